"""OpenVDB files of FDS frames: written with the OpenVDB module that ships in Blender.

No `bpy` import: inside Blender `openvdb` (Blender 4.4+) or `pyopenvdb` (before 4.4)
is importable as is; outside, in a venv with the `bpy` wheel, its module sits in the
wheel's own site-packages (`bpy/<version>/python/lib/pythonX.Y/site-packages`), which
is found from the installed package's location without importing Blender.

One file per frame. Float grids, in metres, at cell centres (the transform maps voxel
(0, 0, 0) to the centre of the first cell, so the FDS origin is kept):
`density` (soot, kg/m3), `temperature` (K), `hrrpuv` (kW/m3), `absorption` (1/m),
`extinction` (1/m), `solid` (1 in obstruction cells), and `emission`, a vector grid: the
fire's source term j in kW/(m3 sr) (kilowatts: a flame's 1e5-1e6 W/(m3 sr) would overflow
the half floats EEVEE keeps volume textures in), linear sRGB, with the default fire model (power from
HRRPUV, colour from the Planckian locus; the FIRESMOKE engine derives its own from its
settings, other renderers can use this one). Voxels equal to a grid's
background (0; ambient 293.15 K for temperature) are left inactive, so the files stay
sparse. Each grid carries `units`; the file carries `chid`, `fds_version`, `time_s` and
the frame times each quantity came from.
"""

from __future__ import annotations

import glob
import importlib
import importlib.util
import json
import os
import sys
from collections import defaultdict

import numpy as np

from ..fds.case import AMBIENT_TEMPERATURE_K, FIELDS, SparseFrame
from ..fds.grid import GridSpec
from ..files import atomic_output

EMISSION_GRID_W_PER_UNIT = 1000.0  # the emission grid holds j in kW/(m3 sr): W/(m3 sr) per grid unit
GRID_NAMES = {field: (grid, units) for field, grid, units in FIELDS.values()}
FIELD_OF_GRID = {grid: field for field, (grid, _) in GRID_NAMES.items()}
_openvdb = None


def _first_importable():
    for name in ("openvdb", "pyopenvdb"):  # named pyopenvdb before Blender 4.4
        try:
            return importlib.import_module(name)
        except ImportError:
            pass
    return None


def import_openvdb():
    """The OpenVDB Python module of Blender or of the `bpy` wheel."""
    global _openvdb
    if _openvdb is None:
        _openvdb = _first_importable()
    spec = importlib.util.find_spec("bpy") if _openvdb is None else None
    if spec is not None and spec.origin:
        python = f"python{sys.version_info[0]}.{sys.version_info[1]}"
        pattern = os.path.join(os.path.dirname(spec.origin), "*", "python", "lib", python, "site-packages")
        for folder in sorted(glob.glob(pattern)):
            if folder not in sys.path:
                sys.path.append(folder)
            _openvdb = _first_importable()
            if _openvdb is not None:
                break
    if _openvdb is None:
        raise ImportError("no OpenVDB Python module: run inside Blender, or install the bpy wheel "
                          "(the README's `make test` does) so its bundled openvdb can be used")
    return _openvdb


def _transform(vdb, world_from_index: np.ndarray):
    m = np.asarray(world_from_index, dtype=float)
    # OpenVDB takes row vectors: the translation is the last row.
    return vdb.createLinearTransform([[float(m[r, c]) for r in range(4)] for c in range(4)])


