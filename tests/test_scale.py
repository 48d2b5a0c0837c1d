"""Big cases within stated memory (issue 17, item 4; issue 14's sparse union), on cases the
generator (fds/synth.py) makes from real FDS output, small enough for CI (at most a few
10^5 cells, well under 1 GB): reading one frame needs at most twice its output arrays;
meshes far apart are read, exported and read back as blocks, without the empty space
between them; a case over the memory limit fails with the size and the limit before
anything is allocated. The 10^6..10^8-cell measurements are bench/bench_scale.py's."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
from conftest import ROOT, smv_path

from firesmoke_addon.fds import FdsFormatError, open_case
from firesmoke_addon.fds import synth as sy

# One frame's read may hold, besides its output arrays, the grid's not-gas mask (1 byte a
# cell) and one mesh's values at a time: the issue asks for about twice the output at most.
MAX_READ_OVER_OUTPUT = 2.0


@pytest.fixture(scope="module")
def tiled(tmp_path_factory):
    return sy.synthesise(smv_path("room_fire_small"), tmp_path_factory.mktemp("tiled"), 3e5, (3, 1, 1), 0.0, [2, 3])


@pytest.fixture(scope="module")
def far(tmp_path_factory):
    """tiny_burner twice, 20 m apart: a lattice 22 times the meshes' cells along x."""
    return sy.synthesise(smv_path("tiny_burner"), tmp_path_factory.mktemp("far"), 2 * 6144, (2, 1, 1), 20.0, [2, 3])


def _peak_bytes(fn):
    tracemalloc.start()
    try:
        result = fn()
        return result, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("source", ["slice", "smoke3d"])
@pytest.mark.parametrize("sparse", [False, True])
def test_one_frame_needs_at_most_twice_its_output(tiled, source, sparse):
    """numpy's allocations (tracemalloc sees them) while a freshly opened case reads its
    first frame, all five quantities of three meshes (Smoke3D: three decoded, two derived),
    against the bytes of the Frame's arrays. Measured 1.20 (slices) and 1.27 (Smoke3D)."""
    case = open_case(tiled.smv)
    t = tiled.times_s[source][1]
    frame, peak = _peak_bytes(lambda: (case.read_sparse if sparse else case.read)(t, source=source))
    assert len(frame.fields if not sparse else frame.blocks[0].fields) == 5
    assert peak <= MAX_READ_OVER_OUTPUT * frame.nbytes, f"{peak / frame.nbytes:.2f} x the frame's arrays"


def test_meshes_far_apart_cost_their_own_cells(far):
    case = open_case(far.smv)
    lattice = case.global_grid()
    blocks = case.blocks()
    assert len(blocks) == 2 and lattice.shape[0] > 20 * blocks[0].grid.shape[0]
    assert blocks[1].offset[0] == round((far.meshes[1].nodes_m[0][0] - lattice.min_corner_m[0]) / lattice.spacing_m[0])
    sparse = case.read_sparse(far.times_s["slice"][0])
    assert sparse.cells == far.cells and sparse.nbytes < 0.1 * lattice.shape[0] * 25 * np.prod(lattice.shape[1:])
    dense = case.read(far.times_s["slice"][0])  # small enough to compare with: the same values where meshes are
    for block in sparse.blocks:
        box = tuple(slice(o, o + n) for o, n in zip(block.offset, block.grid.shape))
        for name, values in block.fields.items():
            np.testing.assert_array_equal(values, dense.fields[name][box])
        np.testing.assert_allclose(
            block.grid.min_corner_m, [n[0] for n in case.meshes[sparse.blocks.index(block)].nodes_m], atol=1e-9
        )
    between = dense.fields["soot_kg_m3"][blocks[0].grid.shape[0] : blocks[1].offset[0]]
    assert not between.any() and not dense.inside[blocks[0].grid.shape[0] : blocks[1].offset[0]].any()


