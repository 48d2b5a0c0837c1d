"""The FIRESMOKE render engine: a thin shell whose callbacks call final.py (final renders)
and viewport.py (the viewport preview), its panels in Render and View Layer Properties,
and the list of Blender's own panels that apply to it (BLENDER_PANELS)."""

import bpy

from ..render.passes import passes
from . import final, viewport

# Blender's own panels that show settings FIRESMOKE uses, by name; register() adds
# "FIRESMOKE" to their COMPAT_ENGINES (the way custom engines join built-in panels) and
# unregister() takes it out again. Left out on purpose: Cycles' and EEVEE's own panels,
# stereoscopy (the engine renders one view), light probes, Freestyle, grease pencil,
# simplify, motion blur, and the volume object's render settings (FIRESMOKE reads the grids
# as they are). A name missing in a Blender version is skipped (VERSION_SPECIFIC_PANELS
# lists those).
BLENDER_PANELS = (
    # Output Properties: resolution, frame range, output file, metadata, post-processing
    "RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_time_stretching",
    "RENDER_PT_output", "RENDER_PT_output_views", "RENDER_PT_output_color_management",
    "RENDER_PT_output_pixel_density", "RENDER_PT_encoding", "RENDER_PT_encoding_video", "RENDER_PT_encoding_audio",
    "RENDER_PT_stamp", "RENDER_PT_stamp_note", "RENDER_PT_stamp_burn", "RENDER_PT_post_processing",
    # Render Properties: colour management (view transform, look, exposure, gamma, curves)
    "RENDER_PT_color_management", "RENDER_PT_color_management_curves", "RENDER_PT_color_management_white_balance",
    "RENDER_PT_color_management_display_settings",  # Blender 4.x
    "RENDER_PT_color_management_advanced", "RENDER_PT_color_management_working_space",  # Blender 5.x
    # View Layer Properties: use for rendering
    "VIEWLAYER_PT_layer",
    # Camera: lens (focal length, type, shift: orthographic and shift are refused with a
    # message), sensor, depth of field (refused, so the artist can turn it off), display
    "DATA_PT_context_camera", "DATA_PT_lens", "DATA_PT_camera", "DATA_PT_camera_dof",
    "DATA_PT_camera_dof_aperture", "DATA_PT_camera_display", "DATA_PT_camera_display_composition_guides",
    "DATA_PT_camera_safe_areas", "DATA_PT_camera_safe_areas_center_cut", "DATA_PT_camera_background_image",
    "DATA_PT_camera_animation", "DATA_PT_custom_props_camera", "CAMERA_PT_presets", "CAMERA_PT_safe_areas_presets",
    # Lights: which light, spot shape (type, colour and power: FIRESMOKE_PT_light; Blender's
    # DATA_PT_light draws only the type, each engine draws the rest)
    "DATA_PT_context_light", "DATA_PT_spot", "DATA_PT_light_animation", "DATA_PT_custom_props_light",
    # The FDS volume: its file and grids; objects: visibility and the fire lights' custom
    # property `intensity`
    "DATA_PT_context_volume", "DATA_PT_volume_file", "DATA_PT_volume_grids", "DATA_PT_volume_viewport_display",
    "DATA_PT_volume_animation", "DATA_PT_custom_props_volume", "OBJECT_PT_visibility", "OBJECT_PT_custom_props",
    "DATA_PT_context_mesh", "DATA_PT_custom_props_mesh",
    # World: which world the scene uses, its surface (a plain Background node's colour and
    # strength are FIRESMOKE's environment: sync.world_background), its custom properties
    "WORLD_PT_context_world", "EEVEE_WORLD_PT_surface", "WORLD_PT_custom_props",
)

# The names of BLENDER_PANELS that only some Blender versions have.
VERSION_SPECIFIC_PANELS = {"RENDER_PT_color_management_display_settings": "4.x",
                           "RENDER_PT_color_management_advanced": "5.x",
                           "RENDER_PT_color_management_working_space": "5.x"}