def write_grids(path: str | os.PathLike, arrays: dict, world_from_index: np.ndarray, metadata: dict,
                backgrounds: dict | None = None, units: dict | None = None, overwrite: bool = True) -> str:
    """Write float grids (name -> float32 [x, y, z] array, or a list of (offset (i, j, k),
    array) blocks placed at those voxels; one transform) as one `.vdb`, atomically
    (files.atomic_output: a unique temporary file beside it, renamed when
    complete, so a failed or killed write never leaves half a file under the name, and a
    symlink there is replaced, not written through). An existing file is replaced unless
    `overwrite` is false. Callers build `path` from safe names (files.safe_name)."""
    vdb = import_openvdb()
    path = os.fspath(path)
    transform = _transform(vdb, world_from_index)
    grids = []
    for name, blocks in arrays.items():
        if not isinstance(blocks, list):
            blocks = [((0, 0, 0), blocks)]
        grid = None
        for offset, values in blocks:
            # The binding takes writable C-contiguous float32 only (a read-only mask is copied).
            values = np.require(values, np.float32, ["C_CONTIGUOUS", "WRITEABLE"])
            if grid is None:
                if values.ndim == 4:  # (x, y, z, 3): a vector grid, which Blender reads as a colour
                    grid = vdb.Vec3SGrid()
                else:
                    grid = vdb.FloatGrid(float((backgrounds or {}).get(name, 0.0)))
            grid.copyFromArray(values, tuple(int(v) for v in offset))
            del values
        grid.name = name
        grid.transform = transform
        if units and name in units:
            grid["units"] = units[name]
        grids.append(grid)
    folder, name = os.path.split(os.path.abspath(path))
    with atomic_output(folder, name, overwrite) as temporary:
        vdb.write(temporary, grids=grids, metadata=metadata)
    return os.path.join(os.path.realpath(folder), name)


def write_frame(path: str | os.PathLike, frame, chid: str, fds_version: str,
                emission=None, overwrite: bool = True) -> str:
    """Write one FDS frame as a `.vdb` (grids as in the module docstring). `frame` is a
    `Frame` (one dense grid) or a `SparseFrame` (blocks on the case's lattice: each grid a
    sparse tree holding only the blocks' voxels, one transform, the lattice's). `emission` is
    the frame's default-model source term if the caller has it (one array per block for a
    SparseFrame; else it is derived here, block by block)."""
    from .scene import scene_from_frame

    blocks = frame.blocks if isinstance(frame, SparseFrame) else [frame]
    if emission is not None and not isinstance(emission, list):
        emission = [emission]
    arrays: dict[str, list] = defaultdict(list)  # grid name -> [(offset, values)], one per block
    units = {}
    for n, block in enumerate(blocks):
        offset = block.offset if isinstance(frame, SparseFrame) else (0, 0, 0)
        for field, values in {**block.fields, "solid": block.solid}.items():
            name, unit = GRID_NAMES.get(field, ("solid", "fraction"))
            arrays[name].append((offset, values))
            units[name] = unit
        j = emission[n] if emission is not None else None
        if j is None and {"temperature_k", "hrrpuv_kw_m3", "extinction_per_m"} <= set(block.fields):
            j = scene_from_frame(block).emission
        if j is not None:
            # The fire's source term with the default fire model, for Cycles and other renderers.
            scaled = np.divide(j, np.float32(EMISSION_GRID_W_PER_UNIT), dtype=np.float32)
            arrays["emission"].append((offset, scaled))
            units["emission"] = "kW/(m3 sr), linear sRGB; power from HRRPUV, colour from the Planckian locus"
        del j
    metadata = {
        "chid": chid,
        "fds_version": fds_version,
        "time_s": float(frame.time_s),
        "source_times_s": json.dumps(frame.source_times_s),
        "derived": json.dumps(frame.derived),
        "index_order": "i,j,k = x,y,z; values at cell centres",
        "creator": "firesmoke",
    }
    if isinstance(frame, SparseFrame) and (len(blocks) > 1 or tuple(blocks[0].offset) != (0, 0, 0)):
        grid = frame.lattice
        # The blocks' boxes on the lattice: read_vdb reads the box around the occupied voxels.
        metadata["blocks"] = json.dumps([[list(b.offset), list(b.grid.shape)] for b in blocks])
        metadata["lattice_shape"] = json.dumps(list(grid.shape))
    else:
        grid = blocks[0].grid
        metadata["grid_shape"] = json.dumps(list(grid.shape))
    return write_grids(path, arrays, grid.world_from_index(), metadata,
                       {"temperature": AMBIENT_TEMPERATURE_K}, units, overwrite)


# The grids whose active voxels a render needs (the medium and the fire): what read_vdb crops to.
RENDER_GRIDS = ("density", "extinction", "absorption", "hrrpuv", "emission")