def test_export_writes_the_blocks_as_sparse_trees_on_one_transform(far, tmp_path):
    """`fds export` of the far-apart case: one VDB whose grids hold only the blocks' voxels
    (OpenVDB's sparsity), at their place on the lattice; read_vdb gives the box around the
    smoke and fire, values and world positions equal to the sparse frame's."""
    from firesmoke_addon.render.vdb import RENDER_GRIDS, active_box, import_openvdb, read_vdb

    t = far.times_s["slice"][1]
    proc = subprocess.run(
        [sys.executable, "-m", "firesmoke_addon.fds", "export", far.smv, "--time", str(t), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    (path,) = [p for p in tmp_path.iterdir() if p.suffix == ".vdb"]
    case = open_case(far.smv)
    sparse = case.read_sparse(t)
    grids, metadata = import_openvdb().readAll(str(path))
    assert [b[0] for b in json.loads(metadata["blocks"])] == [list(b.offset) for b in sparse.blocks]
    density = next(g for g in grids if g.name == "density")
    assert 0 < density.activeVoxelCount() <= sparse.cells
    read, _ = read_vdb(path)
    values, world_from_index = read["density"]
    lo = np.array(world_from_index[:3, 3])  # the centre of the box's first voxel
    spacing = np.diag(world_from_index)[:3]
    box = active_box(grids, RENDER_GRIDS)  # what burns and smokes: the render's box
    assert values.shape == tuple(box[1] - box[0]) and all(
        n <= m for n, m in zip(values.shape, case.global_grid().shape)
    )
    for block in sparse.blocks:
        first = np.array(block.grid.min_corner_m) + 0.5 * spacing
        corner = np.rint((first - lo) / spacing).astype(int)
        np.testing.assert_allclose(lo + corner * spacing, first, atol=1e-6)
        inside = tuple(slice(max(c, 0), c + n) for c, n in zip(corner, block.grid.shape))
        part = values[inside]
        mine = block.fields["soot_kg_m3"][tuple(slice(max(-c, 0), max(-c, 0) + s) for c, s in zip(corner, part.shape))]
        np.testing.assert_array_equal(part, mine)


def test_the_importer_reads_every_block(far, tmp_path):
    from firesmoke_addon.pipeline.importer import export_sequence

    case = open_case(far.smv)
    sequence = export_sequence(
        case, str(tmp_path), fps=1.0, t_start=far.times_s["slice"][1], t_end=far.times_s["slice"][1]
    )
    (lights,) = sequence.fire_lights.values()
    x0 = [m.nodes_m[0][0] for m in far.meshes]
    assert (lights[:, 0] < x0[1]).any() and (lights[:, 0] > x0[1]).any()  # both fires give light


def test_a_case_over_the_limit_fails_before_allocating(tiled, far, monkeypatch, tmp_path):
    """The limit (FIRESMOKE_MEMORY_GB) below the case: one error naming the index, the cells,
    the GiB they need and the limit, while numpy has allocated next to nothing. Meshes far
    apart: the case opens (its blocks fit) but a dense grid over them is refused, and so is
    a render box around fires 1000 m apart."""
    monkeypatch.setenv("FIRESMOKE_MEMORY_GB", "0.01")
    error, peak = _peak_bytes(lambda: pytest.raises(FdsFormatError, open_case, tiled.smv))
    message = str(error.value)
    assert tiled.smv in message
    assert "cells need about" in message and "over the limit of 0.0 GiB" in message and "FIRESMOKE_MEMORY_GB" in message
    assert peak < 2e6
    wide = sy.synthesise(smv_path("tiny_burner"), tmp_path / "wide", 2 * 6144, (2, 1, 1), 1000.0, [2])
    monkeypatch.setenv("FIRESMOKE_MEMORY_GB", "0.2")
    case = open_case(wide.smv)
    with pytest.raises(FdsFormatError, match=r"dense grid over all meshes .* cells\) needs about .* GiB"):
        case.read(wide.times_s["slice"][0])
    out = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "firesmoke_addon.fds",
            "export",
            wide.smv,
            "--frames",
            "0:1",
            "--out",
            str(out),
            "--quantities",
            "soot_density,temperature,hrrpuv",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
        env={**os.environ, "FIRESMOKE_MEMORY_GB": "0.2"},
    )
    assert proc.returncode == 0, proc.stderr
    from firesmoke_addon.render.vdb import read_vdb

    (path,) = out.glob("*.vdb")
    with pytest.raises(ValueError, match=r"box around the smoke and fire of its 2 blocks.*voxels.*over the limit"):
        read_vdb(path)


def test_the_render_grid_is_the_box_around_smoke_and_fire(far):
    """SparseFrame.to_dense: the dense grid the render core takes, cropped to where the
    medium or the fire is not 0; equal to the dense read there."""
    case = open_case(far.smv)
    t = far.times_s["slice"][1]
    sparse, dense = case.read_sparse(t), case.read(t)
    lo, hi = sparse.occupied_box()
    crop = sparse.to_dense()
    assert crop.grid.shape == tuple(hi - lo) and crop.offset == tuple(lo)
    box = tuple(slice(a, b) for a, b in zip(lo, hi))
    for name, values in crop.fields.items():
        np.testing.assert_array_equal(values, dense.fields[name][box])
    np.testing.assert_array_equal(crop.solid, dense.solid[box])
    np.testing.assert_allclose(crop.grid.min_corner_m, np.array(dense.grid.min_corner_m) + lo * dense.grid.spacing_m)
    outside = np.ones(dense.grid.shape, bool)
    outside[box] = False
    assert not dense.fields["extinction_per_m"][outside].any() and not dense.fields["hrrpuv_kw_m3"][outside].any()


def test_blender_renders_both_fires_of_a_sparse_case(far, tmp_path):
    """The whole path in Blender (bpy wheel): the importer writes the two blocks 20 m apart
    into sparse VDB files, Blender loads them, FIRESMOKE reads the two blocks (vdb.read_vdb_blocks,
    not the box around them) and the core renders them as two blocks; seen from the side,
    both fires shine, one in each half (unequally: the tiles hold the source's fire at
    different times)."""
    pytest.importorskip("bpy")
    out = tmp_path / "far.npy"
    stats = tmp_path / "far.json"
    mid = 0.5 * (far.meshes[0].nodes_m[0][0] + far.meshes[1].nodes_m[0][-1])
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "firesmoke_addon.render",
            far.smv,
            "--time",
            str(far.times_s["slice"][1]),
            "--out",
            str(out),
            "--width",
            "96",
            "--height",
            "24",
            "--spp",
            "4",
            "--fov",
            "20",
            "--camera",
            f"{mid},-60,0.5",
            "--look-at",
            f"{mid},0.5,0.5",
            "--json",
            str(stats),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    light = np.load(out)[..., :3].sum(axis=(0, 2))
    assert light[:48].max() > 0 and light[48:].max() > 0
    core = json.loads(stats.read_text())["core"]
    lattice = open_case(far.smv).global_grid()
    assert core["grid_blocks"] == 2 and core["grid_cells"] <= far.cells < np.prod(lattice.shape) / 10
