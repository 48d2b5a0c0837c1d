"""An FDS case: meshes, obstructions and every volume quantity, frame by frame, in SI units.

`open_case(smv)` reads the index, opens (memory-maps) every 3D slice, Plot3D and Smoke3D
file it names, and checks each file's header and record markers. No frame data is read
until a frame is asked for with `FdsCase.read`. A file the index names that is missing or
unreadable does not stop the case from opening: it is left out, named in `warnings` and
in `skipped_files` (path -> reason), and a quantity it held comes from the next source
(or a derivation) instead. 2D slices (the `.smv` line's extents are flat) are never opened.

Quantities (names carry their units):

| key            | field              | VDB grid     | from FDS                                  |
|----------------|--------------------|--------------|-------------------------------------------|
| temperature    | temperature_k      | temperature  | TEMPERATURE (C, +273.15)                   |
| hrrpuv         | hrrpuv_kw_m3       | hrrpuv       | HRRPUV                                    |
| soot_density   | soot_kg_m3         | density      | SOOT DENSITY (FDS 5 Smoke3D: SOOT MASS FRACTION, see smoke3d.py) |
| absorption     | absorption_per_m   | absorption   | ABSORPTION COEFFICIENT (grey gas, infrared) |
| extinction     | extinction_per_m   | extinction   | SOOT EXTINCTION COEFFICIENT (visible)      |

Where several files hold a quantity, 3D slices are preferred, then Plot3D, then Smoke3D
(`SOURCE_PREFERENCE`); a caller may ask for one source. A quantity the case lacks is
derived where a rule exists (`derivations` in the summary says which):
- extinction = K soot density, K the mass extinction coefficient (8700 m2/kg unless the
  `SMOKF3D` line says otherwise); soot density = extinction / K the other way round;
- absorption (soot only) = 3.83 C0 f_v T / C2 (Modest, *Radiative Heat Transfer*, 3rd
  ed., Planck-mean absorption of small soot particles), f_v = soot density / 1800 kg/m3
  (FDS's RHO_SOOT), C0 = 4.89 from the Dalzell-Sarofim refractive index 1.57 - 0.56i,
  C2 = 1.4388e-2 m K. It leaves out CO2 and H2O, so it is lower than FDS's own value.

Cells inside obstructions (from the `OBST` index boxes) are not gas: their soot,
HRRPUV and coefficients are set to 0 and their temperature to ambient, and the solid
mask is returned as its own grid. Cells outside every mesh are empty the same way.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from . import smoke3d as s3d
from .errors import FdsFormatError
from .grid import AxisRemap, Block, GridSpec, lattice_blocks, nodes_to_cells, regular_grid_over
from .plot3d import Plot3DFile
from .slices import SliceFile
from .smv import (
    BYTES_PER_CELL,
    DEFAULT_MASS_EXTINCTION_M2_KG,
    MeshIndex,
    SmvIndex,
    memory_limit_bytes,
    parse_smv,
    plot3d_time_s,
)

AMBIENT_TEMPERATURE_K = 293.15
RHO_SOOT_KG_M3 = 1800.0
C2_M_K = 1.4388e-2
SOOT_C0 = 4.89  # 36 pi n k / ((n^2 - k^2 + 2)^2 + 4 n^2 k^2) for m = 1.57 - 0.56i

FIELDS = {  # key: (field name, VDB grid name, units)
    "temperature": ("temperature_k", "temperature", "K"),
    "hrrpuv": ("hrrpuv_kw_m3", "hrrpuv", "kW/m3"),
    "soot_density": ("soot_kg_m3", "density", "kg/m3"),
    "absorption": ("absorption_per_m", "absorption", "1/m"),
    "extinction": ("extinction_per_m", "extinction", "1/m"),
}
SOURCE_PREFERENCE = ("slice", "plot3d", "smoke3d")


def quantity_key(long_label: str) -> str | None:
    """The firesmoke quantity an FDS label names, or None for quantities it does not use."""
    label = long_label.upper()
    if label == "TEMPERATURE":
        return "temperature"
    if label == "HRRPUV":
        return "hrrpuv"
    if "SOOT" in label and ("DENSITY" in label or "MASS FRACTION" in label):
        return "soot_density"
    if label == "ABSORPTION COEFFICIENT":
        return "absorption"
    if "EXTINCTION COEFFICIENT" in label:
        return "extinction"
    return None


def _is_celsius(units: str) -> bool:
    return units.strip().upper() in ("C", "DEG C", "CELSIUS")


def to_si(key: str, values: np.ndarray, units: str) -> np.ndarray:
    if key == "temperature" and _is_celsius(units):
        return np.add(values, np.float32(273.15), dtype=np.float32)
    return np.asarray(values, dtype=np.float32)


@dataclass
class Mesh:
    """One FDS mesh: 1-based number, id, cell counts and node coordinates (m)."""

    number: int
    id: str
    ijk: tuple[int, int, int]
    nodes_m: tuple[np.ndarray, np.ndarray, np.ndarray]
    solid: np.ndarray  # bool [i, j, k], True in obstruction cells
    index: MeshIndex
    _gas_nodes: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def bounds_m(self) -> tuple[float, ...]:
        return tuple(v for nodes in self.nodes_m for v in (float(nodes[0]), float(nodes[-1])))

    @property
    def uniform(self) -> bool:
        return all(np.allclose(np.diff(n), (n[-1] - n[0]) / (len(n) - 1), rtol=1e-4, atol=1e-7) for n in self.nodes_m)

    @property
    def min_cell_size_m(self) -> float:
        return float(min(np.min(np.diff(n)) for n in self.nodes_m))

    @property
    def own_grid(self) -> GridSpec:
        """The regular grid of this mesh alone (its own cells if uniform, resampled if stretched)."""
        return regular_grid_over([self.nodes_m])

    def gas_nodes(self) -> np.ndarray:
        """~solid_nodes(), computed once per mesh (the node weights of every Plot3D and Smoke3D frame)."""
        if self._gas_nodes is None:
            self._gas_nodes = ~self.solid_nodes()
            self._gas_nodes.flags.writeable = False
        return self._gas_nodes

    def solid_nodes(self) -> np.ndarray:
        """Nodes all of whose neighbouring cells are solid: Plot3D and Smoke3D values there
        are not gas values (Plot3D soot density reads ~1.195 kg/m3 inside OBSTs)."""
        padded = np.pad(self.solid, 1, mode="edge")
        ni, nj, nk = (n + 1 for n in self.ijk)
        inside = np.ones((ni, nj, nk), bool)
        for a in (0, 1):
            for b in (0, 1):
                for c in (0, 1):
                    inside &= padded[a:a + ni, b:b + nj, c:c + nk]
        return inside


def _solid_mask(index: MeshIndex, path: str) -> np.ndarray:
    solid = np.zeros(index.ijk, bool)
    for n, ob in enumerate(index.obstructions):
        if ob.node_box is None:
            continue
        i1, i2, j1, j2, k1, k2 = ob.node_box
        box = (i1, i2, j1, j2, k1, k2)
        if min(box) < 0 or i2 > index.ijk[0] or j2 > index.ijk[1] or k2 > index.ijk[2] or i2 < i1 or j2 < j1 or k2 < k1:
            raise FdsFormatError(path, f"obstruction {n + 1} index box {box} lies outside mesh {index.id!r} "
                                 f"of {index.ijk} cells", record=f"OBST of mesh {index.number}")
        # Node box i1..i2 holds cells i1+1..i2, i.e. 0-based cell indices i1..i2-1.
        solid[i1:i2, j1:j2, k1:k2] = True
    return solid


class _IndexMismatch(FdsFormatError):
    """A file whose header contradicts the `.smv` line naming it (an error, not a skip)."""


@dataclass
class Source:
    """One quantity on one mesh from one kind of file, with its frame times."""

    kind: str  # "slice", "plot3d" or "smoke3d"
    key: str
    mesh: Mesh
    times_s: np.ndarray
    paths: list[str]
    truncated: bool = False
    truncation: str = ""
    _reader: object = None
    _units: str = ""
    _extra: dict = field(default_factory=dict)

    @property
    def complete_frames(self) -> int:
        return len(self.times_s)

    def cells(self, frame: int) -> np.ndarray:
        """Frame `frame` as float32 [i, j, k] cell values of the mesh in SI units (solids not yet masked)."""
        # Every branch gives an array of its own (the file's bytes read into it, or computed),
        # so the unit conversion below works in place: one mesh-sized array per frame read.
        if self.kind == "slice":
            sf: SliceFile = self._reader
            values = sf.cells(frame) if sf.cell_centred else nodes_to_cells(sf.frame(frame))
        elif self.kind == "plot3d":
            path, q = self._extra["files"][frame]
            p3 = Plot3DFile(path, 5, tuple(n + 1 for n in self.mesh.ijk))
            values = nodes_to_cells(p3.quantity(q), self.mesh.gas_nodes())
        else:
            sm: s3d.Smoke3DFile = self._reader
            b = sm.frame_bytes(frame)
            if self.key == "soot_density":
                k, dx = self._extra["mass_extinction_m2_kg"], self.mesh.min_cell_size_m
                decode = lambda part: s3d.decode_soot_kg_m3(part, k, dx)
            elif self.key == "hrrpuv":
                decode = s3d.decode_hrrpuv_kw_m3
            else:
                decode = s3d.decode_temperature_c
            values = nodes_to_cells(b, self.mesh.gas_nodes(), decode)
        if self.key == "temperature" and _is_celsius(self._units):
            np.add(values, np.float32(273.15), out=values)
        # min and max carry NaN and +-Inf through without a mask as large as the mesh.
        if values.size and not (np.isfinite(values.min()) and np.isfinite(values.max())):
            raise FdsFormatError(self.paths[min(frame, len(self.paths) - 1)],
                                 f"non-finite values in {self.key}", record=f"frame {frame}")
        return values


@dataclass
class Frame:
    """Quantities of one time on one regular grid; arrays float32 [i, j, k] at cell centres."""

    time_s: float
    grid: GridSpec
    fields: dict[str, np.ndarray]
    solid: np.ndarray  # float32, 1 in obstruction cells
    inside: np.ndarray  # bool, False outside every mesh
    source_times_s: dict[str, list[float]]
    derived: dict[str, str]
    mesh: int | None = None  # mesh number for a per-mesh frame, None for the global grid
    # This frame's first cell on the case's lattice (the global grid) when it is one block
    # of a SparseFrame; (0, 0, 0) for the global grid itself; None for a mesh's own grid.
    offset: tuple[int, int, int] | None = None

    @property
    def cells(self) -> int:
        return int(np.prod(self.grid.shape, dtype=np.int64))

    @property
    def nbytes(self) -> int:
        """Bytes of the frame's arrays: its fields, solid and inside masks."""
        return int(sum(a.nbytes for a in self.fields.values()) + self.solid.nbytes + self.inside.nbytes)


