"""Regular grids from FDS meshes: stretched meshes, meshes of different cell sizes,
unions that are not boxes. Built from the real room_fire_small and multimesh cases."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.fds.case import FdsCase
from firesmoke_addon.fds.grid import AxisRemap, overlap_matrix, regular_grid_over
from firesmoke_addon.fds.smv import parse_smv


def test_overlap_matrix_rows_are_coverage():
    target = np.linspace(0.0, 1.0, 11)
    source = np.array([0.0, 0.05, 0.3, 0.31, 0.8, 1.2])
    w = overlap_matrix(target, source)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-12)
    aligned = overlap_matrix(target, target)
    assert np.array_equal(aligned, np.eye(10))


def test_stretched_mesh_conserves_soot_along_every_line():
    """A stretched x axis (cells growing 5% each) carrying real soot from room_fire_small
    at t = 12 s is resampled onto the uniform grid at its finest spacing. The integral of
    soot along every x line (kg/m2, proportional to optical depth) must be kept to 1e-5
    relative: the remap is conservative, so only float32 rounding remains."""
    soot = open_case(smv_path("room_fire_small")).read(12.0, ["soot_density"]).fields["soot_kg_m3"]
    nx = soot.shape[0]
    widths = 0.05 * 1.05 ** np.arange(nx)
    x_nodes = np.concatenate([[0.0], np.cumsum(widths)])
    nodes = (x_nodes, np.linspace(0, 4, 41), np.linspace(0, 2.1, 21))
    grid = regular_grid_over([nodes])
    assert grid.spacing_m[0] == pytest.approx(widths[0], rel=0.01) and grid.shape[0] > nx
    remap = AxisRemap(grid, nodes)
    uniform = remap.apply(soot)
    line_in = (soot.astype(np.float64) * widths[:, None, None]).sum(axis=0)
    line_out = uniform.astype(np.float64).sum(axis=0) * grid.spacing_m[0]
    sooty = line_in > 1e-6 * line_in.max()
    np.testing.assert_allclose(line_out[sooty], line_in[sooty], rtol=1e-5)


def _shifted_multimesh(dy_m: float) -> FdsCase:
    """The real multimesh case with its RIGHT mesh moved in y: an L-shaped union, a layout
    no shipped case has, still carrying real data."""
    index = copy.deepcopy(parse_smv(smv_path("multimesh")))
    right = index.meshes[1]
    right.y_nodes_m = right.y_nodes_m + dy_m
    return FdsCase(index)


def test_union_that_is_not_a_box_leaves_empty_cells_not_nan():
    case = _shifted_multimesh(0.4)
    grid = case.global_grid()
    assert grid.shape == (32, 24, 24)  # 1.6 x 1.2 x 1.2 m at 5 cm
    frame = case.read(3.0)
    outside = ~frame.inside
    assert outside.sum() == 2 * 16 * 8 * 24  # two 0.8 x 0.4 m corners
    for name, values in frame.fields.items():
        assert np.all(np.isfinite(values)), name
        fill = 293.15 if name == "temperature_k" else 0.0
        assert np.all(values[outside] == np.float32(fill)), name


def test_multimesh_global_grid_copies_both_meshes_exactly():
    case = open_case(smv_path("multimesh"))
    frame = case.read(3.0, ["temperature"])
    left = case.source("temperature", 1).cells(case.frame_weights(case.times("temperature"), 3.0)[0][0])
    right = case.source("temperature", 2).cells(case.frame_weights(case.times("temperature"), 3.0)[0][0])
    t = frame.fields["temperature_k"]
    gas = frame.solid < 0.5
    np.testing.assert_array_equal(t[:16][gas[:16]], left[gas[:16]])
    np.testing.assert_array_equal(t[16:][gas[16:]], right[gas[16:]])


def test_meshes_of_different_cell_sizes_resample_to_the_finest():
    """A coarse 8x8x12 mesh (10 cm) beside a fine 16x16x24 mesh (5 cm): the global grid takes
    5 cm; each coarse cell's value fills the 2x2x2 fine cells it covers, so totals are kept."""
    fine = (np.linspace(0.8, 1.6, 17), np.linspace(0, 0.8, 17), np.linspace(0, 1.2, 25))
    coarse = (np.linspace(0.0, 0.8, 9), np.linspace(0, 0.8, 9), np.linspace(0, 1.2, 13))
    grid = regular_grid_over([fine, coarse])
    assert grid.shape == (32, 16, 24) and grid.spacing_m == pytest.approx((0.05, 0.05, 0.05))
    rng = np.random.default_rng(1)
    values = rng.random((8, 8, 12)).astype(np.float32)
    remap = AxisRemap(grid, coarse)
    out = remap.apply(values)
    assert out.shape == (16, 16, 24)
    np.testing.assert_array_equal(out[::2, ::2, ::2], values)
    np.testing.assert_array_equal(out[1::2, 1::2, 1::2], values)
    assert out.sum() * 0.05**3 == pytest.approx(values.sum() * 0.1**3, rel=1e-6)


def test_per_mesh_grids_keep_their_own_transform():
    case = open_case(smv_path("multimesh"))
    frame = case.read(3.0, ["soot_density"], mesh=2)
    assert frame.grid.min_corner_m == pytest.approx((0.8, 0.0, 0.0)) and frame.grid.shape == (16, 16, 24)
    np.testing.assert_allclose(frame.grid.world_from_index()[:3, 3], [0.825, 0.025, 0.025])
    assert frame.solid.sum() == case.meshes[1].solid.sum() > 0
    with pytest.raises(ValueError, match="mesh 0 is not one of the case's meshes 1..2"):
        case.read(3.0, mesh=0)


def test_lattice_blocks_group_touching_meshes_and_keep_far_ones_apart():
    """Unit meshes at 0.1 m: two sharing a face and a third touching them at a corner make
    one block (its box 3 x 2 x 1 m, some of it empty); one 5 m away has its own; and one whose
    box would overlap the first block's box without touching any of its meshes joins it, so
    blocks never overlap."""
    from firesmoke_addon.fds.grid import lattice_blocks

    def mesh(x, y, z=0.0, size=1.0):
        return tuple(np.linspace(v, v + size, round(10 * size) + 1) for v in (x, y, z))

    meshes = [mesh(0, 0), mesh(1, 0), mesh(2, 1), mesh(8, 0), mesh(0.2, 1.2, size=0.5)]
    lattice = regular_grid_over(meshes)
    blocks = lattice_blocks(meshes, lattice)
    assert [b.meshes for b in blocks] == [(0, 1, 2, 4), (3,)]
    assert blocks[0].grid.shape == (30, 20, 10) and blocks[0].offset == (0, 0, 0)
    assert blocks[1].offset == (80, 0, 0) and blocks[1].grid.shape == (10, 10, 10)
    np.testing.assert_allclose(blocks[1].grid.min_corner_m, (8.0, 0.0, 0.0))
