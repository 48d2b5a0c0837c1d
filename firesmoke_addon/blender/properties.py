"""Scene.firesmoke: every render setting of the core as a Blender property, built from the
core's table (core.settings(): default, range, description, enum items and their
descriptions), so the two never drift apart; UI below holds only what is Blender's (label,
slider range, subtype, unit). The add-on's own settings (samples, fire model, planner)
follow."""

from dataclasses import dataclass

import bpy

from .. import core
from ..optics.fire import RADIATIVE_FRACTION
from ..optics.medium import SOOT_ALBEDO
from ..render.passes import passes


@dataclass(frozen=True)
class Ui:
    """How a core setting looks in Blender (its meaning, default and hard range are the
    core's): a plain label, the slider's range for real scenes (typing a value still
    reaches the core's range), Blender's subtype (DISTANCE shows metres, FACTOR a 0-1
    slider) and unit."""

    label: str
    soft: tuple | None = None
    subtype: str = "NONE"
    unit: str = "NONE"


UI = {
    "mode": Ui("Integrator"),
    "step_m": Ui("Step Length", (0.005, 0.5), "DISTANCE", "LENGTH"),
    "emission": Ui("Fire Emission"),
    "single_scattering": Ui("Single Scattering"),
    "light_selection": Ui("Light Selection"),
    "lights_per_step": Ui("Lights per Step", (1, 16)),
    "light_scale": Ui("Light Multiplier", (0.0, 10.0)),
    "placement": Ui("Light Placement"),
    "falloff": Ui("Falloff"),
    "ms_directions": Ui("Directions", (0, 16)),
    "ms_depth": Ui("Bounces", (1, 4)),
    "g": Ui("Anisotropy", (-0.9, 0.9), "FACTOR"),
    "direction_g": Ui("Direction Anisotropy", (-0.9, 0.9), "FACTOR"),
    "gradient_rotation": Ui("Follow Heat Gradient"),
    "gradient_adaptive": Ui("Adaptive Directions"),
    "adaptive_kw_m3": Ui("Gradient per Direction (kW/m\u00b3)", (1.0, 1000.0)),
    "adaptive_max": Ui("Max Directions", (1, 32)),
    "combine": Ui("Combine Directions"),
    "max_depth": Ui("Max Path Length", (1, 256)),
    "seed": Ui("Seed", (0, 1000)),
    "threads": Ui("Threads", (0, 64)),
    "interpolation": Ui("Interpolation"),
    "voxel_cache": Ui("Voxel Cache"),
    "cache_photons": Ui("Cache Photons", (1 << 14, 1 << 22)),
    "cache_noise": Ui("Cache Noise", (0.0, 0.1), "FACTOR"),
    "cache_refine": Ui("Cache Refinement", (1, 4)),
}


def _items(spec: core.Setting) -> list[tuple[str, str, str]]:
    """An enum setting's items: (identifier, label, the item's own description)."""
    return [(item.name, item.name.replace("_", " ").title(), item.description) for item in spec.items]


def _property(spec: core.Setting):
    """The Blender property of a core setting: its default, hard range, description and
    items from the core, the rest from UI."""
    ui = UI[spec.name]
    kw = {"name": ui.label, "description": spec.description}
    if spec.kind == "enum":
        return bpy.props.EnumProperty(items=_items(spec), default=spec.default, **kw)
    if spec.kind == "bool":
        return bpy.props.BoolProperty(default=spec.default, **kw)
    kw.update(default=spec.default, min=spec.min, max=spec.max, subtype=ui.subtype)
    if ui.soft is not None:
        kw.update(soft_min=ui.soft[0], soft_max=ui.soft[1])
    if spec.kind == "int":
        return bpy.props.IntProperty(**kw)
    if spec.kind == "float":
        return bpy.props.FloatProperty(unit=ui.unit, **kw)
    return bpy.props.FloatVectorProperty(size=3, unit=ui.unit, **kw)


# Core settings Blender already holds elsewhere: not properties of their own, read from there.
FROM_BLENDER = {"background": "the scene's World (a plain Background node's colour x strength)"}