def active_box(grids, names=None) -> tuple[np.ndarray, np.ndarray] | None:
    """The voxel box [lo, hi) holding every active voxel of the named grids (all if None), or
    None when none is active."""
    lo, hi = None, None
    for grid in grids:
        if names is not None and grid.name not in names:
            continue
        if grid.activeVoxelCount() == 0:
            continue
        a, b = (np.array(c, np.int64) for c in grid.evalActiveVoxelBoundingBox())
        lo = a if lo is None else np.minimum(lo, a)
        hi = b + 1 if hi is None else np.maximum(hi, b + 1)
    return None if lo is None else (lo, hi)


def read_vdb(path: str | os.PathLike, shape: tuple[int, int, int] | None = None) -> tuple[dict, dict]:
    """Read a firesmoke `.vdb` back: ({grid name: (array, world_from_index 4x4)}, file metadata).

    `shape` is the dense array shape to copy into (from the voxel (0,0,0) corner); by
    default the shape firesmoke recorded in the file, else the active bounding box's upper
    corner + 1 (per grid). A sparse firesmoke file (blocks far apart on the case's lattice)
    is read, without `shape`, as the box around the active voxels of RENDER_GRIDS (what a
    render needs: outside it the medium is empty and nothing burns), every grid on that
    box, its transform moved to the box's corner; a box over the memory limit is an error
    before it is allocated.
    """
    vdb = import_openvdb()
    grids, metadata = vdb.readAll(os.fspath(path))
    corner = np.zeros(3, np.int64)
    if shape is None and "grid_shape" in metadata:
        shape = tuple(json.loads(metadata["grid_shape"]))  # firesmoke files record their dense shape
    elif shape is None and "blocks" in metadata:
        box = active_box(grids, RENDER_GRIDS)
        corner, upper = box if box is not None else (np.zeros(3, np.int64), np.ones(3, np.int64))
        shape = tuple(int(v) for v in upper - corner)
        _check_box(path, shape, metadata)
    out = {}
    for grid in grids:
        if shape is None:
            _, hi = grid.evalActiveVoxelBoundingBox()
            dims = tuple(int(h) + 1 for h in hi)
        else:
            dims = tuple(shape)
        out[grid.name] = (_dense(grid, corner, dims), _world_from_index(grid, corner))
    return out, dict(metadata)


def _scene_fields(path, grids: dict, density_to_extinction: float) -> dict:
    """The fields of a volume's grids ({grid name: array}) under their field names: the
    extinction from the density where the file has none, what a volume from elsewhere lacks
    from scene.with_ambient_fields. ValueError names the file when it has neither density
    nor extinction."""
    from .scene import with_ambient_fields

    fields = {FIELD_OF_GRID[name]: values for name, values in grids.items() if name in FIELD_OF_GRID}
    if "density" not in grids and "extinction" not in grids:
        raise ValueError(f"{os.fspath(path)}: the volume has neither a density nor an extinction grid")
    shape = next(iter(grids.values())).shape[:3]
    if "extinction_per_m" not in fields:
        fields["extinction_per_m"] = (fields["soot_kg_m3"] * np.float32(density_to_extinction)).astype(np.float32)
    return with_ambient_fields(fields, shape)


def _grid_of(path, transform, shape) -> GridSpec:
    try:
        return GridSpec.from_world_from_index(transform, shape)
    except ValueError as exc:
        raise ValueError(f"{os.fspath(path)}: {exc}") from None


def read_scene_fields(path: str | os.PathLike, density_to_extinction: float) -> tuple[dict, GridSpec]:
    """The fields a render scene is built from (scene.scene_from_fields) and their grid, read
    from a `.vdb` as a Blender volume shows it (read_vdb: a sparse file as the box around
    what renders): every grid FIELDS names, under its field name; where the file has no
    extinction grid, the soot density times `density_to_extinction` (m2/kg); where it has no
    temperature or HRRPUV (a volume from elsewhere), scene.with_ambient_fields. ValueError
    names the file when it has neither density nor extinction, or voxels not axis-aligned."""
    grids, _ = read_vdb(path)
    fields = _scene_fields(path, {name: values for name, (values, _) in grids.items()}, density_to_extinction)
    transform = (grids.get("extinction") or grids.get("density"))[1]
    return fields, _grid_of(path, transform, fields["extinction_per_m"].shape)


