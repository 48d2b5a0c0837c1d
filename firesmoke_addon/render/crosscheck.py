"""The Cycles cross-check without Blender: the grids Cycles renders, and the comparison.

Cycles solves the same transfer equation as the reference estimator when it is given the
same medium and the same source term, so the grids here come from the very `RenderScene`
the FIRESMOKE engine renders:

- `sigma_a`, `sigma_s` (1/m): Volume Absorption and Volume Scatter densities; solid
  voxels, where the scene has them, get `SOLID_SIGMA_A_PER_M`, enough to make them opaque
  (e^-100 per voxel). In Blender the solids are the scene's meshes instead, rendered by
  Cycles as the diffuse surfaces FIRESMOKE shades (blender/cycles.py).
- `emission_r`, `emission_g`, `emission_b`: the source term j (W/(m3 sr)) divided by the
  emission scale K. Cycles integrates a volume Emission shader of strength 1 as radiance
  per metre, so colour = j gives the same source term.

Why K: Cycles' null-scattering volume tracking (Blender 5) takes max(sigma_t, emission) as
its majorant and stops after a fixed number of steps, so a physical fire (j around 1e5)
would be cut off and come out far too dark. Dividing j, the lamps and the world by
K = max(j) / max(max(sigma_t), 1) keeps the majorant near the extinction; the image is
multiplied by K afterwards. The transfer equation is linear in its sources, so the
scaled render times K is the same solution.

Modelling differences that remain (docs/blender.md): Cycles interpolates grids
trilinearly, FIRESMOKE treats voxels as constant; `upsample` repeats each voxel n^3
times (nearest neighbour) so Cycles' interpolation only blurs 1/n of a voxel at each
edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fds.grid import GridSpec
from . import images
from .scene import RenderScene

SOLID_SIGMA_A_PER_M = 1000.0  # 1/m; across a 0.1 m voxel an optical depth of 100
EMISSION_CHANNELS = ("emission_r", "emission_g", "emission_b")


@dataclass
class CyclesGrids:
    arrays: dict[str, np.ndarray]   # float32 C-order [x, y, z] at cell centres of `grid`
    grid: GridSpec
    emission_scale: float           # K: Cycles renders j / K; multiply its image by K

    def world_from_index(self) -> np.ndarray:
        return self.grid.world_from_index()


def emission_scale(scene: RenderScene) -> float:
    """K = max(j) / max(max(sigma_t), 1), at least 1 (a cold scene is not scaled)."""
    if scene.emission is None or scene.emission.size == 0:
        return 1.0
    j_max = float(np.max(scene.emission))
    sigma_max = float(np.max(np.where(np.isfinite(scene.sigma_t), scene.sigma_t, 0.0)))
    return max(j_max / max(sigma_max, 1.0), 1.0)


def cycles_grids(scene: RenderScene, upsample: int = 2) -> CyclesGrids:
    """The grids of `scene` for Cycles (see the module docstring): its solid voxels, where
    it has them, opaque as FIRESMOKE renders them. The Blender cross-check's scenes have
    none (blender/sync.py: the solids are the scene's meshes, which Cycles renders as
    surfaces; as opaque voxels, Cycles' trilinear interpolation spreads their absorption
    into the fluid voxels next to them, the flame on a couch's seat)."""
    if not isinstance(scene, RenderScene):
        raise TypeError(f"the Cycles cross-check takes one dense grid; this scene's cells are {len(scene.blocks)} "
                        "blocks far apart (a BlockScene)")
    if not 1 <= int(upsample) <= 8:
        raise ValueError(f"upsample {upsample} must be 1..8")
    n = int(upsample)
    k = emission_scale(scene)
    sigma_s = np.maximum(scene.sigma_s, 0.0)
    sigma_a = np.maximum(scene.sigma_t - sigma_s, 0.0)
    if scene.solid is not None:
        sigma_a = np.where(scene.solid > 0.5, np.float32(SOLID_SIGMA_A_PER_M), sigma_a)
    # Every voxel active (OpenVDB leaves voxels equal to the background out): Cycles bounds
    # a volume by its active voxels, and a camera in an inactive pocket inside the domain
    # then sees nothing along its first ray. 1e-12/m changes no transmittance.
    sigma_a = np.maximum(sigma_a, np.float32(1e-12))
    arrays = {"sigma_a": sigma_a, "sigma_s": sigma_s}
    emission = scene.emission if scene.emission is not None else np.zeros((*scene.sigma_t.shape, 3), np.float32)
    for c, name in enumerate(EMISSION_CHANNELS):
        arrays[name] = emission[..., c] / np.float32(k)

    def refine(a: np.ndarray) -> np.ndarray:
        for axis in range(3):
            a = np.repeat(a, n, axis=axis)
        return np.ascontiguousarray(a, np.float32)

    arrays = {name: refine(a) for name, a in arrays.items()}
    g = scene.grid
    grid = GridSpec(g.min_corner_m, tuple(s / n for s in g.spacing_m), tuple(s * n for s in g.shape))
    return CyclesGrids(arrays, grid, k)


def write_cycles_vdb(path: str, grids: CyclesGrids) -> str:
    """The grids as one `.vdb` (Blender makes Volume objects only from files)."""
    import json

    from .vdb import write_grids

    return write_grids(path, grids.arrays, grids.world_from_index(),
                       {"creator": "firesmoke cycles cross-check", "emission_scale": repr(grids.emission_scale),
                        "grid_shape": json.dumps(list(grids.grid.shape))})


@dataclass
class Comparison:
    rms_255: float        # RMS difference, 0-255 sRGB per channel (the thesis's measure)
    rel_l2: float         # relative L2 difference in linear radiance, against `reference`
    exposure: float       # the exposure both images were encoded with
    difference_srgb: np.ndarray  # |a - b| in 0-255 sRGB, times 4 so small errors show


def compare(image: np.ndarray, reference: np.ndarray, exposure: float | None = None) -> Comparison:
    """Two linear RGB(A) images of the same shape, encoded with one exposure (by default
    the reference's auto exposure)."""
    a = np.asarray(image, np.float64)[..., :3]
    b = np.asarray(reference, np.float64)[..., :3]
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("an image holds NaN or Inf")
    e = images.auto_exposure(b) if exposure is None else float(exposure)
    diff = np.abs(images.to_srgb8(a, e) - images.to_srgb8(b, e))
    return Comparison(images.rms_255(a, b, e), images.relative_l2(a, b), e, np.minimum(diff * 4.0, 255.0))
