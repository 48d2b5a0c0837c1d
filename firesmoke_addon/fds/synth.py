"""Big FDS cases made from real ones: the test data for the readers at 10^6 to 10^8 cells.

    python -m firesmoke_addon.fds.synth SOURCE.smv --out DIR --cells 1e7 --tiles 4,4,1 [--gap 50]

A real single-mesh case (room_fire_small, tiny_burner) is **resampled and tiled**: each
tile of a `tiles` = (tx, ty, tz) arrangement is one FDS mesh covering a copy of the
source's whole domain (scaled by under 1e-5 m per cell, so that coordinates are exact to
the 5 decimals FDS writes them with), at a resolution chosen so the case has about `cells` cells in all;
tiles touch (`gap_m` = 0: one block of rooms) or stand `gap_m` metres apart (a site of
buildings far from each other). Nothing is invented: every value written is a value the
source's files hold, picked by nearest-neighbour resampling (the source cell whose span
holds the target cell's centre; for Smoke3D's nodes, the nearest source node). To make the
meshes differ, tile t at output frame f takes the source's frame (f + t) mod F of the F
chosen frames; every file of a quantity still says frame f is at the source's time of
frame f.

The files are FDS's own formats, written as FDS writes them (and read back by this
package's readers and by fdsreader, tests/test_synth.py):
- `CHID.smv`: `CHID`, `FDSVERSION` (the source's), `NMESHES`, the source's `SURFACE`
  blocks, then per mesh `OFFSET`, `GRID`, `PDIM`, `TRNX/TRNY/TRNZ`, `OBST` (the source's
  obstructions, their index boxes resampled the same way as the cells), `VENT` (the
  source's vents, resampled alike: its OPEN sides stay open), `CVENT`; then one `SLCC` line per 3D slice (FDS 6: mesh number and index extents) and one
  `SMOKF3D` line per Smoke3D file.
- 3D slices `CHID_M_Q.sf`: Fortran records; three 30-character labels, the extents
  0 I 0 J 0 K, then per frame the time and (I+1)(J+1)(K+1) float32 values, i fastest, in
  the source's units (temperature in C), the ghost entries at index 0 copied from the
  source's own ghost entries.
- Smoke3D `CHID_M_Q.s3d`: header (1, 0, 0, I, 0, J, 0, K); per frame the time, (nodes,
  encoded bytes) and the run-length-encoded bytes (FDS's encoding: byte 255, value, count
  for runs of three or more); `.s3d.sz` beside it with FDS's per-frame sizes and the
  source frame's maximum.

`SynthCase.expected_cells` gives the values any mesh's frame was made from, straight from
the source's files, for tests to compare with what the readers give back.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from ..files import atomic_output, output_folder, safe_name
from .slices import LABEL_RECORD_BYTES, SliceFile
from .smoke3d import RLE_MARK, Smoke3DFile
from .smv import parse_smv

# The longest run one (mark, value, count) triple holds: the count is one byte, and 255 is the mark.
MAX_RUN = 254


def cell_map(n_source: int, n_target: int) -> np.ndarray:
    """For each of n_target equal cells over a span, the source cell (of n_source equal cells
    over the same span) that holds its centre."""
    centres = (np.arange(n_target) + 0.5) * (n_source / n_target)
    return np.minimum(centres.astype(np.int64), n_source - 1)


def node_map(n_source_cells: int, n_target_cells: int) -> np.ndarray:
    """For each of the n_target_cells + 1 nodes, the nearest of the source's nodes."""
    return np.minimum(
        np.rint(np.arange(n_target_cells + 1) * (n_source_cells / n_target_cells)).astype(np.int64), n_source_cells
    )


def rle_encode(values: np.ndarray) -> np.ndarray:
    """FDS's Smoke3D run-length encoding of uint8 values (all < 255): a run of three or more
    equal bytes (at most MAX_RUN) becomes 255, value, count; other bytes are written as they are."""
    values = np.ascontiguousarray(values, np.uint8).ravel()
    if values.size and values.max() >= RLE_MARK:
        raise ValueError("Smoke3D values must be below 255 (255 marks a run)")
    if values.size == 0:
        return values
    starts = np.concatenate([[0], np.flatnonzero(np.diff(values)) + 1])
    run_lengths = np.diff(np.concatenate([starts, [values.size]]))
    pieces = (run_lengths + MAX_RUN - 1) // MAX_RUN  # a longer run is cut into pieces of MAX_RUN
    run_of_piece = np.repeat(np.arange(starts.size), pieces)
    first_piece = np.repeat(np.cumsum(pieces) - pieces, pieces)
    piece_length = np.minimum(
        MAX_RUN, run_lengths[run_of_piece] - MAX_RUN * (np.arange(run_of_piece.size) - first_piece)
    )
    piece_value = values[starts[run_of_piece]]
    marked = piece_length >= 3
    out_length = np.where(marked, 3, piece_length)
    offsets = np.cumsum(out_length) - out_length
    out = np.empty(int(out_length.sum()), np.uint8)
    out[offsets[marked]] = RLE_MARK
    out[offsets[marked] + 1] = piece_value[marked]
    out[offsets[marked] + 2] = piece_length[marked]
    plain = ~marked
    reps = piece_length[plain]
    within = np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps)
    out[np.repeat(offsets[plain], reps) + within] = np.repeat(piece_value[plain], reps)
    return out