class FiresmokeRenderEngine(bpy.types.RenderEngine):
    bl_idname = "FIRESMOKE"
    bl_label = "FIRESMOKE"
    bl_use_preview = False
    bl_use_postprocess = True  # the compositor (Denoise) and sequencer run on its renders

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.preview = None  # the viewport's progressive image (viewport.py)

    def __del__(self):
        preview = getattr(self, "preview", None)
        if preview is not None:
            preview.stop()

    def render(self, depsgraph):
        final.render_final(self, depsgraph)

    def update_render_passes(self, scene=None, renderlayer=None):
        for spec in final.enabled_passes(renderlayer):
            self.register_pass(scene, renderlayer, spec.name, len(spec.channels), spec.channels, spec.kind)

    def view_update(self, context, depsgraph):
        if self.preview is None:
            self.preview = viewport.Preview(self.tag_redraw)
        self.preview.update(depsgraph)

    def view_draw(self, context, depsgraph):
        if self.preview is None:
            self.view_update(context, depsgraph)
        viewport.draw(self, context, depsgraph, self.preview)


class _FiresmokePanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    COMPAT_ENGINES = {"FIRESMOKE"}  # noqa: RUF012 - the set Blender panels use
    # The settings the panel shows, in order, on Scene.firesmoke (drawn with plain
    # labels and units from properties.py; each setting is drawn by exactly one panel).
    settings: tuple = ()

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        props = context.scene.firesmoke
        for name in self.settings:
            column = layout.column()
            column.active = setting_applies(props, name)
            column.prop(props, name)


def setting_applies(props, name: str) -> bool:
    """Whether a setting changes the render with the others as they are (a setting that
    does not is drawn greyed out, as Cycles does)."""
    multiple = props.ms_directions > 0
    return {
        "max_depth": props.mode in ("reference", "cache", "cache_unbiased"),
        "cache_photons": props.mode in ("cache", "cache_unbiased"),
        "cache_noise": props.mode in ("cache", "cache_unbiased"),
        "cache_refine": props.mode in ("cache", "cache_unbiased"),
        "ms_depth": multiple, "combine": multiple, "direction_g": multiple, "gradient_rotation": multiple,
        "gradient_adaptive": multiple, "adaptive_kw_m3": multiple and props.gradient_adaptive,
        "adaptive_max": multiple and props.gradient_adaptive,
        "lights_per_step": props.light_selection in ("monte_carlo", "power"),
        "albedo": props.medium_model == "soot",
        "error_budget_rms": props.error_budget == "custom",
        "time_budget_s": props.error_budget != "off",
    }.get(name, True)