class FiresmokeSceneSettings(bpy.types.PropertyGroup):
    __annotations__ = {name: _property(spec) for name, spec in core.settings().items() if name not in FROM_BLENDER}
    __annotations__.update({
        "samples": bpy.props.IntProperty(name="Samples", default=15, min=1, max=1 << 20, soft_max=1024,
                                         description="Camera samples per pixel of a final render"),
        "samples_per_pass": bpy.props.IntProperty(
            name="Samples per Pass", default=1, min=1, max=4096, soft_max=64,
            description="Samples added before the image is updated and Esc is checked"),
        "adaptive_samples": bpy.props.BoolProperty(
            name="Adaptive Samples", default=True,
            description="Take a quarter of the samples in every pixel, then the rest where those differ most (the "
                        "edges of the flames and of solids): the same samples in all, several times less error "
                        "(docs/theory.md)"),
        "medium_model": bpy.props.EnumProperty(
            name="Smoke Model", default="soot",
            items=[("soot", "Soot", "Scattering = soot albedo x extinction (physical, default)"),
                   ("thesis", "Thesis", "Scattering = extinction - FDS absorption (Eq. 3.3)"),
                   ("thesis_constant", "Constant 7.8 m2/g", "Scattering = 7.8 m2/g x soot density")],
            description="How the smoke scatters light (docs/theory.md)"),
        "albedo": bpy.props.FloatProperty(name="Soot Albedo", default=SOOT_ALBEDO, min=0.0, max=1.0, subtype="FACTOR",
                                          description="Visible single-scattering albedo of soot (soot model)"),
        "power": bpy.props.EnumProperty(
            name="Fire Power", default="hrrpuv",
            items=[("hrrpuv", "HRRPUV", "Radiant fraction x heat release rate"),
                   ("stefan_boltzmann", "Stefan-Boltzmann", "Absorption x sigma T^4 / pi")],
            description="What sets how much light the fire gives"),
        "colour": bpy.props.EnumProperty(
            name="Fire Colour", default="locus",
            items=[("locus", "Planckian Locus", "Fast approximation (thesis Eqs. 3.7-3.10)"),
                   ("planck", "Planck's Law", "Blackbody spectrum against the CIE 1931 functions")],
            description="How the fire's colour follows its temperature"),
        "radiative_fraction": bpy.props.FloatProperty(
            name="Radiative Fraction", default=RADIATIVE_FRACTION, min=0.0, max=1.0, subtype="FACTOR",
            description="Share of the heat release rate given off as light (FDS default 0.35)"),
        "fire_intensity": bpy.props.FloatProperty(
            name="Fire Intensity", default=1.0, min=0.0, soft_max=10.0,
            description="Multiplier on the fire's light (emission and fire lights; 1 is the physical value)"),
        "error_budget": bpy.props.EnumProperty(
            name="Error Budget", default="off",
            items=[("off", "Off", "Render every effect the settings ask for"),
                   ("preview", "Preview", "Skip effects worth less than RMS 8/255 and sample for that noise"),
                   ("final", "Final", "Skip effects worth less than RMS 2/255 and sample for that noise"),
                   ("reference", "Reference", "Skip only effects worth less than RMS 0.5/255"),
                   ("custom", "Custom", "The RMS below")],
            description="Let the effect planner choose which effects to render and how many samples, within "
                        "this error (RMS in 0-255 sRGB against the image with every effect)"),
        "error_budget_rms": bpy.props.FloatProperty(
            name="Budget RMS", default=2.0, min=0.0, max=255.0, soft_min=0.25, soft_max=16.0,
            description="Custom error budget: RMS difference in 0-255 sRGB"),
        "denoise": bpy.props.BoolProperty(
            name="Denoise", default=False, update=lambda self, context: _denoise_changed(self),
            description="Run Blender's Denoise compositor node (OpenImageDenoise) on the final render: smooths "
                        "the noise of few-sample previews, and can blur fine smoke; off for physical images. Adds the "
                        "node 'FIRESMOKE Denoise' after Render Layers in the Compositor, and takes it out again"),
        "time_budget_s": bpy.props.FloatProperty(
            name="Time Budget", default=0.0, min=0.0, soft_max=600.0, unit="TIME_ABSOLUTE",
            description="With an error budget: the longest the render may take (seconds; 0 = no limit). The "
                        "planner then takes the samples that fit and reports the noise they leave"),
        "density_to_extinction": bpy.props.FloatProperty(
            name="Extinction per Density (m\u00b2/kg)", default=8700.0, min=0.0, soft_max=20000.0,
            description="For volumes without an extinction grid: extinction (1/m) per unit of density "
                        "(8700 m2/kg turns FDS soot density into its visible extinction)"),
    })

    def budget(self):
        """None (planner off), a preset name or an RMS."""
        if self.error_budget == "off":
            return None
        return self.error_budget_rms if self.error_budget == "custom" else self.error_budget

    def marcher_settings(self, warnings: list | None = None) -> dict:
        """The core's settings: these properties, and the background from the scene's World
        (sync.world_background; what it cannot read goes to `warnings`)."""
        from .sync import world_background

        settings = {name: getattr(self, name) for name in core.settings() if name not in FROM_BLENDER}
        settings["background"] = world_background(self.id_data, warnings)
        return settings


def _denoise_changed(settings):
    from .final import set_denoise

    set_denoise(settings.id_data, settings.denoise)


def _passes_changed(self, context):
    # Blender asks the engine for its passes again (update_render_passes).
    context.view_layer.update_render_passes()


class FiresmokeViewLayerSettings(bpy.types.PropertyGroup):
    """ViewLayer.firesmoke: which of FIRESMOKE's passes (passes.PASS_TABLE) the final
    render writes; Depth is Blender's own `use_pass_z`."""

    __annotations__ = {p.toggle: bpy.props.BoolProperty(name=p.label, description=p.description, default=False,
                                                        update=_passes_changed)
                       for p in passes() if p.toggle and p.toggle != "use_pass_z"}


CLASSES = (FiresmokeSceneSettings, FiresmokeViewLayerSettings)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.firesmoke = bpy.props.PointerProperty(type=FiresmokeSceneSettings)
    bpy.types.ViewLayer.firesmoke = bpy.props.PointerProperty(type=FiresmokeViewLayerSettings)


def unregister():
    del bpy.types.ViewLayer.firesmoke
    del bpy.types.Scene.firesmoke
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
