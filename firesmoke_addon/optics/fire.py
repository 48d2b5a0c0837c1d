"""Fire lights and emission from FDS fields (Shin 2013, Sections 3.3 and 3.4), per voxel.

Everything here is per voxel, not per ray, so it is numpy; the native core gets arrays.

Emission source j (W/(m3 sr), RGB), one model under every render mode (docs/theory.md):
- power from HRRPUV (default): j = chi_r q''' w(q''') / (4 pi), chi_r the radiative fraction
  (FDS's default RADIATIVE_FRACTION 0.35), q''' in W/m3, in *every* voxel that releases heat:
  a frame's radiant power is chi_r times its heat release rate, as in FDS's own radiation
  model, so the fire's brightness follows the HRR curve and no voxel switches on or off.
  w ramps linearly from 0 at MIN_HRRPUV_KW_M3 to 1 at twice that (a continuous floor that
  keeps the count of fire lights sane and loses about 1% of the power on the shipped cases);
- power from Stefan-Boltzmann: j = kappa sigma T^4 / pi, the emission of a grey medium of
  absorption coefficient kappa (1/m), faded in linearly over the LIT_FADE_K below
  LIT_TEMPERATURE_K (the thesis's Algorithm 2 switches voxels on at 1000 K; the fade keeps
  that rule without the switch, and keeps warm smoke, whose T^4 is infrared, dark);
- colour: the fire colour at max(T, FLAME_COLOUR_FLOOR_K) (colour.py), of unit luminance, so
  luminance carries j. A voxel that burns holds a flame sheet FDS does not resolve, so its
  cell-mean temperature is diluted by the cold gas beside the sheet (the median burning
  voxel of room_fire_small at 12 s is at 805 K, the tenth percentile at 456 K): the floor is
  a typical soot temperature of luminous flames, so those voxels glow orange, not the deep
  red of the locus's 1000 K start.

The thesis's point lights are the same emission lumped per voxel: a lit voxel of
volume V is a point light of intensity I = j V (W/sr) at its centre.
"""

from __future__ import annotations

import numpy as np

from .. import core
from .colour import LUMINANCE_WEIGHTS, locus_rgb, planck_rgb

LIT_TEMPERATURE_K = 1000.0  # Algorithm 2's threshold; also the coolest colour of the locus
LIT_FADE_K = 200.0          # Stefan-Boltzmann power fades in over this many kelvin below it
MIN_HRRPUV_KW_M3 = 10.0     # HRRPUV power fades in from here to twice this
FLAME_COLOUR_FLOOR_K = 1300.0  # the coolest colour a burning voxel takes
STEFAN_BOLTZMANN_W_M2_K4 = 5.670374419e-8
RADIATIVE_FRACTION = 0.35
LUMINANCE = LUMINANCE_WEIGHTS  # linear sRGB -> Y


def fire_colour(temperature_k: np.ndarray, method: str = "locus") -> np.ndarray:
    if method == "locus":
        return locus_rgb(temperature_k)
    if method == "planck":
        return planck_rgb(temperature_k)
    raise ValueError(f"colour method {method!r} is not 'locus' or 'planck'")


def emission_w_m3_sr(temperature_k: np.ndarray, hrrpuv_kw_m3: np.ndarray, absorption_per_m: np.ndarray | None,
                     power: str = "hrrpuv", colour: str = "locus",
                     radiative_fraction: float = RADIATIVE_FRACTION,
                     min_hrrpuv_kw_m3: float = MIN_HRRPUV_KW_M3,
                     lit_temperature_k: float = LIT_TEMPERATURE_K) -> np.ndarray:
    """RGB emission source j (W/(m3 sr)) per voxel, float32 [..., 3]; 0 where nothing burns.

    Both power rules are continuous in the data (no voxel jumps from dark to full emission):
    HRRPUV power ramps in from `min_hrrpuv_kw_m3` to twice it; Stefan-Boltzmann power from
    `lit_temperature_k - LIT_FADE_K` to `lit_temperature_k`."""
    temperature_k = np.asarray(temperature_k)
    if not (np.isfinite(min_hrrpuv_kw_m3) and min_hrrpuv_kw_m3 >= 0):
        raise ValueError(f"minimum HRRPUV {min_hrrpuv_kw_m3} kW/m3 must be a finite number >= 0")
    if not (np.isfinite(lit_temperature_k) and lit_temperature_k > LIT_FADE_K):
        raise ValueError(f"lit temperature {lit_temperature_k} K must be a finite number > {LIT_FADE_K:g} K")
    # Only voxels that can emit are computed (in float64): HRRPUV > 0, or absorption > 0 for
    # Stefan-Boltzmann; elsewhere j is 0. A large grid then costs its output, not float64 copies.
    if power == "hrrpuv":
        # FDS writes small negative HRRPUV values; they emit nothing.
        hrrpuv = np.asarray(hrrpuv_kw_m3).reshape(-1)
        candidates = np.flatnonzero(hrrpuv > 0)
        q = hrrpuv[candidates].astype(np.float64)
        if min_hrrpuv_kw_m3 > 0:
            weight = np.clip(q / min_hrrpuv_kw_m3 - 1.0, 0.0, 1.0)
        else:
            weight = np.ones_like(q)
        j = radiative_fraction * q * weight * 1e3 / (4.0 * np.pi)
    elif power == "stefan_boltzmann":
        if absorption_per_m is None:
            raise ValueError("Stefan-Boltzmann power needs the absorption coefficient")
        kappa = np.asarray(absorption_per_m)
        temperature_k, kappa = np.broadcast_arrays(temperature_k, kappa)
        kappa = kappa.reshape(-1)
        candidates = np.flatnonzero(kappa > 0)
        t = temperature_k.reshape(-1)[candidates].astype(np.float64)
        weight = np.clip((t - (lit_temperature_k - LIT_FADE_K)) / LIT_FADE_K, 0.0, 1.0)
        j = np.maximum(kappa[candidates], 0.0) * STEFAN_BOLTZMANN_W_M2_K4 * t**4 / np.pi * weight
    else:
        raise ValueError(f"power {power!r} is not 'hrrpuv' or 'stefan_boltzmann'")
    out = np.zeros(temperature_k.shape + (3,), np.float32)
    lit = j > 0
    if lit.any():
        where = candidates[lit]
        t_lit = temperature_k.reshape(-1)[where].astype(np.float64)
        out.reshape(-1, 3)[where] = (j[lit][:, None] * fire_colour(np.maximum(t_lit, FLAME_COLOUR_FLOOR_K),
                                                                   colour)).astype(np.float32)
    return out


