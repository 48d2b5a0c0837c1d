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

import numpy as np

from .fds.case import AMBIENT_TEMPERATURE_K, FIELDS, Frame
from .files import atomic_output

EMISSION_GRID_W_PER_UNIT = 1000.0  # the emission grid holds j in kW/(m3 sr): W/(m3 sr) per grid unit
GRID_NAMES = {field: (grid, units) for field, grid, units in FIELDS.values()}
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
    """Write float grids (name -> float32 [x, y, z] array, one transform) as one `.vdb`,
    atomically (files.atomic_output: a unique temporary file beside it, renamed when
    complete, so a failed or killed write never leaves half a file under the name, and a
    symlink there is replaced, not written through). An existing file is replaced unless
    `overwrite` is false. Callers build `path` from safe names (files.safe_name)."""
    vdb = import_openvdb()
    path = os.fspath(path)
    transform = _transform(vdb, world_from_index)
    grids = []
    for name, values in arrays.items():
        values = np.ascontiguousarray(values, dtype=np.float32)
        if values.ndim == 4:  # (x, y, z, 3): a vector grid, which Blender reads as a colour
            grid = vdb.Vec3SGrid()
        else:
            grid = vdb.FloatGrid(float((backgrounds or {}).get(name, 0.0)))
        grid.copyFromArray(values)
        grid.name = name
        grid.transform = transform
        if units and name in units:
            grid["units"] = units[name]
        grids.append(grid)
    folder, name = os.path.split(os.path.abspath(path))
    with atomic_output(folder, name, overwrite) as temporary:
        vdb.write(temporary, grids=grids, metadata=metadata)
    return os.path.join(os.path.realpath(folder), name)


def write_frame(path: str | os.PathLike, frame: Frame, chid: str, fds_version: str,
                emission: np.ndarray | None = None, overwrite: bool = True) -> str:
    """Write one FDS frame as a `.vdb` (grids as in the module docstring). `emission` is
    the frame's default-model source term if the caller has it (else it is derived here)."""
    from .scene import scene_from_frame

    arrays, units = {}, {}
    for field, values in {**frame.fields, "solid": frame.solid}.items():
        name, unit = GRID_NAMES.get(field, ("solid", "fraction"))
        arrays[name] = values
        units[name] = unit
    if emission is None and {"temperature_k", "hrrpuv_kw_m3", "extinction_per_m"} <= set(frame.fields):
        emission = scene_from_frame(frame).emission
    if emission is not None:
        # The fire's source term with the default fire model, for Cycles and other renderers.
        arrays["emission"] = (np.asarray(emission, np.float32) / np.float32(EMISSION_GRID_W_PER_UNIT)).astype(np.float32)
        units["emission"] = "kW/(m3 sr), linear sRGB; power from HRRPUV, colour from the Planckian locus"
    metadata = {
        "chid": chid,
        "fds_version": fds_version,
        "time_s": float(frame.time_s),
        "source_times_s": json.dumps(frame.source_times_s),
        "derived": json.dumps(frame.derived),
        "index_order": "i,j,k = x,y,z; values at cell centres",
        "grid_shape": json.dumps(list(frame.grid.shape)),
        "creator": "firesmoke",
    }
    return write_grids(path, arrays, frame.grid.world_from_index(), metadata,
                       {"temperature": AMBIENT_TEMPERATURE_K}, units, overwrite)


def read_vdb(path: str | os.PathLike, shape: tuple[int, int, int] | None = None) -> tuple[dict, dict]:
    """Read a firesmoke `.vdb` back: ({grid name: (array, world_from_index 4x4)}, file metadata).

    `shape` is the dense array shape to copy into (from the voxel (0,0,0) corner); by
    default the shape firesmoke recorded in the file, else the active bounding box's upper
    corner + 1 (per grid).
    """
    vdb = import_openvdb()
    grids, metadata = vdb.readAll(os.fspath(path))
    if shape is None and "grid_shape" in metadata:
        shape = tuple(json.loads(metadata["grid_shape"]))  # firesmoke files record their dense shape
    out = {}
    for grid in grids:
        if shape is None:
            _, hi = grid.evalActiveVoxelBoundingBox()
            dims = tuple(int(h) + 1 for h in hi)
        else:
            dims = tuple(shape)
        if isinstance(grid.background, (tuple, list)):  # a vector grid
            values = np.zeros((*dims, 3), dtype=np.float32)
        else:
            values = np.full(dims, grid.background, dtype=np.float32)
        grid.copyToArray(values)
        m = np.eye(4)
        origin = np.array(grid.transform.indexToWorld((0, 0, 0)))
        for a in range(3):
            unit = [0, 0, 0]
            unit[a] = 1
            m[:3, a] = np.array(grid.transform.indexToWorld(tuple(unit))) - origin
        m[:3, 3] = origin
        out[grid.name] = (values, m)
    return out, dict(metadata)