# The fields where anything a render sees is not 0: the medium (smoke) and the fire.
OCCUPIED_FIELDS = ("extinction_per_m", "soot_kg_m3", "hrrpuv_kw_m3")


@dataclass
class SparseFrame:
    """One time of a case as blocks on its lattice (`FdsCase.read_sparse`): each block a
    `Frame` over the box of a group of meshes that touch (fds.grid.lattice_blocks), with its
    `offset` on `lattice`, the regular grid over all meshes (which is never allocated). Meshes
    far apart cost their own cells, not the empty space between them; a case whose meshes
    touch is one block, the global grid's Frame itself."""

    time_s: float
    lattice: GridSpec
    blocks: list[Frame]
    path: str = ""  # the case's index, for error messages

    @property
    def cells(self) -> int:
        """The cells the blocks hold (what is allocated), against lattice's product."""
        return sum(b.cells for b in self.blocks)

    @property
    def nbytes(self) -> int:
        return sum(b.nbytes for b in self.blocks)

    @property
    def source_times_s(self) -> dict[str, list[float]]:
        times: dict[str, set] = {}
        for b in self.blocks:
            for k, v in b.source_times_s.items():
                times.setdefault(k, set()).update(v)
        return {k: sorted(v) for k, v in times.items()}

    @property
    def derived(self) -> dict[str, str]:
        return dict(self.blocks[0].derived) if self.blocks else {}

    def occupied_box(self, field_names=None):
        """The lattice box (lo, hi) around the cells where any of the fields is not 0 (smoke or
        fire): outside it a render sees nothing. None if the frame is empty."""
        field_names = OCCUPIED_FIELDS if field_names is None else field_names
        lo, hi = None, None
        for b in self.blocks:
            mask = None
            for name in field_names:
                if name in b.fields:
                    nonzero = b.fields[name] != 0
                    mask = nonzero if mask is None else np.logical_or(mask, nonzero, out=mask)
            if mask is None or not mask.any():
                continue
            axes = [np.flatnonzero(mask.any(axis=tuple(x for x in range(3) if x != a))) for a in range(3)]
            b_lo = np.array([b.offset[a] + axes[a][0] for a in range(3)])
            b_hi = np.array([b.offset[a] + axes[a][-1] + 1 for a in range(3)])
            lo = b_lo if lo is None else np.minimum(lo, b_lo)
            hi = b_hi if hi is None else np.maximum(hi, b_hi)
        return None if lo is None else (lo, hi)

    def to_dense(self, box=None) -> Frame:
        """One dense Frame over a lattice box (lo, hi), by default `occupied_box()`, for what
        takes one dense grid (the planner, the Cycles cross-check; the render core takes the
        blocks themselves: scene.scene_from_sparse). The blocks' values are copied in,
        ambient temperature and 0 elsewhere. The box's cells are checked against the memory
        limit first (fires far apart make it large: the error names the blocks' cells). A
        box that is one whole block returns that block itself."""
        if box is None:
            box = self.occupied_box()
        if box is None:  # nothing burns or smokes: the first block as it is
            return self.blocks[0]
        lo, hi = (np.asarray(v, np.int64) for v in box)
        shape = tuple(int(v) for v in hi - lo)
        for b in self.blocks:
            if tuple(lo) == tuple(b.offset) and shape == b.grid.shape:
                return b
        cells = float(np.prod(shape, dtype=np.float64))
        limit = memory_limit_bytes()
        if cells * BYTES_PER_CELL > limit:
            raise FdsFormatError(
                self.path or "(sparse frame)",
                f"one dense render grid around the smoke and fire of {len(self.blocks)} blocks "
                f"({' x '.join(map(str, shape))} = {cells:.3g} cells) needs about {cells * BYTES_PER_CELL / 2**30:.1f} "
                f"GiB, over the limit of {limit / 2**30:.1f} GiB (FIRESMOKE_MEMORY_GB raises it); the blocks hold "
                f"{self.cells:.3g} cells, which the render core takes as blocks (scene.scene_from_sparse)")
        corner = tuple(self.lattice.min_corner_m[a] + self.lattice.spacing_m[a] * int(lo[a]) for a in range(3))
        grid = GridSpec(corner, self.lattice.spacing_m, shape)
        names = set().union(*(b.fields for b in self.blocks))
        fields = {n: np.full(shape, np.float32(AMBIENT_TEMPERATURE_K if n == "temperature_k" else 0.0), np.float32)
                  for n in names}
        solid = np.zeros(shape, np.float32)
        inside = np.zeros(shape, bool)
        for b in self.blocks:
            # The part of block b inside the box, in the box's and in the block's indices.
            start = np.maximum(lo, b.offset)
            stop = np.minimum(hi, np.array(b.offset) + b.grid.shape)
            if np.any(stop <= start):
                continue
            dst = tuple(slice(int(a - o), int(z - o)) for a, z, o in zip(start, stop, lo))
            src = tuple(slice(int(a - o), int(z - o)) for a, z, o in zip(start, stop, b.offset))
            for n, values in b.fields.items():
                fields[n][dst] = values[src]
            solid[dst] = b.solid[src]
            inside[dst] = b.inside[src]
        offset = tuple(int(v) for v in lo)
        return Frame(self.time_s, grid, fields, solid, inside, self.source_times_s, self.derived, None, offset)

    def peak(self, field_name: str, gas_only: bool = True) -> float | None:
        """The largest value of a field over the blocks (over gas cells: inside a mesh, not solid)."""
        peaks = []
        for b in self.blocks:
            values = b.fields.get(field_name)
            if values is None:
                continue
            if gas_only:
                gas = b.inside & (b.solid < 0.5)
                if gas.any():
                    peaks.append(float(values[gas].max()))
            else:
                peaks.append(float(values.max()))
        return max(peaks) if peaks else None