def radiant_power_w(emission: np.ndarray, spacing_m) -> float:
    """A frame's radiant power (W): 4 pi times the luminance of j summed over the voxels'
    volume (j is isotropic, and its luminance carries its power)."""
    lum = np.asarray(emission, dtype=np.float64) @ LUMINANCE
    return float(4.0 * np.pi * lum.sum() * np.prod(spacing_m))


def no_lights() -> np.ndarray:
    """An empty array of fire-light rows (core.light_fields)."""
    return np.zeros((0, core.row_floats(core.light_fields())), np.float32)


def point_lights(emission: np.ndarray, min_corner_m, spacing_m) -> np.ndarray:
    """The lit voxels as point lights: float32 rows of the core's fire-light fields
    (core.light_fields): position x, y, z (m), rgb intensity (W/sr) = j V, and the
    radius (m) of the sphere inscribed in the voxel."""
    fields = core.light_fields()
    lit = np.nonzero(emission.max(axis=-1) > 0)
    volume = float(np.prod(spacing_m))
    lights = np.empty((len(lit[0]), core.row_floats(fields)), np.float32)
    lights[:, fields["position"].columns] = np.stack(
        [min_corner_m[a] + (lit[a] + 0.5) * spacing_m[a] for a in range(3)], axis=-1)
    lights[:, fields["rgb"].columns] = emission[lit] * volume
    lights[:, fields["radius"].columns] = 0.5 * min(spacing_m)
    return lights


def voxel_placement(divisions: int = 10, seed: int = 7) -> np.ndarray:
    """Section 3.3.3 voxel sampling: divisions^3 mini-voxel centres with half jitter
    (at most a quarter of a mini-voxel either way), in voxel units [-0.5, 0.5]^3."""
    rng = np.random.default_rng(seed)
    c = (np.arange(divisions) + 0.5) / divisions - 0.5
    grid = np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1).reshape(-1, 3)
    jitter = (rng.random(grid.shape) - 0.5) * 0.5 / divisions
    return (grid + jitter).astype(np.float32)


def hrrpuv_gradient(hrrpuv_kw_m3: np.ndarray) -> np.ndarray:
    """Eqs. 3.11-3.13: v = (1/6) sum over the six neighbours of (unit direction) x
    (HRRPUV_neighbour - HRRPUV_voxel), in kW/m3 per voxel; float32 [..., 3]. Missing
    neighbours at the grid's edge count as equal to the voxel."""
    h = np.asarray(hrrpuv_kw_m3, dtype=np.float64)
    out = np.zeros(h.shape + (3,), np.float64)
    for a in range(3):
        padded = np.pad(h, [(1, 1) if b == a else (0, 0) for b in range(3)], mode="edge")
        ahead = np.take(padded, range(2, h.shape[a] + 2), axis=a)
        behind = np.take(padded, range(h.shape[a]), axis=a)
        out[..., a] = ((ahead - h) - (behind - h)) / 6.0
    return out.astype(np.float32)


def _voxel_centres(shape, min_corner_m, spacing_m) -> np.ndarray:
    axes = [min_corner_m[a] + (np.arange(shape[a]) + 0.5) * spacing_m[a] for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def light_index_grid(lights: np.ndarray, shape, min_corner_m, spacing_m, rule: str = "closest",
                     chunk: int = 4096) -> np.ndarray:
    """Per-voxel light for the index-grid light selection, int32 `shape` (-1 with no lights).

    - "closest" (Section 3.3.2): the light in the nearest lit voxel;
    - "strongest" (Algorithm 6): the light of largest luminance / d^2 at the voxel
      centre, d^2 floored at R^2/3 as in the core.
    Cost is voxels x lights distance evaluations, in chunks.
    """
    n_vox = int(np.prod(shape))
    out = np.full(n_vox, -1, np.int32)
    if len(lights) == 0:
        return out.reshape(shape)
    centres = _voxel_centres(shape, min_corner_m, spacing_m)
    fields = core.light_fields()
    pos = lights[:, fields["position"].columns].astype(np.float64)
    power = (lights[:, fields["rgb"].columns].astype(np.float64) * LUMINANCE).sum(axis=1)
    d2_min = lights[:, fields["radius"].columns][:, 0].astype(np.float64) ** 2 / 3.0
    step = max(1, chunk * 64 // max(1, len(lights)))
    for start in range(0, n_vox, step):
        c = centres[start:start + step]
        d2 = ((c[:, None, :] - pos[None, :, :]) ** 2).sum(axis=-1)
        if rule == "closest":
            out[start:start + step] = np.argmin(d2, axis=1)
        elif rule == "strongest":
            out[start:start + step] = np.argmax(power[None, :] / np.maximum(d2, d2_min[None, :]), axis=1)
        else:
            raise ValueError(f"rule {rule!r} is not 'closest' or 'strongest'")
    return out.reshape(shape)
