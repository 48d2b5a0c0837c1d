"""Exposure: one scene-referred scale per case, set once at import, the same for every frame.

FIRESMOKE (and Cycles from the same grids) renders physical radiance in W/(m2 sr); a
flame's is 1e2-1e4, so what reaches the view transform at exposure 0 is luck: a 64 kW
burner renders blown to white, a smoke-only frame black. A camera sets its exposure once
for the scene, not per frame (per-frame auto exposure makes a sequence flicker), so
firesmoke does the same:

- the case's *reference radiance* L_ref is the brightest flame radiance seen along the
  grid's six axis directions (the emission-absorption integral through every column, the
  `percentile` over the lit columns of their brightest colour channel, since a flame's red is
  about four times its luminance and clips first, over up to `max_frames` frames spread over the
  imported time range): it depends on the case, not on the camera or the frame;
- the exposure is EV = log2(KEY / L_ref), so the brightest flame lands at scene-linear
  KEY. The importer stores it as Blender's own view exposure (Colour Management >
  Exposure), which FIRESMOKE, Cycles, EEVEE and the headless command all apply, and which
  the artist can change like any other Blender setting.

KEY = 4 puts the flame's core two stops under the white point of Blender's default view
transform (AgX maps about 16 to white; 4 shows as 0.91) and two over Standard's: a bright
but unclipped flame under AgX. The room the fire lights is about 2000 times darker than
the flame (room_fire_small: its floor at 5 W/(m2 sr) near the couch against 1e4 in the
flame), so it shows dim, as it would to a camera exposed for the flame; lamps or a higher
exposure show more of it. A case with no fire at all has
no L_ref: `exposure_ev` then exposes for a lamp of the given irradiance on a white diffuse
surface (radiance E / pi), the default light rig's.
"""

from __future__ import annotations

import math

import numpy as np

from ..fds.case import FdsCase
from .scene import RenderScene, scene_from_frame

KEY = 4.0               # scene-linear value the reference radiance maps to
PERCENTILE = 99.0       # of the lit columns' brightest channel
MIN_EV, MAX_EV = -30.0, 30.0


def axis_radiance_maps(scene: RenderScene) -> list[np.ndarray]:
    """Six orthographic views along +-x, +-y, +-z of the emission-absorption integral
    L = sum_k j_k (1 - exp(-sigma_k d)) / sigma_k exp(-tau_before_k), voxel-constant (Eq. 3.5
    without scattering), as the brightest RGB channel (W/(m2 sr)) per column."""
    if scene.emission is None:
        return []
    emission = np.asarray(scene.emission, np.float64)
    sigma = np.maximum(np.asarray(scene.sigma_t, np.float64), 0.0)[..., None]
    maps = []
    for axis in range(3):
        d = scene.grid.spacing_m[axis]
        tau = sigma * d
        # Each voxel's own emission over its length: j d for a clear voxel, j (1 - e^-tau)/sigma.
        own = np.where(tau > 1e-6, emission * -np.expm1(-tau) / np.where(sigma > 0, sigma, 1.0), emission * d)
        for flip in (False, True):
            o, t = (np.flip(own, axis), np.flip(tau, axis)) if flip else (own, tau)
            before = np.cumsum(t, axis=axis) - t
            maps.append((o * np.exp(-before)).sum(axis=axis).max(axis=-1))
    return maps


def reference_radiance(scenes, percentile: float = PERCENTILE) -> float:
    """L_ref (W/(m2 sr)) of render scenes: the percentile of the brightest channel of every
    lit column of their axis views; 0 if nothing emits."""
    values = [m[m > 0].ravel() for s in scenes for m in axis_radiance_maps(s)]
    values = np.concatenate(values) if values else np.zeros(0)
    return float(np.percentile(values, percentile)) if values.size else 0.0


def exposure_ev(reference_radiance_w_m2_sr: float, lamp_irradiance_w_m2: float = 0.0) -> float:
    """Blender's view exposure (stops) that maps the reference radiance to KEY; with no fire,
    the radiance E / pi of a white diffuse surface under the lamp; 0 with neither."""
    level = reference_radiance_w_m2_sr
    if not (math.isfinite(level) and level > 0):
        level = lamp_irradiance_w_m2 / math.pi if math.isfinite(lamp_irradiance_w_m2) else 0.0
    if not level > 0:
        return 0.0
    return float(np.clip(math.log2(KEY / level), MIN_EV, MAX_EV))


def case_reference_radiance(case: FdsCase, times_s, source: str = "auto", max_frames: int = 6,
                            mesh: int | None = None, **scene_options) -> float:
    """L_ref of a case over the FDS times it shows (the frames nearest up to `max_frames`
    times spread evenly over them), with the render scene's fire model (`scene_options` as for
    scene.scene_from_fields)."""
    times = np.unique(np.asarray(times_s, np.float64))
    if times.size == 0:
        return 0.0
    picks = times[np.unique(np.linspace(0, times.size - 1, min(max_frames, times.size)).round().astype(int))]
    scenes = []
    for t in picks:
        # One scene per block of touching meshes (one for most cases; meshes far apart: several).
        frames = [case.read(float(t), source=source, mesh=mesh)] if mesh else \
            case.read_sparse(float(t), source=source).blocks
        for frame in frames:
            if {"temperature_k", "hrrpuv_kw_m3", "extinction_per_m"} <= set(frame.fields):  # else cold smoke: no fire
                scenes.append(scene_from_frame(frame, **scene_options))
    return reference_radiance(scenes)