def read_scene_blocks(path: str | os.PathLike, density_to_extinction: float):
    """A sparse firesmoke `.vdb` (fires far apart, read_vdb_blocks) as (the lattice's
    GridSpec, [(block offset on the lattice, its fields as read_scene_fields gives them)]),
    for scene.scene_from_blocks; None for any other file (read_scene_fields)."""
    sparse = read_vdb_blocks(path)
    if sparse is None:
        return None
    blocks, lattice_transform = sparse
    parts = [(offset, _scene_fields(path, grids, density_to_extinction)) for offset, grids in blocks]
    shape = tuple(max(o[a] + f["extinction_per_m"].shape[a] for o, f in parts) for a in range(3))
    return _grid_of(path, lattice_transform, shape), parts


def _dense(grid, corner, dims) -> np.ndarray:
    """The grid's values over the voxel box at `corner` of size `dims` (background elsewhere)."""
    if isinstance(grid.background, (tuple, list)):  # a vector grid
        values = np.zeros((*dims, 3), dtype=np.float32)
    else:
        values = np.full(dims, grid.background, dtype=np.float32)
    grid.copyToArray(values, tuple(int(v) for v in corner))
    return values


def _world_from_index(grid, corner) -> np.ndarray:
    """The 4x4 matrix from voxel indices counted from `corner` to world space."""
    m = np.eye(4)
    origin = np.array(grid.transform.indexToWorld(tuple(float(v) for v in corner)))
    for a in range(3):
        unit = [float(v) for v in corner]
        unit[a] += 1
        m[:3, a] = np.array(grid.transform.indexToWorld(tuple(unit))) - origin
    m[:3, 3] = origin
    return m


def read_vdb_blocks(path: str | os.PathLike) -> tuple[list[tuple[tuple[int, int, int], dict]], np.ndarray] | None:
    """A sparse firesmoke `.vdb` (the blocks of a case whose meshes stand far apart, written
    by write_frame from a SparseFrame) as its blocks: [(the block's first voxel on the
    lattice, {grid name: array over the block's box})], and the lattice's world_from_index
    (4x4, from voxel (0, 0, 0)). None for any other file (one dense grid: read_vdb). The
    blocks' voxels, not the box around them, are what is allocated; they are checked against
    the memory limit first."""
    vdb = import_openvdb()
    metadata = vdb.readMetadata(os.fspath(path))
    if "blocks" not in metadata:
        return None
    boxes = json.loads(metadata["blocks"])
    if len(boxes) < 2:
        return None
    held = sum(int(np.prod(s, dtype=np.int64)) for _, s in boxes)
    _check_cells(path, held, f"its {len(boxes)} blocks hold {held:.3g} voxels")
    grids, _ = vdb.readAll(os.fspath(path))
    if not grids:
        return None
    blocks = [(tuple(int(v) for v in offset), {grid.name: _dense(grid, offset, tuple(shape)) for grid in grids})
              for offset, shape in boxes]
    return blocks, _world_from_index(grids[0], (0, 0, 0))


def _check_box(path, shape, metadata) -> None:
    blocks = json.loads(metadata["blocks"])
    held = sum(int(np.prod(s, dtype=np.int64)) for _, s in blocks)
    _check_cells(path, float(np.prod(shape, dtype=np.float64)),
                 f"the box around the smoke and fire of its {len(blocks)} blocks ({' x '.join(map(str, shape))} = "
                 f"{float(np.prod(shape, dtype=np.float64)):.3g} voxels)",
                 f"; the blocks hold {held:.3g} voxels, which read_vdb_blocks reads alone (docs/scale.md)")


def _check_cells(path, cells: float, what: str, tail: str = "") -> None:
    """ValueError naming the file when `cells` voxels would need more than the memory limit."""
    from ..fds.smv import BYTES_PER_CELL, memory_limit_bytes

    limit = memory_limit_bytes()
    if cells * BYTES_PER_CELL > limit:
        raise ValueError(
            f"{os.fspath(path)}: {what} needs about {cells * BYTES_PER_CELL / 2**30:.1f} GiB to render, over the "
            f"limit of {limit / 2**30:.1f} GiB (FIRESMOKE_MEMORY_GB raises it){tail}")