class FdsCase:
    """An opened FDS case. See the module docstring for quantities and sources."""

    def __init__(self, index: SmvIndex):
        self.index = index
        self.path = index.path
        self.chid = index.chid or os.path.splitext(os.path.basename(index.path))[0]
        self.fds_version = index.fds_version
        self.warnings: list[str] = list(index.warnings)
        self.meshes = [
            Mesh(m.number, m.id, m.ijk, (m.x_nodes_m, m.y_nodes_m, m.z_nodes_m), _solid_mask(m, index.path), m)
            for m in index.meshes
        ]
        self.mass_extinction_m2_kg = DEFAULT_MASS_EXTINCTION_M2_KG
        self.sources: dict[tuple[str, int], dict[str, Source]] = {}
        self.skipped_files: dict[str, str] = {}  # path -> why it was left out
        self._open_sources()
        self._grid: GridSpec | None = None
        self._blocks: list[Block] | None = None
        self._remaps: dict[tuple[int, GridSpec], AxisRemap] = {}
        self._occupancies: dict[tuple[tuple[int, ...], GridSpec], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    # -- opening ----------------------------------------------------------------------
    def _add(self, source: Source) -> None:
        kinds = self.sources.setdefault((source.key, source.mesh.number), {})
        if source.kind in kinds:
            first = kinds[source.kind]._reader
            if source.kind == "slice" and first.cell_centred and not source._reader.cell_centred:
                return  # a node-centred twin of a cell-centred slice adds nothing
            self.warnings.append(f"{os.path.basename(source.paths[0])}: a second {source.kind} of "
                                 f"{source.key} on mesh {source.mesh.number}; the first is used")
            return
        kinds[source.kind] = source

    def _skip(self, path: str, reason: str) -> None:
        self.skipped_files[path] = reason
        self.warnings.append(f"{os.path.basename(path)}: {reason}; not used")

    def _open_sources(self) -> None:
        plot3d: dict[int, list] = {}
        for entry in self.index.files:
            mesh = self.meshes[entry.mesh_number - 1]
            if entry.keyword in ("SLCC", "SLCF") and entry.extent is not None and (
                    entry.extent[0] == entry.extent[1] or entry.extent[2] == entry.extent[3]
                    or entry.extent[4] == entry.extent[5]):
                continue  # a 2D slice (flat extents on the FDS 6 line): nothing to render, never opened
            if entry.keyword != "PL3D" and quantity_key(entry.labels[0][0]) is None:
                continue  # a quantity firesmoke does not use: not opened either
            if not os.path.exists(entry.path):
                self._skip(entry.path, f"named in {os.path.basename(self.path)} line {entry.line} but missing")
                continue
            if entry.keyword == "PL3D":
                plot3d.setdefault(mesh.number, []).append(entry)
                continue
            try:
                self._open_entry(entry, mesh)
            except _IndexMismatch:
                raise  # the index and the file disagree: the index itself is suspect
            except FdsFormatError as exc:
                self._skip(entry.path, f"unreadable ({exc.what})")
        for number, entries in plot3d.items():
            self._open_plot3d(self.meshes[number - 1], entries)

    def _open_entry(self, entry, mesh: Mesh) -> None:
        """Open one slice or Smoke3D file; FdsFormatError if it is broken."""
        name = os.path.basename(entry.path)
        key = quantity_key(entry.labels[0][0])
        units = entry.labels[0][2]
        if entry.keyword in ("SLCC", "SLCF"):
            sf = SliceFile(entry.path, cell_centred=entry.keyword == "SLCC")
            if not sf.is_3d:
                return
            full = (0, mesh.ijk[0], 0, mesh.ijk[1], 0, mesh.ijk[2])
            if sf.extent != full:
                self.warnings.append(f"{name}: 3D slice over {sf.extent}, not the whole mesh {full}; not used")
                return
            if entry.extent is not None and tuple(entry.extent) != sf.extent:
                raise _IndexMismatch(entry.path, f"header extents {sf.extent} disagree with the .smv "
                                     f"line {entry.line} ({entry.extent})", record="header index extents")
            src = Source("slice", key, mesh, sf.times_s, [entry.path], sf.truncated, sf.truncation, sf, units)
        else:
            sm = s3d.Smoke3DFile(entry.path)
            nodes = (0, mesh.ijk[0], 0, mesh.ijk[1], 0, mesh.ijk[2])
            if sm.extent != nodes:
                raise FdsFormatError(entry.path, f"extents {sm.extent} disagree with mesh {mesh.id!r} {nodes}",
                                     record="header")
            k = entry.mass_extinction_m2_kg or DEFAULT_MASS_EXTINCTION_M2_KG
            if key == "soot_density":
                self.mass_extinction_m2_kg = k
            src = Source("smoke3d", key, mesh, sm.times_s, [entry.path], sm.truncated, sm.truncation, sm,
                         "C" if key == "temperature" else units, {"mass_extinction_m2_kg": k})
        if src.truncated:
            self.warnings.append(f"{name}: {src.complete_frames} complete frames, {src.truncation}")
        self._add(src)

    def _open_plot3d(self, mesh: Mesh, entries: list) -> None:
        per_key: dict[str, list] = {}
        for entry in sorted(entries, key=plot3d_time_s):
            try:
                Plot3DFile(entry.path, len(entry.labels), tuple(n + 1 for n in mesh.ijk))
            except FdsFormatError as exc:
                # One dump per file: a dump FDS has not finished is dropped, the rest stay.
                if "past the end" in exc.what or "file ends" in exc.what:
                    self.skipped_files[entry.path] = f"incomplete Plot3D dump ({exc.what})"
                    self.warnings.append(f"{os.path.basename(entry.path)}: incomplete Plot3D dump skipped ({exc.what})")
                else:
                    self._skip(entry.path, f"unreadable ({exc.what})")
                continue
            for q, (long_label, _, units) in enumerate(entry.labels):
                key = quantity_key(long_label)
                if key is not None:
                    per_key.setdefault(key, []).append((plot3d_time_s(entry), entry.path, q, units))
        for key, items in per_key.items():
            self._add(Source("plot3d", key, mesh, np.array([t for t, *_ in items]), [p for _, p, _, _ in items],
                             _units=items[0][3], _extra={"files": [(p, q) for _, p, q, _ in items]}))

    # -- choosing sources ---------------------------------------------------------------
    def source(self, key: str, mesh_number: int, kind: str = "auto") -> Source | None:
        kinds = self.sources.get((key, mesh_number), {})
        if kind != "auto":
            return kinds.get(kind)
        for k in SOURCE_PREFERENCE:
            if k in kinds and kinds[k].complete_frames:
                return kinds[k]
        return None

    def available(self, key: str, kind: str = "auto") -> bool:
        return all(self.source(key, m.number, kind) is not None for m in self.meshes)

    def derivation(self, key: str, kind: str = "auto") -> str | None:
        """How a quantity the case lacks is derived, or None if it is read (or cannot be had)."""
        if self.available(key, kind):
            return None
        if key == "extinction" and self.available("soot_density", kind):
            return f"extinction_per_m = {self.mass_extinction_m2_kg:g} m2/kg x soot_kg_m3"
        if key == "soot_density" and self.available("extinction", kind):
            return f"soot_kg_m3 = extinction_per_m / {self.mass_extinction_m2_kg:g} m2/kg"
        if key == "absorption" and self.available("temperature", kind) and (
                self.available("soot_density", kind) or self.available("extinction", kind)):
            return "absorption_per_m = 3.83 C0 f_v T / C2 (soot only, Modest), f_v = soot_kg_m3 / 1800"
        return None

    # -- grids --------------------------------------------------------------------------
    def global_grid(self) -> GridSpec:
        """The regular grid over all meshes (the lattice of every block; allocated only by
        `read` without `mesh`)."""
        if self._grid is None:
            self._grid = regular_grid_over([m.nodes_m for m in self.meshes])
        return self._grid

    def blocks(self) -> list[Block]:
        """The blocks of `read_sparse` on the global grid: one per group of meshes that touch."""
        if self._blocks is None:
            self._blocks = lattice_blocks([m.nodes_m for m in self.meshes], self.global_grid())
        return self._blocks

    def _remap(self, mesh: Mesh, grid: GridSpec) -> AxisRemap:
        key = (mesh.number, grid)
        if key not in self._remaps:
            self._remaps[key] = AxisRemap(grid, mesh.nodes_m)
        return self._remaps[key]

    def _occupancy(self, numbers: tuple[int, ...], grid: GridSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells inside some mesh, the solid mask (1 in obstruction cells) and the cells that
        are not gas (outside every mesh, or solid), on `grid`. Kept for the frames that follow
        (read-only: every frame on this grid shares them), for the last grids asked for."""
        key = (numbers, grid)
        if key not in self._occupancies:
            inside = np.zeros(grid.shape, bool)
            solid = np.zeros(grid.shape, np.float32)
            for number in numbers:
                mesh = self.meshes[number - 1]
                remap = self._remap(mesh, grid)
                sl = remap.target_slices
                ins = remap.inside
                inside[sl] |= ins
                remapped = remap.apply(mesh.solid.astype(np.float32)) >= 0.5
                np.copyto(solid[sl], remapped, where=ins)
            not_gas = ~inside
            not_gas |= solid >= 0.5
            for array in (inside, solid, not_gas):
                array.flags.writeable = False
            while len(self._occupancies) >= max(1, len(self.blocks())):
                self._occupancies.pop(next(iter(self._occupancies)))  # the oldest grid's masks go
            self._occupancies[key] = (inside, solid, not_gas)
        return self._occupancies[key]

    def check_dense(self, grid: GridSpec | None = None) -> None:
        """FdsFormatError if a dense frame on `grid` (the global grid by default) would need
        more than the memory limit: meshes far apart make the global grid far larger than
        their cells, and `read_sparse` reads only those."""
        grid = self.global_grid() if grid is None else grid
        cells = float(np.prod(grid.shape, dtype=np.float64))
        limit = memory_limit_bytes()
        if cells * BYTES_PER_CELL > limit:
            occupied = sum(b.cells for b in self.blocks())
            raise FdsFormatError(
                self.path, f"one dense grid over all meshes ({' x '.join(map(str, grid.shape))} = {cells:.3g} cells) "
                f"needs about {cells * BYTES_PER_CELL / 2**30:.1f} GiB per frame, over the limit of "
                f"{limit / 2**30:.1f} GiB (FIRESMOKE_MEMORY_GB raises it); the meshes' {len(self.blocks())} "
                f"blocks hold {occupied:.3g} cells: read them sparse (FdsCase.read_sparse; `fds export` and the "
                "importer do)")

    # -- reading ------------------------------------------------------------------------
    @staticmethod
    def frame_weights(times_s: np.ndarray, time_s: float, interpolation: str = "nearest") -> list[tuple[int, float]]:
        """Frames and weights that give `time_s`: the nearest frame, or the linear blend of
        the two around it (clamped to the first and last frame)."""
        if len(times_s) == 0:
            raise ValueError("no complete frames")
        if not np.isfinite(time_s):
            raise ValueError(f"time {time_s} s is not finite")
        if interpolation == "nearest" or len(times_s) == 1:
            return [(int(np.argmin(np.abs(times_s - time_s))), 1.0)]
        if interpolation != "linear":
            raise ValueError(f"interpolation {interpolation!r} is not 'nearest' or 'linear'")
        if time_s <= times_s[0]:
            return [(0, 1.0)]
        if time_s >= times_s[-1]:
            return [(len(times_s) - 1, 1.0)]
        hi = int(np.searchsorted(times_s, time_s, side="right"))
        lo = hi - 1
        w = float((time_s - times_s[lo]) / (times_s[hi] - times_s[lo]))
        return [(lo, 1.0 - w), (hi, w)]

    def _mesh_cells(self, key: str, mesh: Mesh, time_s: float, interpolation: str, kind: str,
                    used: list[float]) -> np.ndarray:
        src = self.source(key, mesh.number, kind)
        total = None
        for frame, w in self.frame_weights(src.times_s, time_s, interpolation):
            used.append(float(src.times_s[frame]))
            part = src.cells(frame)
            if w != 1.0:
                part *= np.float32(w)
            total = part if total is None else np.add(total, part, out=total)
        return total

    def _check_read(self, quantities, source: str, mesh: int | None) -> list[str]:
        if source not in ("auto",) + SOURCE_PREFERENCE:
            raise ValueError(f"source {source!r} is not one of auto, slice, plot3d, smoke3d")
        keys = list(FIELDS) if quantities is None else list(quantities)
        for key in keys:
            if key not in FIELDS:
                raise ValueError(f"unknown quantity {key!r}; expected one of {', '.join(FIELDS)}")
        if mesh is not None and not 1 <= mesh <= len(self.meshes):
            raise ValueError(f"mesh {mesh} is not one of the case's meshes 1..{len(self.meshes)}")
        return keys

    def read(self, time_s: float, quantities: list[str] | None = None, interpolation: str = "nearest",
             source: str = "auto", mesh: int | None = None) -> Frame:
        """Read the quantities at `time_s` onto the global grid (or one mesh's own grid).

        Derived quantities follow `derivation`. Quantities that can be neither read nor
        derived are left out (and named in the warnings of `summary.summarise`). A global
        grid too large for the memory limit (meshes far apart) is an FdsFormatError before
        anything is allocated: `read_sparse` reads such a case.
        """
        keys = self._check_read(quantities, source, mesh)
        if mesh is not None:
            m = self.meshes[mesh - 1]
            return self._read_on(m.own_grid, [m], keys, time_s, interpolation, source, mesh, None)
        self.check_dense()
        return self._read_on(self.global_grid(), self.meshes, keys, time_s, interpolation, source, None, (0, 0, 0))

    def read_sparse(self, time_s: float, quantities: list[str] | None = None, interpolation: str = "nearest",
                    source: str = "auto") -> SparseFrame:
        """The quantities at `time_s` as a SparseFrame: one Frame per block of touching meshes
        (`blocks`), each on its own box of the global grid. The memory it takes is that of the
        meshes' boxes, checked when the case was opened."""
        keys = self._check_read(quantities, source, None)
        frames = []
        for block in self.blocks():
            meshes = [self.meshes[n] for n in block.meshes]
            frames.append(self._read_on(block.grid, meshes, keys, time_s, interpolation, source, None, block.offset))
        return SparseFrame(float(time_s), self.global_grid(), frames, self.path)

    def _read_on(self, grid: GridSpec, meshes: list[Mesh], keys: list[str], time_s: float, interpolation: str,
                 source: str, mesh: int | None, offset) -> Frame:
        """The quantities of `meshes` on `grid`. Memory: the frame's own arrays, the grid's
        masks (kept for the next frame) and one mesh's cells at a time; each quantity is
        filled in place (meshes, then ambient or 0 outside the gas) and derived ones computed
        in place, so the peak stays near the size of the output (tests/test_scale_memory.py)."""
        fields: dict[str, np.ndarray] = {}
        used: dict[str, list[float]] = {}
        # Coarse meshes first, so where meshes overlap the finest one wins.
        order = sorted(meshes, key=lambda m: -np.prod([np.mean(np.diff(n)) for n in m.nodes_m]))
        inside, solid, not_gas = self._occupancy(tuple(m.number for m in order), grid)
        needed = set(keys)
        derived: dict[str, str] = {}
        for key in list(keys):
            rule = self.derivation(key, source)
            if rule:
                derived[key] = rule
                needed |= {"soot_density", "extinction", "temperature"} & {
                    k for k in FIELDS if self.available(k, source)}
        for key in [k for k in FIELDS if k in needed]:
            if not self.available(key, source):
                continue
            # Outside every mesh and in solids: ambient temperature, 0 for everything else.
            fill = np.float32(AMBIENT_TEMPERATURE_K if key == "temperature" else 0.0)
            out = np.full(grid.shape, fill, np.float32)
            used[key] = []
            for m in order:
                remap = self._remap(m, grid)
                values = remap.apply(self._mesh_cells(key, m, time_s, interpolation, source, used[key]))
                if remap.full:
                    out[remap.target_slices] = values
                else:
                    np.copyto(out[remap.target_slices], values, where=remap.inside)
                del values
            np.copyto(out, fill, where=not_gas)
            fields[key] = out
        k_ext = np.float32(self.mass_extinction_m2_kg)
        # Derivations on gas cells only: 0 stays 0 (the fill), so computing everywhere is the same.
        if "extinction" in derived:
            fields["extinction"] = np.multiply(fields["soot_density"], k_ext, dtype=np.float32)
        if "soot_density" in derived:
            fields["soot_density"] = np.divide(fields["extinction"], k_ext, dtype=np.float32)
        if "absorption" in derived:
            soot = fields["soot_density"] if "soot_density" in fields else fields["extinction"] / k_ext
            fields["absorption"] = soot_absorption_per_m(soot, fields["temperature"])
            np.copyto(fields["absorption"], np.float32(0.0), where=not_gas)
        result = {FIELDS[key][0]: fields.pop(key) for key in keys if key in fields}
        fields.clear()
        return Frame(float(time_s), grid, result, solid, inside, {k: sorted(set(v)) for k, v in used.items()},
                     {FIELDS[k][0]: v for k, v in derived.items()}, mesh, offset)

    def times(self, key: str, kind: str = "auto") -> np.ndarray:
        src = self.source(key, 1, kind)
        return np.zeros(0) if src is None else src.times_s


def soot_absorption_per_m(soot_kg_m3: np.ndarray, temperature_k: np.ndarray) -> np.ndarray:
    """Planck-mean absorption of soot (1/m), 3.83 C0 f_v T / C2 (Modest); soot only.
    Computed a slab at a time, so the work arrays stay small on large grids."""
    soot = np.asarray(soot_kg_m3)
    temperature = np.broadcast_to(temperature_k, soot.shape)
    out = np.empty(soot.shape, np.float32)
    flat_soot, flat_t, flat_out = soot.reshape(-1), temperature.reshape(-1), out.reshape(-1)
    step = 1 << 20
    for a in range(0, flat_out.size, step):
        f_v = np.maximum(flat_soot[a:a + step], 0.0) / RHO_SOOT_KG_M3
        flat_out[a:a + step] = 3.83 * SOOT_C0 * f_v * flat_t[a:a + step] / C2_M_K
    return out


def open_case(smv_path: str | os.PathLike, allow_outside_files: bool = False) -> FdsCase:
    """Open an FDS case from its `.smv` index. Raises FdsFormatError for bad input. Data
    files named outside the case's folder are not read unless `allow_outside_files`."""
    return FdsCase(parse_smv(smv_path, allow_outside_files))

