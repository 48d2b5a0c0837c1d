"""The Smokeview index (`CHID.smv`) of FDS 6.x and FDS 5.5, parsed into plain records.

The `.smv` is a text file of blocks: a keyword at column 0, then its data lines. FDS
writes one group of mesh blocks per mesh (`OFFSET`, `GRID`, `PDIM`, `TRNX/Y/Z`, `OBST`,
`VENT`), then one block per output file (`SLCC`/`SLCF`, `PL3D`, `SMOKE3D`/`SMOKF3D`).

The two dialects differ where this reader cares:
- FDS 6 slice lines carry the mesh number and the index extents
  (`SLCC 1 # STRUCTURED & 0 80 0 40 0 20 ! 1 1 0`); FDS 5 lines carry only the mesh
  number (`SLCC 1`), so the extents come from the slice file's own header.
- FDS 6 writes `SMOKF3D mesh mass_extinction_m2_kg`; FDS 5 writes `SMOKE3D mesh`.
- FDS 6 writes `FDSVERSION` with the version at column 0; FDS 5 writes `VERSION`.

Unknown keywords are skipped with one warning each, so a newer FDS does not stop the
import. A block cut short (the file ends, or a new keyword starts, before the lines the
block announces) is an `FdsFormatError` naming the line.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from .errors import FdsFormatError

# Keywords whose blocks carry nothing the importer needs: skipped without a warning.
IGNORED_KEYWORDS = {
    "TITLE", "INPF", "CSVF", "TIMES", "VIEWTIMES", "IBLANK", "GVEC", "SURFDEF",
    "OUTLINE", "TOFFSET", "HoC", "FUEL", "PROP", "DEVICE", "DEVICE_ACT", "VENTORIG", "CVENT",
    "RAMP", "ENDF", "MATL", "CLASS_OF_PARTICLES", "PRT5", "PART", "ISOF", "TISOF", "ISOG",
    "BNDF", "BNDC", "BNDE", "BNDS", "XYZ", "CADGEOM", "GEOM", "SMOKEDIFF", "ENDIAN",
    "SMVFILE", "HRRPUVMAX", "XLEVEL", "YLEVEL", "ZLEVEL", "LABEL", "TICKS", "VIEWPOINT",
    "CHECKSUM", "MINMAXBNDF", "MINMAXPL3D", "MINMAXSLCF", "DEFINE_SMOKEVIEW_QUANTITIES",
    "DEFAULT_SETTINGS", "SPRK", "HEAT", "SMOD", "THCP", "TREE", "MOVIE", "HVACNODE",
    "HVACDUCT", "HVACVALS", "SHOW_OBST", "HIDE_OBST", "OPEN_VENT", "CLOSE_VENT",
    "SHOW_HVACDUCT_VAL", "CSVFILE", "STAT_GEOM", "INCLUDE_GEOM", "OBSTVIS", "TERRAIN",
    "BOUNDS", "GEOMDIAG",
}
SLICE_KEYWORDS = {"SLCC", "SLCF"}
SMOKE3D_KEYWORDS = {"SMOKE3D", "SMOKF3D", "SMOKG3D"}
# Default mass extinction coefficient of soot (m2/kg) that FDS uses when the index
# does not state one (FDS 5 `SMOKE3D` lines, FDS User's Guide MASS_EXTINCTION_COEFFICIENT).
DEFAULT_MASS_EXTINCTION_M2_KG = 8700.0
# The largest mesh side believed (m): FDS domains are buildings and city blocks, not 1e308 m.
MAX_EXTENT_M = 1e6
# Memory for one frame, per cell read: the five float32 fields, the solid and occupancy
# masks, the render scene's coefficients, its RGB emission, the core's copies and the
# lighting cache's rows (the default mode; measured peak of a render 125-131 bytes a cell
# at 1e6-1e8 cells over the process at rest, docs/scale.md): a margin over that.
BYTES_PER_CELL = 136


def memory_limit_bytes() -> int:
    """The largest one-frame footprint a case may ask for: FIRESMOKE_MEMORY_GB (GiB) if set,
    else 60% of this machine's memory."""
    text = os.environ.get("FIRESMOKE_MEMORY_GB")
    if text:
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"FIRESMOKE_MEMORY_GB={text!r}: expected a number of GiB") from None
        if not value > 0:
            raise ValueError(f"FIRESMOKE_MEMORY_GB={text!r}: expected a positive number of GiB")
        return int(value * 2**30)
    try:
        return int(0.6 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


@dataclass
class Obstruction:
    """An `OBST` box: world bounds (m) and its node-index box from the index block."""

    bounds_m: tuple[float, float, float, float, float, float]
    node_box: tuple[int, int, int, int, int, int] | None
    label: str = ""
    # Indices into SmvIndex.surfaces of the six faces (-x, +x, -y, +y, -z, +z), where given.
    surface_indices: tuple[int, ...] = ()
    # The obstruction's own colour (linear 0..1 RGB as Smokeview stores it: colour index -3), or None.
    colour_rgb: tuple[float, float, float] | None = None


@dataclass
class Vent:
    bounds_m: tuple[float, float, float, float, float, float]
    node_box: tuple[int, int, int, int, int, int] | None
    surface: int | None = None  # index into SmvIndex.surfaces, as the VENT line gives it


@dataclass
class Surface:
    """A `SURFACE` block: the SURF's name, Smokeview's type flag (2 marks OPEN, -2 MIRROR) and
    its colour (linear 0-1 RGB as FDS writes it)."""

    name: str
    colour_rgb: tuple[float, float, float]
    kind: int = 0

    @property
    def is_open(self) -> bool:
        return self.name.upper() == "OPEN" or self.kind == 2


@dataclass
class MeshIndex:
    """One `GRID` mesh: cell counts, node coordinates (m) and its obstructions."""

    number: int  # 1-based, as FDS numbers meshes in file names and slice lines
    id: str
    ijk: tuple[int, int, int]
    pdim_m: tuple[float, float, float, float, float, float] | None = None
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    x_nodes_m: np.ndarray | None = None
    y_nodes_m: np.ndarray | None = None
    z_nodes_m: np.ndarray | None = None
    obstructions: list[Obstruction] = field(default_factory=list)
    vents: list[Vent] = field(default_factory=list)


@dataclass
class FileEntry:
    """One output file named in the index.

    `labels` holds (long label, short label, units) per quantity: one for slices and
    Smoke3D, five for Plot3D. `extent` is the FDS 6 slice index box (None for FDS 5).
    """

    keyword: str
    mesh_number: int
    path: str
    labels: list[tuple[str, str, str]]
    line: int
    extent: tuple[int, int, int, int, int, int] | None = None
    time_s: float | None = None
    mass_extinction_m2_kg: float | None = None


@dataclass
class SmvIndex:
    path: str
    chid: str = ""
    fds_version: str = ""
    nmeshes: int = 0
    meshes: list[MeshIndex] = field(default_factory=list)
    files: list[FileEntry] = field(default_factory=list)
    hrrpuv_cut_kw_m3: list[float] = field(default_factory=list)
    albedo: float | None = None
    surfaces: list[Surface] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


class _Lines:
    """A cursor over the index's lines that names the line of every error."""

    def __init__(self, path: str, text: str):
        self.path = path
        # Lines end at \n (and \r\n) only: str.splitlines() also breaks at \x85, \u2028 and
        # others, which can sit inside a name.
        self.lines = [line.removesuffix("\r") for line in text.split("\n")]
        if self.lines and not self.lines[-1]:
            self.lines.pop()  # the newline that ends the last line starts no line
        self.pos = 0

    def error(self, what: str, keyword: str) -> FdsFormatError:
        return FdsFormatError(self.path, what, record=f"line {self.pos + 1}, block {keyword}")

    def take(self, keyword: str, what: str) -> str:
        """The next data line of a block; a missing line is an error naming what it should hold."""
        if self.pos >= len(self.lines):
            raise self.error(f"file ends inside the {keyword} block, expected {what}", keyword)
        line = self.lines[self.pos]
        if not line.strip():
            raise self.error(f"blank line inside the {keyword} block, expected {what}", keyword)
        self.pos += 1
        return line

    def numbers(self, keyword: str, what: str, count: int, kind=float) -> list:
        line = self.take(keyword, what)
        tokens = line.split("!")[0].split()
        if len(tokens) < count:
            self.pos -= 1
            raise self.error(f"expected {count} numbers ({what}), found {line.strip()!r}", keyword)
        try:
            if kind is int:  # "16.7" is not a cell count: integers must be written as integers
                values = [float(t) for t in tokens[:count]]
                if not all(np.isfinite(v) and v == int(v) for v in values):
                    raise ValueError
                return [int(v) for v in values]
            return [kind(t) for t in tokens[:count]]
        except (ValueError, OverflowError):
            self.pos -= 1
            raise self.error(f"expected {count} numbers ({what}), found {line.strip()!r}", keyword) from None

    def skip_block(self):
        while self.pos < len(self.lines) and not _is_keyword_line(self.lines[self.pos]):
            self.pos += 1


def _is_keyword_line(line: str) -> bool:
    return bool(line) and not line[0].isspace() and line[0].isalpha()


def _finite(values, lines: _Lines, keyword: str, what: str):
    if not np.all(np.isfinite(values)):
        raise lines.error(f"{what} must be finite numbers, found {values}", keyword)
    return values


def parse_smv(path: str | os.PathLike, allow_outside_files: bool = False) -> SmvIndex:
    """Parse a `.smv` file. Raises `FdsFormatError` for a missing or malformed index.

    A case is untrusted input: a data file the index names outside its own folder (an
    absolute name, `..`, or a symlink leading out) is not read, with a warning, unless
    `allow_outside_files`."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise FdsFormatError(path, f"cannot read the Smokeview index: {exc.strerror or exc}") from None
    if b"\x00" in raw:
        raise FdsFormatError(path, "contains NUL bytes: this is not a Smokeview text index")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:  # FDS writes ASCII, and names it was given in UTF-8
        line = raw.count(b"\n", 0, exc.start) + 1
        raise FdsFormatError(path, f"byte {exc.start} is not UTF-8 text ({raw[exc.start:exc.start + 1]!r})",
                             record=f"line {line}") from None
    index = SmvIndex(path=path)
    folder = os.path.dirname(os.path.abspath(path))
    lines = _Lines(path, text)
    unknown: dict[str, int] = {}
    pending_offset = (0.0, 0.0, 0.0)

    def current_mesh(keyword: str) -> MeshIndex:
        if not index.meshes:
            raise lines.error(f"{keyword} block before any GRID block", keyword)
        return index.meshes[-1]

    while lines.pos < len(lines.lines):
        line = lines.lines[lines.pos]
        if not _is_keyword_line(line):
            lines.pos += 1
            continue
        tokens = line.split()
        keyword = tokens[0]
        lines.pos += 1
        if keyword == "CHID":
            index.chid = lines.take(keyword, "the case name").strip()
        elif keyword == "FDSVERSION":
            index.fds_version = lines.take(keyword, "the FDS version").strip()
        elif keyword == "VERSION":  # FDS 5: "5.0  5.5.3" (Smokeview format, FDS version)
            parts = lines.take(keyword, "the FDS version").split()
            index.fds_version = "FDS " + parts[-1]
        elif keyword == "REVISION":
            lines.take(keyword, "the revision")
        elif keyword == "NMESHES":
            (index.nmeshes,) = lines.numbers(keyword, "mesh count", 1, int)
            if not 0 < index.nmeshes <= 100_000:
                raise lines.error(f"mesh count {index.nmeshes} is not between 1 and 100000", keyword)
        elif keyword == "ALBEDO":
            (index.albedo,) = lines.numbers(keyword, "smoke albedo", 1)
            if not 0.0 <= index.albedo <= 1.0:  # also NaN
                lines.pos -= 1
                raise lines.error(f"smoke albedo {index.albedo} must be between 0 and 1", keyword)
        elif keyword == "HRRPUVCUT":
            (count,) = lines.numbers(keyword, "count", 1, int)
            if not 0 <= count <= 1000:
                raise lines.error(f"count {count} is not between 0 and 1000", keyword)
            index.hrrpuv_cut_kw_m3 = [lines.numbers(keyword, "HRRPUV cut-off", 1)[0] for _ in range(count)]
        elif keyword == "OFFSET":
            pending_offset = tuple(_finite(lines.numbers(keyword, "mesh offset", 3), lines, keyword, "offset"))
        elif keyword == "GRID":
            mesh_id = line[len("GRID"):].strip() or f"MESH {len(index.meshes) + 1}"
            ijk = tuple(lines.numbers(keyword, "IBAR JBAR KBAR", 3, int))
            if min(ijk) < 1 or max(ijk) > 100_000:
                raise lines.error(f"cell counts {ijk} must be between 1 and 100000", keyword)
            index.meshes.append(MeshIndex(len(index.meshes) + 1, mesh_id, ijk, offset_m=pending_offset))
        elif keyword == "PDIM":
            mesh = current_mesh(keyword)
            pdim = tuple(_finite(lines.numbers(keyword, "XMIN XMAX YMIN YMAX ZMIN ZMAX", 6),
                                 lines, keyword, "mesh bounds"))
            for a in range(3):
                extent = pdim[2 * a + 1] - pdim[2 * a]
                if not 0 < extent < MAX_EXTENT_M:
                    lines.pos -= 1
                    raise lines.error(f"mesh {mesh.id!r} extends {extent:g} m along {'xyz'[a]} "
                                      f"({pdim[2 * a]:g} to {pdim[2 * a + 1]:g}); expected a positive size "
                                      f"below {MAX_EXTENT_M:g} m", keyword)
            mesh.pdim_m = pdim
        elif keyword in ("TRNX", "TRNY", "TRNZ"):
            mesh = current_mesh(keyword)
            axis = "xyz".index(keyword[-1].lower())
            (n_custom,) = lines.numbers(keyword, "count of stretching points", 1, int)
            if not 0 <= n_custom <= 100_000:
                raise lines.error(f"count of stretching points {n_custom} out of range", keyword)
            for _ in range(n_custom):
                lines.take(keyword, "a stretching point")
            if getattr(mesh, f"{'xyz'[axis]}_nodes_m") is not None:
                lines.pos -= 1
                raise lines.error(f"a second {keyword} block for mesh {mesh.id!r}: which one holds its nodes?",
                                  keyword)
            n_nodes = mesh.ijk[axis] + 1
            nodes = np.empty(n_nodes)
            for i in range(n_nodes):
                number, coordinate = lines.numbers(keyword, f"node {i} index and coordinate", 2)
                if int(number) != i:
                    lines.pos -= 1
                    raise lines.error(f"node index {int(number)}, expected {i}", keyword)
                nodes[i] = coordinate
            _finite(nodes, lines, keyword, "node coordinates")
            if np.any(np.diff(nodes) <= 0):
                raise lines.error("node coordinates must increase strictly", keyword)
            setattr(mesh, f"{'xyz'[axis]}_nodes_m", nodes)
        elif keyword == "OBST":
            mesh = current_mesh(keyword)
            (count,) = lines.numbers(keyword, "obstruction count", 1, int)
            if not 0 <= count <= 10_000_000:
                raise lines.error(f"obstruction count {count} out of range", keyword)
            boxes = []
            for n in range(count):
                raw = lines.take(keyword, f"obstruction {n + 1} bounds")
                label = raw.split("!", 1)[1].strip() if "!" in raw else ""
                lines.pos -= 1
                bounds = tuple(lines.numbers(keyword, f"obstruction {n + 1} bounds", 6))
                boxes.append((_finite(bounds, lines, keyword, "obstruction bounds"), label,
                              _optional_ints(raw, 7, 6)))
            for n, (bounds, label, surfaces) in enumerate(boxes):
                raw = lines.take(keyword, f"obstruction {n + 1} index box")
                lines.pos -= 1
                node_box = tuple(lines.numbers(keyword, f"obstruction {n + 1} index box", 6, int))
                mesh.obstructions.append(Obstruction(bounds, node_box, label, surfaces, _obst_colour(raw)))
        elif keyword == "VENT":
            mesh = current_mesh(keyword)
            count, _ = lines.numbers(keyword, "vent counts", 2, int)
            if not 0 <= count <= 10_000_000:
                raise lines.error(f"vent count {count} out of range", keyword)
            rows = [lines.take(keyword, f"vent {n + 1} bounds") for n in range(count)]
            lines.pos -= count
            bounds = [tuple(lines.numbers(keyword, f"vent {n + 1} bounds", 6)) for n in range(count)]
            for n in range(count):
                node_box = tuple(lines.numbers(keyword, f"vent {n + 1} index box", 6, int))
                # Bounds, the vent's number, then its SURF's index (FDS 5 and 6 alike).
                surface = _optional_ints(rows[n], 7, 1)
                mesh.vents.append(Vent(bounds[n], node_box, surface[0] if surface else None))
        elif keyword == "SURFACE":
            # name, "temperature thickness", "type texture_w texture_h r g b a" (Smokeview's colour)
            name = lines.take(keyword, "the surface name").strip()
            lines.take(keyword, "the surface's temperature and thickness")
            values = _optional_floats(lines.take(keyword, "the surface's type, texture size and colour"), 0, 6)
            rgb = None if values is None else tuple(min(max(c, 0.0), 1.0) for c in values[3:6])
            kind = 0 if values is None else int(values[0])  # 2 marks OPEN, -2 MIRROR
            index.surfaces.append(Surface(name, rgb if rgb is not None else (0.6, 0.6, 0.6), kind))
            lines.skip_block()
        elif keyword in SLICE_KEYWORDS or keyword in SMOKE3D_KEYWORDS or keyword == "PL3D":
            index.files.append(_file_entry(keyword, tokens, line, lines, folder))
        elif keyword in IGNORED_KEYWORDS:
            lines.skip_block()
        else:
            unknown[keyword] = unknown.get(keyword, 0) + 1
            lines.skip_block()

    for keyword, count in unknown.items():
        times = f" ({count} blocks)" if count > 1 else ""
        index.warnings.append(f"{os.path.basename(path)}: skipped unknown keyword {keyword}{times}")
    if not allow_outside_files:
        inside = []
        for entry in index.files:
            if _inside(entry.path, folder):
                inside.append(entry)
            else:
                index.warnings.append(f"{os.path.basename(path)} line {entry.line}: {entry.path} is outside the "
                                      f"case folder {folder}; not read (allow_outside_files reads it)")
        index.files = inside
    _check_index(index)
    return index


def _check_memory(index: SmvIndex) -> None:
    """The geometry's memory before anything is allocated: the meshes' own cells, and the
    blocks a frame is read into (fds.grid.lattice_blocks: meshes that touch share the box
    around them, meshes far apart have boxes of their own, the space between costs nothing)."""
    from .grid import lattice_blocks, regular_grid_over

    limit = memory_limit_bytes()
    node_sets = [(m.x_nodes_m, m.y_nodes_m, m.z_nodes_m) for m in index.meshes]
    own = sum(int(np.prod(m.ijk, dtype=np.int64)) for m in index.meshes)
    blocks = lattice_blocks(node_sets, regular_grid_over(node_sets))
    largest = max(blocks, key=lambda b: b.cells)
    occupied = sum(b.cells for b in blocks)
    shapes = (f"{len(blocks)} block{'s' if len(blocks) > 1 else ''}, "
              f"the largest {' x '.join(map(str, largest.grid.shape))}")
    for what, count in (("the meshes' cells", own), (f"the boxes around touching meshes ({shapes})", occupied)):
        need = float(count) * BYTES_PER_CELL
        if need > limit:
            raise FdsFormatError(
                index.path, f"{what}: {count:.3g} cells need about {need / 2**30:.1f} GiB per frame (about "
                f"{BYTES_PER_CELL} bytes a cell), over the limit of {limit / 2**30:.1f} GiB (set FIRESMOKE_MEMORY_GB "
                "to raise it, or import one mesh with --mesh)")


def _inside(path: str, folder: str) -> bool:
    """Is `path`, with every symlink resolved, inside `folder` (itself resolved)?"""
    root = os.path.realpath(folder)
    return os.path.commonpath([root, os.path.realpath(path)]) == root


def _optional_floats(line: str, start: int, count: int) -> tuple[float, ...] | None:
    """`count` numbers from token `start` of a data line, or None when the line has fewer
    (older FDS versions write less) or they are not numbers: optional data, never an error."""
    tokens = line.split("!")[0].split()
    try:
        values = tuple(float(t) for t in tokens[start:start + count])
    except ValueError:
        return None
    return values if len(values) == count and all(np.isfinite(values)) else None


def _optional_ints(line: str, start: int, count: int) -> tuple[int, ...]:
    values = _optional_floats(line, start, count)
    return () if values is None else tuple(int(v) for v in values)


def _obst_colour(line: str) -> tuple[float, float, float] | None:
    """The RGB after an OBST index box whose colour index is -3 (Smokeview: explicit colour)."""
    head = _optional_floats(line, 6, 1)
    if head is None or int(head[0]) != -3:
        return None
    rgb = _optional_floats(line, 8, 3)
    return None if rgb is None else tuple(min(max(c, 0.0), 1.0) for c in rgb)


def _file_entry(keyword: str, tokens: list[str], line: str, lines: _Lines, folder: str) -> FileEntry:
    line_number = lines.pos
    try:
        if keyword == "PL3D":
            time_s, mesh_number = float(tokens[1]), int(tokens[2])
        else:
            mesh_number = int(tokens[1])
    except (IndexError, ValueError):
        lines.pos -= 1
        raise lines.error(f"cannot read the mesh number from {line.strip()!r}", keyword) from None
    entry = FileEntry(keyword, mesh_number, "", [], line_number)
    if keyword == "PL3D":
        entry.time_s = time_s
    if keyword in SLICE_KEYWORDS and "&" in line:
        try:
            extent = tuple(int(t) for t in line.split("&", 1)[1].split("!")[0].split()[:6])
        except ValueError:
            extent = ()
        if len(extent) != 6:
            lines.pos -= 1
            raise lines.error(f"cannot read six index extents from {line.strip()!r}", keyword)
        entry.extent = extent
    if keyword in SMOKE3D_KEYWORDS and len(tokens) > 2:
        try:
            k = float(tokens[2])
        except ValueError:
            k = float("nan")
        if not (np.isfinite(k) and k >= 0):  # FDS writes 0 for quantities that are not soot
            lines.pos -= 1
            raise lines.error(f"mass extinction coefficient {tokens[2]!r} must be a number >= 0 (m2/kg)", keyword)
        entry.mass_extinction_m2_kg = k or None
    entry.path = os.path.join(folder, lines.take(keyword, "the file name").strip())
    n_quantities = 5 if keyword == "PL3D" else 1
    for q in range(n_quantities):
        labels = tuple(lines.take(keyword, f"quantity {q + 1} {part}").strip()
                       for part in ("long label", "short label", "units"))
        entry.labels.append(labels)
    return entry


def _check_index(index: SmvIndex) -> None:
    """Whole-index consistency: mesh count, coordinates and file mesh numbers."""
    if not index.meshes:
        raise FdsFormatError(index.path, "no GRID block: the index ends before any mesh is described")
    if index.nmeshes and len(index.meshes) != index.nmeshes:
        raise FdsFormatError(
            index.path, f"NMESHES says {index.nmeshes} meshes but {len(index.meshes)} GRID blocks were found "
            "(the index may have been cut short)")
    for mesh in index.meshes:
        for axis in "xyz":
            if getattr(mesh, f"{axis}_nodes_m") is None:
                if mesh.pdim_m is None:
                    raise FdsFormatError(index.path, f"mesh {mesh.id!r} has neither TRN{axis.upper()} nor PDIM")
                a = "xyz".index(axis)
                lo, hi = mesh.pdim_m[2 * a], mesh.pdim_m[2 * a + 1]
                setattr(mesh, f"{axis}_nodes_m", np.linspace(lo, hi, mesh.ijk[a] + 1))
    _check_memory(index)
    for entry in index.files:
        if not 1 <= entry.mesh_number <= len(index.meshes):
            raise FdsFormatError(
                index.path, f"{os.path.basename(entry.path)} names mesh {entry.mesh_number}, "
                f"but the case has {len(index.meshes)} meshes", record=f"line {entry.line}")


_PL3D_TIME_FDS6 = re.compile(r"_(\d+)p(\d+)\.q$")        # CHID_1_12p00.q -> 12.00 s
_PL3D_TIME_FDS5 = re.compile(r"_(\d{8})_(\d{2})\.q$")    # CHID_0001_00000001_02.q -> 1.02 s


def plot3d_time_s(entry: FileEntry) -> float:
    """The Plot3D dump time. The file name holds it to 0.01 s; the `.smv` rounds to 0.1 s
    (`PL3D 2.1` for a dump at t = 2.01 s), so the name wins when it parses."""
    name = os.path.basename(entry.path)
    match = _PL3D_TIME_FDS6.search(name) or _PL3D_TIME_FDS5.search(name)
    if match:
        whole, hundredths = match.groups()
        return int(whole) + int(hundredths) / 10 ** len(hundredths)
    return float(entry.time_s)
