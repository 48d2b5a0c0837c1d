"""Scene.firesmoke: every render setting as a Blender property, generated from the one
table in marcher.py (SETTINGS, CHOICES, DESCRIPTIONS), so the two never drift apart."""

import bpy

from ..marcher import CHOICES, DESCRIPTIONS, SETTINGS
from ..optics.fire import RADIATIVE_FRACTION
from ..optics.medium import SOOT_ALBEDO

LIMITS = {  # the binding's ranges, so the UI offers only what the core accepts
    "step_m": (1e-4, 10.0), "lights_per_step": (1, 4096), "light_scale": (0.0, 1e6), "ms_directions": (0, 64),
    "ms_depth": (1, 16), "g": (-0.999, 0.999), "direction_g": (-0.999, 0.999), "adaptive_kw_m3": (1e-3, 1e6),
    "adaptive_max": (1, 64), "max_depth": (1, 100000), "seed": (0, 2**31 - 1), "threads": (0, 1024),
}
LABELS = {"step_m": "Step (m)", "g": "Anisotropy", "ms_directions": "Scattering Directions",
          "adaptive_kw_m3": "Adaptive Step (kW/m3)"}


def _property(name, default):
    label = LABELS.get(name, name.replace("_", " ").title())
    kw = {"name": label, "description": DESCRIPTIONS[name]}
    if name in CHOICES:
        items = [(key, key.replace("_", " ").title(), DESCRIPTIONS[name]) for key in CHOICES[name]]
        return bpy.props.EnumProperty(items=items, default=default, **kw)
    if isinstance(default, bool):
        return bpy.props.BoolProperty(default=default, **kw)
    lo, hi = LIMITS.get(name, (None, None))
    if isinstance(default, int):
        return bpy.props.IntProperty(default=default, min=lo if lo is not None else -2**31,
                                     max=hi if hi is not None else 2**31 - 1, **kw)
    if isinstance(default, float):
        return bpy.props.FloatProperty(default=default, min=lo if lo is not None else -1e30,
                                       max=hi if hi is not None else 1e30, **kw)
    return bpy.props.FloatVectorProperty(default=default, size=3, min=0.0, subtype="COLOR", **kw)


class FiresmokeSceneSettings(bpy.types.PropertyGroup):
    __annotations__ = {name: _property(name, default) for name, default in SETTINGS.items()}
    __annotations__.update({
        "samples": bpy.props.IntProperty(name="Samples", default=15, min=1, max=1 << 20,
                                         description="Camera samples per pixel of a final render"),
        "samples_per_pass": bpy.props.IntProperty(
            name="Samples per Pass", default=1, min=1, max=4096,
            description="Samples added before the image is updated and Esc is checked"),
        "medium_model": bpy.props.EnumProperty(
            name="Smoke Model", default="soot",
            items=[("soot", "Soot", "Scattering = soot albedo x extinction (physical, default)"),
                   ("thesis", "Thesis", "Scattering = extinction - FDS absorption (Eq. 3.3)"),
                   ("thesis_constant", "Constant 7.8 m2/g", "Scattering = 7.8 m2/g x soot density")],
            description="How the smoke scatters light (docs/theory.md)"),
        "albedo": bpy.props.FloatProperty(name="Soot Albedo", default=SOOT_ALBEDO, min=0.0, max=1.0,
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
            name="Radiative Fraction", default=RADIATIVE_FRACTION, min=0.0, max=1.0,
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
            name="Budget RMS", default=2.0, min=0.0, max=255.0,
            description="Custom error budget: RMS difference in 0-255 sRGB"),
        "time_budget_s": bpy.props.FloatProperty(
            name="Time Budget", default=0.0, min=0.0, soft_max=600.0, unit="TIME_ABSOLUTE",
            description="With an error budget: the longest the render may take (seconds; 0 = no limit). The "
                        "planner then takes the samples that fit and reports the noise they leave"),
        "density_to_extinction": bpy.props.FloatProperty(
            name="Extinction per Density", default=8700.0, min=0.0,
            description="For volumes without an extinction grid: extinction (1/m) per unit of density "
                        "(8700 m2/kg turns FDS soot density into its visible extinction)"),
    })

    def budget(self):
        """None (planner off), a preset name or an RMS."""
        if self.error_budget == "off":
            return None
        return self.error_budget_rms if self.error_budget == "custom" else self.error_budget

    def marcher_settings(self) -> dict:
        return {name: (tuple(getattr(self, name)) if name == "background" else getattr(self, name))
                for name in SETTINGS}


CLASSES = (FiresmokeSceneSettings,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.firesmoke = bpy.props.PointerProperty(type=FiresmokeSceneSettings)


def unregister():
    del bpy.types.Scene.firesmoke
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
