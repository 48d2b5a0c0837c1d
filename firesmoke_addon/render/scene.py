"""The render-ready scene: plain arrays for the native core, built from an FDS frame.

No bpy here: the Blender shell, the command line and the benchmarks all build a
`RenderScene` the same way and hand it to `marcher.Marcher`. Of the native core only
the layout of its fire-light and lamp rows is read (core.light_fields, core.lamp_fields).
Grids are float32 C-order [i, j, k] = [x, y, z] at cell centres on `GridSpec`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from .. import core
from ..fds.case import AMBIENT_TEMPERATURE_K, OCCUPIED_FIELDS, Frame, SparseFrame
from ..fds.grid import GridSpec
from ..optics import fire, medium


@dataclass
class Lamp:
    """An external light. Point and spot: `rgb` is intensity (W/sr); sun: irradiance (W/m2);
    area: the on-axis intensity I0 (W/sr) of a one-sided Lambertian emitter at `position`,
    I(theta) = I0 max(0, cos theta) about `direction` (a Blender area light of power P W
    has I0 = P / pi; approximated as a point at its centre, exact far from it).
    `direction` is the way the light travels (spot axis, sun rays, area normal)."""

    kind: str
    rgb: tuple[float, float, float]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    spot_angle_rad: float = np.pi / 4  # full cone angle, as Blender's spot_size
    spot_blend: float = 0.15

    def row(self) -> np.ndarray:
        """The core's lamp row (core.lamp_fields: type, position, direction, rgb, cos_outer,
        cos_inner), float32."""
        fields = core.lamp_fields()
        values = {"type": fields["type"].value_of(self.kind), "position": self.position,
                  "direction": self.direction, "rgb": self.rgb,
                  "cos_outer": np.cos(self.spot_angle_rad / 2),
                  "cos_inner": np.cos(self.spot_angle_rad / 2 * (1 - self.spot_blend))}
        row = np.zeros(core.row_floats(fields), np.float32)
        for name, f in fields.items():
            row[f.columns] = values[name]  # a field the core gains and this lacks is a KeyError here
        return row


@dataclass
class Surfaces:
    """Opaque, double-sided Lambertian surfaces: `triangles` float32 (n, 3, 3), three
    vertices (x, y, z) in metres in the grid's frame (anywhere, not only inside the grid);
    `albedo` float32 (n, 3), linear-RGB diffuse reflectance in [0, 1] per triangle."""

    triangles: np.ndarray
    albedo: np.ndarray

    def __post_init__(self):
        self.triangles = np.ascontiguousarray(self.triangles, np.float32)
        self.albedo = np.ascontiguousarray(self.albedo, np.float32)
        if self.triangles.ndim != 3 or self.triangles.shape[1:] != (3, 3):
            raise ValueError(f"surface triangles must have shape (n, 3, 3), got {self.triangles.shape}")
        if self.albedo.shape != (len(self.triangles), 3):
            raise ValueError(f"surface albedo must have shape ({len(self.triangles)}, 3), got {self.albedo.shape}")

    def __len__(self) -> int:
        return len(self.triangles)


# The 12 triangles of a box, as corner numbers (bit 0: x max, bit 1: y max, bit 2: z max).
_BOX_FACES = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                       [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])


def box_surfaces(boxes, albedo=(0.5, 0.5, 0.5)) -> Surfaces:
    """12 triangles per box (xmin, xmax, ymin, ymax, zmin, zmax) in metres, as
    importer.obstruction_boxes gives them; `albedo` one RGB for all, or one per box. A box
    flat on one axis (a wall or floor of zero thickness) keeps only its triangles with an
    area: the two faces of its plane."""
    b = np.asarray(boxes, np.float64).reshape(-1, 6)
    if (b[:, 1] < b[:, 0]).any() or (b[:, 3] < b[:, 2]).any() or (b[:, 5] < b[:, 4]).any():
        raise ValueError("every box must have xmin <= xmax, ymin <= ymax, zmin <= zmax")
    corners = np.stack([np.stack([b[:, 0 + (c & 1)], b[:, 2 + ((c >> 1) & 1)], b[:, 4 + ((c >> 2) & 1)]], -1)
                        for c in range(8)], 1)  # (n, 8, 3)
    triangles = corners[:, _BOX_FACES].reshape(-1, 3, 3)
    rho = np.repeat(np.broadcast_to(np.asarray(albedo, np.float32).reshape(-1, 3), (len(b), 3)), 12, axis=0)
    area2 = np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)
    keep = area2 > 0
    return Surfaces(triangles[keep], rho[keep])


@dataclass
class RenderScene:
    grid: GridSpec
    sigma_t: np.ndarray                 # extinction, 1/m
    sigma_s: np.ndarray                 # scattering, 1/m
    emission: np.ndarray | None = None  # j, W/(m3 sr), RGB [..., 3]
    solid: np.ndarray | None = None     # 1 in opaque cells
    hrrpuv_kw_m3: np.ndarray | None = None
    lights: np.ndarray = field(default_factory=fire.no_lights)  # rows of core.light_fields
    lamps: list[Lamp] = field(default_factory=list)
    surfaces: Surfaces | None = None    # opaque triangles (FIRESMOKE renders them; the grid's solid is separate)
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
        return np.stack([lamp.row() for lamp in self.lamps])

    def digest(self) -> str:
        """A fingerprint of everything the core reads from this scene (grids, lights,
        lamps, surfaces): equal digests render the same, so a renderer made for one can
        take a new camera (Marcher.set_camera) instead of building its tables and
        lighting cache again, e.g. for animation frames that show the same FDS frame."""
        h = hashlib.blake2b(digest_size=16)
        h.update(repr((tuple(self.grid.min_corner_m), tuple(self.grid.spacing_m), tuple(self.grid.shape))).encode())
        arrays = [self.sigma_t, self.sigma_s, self.emission, self.solid, self.hrrpuv_kw_m3, self.lights,
                  self.lamp_array()]
        if self.surfaces is not None:
            arrays += [self.surfaces.triangles, self.surfaces.albedo]
        for a in arrays:
            h.update(b"-" if a is None else repr((a.dtype.str, a.shape)).encode() + np.ascontiguousarray(a).tobytes())
        return h.hexdigest()
    @property
    def cells(self) -> int:
        return int(np.prod(self.grid.shape, dtype=np.int64))

    def core_cells(self, light_rule: str | None = None, gradient: bool = False) -> dict:
        """The native core's create() keywords for the cells: one dense grid at the grid's
        corner; the per-voxel light of the index-grid `light_rule` and the HRRPUV gradient
        only when asked for."""
        return {"sigma_t": self.sigma_t, "sigma_s": self.sigma_s, "emission": self.emission, "solid": self.solid,
                "gradient": self.gradient() if gradient else None,
                "light_index": self.light_index(light_rule) if light_rule else None,
                "min_corner": self.grid.min_corner_m, "spacing": self.grid.spacing_m}


@dataclass
class BlockScene:
    """A render scene whose cells are disjoint blocks of one lattice, so the empty space
    between fires far apart costs nothing (the core holds it so: native/src/fs_grid.h). Each
    block is a RenderScene on its own box of `lattice` (its grid's corner at the lattice's
    corner + offset x spacing), without lights of its own: `lights` are every block's, and
    the lamps and surfaces are the scene's. Each block renders as it would alone (the
    interpolation stops at its faces); light goes from block to block."""

    lattice: GridSpec  # the blocks' lattice: its corner and spacing (its shape: the box around the blocks)
    blocks: list[RenderScene]
    offsets: list[tuple[int, int, int]]
    lights: np.ndarray = field(default_factory=fire.no_lights)
    lamps: list[Lamp] = field(default_factory=list)
    surfaces: Surfaces | None = None
    _index_grids: dict = field(default_factory=dict)

    @property
    def grid(self) -> GridSpec:
        return self.lattice

    @property
    def cells(self) -> int:
        """The cells held (the blocks'), against the lattice box's product."""
        return sum(b.cells for b in self.blocks)

    def light_index(self, rule: str) -> list[np.ndarray]:
        """Per block, each voxel's light (a number into `lights`) by the index-grid rule."""
        if rule not in self._index_grids:
            self._index_grids[rule] = [fire.light_index_grid(self.lights, b.grid.shape, b.grid.min_corner_m,
                                                             b.grid.spacing_m, rule) for b in self.blocks]
        return self._index_grids[rule]

    def lamp_array(self) -> np.ndarray | None:
        return RenderScene.lamp_array(self)

    def digest(self) -> str:
        """As RenderScene.digest, over the blocks, their offsets and the scene's lights."""
        h = hashlib.blake2b(digest_size=16)
        whole = RenderScene(self.lattice, np.zeros(0, np.float32), np.zeros(0, np.float32), lights=self.lights,
                            lamps=self.lamps, surfaces=self.surfaces)
        h.update(whole.digest().encode() + repr(self.offsets).encode())
        for block in self.blocks:
            h.update(block.digest().encode())
        return h.hexdigest()

    def core_cells(self, light_rule: str | None = None, gradient: bool = False) -> dict:
        """The native core's create() keywords for the cells: a list per field, one entry a
        block, and the blocks' offsets on the lattice at its corner."""
        def each(values):
            values = list(values)
            return None if all(v is None for v in values) else values

        return {"sigma_t": [b.sigma_t for b in self.blocks], "sigma_s": each(b.sigma_s for b in self.blocks),
                "emission": each(b.emission for b in self.blocks), "solid": each(b.solid for b in self.blocks),
                "gradient": each(b.gradient() for b in self.blocks) if gradient else None,
                "light_index": self.light_index(light_rule) if light_rule else None,
                "block_offsets": [tuple(map(int, o)) for o in self.offsets],
                "min_corner": self.lattice.min_corner_m, "spacing": self.lattice.spacing_m}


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


def with_ambient_fields(fields: dict, shape) -> dict:
    """`fields`, given what a volume from elsewhere may lack: the ambient temperature
    (fds.case.AMBIENT_TEMPERATURE_K) where it has no temperature, no heat release where it
    has no HRRPUV (both float32 of `shape`). Changes and returns `fields`."""
    fields.setdefault("temperature_k", np.full(shape, AMBIENT_TEMPERATURE_K, np.float32))
    fields.setdefault("hrrpuv_kw_m3", np.zeros(shape, np.float32))
    return fields


def scene_from_frame(frame: Frame, **options) -> RenderScene:
    """The render scene of one FDS frame (options as for scene_from_fields)."""
    return scene_from_fields(frame.fields, frame.grid, frame.solid, **options)


def occupied_slices(fields: dict) -> tuple[slice, slice, slice] | None:
    """The index box around the cells where the medium or the fire is not 0 (the fields of
    fds.case.OCCUPIED_FIELDS that `fields` has), None where there is none."""
    mask = None
    for name in OCCUPIED_FIELDS:
        if name in fields:
            nonzero = np.asarray(fields[name]) != 0
            mask = nonzero if mask is None else np.logical_or(mask, nonzero, out=mask)
    if mask is None or not mask.any():
        return None
    axes = [np.flatnonzero(mask.any(axis=tuple(x for x in range(3) if x != a))) for a in range(3)]
    return tuple(slice(int(i[0]), int(i[-1]) + 1) for i in axes)


def scene_from_blocks(lattice: GridSpec, blocks, **options) -> RenderScene | BlockScene:
    """A scene of blocks on `lattice`: `blocks` (offset on the lattice, fields, solid or None)
    each cropped to its smoke and fire (occupied_slices; a block without any is left out)
    and made a scene of its own (options as for scene_from_fields), in a BlockScene; one
    left: its RenderScene; none: the first block's (nothing to see)."""
    kept = []
    for offset, fields, solid in blocks:
        box = occupied_slices(fields)
        if box is None:
            continue
        if any(b.start != 0 or b.stop != n for b, n in zip(box, next(iter(fields.values())).shape)):
            fields = {name: np.ascontiguousarray(values[box]) for name, values in fields.items()}
            solid = None if solid is None else np.ascontiguousarray(solid[box])
            offset = tuple(int(offset[a]) + box[a].start for a in range(3))
        kept.append((tuple(int(v) for v in offset), fields, solid))
    if not kept:
        kept = [tuple(blocks[0])]

    def build(offset, fields, solid) -> RenderScene:
        shape = next(iter(fields.values())).shape[:3]
        corner = tuple(lattice.min_corner_m[a] + lattice.spacing_m[a] * offset[a] for a in range(3))
        return scene_from_fields(fields, GridSpec(corner, lattice.spacing_m, shape), solid, **options)

    scenes = [build(*block) for block in kept]
    if len(scenes) == 1:
        return scenes[0]
    lights = np.concatenate([b.lights for b in scenes])
    for b in scenes:
        b.lights = fire.no_lights()
    return BlockScene(lattice, scenes, [offset for offset, _, _ in kept], lights)


def scene_from_sparse(frame: SparseFrame, solid: bool = True, fields=None, **options) -> RenderScene | BlockScene:
    """The render scene of a sparse frame (FdsCase.read_sparse) without the space between
    its blocks. One block (a case whose meshes touch): the plain RenderScene of it, as a
    dense read renders. Several: scene_from_blocks (each cropped to its smoke and fire).
    `solid`: the blocks' solid cells (or none, where surfaces stand for the obstructions);
    `fields(block)`: the fields to build a block from (default its own); options as for
    scene_from_fields."""
    def values(block: Frame) -> dict:
        return block.fields if fields is None else fields(block)

    if len(frame.blocks) == 1:
        block = frame.blocks[0]
        return scene_from_fields(values(block), block.grid, block.solid if solid else None, **options)
    return scene_from_blocks(frame.lattice, [(b.offset, values(b), b.solid if solid else None) for b in frame.blocks],
                             **options)
