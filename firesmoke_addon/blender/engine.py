"""The FIRESMOKE render engine: a thin shell whose callbacks call render.py (final renders)
and viewport.py (the viewport preview)."""

import bpy

from . import render, viewport


class FiresmokeRenderEngine(bpy.types.RenderEngine):
    bl_idname = "FIRESMOKE"
    bl_label = "FIRESMOKE"
    bl_use_preview = False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.preview = None  # the viewport's progressive image (viewport.py)

    def render(self, depsgraph):
        render.render_final(self, depsgraph)

    def view_update(self, context, depsgraph):
        if self.preview is None:
            self.preview = viewport.Preview()
        self.preview.update(depsgraph)

    def view_draw(self, context, depsgraph):
        if self.preview is None:
            self.view_update(context, depsgraph)
        viewport.draw(self, context, depsgraph, self.preview)


class _RenderPropertiesPanel:
    """Where FIRESMOKE's panels live: Render Properties, shown while FIRESMOKE renders."""

    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    COMPAT_ENGINES = {"FIRESMOKE"}  # noqa: RUF012 - the set Blender panels use

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES


class FIRESMOKE_PT_render(_RenderPropertiesPanel, bpy.types.Panel):
    bl_label = "FIRESMOKE"

    def draw(self, context):
        props = context.scene.firesmoke
        layout = self.layout
        layout.use_property_split = True
        groups = {
            "Sampling": ("mode", "samples", "samples_per_pass", "step_m", "seed", "threads"),
            "Light Paths": ("emission", "single_scattering", "ms_directions", "ms_depth", "max_depth", "combine"),
            "Fire Lights": ("light_selection", "lights_per_step", "light_scale", "placement", "falloff",
                            "power", "colour", "radiative_fraction", "fire_intensity"),
            "Scattering Directions": ("direction_g", "gradient_rotation", "gradient_adaptive", "adaptive_kw_m3",
                                      "adaptive_max"),
            "Smoke": ("medium_model", "albedo", "g", "density_to_extinction", "background"),
            "Performance": ("voxel_cache", "error_budget", "error_budget_rms", "time_budget_s"),
        }
        for title, names in groups.items():
            box = layout.box()
            box.label(text=title)
            for name in names:
                box.prop(props, name)


class FIRESMOKE_PT_planner(_RenderPropertiesPanel, bpy.types.Panel):
    """What the effect planner decided for the last final render, and why."""

    bl_label = "FIRESMOKE Planner Report"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012 - the set Blender panels use

    def draw(self, context):
        plan = render.last_render.get("plan")
        if not plan:
            self.layout.label(text="Set an Error Budget and render to see the planner's choices")
            return
        for d in plan:
            row = self.layout.row()
            row.label(text=f"{d['effect']}: {d['decision']}")
            row.label(text=f"RMS {d['estimated_error']:.2f}")
            self.layout.label(text=f"    {d['reason']}")


CLASSES = (FiresmokeRenderEngine, FIRESMOKE_PT_render, FIRESMOKE_PT_planner)