class FIRESMOKE_PT_sampling(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Sampling"
    settings = ("mode", "samples", "adaptive_samples", "samples_per_pass", "step_m", "cache_photons", "cache_noise", "cache_refine", "seed")


class FIRESMOKE_PT_light_paths(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Light Paths"
    settings = ("emission", "single_scattering", "max_depth")


class FIRESMOKE_PT_multiple_scattering(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Multiple Scattering"
    bl_parent_id = "FIRESMOKE_PT_light_paths"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012 - the set Blender panels use
    settings = ("ms_directions", "ms_depth", "combine", "direction_g", "gradient_rotation", "gradient_adaptive",
                "adaptive_kw_m3", "adaptive_max")


class FIRESMOKE_PT_fire(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Fire"
    settings = ("power", "colour", "radiative_fraction", "fire_intensity")


class FIRESMOKE_PT_fire_lights(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Fire Lights"
    bl_parent_id = "FIRESMOKE_PT_fire"
    settings = ("light_selection", "lights_per_step", "light_scale", "placement", "falloff")


class FIRESMOKE_PT_medium(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Medium"
    settings = ("medium_model", "albedo", "g", "density_to_extinction", "interpolation")


class FIRESMOKE_PT_film(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Film"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012 - the set Blender panels use
    settings = ("denoise",)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(context.scene.render, "film_transparent", text="Transparent")
        _FiresmokePanel.draw(self, context)


class FIRESMOKE_PT_performance(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Performance"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012 - the set Blender panels use
    settings = ("threads", "voxel_cache")


class FIRESMOKE_PT_planner(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Planner"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012 - the set Blender panels use
    settings = ("error_budget", "error_budget_rms", "time_budget_s")


class FIRESMOKE_PT_planner_report(_FiresmokePanel, bpy.types.Panel):
    """What the effect planner decided for the last final render, and why."""

    bl_label = "Last Render"
    bl_parent_id = "FIRESMOKE_PT_planner"

    def draw(self, context):
        plan = final.last_render.get("plan")
        if not plan:
            self.layout.label(text="Set an Error Budget and render to see the planner's choices")
            return
        for d in plan:
            row = self.layout.row()
            row.label(text=f"{d['effect']}: {d['decision']}")
            row.label(text=f"RMS {d['estimated_error']:.2f}")
            self.layout.label(text=f"    {d['reason']}")


class FIRESMOKE_PT_cross_check(_FiresmokePanel, bpy.types.Panel):
    bl_label = "Cycles Cross-Check"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012 - the set Blender panels use

    def draw(self, context):
        column = self.layout.column()
        column.operator("firesmoke.cycles_compare")
        column.operator("firesmoke.cycles_setup")


class FIRESMOKE_PT_passes(bpy.types.Panel):
    """View Layer Properties > Passes: one toggle per pass of passes.PASS_TABLE."""

    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "view_layer"
    bl_label = "Passes"
    COMPAT_ENGINES = {"FIRESMOKE"}  # noqa: RUF012 - the set Blender panels use

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        view_layer = context.view_layer
        column = layout.column(heading="Include", align=True)
        for spec in passes():
            if spec.toggle == "use_pass_z":
                column.prop(view_layer, "use_pass_z", text=spec.label)
            elif spec.toggle:
                column.prop(view_layer.firesmoke, spec.toggle)


class FIRESMOKE_PT_light(bpy.types.Panel):
    """Light Properties > Light: what FIRESMOKE takes from a lamp (sync.lamps)."""

    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "data"
    bl_label = "Light"
    COMPAT_ENGINES = {"FIRESMOKE"}  # noqa: RUF012 - the set Blender panels use

    @classmethod
    def poll(cls, context):
        return context.light is not None and context.engine in cls.COMPAT_ENGINES

    def draw(self, context):
        layout = self.layout
        light = context.light
        layout.row().prop(light, "type", expand=True)
        layout.use_property_split = True
        layout.use_property_decorate = False
        if light.type == "AREA":
            layout.label(text="FIRESMOKE renders an area light as a point at its centre, cosine falloff", icon="INFO")
            return
        column = layout.column()
        column.prop(light, "color")
        # A point or spot of power P (W) is an intensity of P/(4 pi) W/sr; a sun's strength
        # is its irradiance (W/m2).
        column.prop(light, "energy", text="Strength" if light.type == "SUN" else "Power")


SETTINGS_PANELS = (FIRESMOKE_PT_sampling, FIRESMOKE_PT_light_paths, FIRESMOKE_PT_multiple_scattering,
                   FIRESMOKE_PT_fire, FIRESMOKE_PT_fire_lights, FIRESMOKE_PT_medium, FIRESMOKE_PT_film,
                   FIRESMOKE_PT_performance, FIRESMOKE_PT_planner)
CLASSES = (FiresmokeRenderEngine, *SETTINGS_PANELS, FIRESMOKE_PT_planner_report, FIRESMOKE_PT_cross_check,
           FIRESMOKE_PT_passes, FIRESMOKE_PT_light)


def blender_panels() -> list:
    """Blender's panel classes of BLENDER_PANELS that this Blender has."""
    return [getattr(bpy.types, name) for name in BLENDER_PANELS if hasattr(bpy.types, name)]


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    for panel in blender_panels():
        panel.COMPAT_ENGINES.add(FiresmokeRenderEngine.bl_idname)


def unregister():
    for panel in blender_panels():
        panel.COMPAT_ENGINES.discard(FiresmokeRenderEngine.bl_idname)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