def _record(fh, payload) -> None:
    """One Fortran unformatted record: int32 length, payload, int32 length."""
    data = memoryview(np.ascontiguousarray(payload)).cast("B")
    marker = np.array([data.nbytes], "<i4").tobytes()
    fh.write(marker)
    fh.write(data)
    fh.write(marker)


def _label(text: str) -> bytes:
    return text.encode("latin-1")[:LABEL_RECORD_BYTES].ljust(LABEL_RECORD_BYTES)


@dataclass
class SynthMesh:
    number: int
    tile: tuple[int, int, int]
    ijk: tuple[int, int, int]
    origin_m: tuple[float, float, float]  # where the copy of the source's domain starts
    nodes_m: tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass
class SynthCase:
    smv: str
    chid: str
    source_smv: str
    meshes: list[SynthMesh]
    # kind ("slice", "smoke3d") -> the source's frame indices chosen, and their times
    source_frames: dict[str, list[int]]
    times_s: dict[str, list[float]]
    slice_files: dict[str, str] = field(default_factory=dict)  # quantity label -> source slice path
    smoke3d_files: dict[str, str] = field(default_factory=dict)

    @property
    def cells(self) -> int:
        return int(sum(np.prod(m.ijk, dtype=np.int64) for m in self.meshes))

    def source_frame(self, kind: str, mesh: SynthMesh, frame: int) -> int:
        """The source's frame that mesh `mesh` holds at output frame `frame`."""
        frames = self.source_frames[kind]
        return frames[(frame + self.tile_number(mesh)) % len(frames)]

    def tile_number(self, mesh: SynthMesh) -> int:
        return mesh.number - 1

    def expected_cells(self, label: str, mesh_number: int, frame: int) -> np.ndarray:
        """The cell values (the source's units, float32 [i, j, k]) mesh `mesh_number` of a 3D
        slice of `label` holds at `frame`, taken from the source's file."""
        mesh = self.meshes[mesh_number - 1]
        source = SliceFile(self.slice_files[label], cell_centred=True)
        cells = source.cells(self.source_frame("slice", mesh, frame))
        maps = [cell_map(cells.shape[a], mesh.ijk[a]) for a in range(3)]
        return cells[np.ix_(*maps)]

    def expected_bytes(self, label: str, mesh_number: int, frame: int) -> np.ndarray:
        """The Smoke3D bytes (uint8 [i, j, k] at the nodes) of `label` on a mesh at `frame`."""
        mesh = self.meshes[mesh_number - 1]
        source = Smoke3DFile(self.smoke3d_files[label])
        nodes = source.frame_bytes(self.source_frame("smoke3d", mesh, frame))
        maps = [node_map(nodes.shape[a] - 1, mesh.ijk[a]) for a in range(3)]
        return nodes[np.ix_(*maps)]


def mesh_cells_for(total_cells: float, source_ijk: tuple[int, int, int], n_tiles: int) -> tuple[int, int, int]:
    """Cells per axis of each tile so that n_tiles tiles hold about total_cells cells,
    keeping the source's cell shape (the same scale on every axis)."""
    scale = (float(total_cells) / n_tiles / float(np.prod(source_ijk))) ** (1.0 / 3.0)
    return tuple(max(1, round(n * scale)) for n in source_ijk)


