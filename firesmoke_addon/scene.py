"""The render-ready scene: plain arrays for the native core, built from an FDS frame.

No bpy and no native import here: the Blender shell, the command line and the
benchmarks all build a `RenderScene` the same way and hand it to `marcher.Marcher`.
Grids are float32 C-order [i, j, k] = [x, y, z] at cell centres on `GridSpec`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .fds.case import Frame
from .fds.grid import GridSpec
from .optics import fire, medium

LAMP_POINT, LAMP_SPOT, LAMP_SUN = 0, 1, 2


@dataclass
class Lamp:
    """An external light. Point and spot: `rgb` is intensity (W/sr); sun: irradiance (W/m2).
    `direction` is the way the light travels (spot axis, sun rays)."""

    kind: str
    rgb: tuple[float, float, float]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    spot_angle_rad: float = np.pi / 4  # full cone angle, as Blender's spot_size
    spot_blend: float = 0.15

    def row(self) -> list[float]:
        kind = {"point": LAMP_POINT, "spot": LAMP_SPOT, "sun": LAMP_SUN}[self.kind]
        cos_outer = float(np.cos(self.spot_angle_rad / 2))
        cos_inner = float(np.cos(self.spot_angle_rad / 2 * (1 - self.spot_blend)))
        return [kind, *self.position, *self.direction, *self.rgb, cos_outer, cos_inner]


@dataclass
class RenderScene:
    grid: GridSpec
    sigma_t: np.ndarray                 # extinction, 1/m
    sigma_s: np.ndarray                 # scattering, 1/m
    emission: np.ndarray | None = None  # j, W/(m3 sr), RGB [..., 3]
    solid: np.ndarray | None = None     # 1 in opaque cells
    hrrpuv_kw_m3: np.ndarray | None = None
    lights: np.ndarray = field(default_factory=lambda: np.zeros((0, 7), np.float32))
    lamps: list[Lamp] = field(default_factory=list)
    _index_grids: dict = field(default_factory=dict)
    _gradient: np.ndarray | None = None

    def light_index(self, rule: str) -> np.ndarray:
        if rule not in self._index_grids:
            self._index_grids[rule] = fire.light_index_grid(self.lights, self.grid.shape, self.grid.min_corner_m,
                                                            self.grid.spacing_m, rule)
        return self._index_grids[rule]

    def gradient(self) -> np.ndarray | None:
        if self._gradient is None and self.hrrpuv_kw_m3 is not None:
            self._gradient = fire.hrrpuv_gradient(self.hrrpuv_kw_m3)
        return self._gradient

    def lamp_array(self) -> np.ndarray | None:
        if not self.lamps:
            return None
        return np.array([lamp.row() for lamp in self.lamps], np.float32)


def scene_from_fields(fields: dict, grid: GridSpec, solid: np.ndarray | None = None, medium_model: str = "soot",
                      albedo: float = medium.SOOT_ALBEDO, power: str = "hrrpuv", colour: str = "locus",
                      radiative_fraction: float = fire.RADIATIVE_FRACTION,
                      fire_intensity: float = 1.0, min_hrrpuv_kw_m3: float = fire.MIN_HRRPUV_KW_M3,
                      lit_temperature_k: float = fire.LIT_TEMPERATURE_K) -> RenderScene:
    """Coefficients, emission and fire lights from named fields (see optics/ for each rule).
    `fire_intensity` multiplies the fire's source term (an artist's control; 1 is physical);
    `min_hrrpuv_kw_m3` and `lit_temperature_k` are where the HRRPUV and the Stefan-Boltzmann
    power rules fade in (optics/fire.py).

    Needs extinction_per_m, temperature_k and hrrpuv_kw_m3; absorption_per_m and soot_kg_m3
    where the medium model asks for them."""
    missing = {"extinction_per_m", "temperature_k", "hrrpuv_kw_m3"} - set(fields)
    if missing:
        raise ValueError(f"the scene needs the fields {', '.join(sorted(missing))}")
    sigma_t, sigma_s = medium.coefficients(fields["extinction_per_m"], fields.get("absorption_per_m"),
                                           fields.get("soot_kg_m3"), medium_model, albedo)
    kappa = sigma_t - np.maximum(sigma_s, 0) if power == "stefan_boltzmann" else None
    if not (np.isfinite(fire_intensity) and fire_intensity >= 0):
        raise ValueError(f"fire intensity {fire_intensity} must be a finite number >= 0")
    emission = fire.emission_w_m3_sr(fields["temperature_k"], fields["hrrpuv_kw_m3"], kappa, power, colour,
                                     radiative_fraction, min_hrrpuv_kw_m3, lit_temperature_k)
    if fire_intensity != 1.0:
        emission = (emission * np.float32(fire_intensity)).astype(np.float32)
    lights = fire.point_lights(emission, grid.min_corner_m, grid.spacing_m)
    return RenderScene(grid, sigma_t, sigma_s, emission, None if solid is None else solid.astype(np.float32),
                       np.asarray(fields["hrrpuv_kw_m3"], np.float32), lights)


def scene_from_frame(frame: Frame, **options) -> RenderScene:
    """The render scene of one FDS frame (options as for scene_from_fields)."""
    return scene_from_fields(frame.fields, frame.grid, frame.solid, **options)