def synthesise(
    source_smv: str | os.PathLike,
    out: str | os.PathLike,
    cells: float,
    tiles=(1, 1, 1),
    gap_m: float = 0.0,
    slice_frames: list[int] | None = None,
    smoke3d: bool = True,
    chid: str | None = None,
    overwrite: bool = False,
    progress=None,
) -> SynthCase:
    """Write a case of about `cells` cells into `out` (see the module docstring)."""
    index = parse_smv(source_smv)
    if len(index.meshes) != 1:
        raise ValueError(f"{source_smv}: the source must have one mesh, it has {len(index.meshes)}")
    if not all(int(t) >= 1 for t in tiles) or len(tiles) != 3:
        raise ValueError(f"tiles {tiles} must be three counts >= 1")
    if not (np.isfinite(gap_m) and gap_m >= 0):
        raise ValueError(f"gap {gap_m} m must be >= 0")
    src = index.meshes[0]
    src_nodes = (src.x_nodes_m, src.y_nodes_m, src.z_nodes_m)
    for a, nodes in enumerate(src_nodes):
        if not np.allclose(np.diff(nodes), np.diff(nodes).mean(), rtol=1e-4):
            raise ValueError(f"{source_smv}: the source mesh is stretched along {'xyz'[a]}; a uniform one is needed")
    lo = np.array([n[0] for n in src_nodes])
    size = np.array([n[-1] - n[0] for n in src_nodes])
    tiles = tuple(int(t) for t in tiles)
    n_tiles = int(np.prod(tiles))
    ijk = mesh_cells_for(cells, src.ijk, n_tiles)
    chid = safe_name(chid or f"{index.chid}_x{n_tiles}")
    folder = output_folder(os.fspath(out))

    # The .smv holds coordinates to 5 decimals (as FDS writes them): cell sizes and origins
    # that are exact there keep the meshes on one lattice, so the global grid copies them bit
    # for bit. The copy of the source's domain is therefore scaled by less than 1e-5 m per cell.
    spacing = np.round(size / np.array(ijk), 5)
    if not np.all(spacing > 0):
        raise ValueError(f"{cells:g} cells make cells smaller than 1e-5 m, what the .smv can hold")
    pitch = np.round(spacing * np.array(ijk) + round(float(gap_m), 5), 5)
    meshes = []
    for number, tile in enumerate(np.ndindex(*tiles), start=1):
        origin = np.round(lo + np.array(tile) * pitch, 5)
        nodes = tuple(np.round(origin[a] + spacing[a] * np.arange(ijk[a] + 1), 5) for a in range(3))
        meshes.append(SynthMesh(number, tuple(int(t) for t in tile), ijk, tuple(float(v) for v in origin), nodes))

    slices = [
        e for e in index.files if e.keyword == "SLCC" and e.extent == (0, src.ijk[0], 0, src.ijk[1], 0, src.ijk[2])
    ]
    smokes = [e for e in index.files if e.keyword in ("SMOKF3D", "SMOKE3D")] if smoke3d else []
    if not slices:
        raise ValueError(f"{source_smv}: no cell-centred 3D slice over the whole mesh to resample")
    slice_readers = {e.labels[0][0]: SliceFile(e.path, cell_centred=True) for e in slices}
    n_slice = min(r.complete_frames for r in slice_readers.values())
    frames = list(range(n_slice)) if slice_frames is None else [int(f) for f in slice_frames]
    if not frames or not all(0 <= f < n_slice for f in frames):
        raise ValueError(f"slice frames {frames} must be some of 0..{n_slice - 1}")
    slice_times = [float(next(iter(slice_readers.values())).times_s[f]) for f in frames]
    smoke_readers = {e.labels[0][0]: Smoke3DFile(e.path) for e in smokes}
    smoke_frames, smoke_times = [], []
    if smoke_readers:
        times = next(iter(smoke_readers.values())).times_s
        smoke_frames = [int(np.argmin(np.abs(times - t))) for t in slice_times]
        smoke_times = [float(times[f]) for f in smoke_frames]
    synth = SynthCase(
        os.path.join(os.path.realpath(folder), f"{chid}.smv"),
        chid,
        os.fspath(source_smv),
        meshes,
        {"slice": frames, "smoke3d": smoke_frames},
        {"slice": slice_times, "smoke3d": smoke_times},
        {e.labels[0][0]: e.path for e in slices},
        {e.labels[0][0]: e.path for e in smokes},
    )

    lines = _smv_head(index, chid, meshes, src)
    jobs = len(meshes) * (len(slices) + len(smokes))
    done = 0
    for mesh in meshes:
        for q, entry in enumerate(slices, start=1):
            name = f"{chid}_{mesh.number}_{q}.sf"
            _write_slice(folder, name, slice_readers[entry.labels[0][0]], synth, mesh, entry.labels[0], overwrite)
            i, j, k = mesh.ijk
            head = (
                f"SLCC {mesh.number:5d} # STRUCTURED & {0:5d} {i:5d} {0:5d} {j:5d} {0:5d} {k:5d} ! {q:6d}      1      0"
            )
            lines += [head, f" {name}", *(f" {t}" for t in entry.labels[0]), ""]
            done += 1
            if progress:
                progress(done, jobs)
        for q, entry in enumerate(smokes, start=len(slices) + 1):
            name = f"{chid}_{mesh.number}_{q}.s3d"
            _write_smoke3d(folder, name, smoke_readers[entry.labels[0][0]], synth, mesh, overwrite)
            k_ext = entry.mass_extinction_m2_kg or 0.0
            lines += [f"SMOKF3D {mesh.number:5d} {k_ext:10.3f}", f" {name}", *(f" {t}" for t in entry.labels[0]), ""]
            done += 1
            if progress:
                progress(done, jobs)
    with atomic_output(folder, f"{chid}.smv", overwrite) as temporary, open(temporary, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return synth


def _smv_head(index, chid: str, meshes: list[SynthMesh], src) -> list[str]:
    lines = ["CHID", f" {chid}", "", "FDSVERSION", index.fds_version or "FDS-6", "", "NMESHES", f"{len(meshes):6d}", ""]
    if index.albedo is not None:
        lines += ["ALBEDO", f"{index.albedo:13.5f}", ""]
    lines += ["TOFFSET", "      0.00000      0.00000      0.00000", ""]  # texture origin, read by fdsreader
    for s in index.surfaces:
        r, g, b = s.colour_rgb
        lines += [
            "SURFACE",
            f" {s.name}",
            " 5000.00    1.00",
            f" {s.kind:d}      1.00000      1.00000 {r:12.5f} {g:12.5f} {b:12.5f}      1.00000",
            " null",
            "",
        ]
    maps = [cell_map(src.ijk[a], meshes[0].ijk[a]) for a in range(3)]
    for mesh in meshes:
        lines += [
            "OFFSET",
            "".join(f"{v:14.5f}" for v in mesh.origin_m),
            "",
            f"GRID   MESH_{mesh.number:07d}",
            "".join(f"{n:6d}" for n in mesh.ijk) + "     0" * 6,
            "",
            "PDIM",
            "".join(f"{v:14.5f}" for n in mesh.nodes_m for v in (n[0], n[-1])) + "       0.00000" * 3,
        ]
        for a, axis in enumerate("XYZ"):
            lines += ["", f"TRN{axis}", "    0"] + [f"{i:5d} {v:14.5f}" for i, v in enumerate(mesh.nodes_m[a])]
        boxes = [(ob, box) for ob in src.obstructions if (box := _resampled_box(ob.node_box, maps, mesh, src))]
        lines += ["", "OBST", f"{len(boxes):6d}"]
        for n, (ob, box) in enumerate(boxes, start=1):
            bounds = [mesh.nodes_m[a][box[2 * a + s]] for a in range(3) for s in (0, 1)]
            faces = list(ob.surface_indices) if len(ob.surface_indices) == 6 else [0] * 6
            lines.append(
                "".join(f"{v:14.5f}" for v in bounds)
                + f" {n:6d}"
                + "".join(f" {s:3d}" for s in faces)
                + f"  ! {ob.label or f'OBST-{n}'}"
            )
        for ob, box in boxes:
            colour = (
                ("  -3   0" + "".join(f" {c:8.5f}" for c in ob.colour_rgb) + "  1.00000")
                if ob.colour_rgb
                else "  -1   0"
            )
            lines.append("".join(f"{v:5d}" for v in box) + colour)
        # The source's vents (its OPEN sides: without them every mesh face is a wall), resampled
        # as the obstructions; FDS's -999 texture origin (none); no dummy vents.
        vents = [(v, box) for v in src.vents if (box := _resampled_box(v.node_box, maps, mesh, src))]
        lines += ["", "VENT", f"{len(vents):6d}     0"]
        for n, (vent, box) in enumerate(vents, start=1):
            bounds = [mesh.nodes_m[a][box[2 * a + s]] for a in range(3) for s in (0, 1)]
            surface = vent.surface if vent.surface is not None else 0
            lines.append("".join(f"{v:14.5f}" for v in bounds) + f" {n:6d} {surface:3d}" + "    -999.00000" * 3)
        lines += ["".join(f"{v:5d}" for v in box) + "   99   0" for _, box in vents]
        lines += ["", "CVENT", "    0", ""]
    return lines


def _resampled_box(node_box, maps: list[np.ndarray], mesh: SynthMesh, src) -> list[int] | None:
    """A source node box i1 i2 j1 j2 k1 k2 on a tile: along an axis it spans, the target cells
    whose centre lies in its cells (the cell map's own choice, so the solid cells are the
    source's, resampled); along a flat axis, the nearest node. None where it holds no cell."""
    if node_box is None:
        return None
    box = []
    for a in range(3):
        n1, n2 = node_box[2 * a], node_box[2 * a + 1]
        if n2 > n1:
            held = np.flatnonzero((maps[a] >= n1) & (maps[a] < n2))
            if not held.size:
                return None
            box += [int(held[0]), int(held[-1]) + 1]
        else:
            t = int(np.rint(n1 * mesh.ijk[a] / src.ijk[a]))
            box += [t, t]
    return box


def _write_slice(
    folder: str, name: str, source: SliceFile, synth: SynthCase, mesh: SynthMesh, labels, overwrite: bool
) -> None:
    ni, nj, nk = mesh.ijk
    # Entry 0 of each axis is the ghost (the source's own), entries 1.. the cells.
    maps = [np.concatenate([[0], 1 + cell_map(source.shape[a] - 1, mesh.ijk[a])]) for a in range(3)]
    with atomic_output(folder, name, overwrite) as temporary, open(temporary, "wb") as fh:
        for text in labels:
            _record(fh, np.frombuffer(_label(text), np.uint8))
        _record(fh, np.array([0, ni, 0, nj, 0, nk], "<i4"))
        for f, time_s in enumerate(synth.times_s["slice"]):
            # The source's frame as stored (k slowest), picked on each axis: written as is.
            stored = source.frame(synth.source_frame("slice", mesh, f)).transpose(2, 1, 0)
            _record(fh, np.array([time_s], "<f4"))
            _record(fh, stored[np.ix_(maps[2], maps[1], maps[0])].astype("<f4", copy=False))


def _write_smoke3d(
    folder: str, name: str, source: Smoke3DFile, synth: SynthCase, mesh: SynthMesh, overwrite: bool
) -> None:
    ni, nj, nk = mesh.ijk
    maps = [node_map(source.shape[a] - 1, mesh.ijk[a]) for a in range(3)]
    n_nodes = (ni + 1) * (nj + 1) * (nk + 1)
    maxima = _sz_maxima(source)
    sizes = []
    with atomic_output(folder, name, overwrite) as temporary, open(temporary, "wb") as fh:
        _record(fh, np.array([1, 0, 0, ni, 0, nj, 0, nk], "<i4"))
        for f, time_s in enumerate(synth.times_s["smoke3d"]):
            n = synth.source_frame("smoke3d", mesh, f)
            stored = source.frame_bytes(n).transpose(2, 1, 0)
            encoded = rle_encode(stored[np.ix_(maps[2], maps[1], maps[0])])
            _record(fh, np.array([time_s], "<f4"))
            _record(fh, np.array([n_nodes, encoded.size], "<i4"))
            _record(fh, encoded)
            sizes.append((time_s, n_nodes, encoded.size, maxima[n] if n < len(maxima) else 0.0))
    rows = ["           0"] + [f"{t:13.8f} {a:15d} {b:11d} {m:13.8f}" for t, a, b, m in sizes]
    with atomic_output(folder, name + ".sz", overwrite) as temporary, open(temporary, "w") as fh:
        fh.write("\n".join(rows) + "\n")


def _sz_maxima(source: Smoke3DFile) -> list[float]:
    """The per-frame maximum FDS wrote in the source's `.s3d.sz` (last column), or none."""
    try:
        with open(source.path + ".sz") as fh:
            rows = fh.read().split("\n")[1:]
        return [float(r.split()[-1]) for r in rows if r.strip()]
    except (OSError, ValueError, IndexError):
        return []


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firesmoke_addon.fds.synth", description=__doc__.split("\n")[0])
    parser.add_argument("source", help="a real single-mesh case's .smv (room_fire_small, tiny_burner)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--cells", type=float, required=True, help="about how many cells in all (1e7)")
    parser.add_argument("--tiles", default="1,1,1", help="meshes along x,y,z (4,4,1)")
    parser.add_argument("--gap", type=float, default=0.0, help="metres between tiles (0: they touch)")
    parser.add_argument("--frames", default=None, help="the source's 3D slice frames to use (2,3)")
    parser.add_argument("--no-smoke3d", action="store_true", help="write the 3D slices only")
    parser.add_argument("--chid", default=None)
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    try:
        tiles = tuple(int(t) for t in args.tiles.split(","))
        frames = None if args.frames is None else [int(f) for f in args.frames.split(",")]
        synth = synthesise(
            args.source, args.out, args.cells, tiles, args.gap, frames, not args.no_smoke3d, args.chid, args.overwrite
        )
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {synth.smv}: {len(synth.meshes)} meshes of {synth.meshes[0].ijk} cells, {synth.cells:.3g} cells")
    return 0


if __name__ == "__main__":
    sys.exit(main())
