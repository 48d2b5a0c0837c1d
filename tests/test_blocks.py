"""The core's cells as blocks (issue 17 item 4; native/src/fs_grid.h, fs_walk.h): disjoint dense boxes of
one lattice, the space between them not held.

- A grid cut into blocks that tile it (touching, or with the empty cells left out) renders
  as the dense grid does: the walker's segments are the same cells, so in nearest mode the
  emission-absorption integral is the same sum (to float32 round-off).
- The walker crosses blocks in the order the ray enters them: the transmittance through two
  blocks is the product of each one's, in both interpolations.
- A case whose fires stand far apart (fds/synth.py's tiny_burner twice, 20 m apart) renders
  from its blocks; where the groups do not see each other, each view equals its group
  rendered alone as a dense grid: bit for bit where no light is sampled from the other group
  (emission, the closest-light selection), within the noise where it is (the other group's
  light is about 1/1000 of the own one's at 20 m: far below the noise of these renders).
- The core's memory (its own count, stats()["grid_bytes"]) is the blocks', against the box
  around them that a dense grid needs.
- Bad blocks are Python exceptions that say what is wrong.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import smv_path

from firesmoke_addon import core
from firesmoke_addon.core import _core
from firesmoke_addon.fds import open_case
from firesmoke_addon.fds import synth as sy
from firesmoke_addon.fds.grid import GridSpec
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import BlockScene, RenderScene, scene_from_frame, scene_from_sparse

SPACING = 0.125  # binary: block corners at offset x spacing are exact, as a dense grid's own corner


def _random_scene(shape, seed, emission=True) -> RenderScene:
    rng = np.random.default_rng(seed)
    sigma_t = (rng.random(shape) * 4.0).astype(np.float32)
    sigma_t[rng.random(shape) < 0.3] = 0.0
    j = (rng.random((*shape, 3)) * (rng.random(shape) < 0.2)[..., None] * 50.0).astype(np.float32) if emission else None
    return RenderScene(GridSpec((0.0, 0.0, 0.0), (SPACING,) * 3, shape), sigma_t, 0.4 * sigma_t, j)


def _blocks_of(scene: RenderScene, boxes) -> BlockScene:
    """The dense scene's cells in the lattice boxes (lo, hi) as blocks of a BlockScene."""
    blocks = []
    for lo, hi in boxes:
        sl = tuple(slice(a, b) for a, b in zip(lo, hi))
        corner = tuple(scene.grid.min_corner_m[a] + SPACING * lo[a] for a in range(3))
        blocks.append(
            RenderScene(
                GridSpec(corner, scene.grid.spacing_m, tuple(b - a for a, b in zip(lo, hi))),
                np.ascontiguousarray(scene.sigma_t[sl]),
                np.ascontiguousarray(scene.sigma_s[sl]),
                None if scene.emission is None else np.ascontiguousarray(scene.emission[sl]),
            )
        )
    return BlockScene(scene.grid, blocks, [tuple(lo) for lo, _ in boxes], scene.lights)


def _render(scene, camera, spp=2, **settings):
    m = Marcher(scene, camera, **{"mode": "thesis", "single_scattering": False, **settings})
    m.render(spp, samples_per_pass=spp)
    return m


CAMERA = Camera((-1.0, 0.9, 1.3), (1.5, 0.7, 0.6), 50.0, 40, 30)


def test_blocks_that_tile_a_grid_render_as_the_grid():
    """Three touching blocks cut from a 20 x 12 x 10 grid, and the same with a box of its
    cells left out (zeroed in the dense grid): the emission-absorption image and the
    transmittance equal the dense grid's to float32 round-off (the walker's segments are
    the same cells; their sums differ only in the order of additions at block faces)."""
    dense = _random_scene((20, 12, 10), 1)
    tiles = [((0, 0, 0), (7, 12, 10)), ((7, 0, 0), (20, 5, 10)), ((7, 5, 0), (20, 12, 10))]
    reference = _render(dense, CAMERA, interpolation="nearest")
    blocked = _render(_blocks_of(dense, tiles), CAMERA, interpolation="nearest")
    assert blocked.stats()["grid_blocks"] == 3 and blocked.stats()["grid_cells"] == dense.sigma_t.size
    for layer in ("combined", "transmittance", "emission"):
        np.testing.assert_allclose(blocked.image(layer), reference.image(layer), rtol=2e-5, atol=1e-6)
    # leave out the cells of [7, 20) x [5, 12) x all: the dense grid holds nothing there
    holed = copy.copy(dense)
    holed.sigma_t, holed.sigma_s, holed.emission = dense.sigma_t.copy(), dense.sigma_s.copy(), dense.emission.copy()
    for a in (holed.sigma_t, holed.sigma_s, holed.emission):
        a[7:, 5:] = 0.0
    reference = _render(holed, CAMERA, interpolation="nearest")
    blocked = _render(_blocks_of(dense, tiles[:2]), CAMERA, interpolation="nearest")
    assert blocked.stats()["grid_cells"] == 7 * 12 * 10 + 13 * 5 * 10
    for layer in ("combined", "transmittance", "emission"):
        np.testing.assert_allclose(blocked.image(layer), reference.image(layer), rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize("interpolation", ["nearest", "trilinear"])
def test_the_walker_crosses_blocks_in_order(interpolation):
    """Two blocks 3 m apart along x, a camera beyond the first looking through both (and
    past them at the edges): each pixel's transmittance is the product of
    its transmittance through each block alone, the same rays (one sample, the same seed)."""
    a, b = _random_scene((8, 8, 8), 2, emission=False), _random_scene((6, 8, 8), 3, emission=False)
    offsets = [(0, 0, 0), (32, 0, 0)]
    both = BlockScene(
        GridSpec((0.0, 0.0, 0.0), (SPACING,) * 3, (38, 8, 8)),
        [a, RenderScene(GridSpec((32 * SPACING, 0, 0), (SPACING,) * 3, (6, 8, 8)), b.sigma_t, b.sigma_s)],
        offsets,
    )
    far_b = BlockScene(both.lattice, [both.blocks[1]], [offsets[1]])
    camera = Camera((-2.0, 0.5, 0.55), (5.0, 0.5, 0.45), 8.0, 24, 16)
    settings = {"interpolation": interpolation, "emission": False}
    t_both = _render(both, camera, 1, **settings).image("transmittance")[..., 0]
    t_a = _render(a, camera, 1, **settings).image("transmittance")[..., 0]
    t_b = _render(far_b, camera, 1, **settings).image("transmittance")[..., 0]
    assert (t_a < 0.99).mean() > 0.5 and (t_b < 0.99).mean() > 0.5  # most rays cross both blocks
    np.testing.assert_allclose(t_both, t_a * t_b, rtol=1e-5, atol=1e-7)


@pytest.fixture(scope="module")
def far(tmp_path_factory):
    """tiny_burner twice, 20 m apart (as tests/test_scale.py): two blocks on a lattice 22 times
    their length; its spacing (0.0625 m) is binary, so the blocks' corners are exact."""
    case = sy.synthesise(smv_path("tiny_burner"), tmp_path_factory.mktemp("far"), 2 * 6144, (2, 1, 1), 20.0, [2, 3])
    frame = open_case(case.smv).read_sparse(case.times_s["slice"][1])
    return frame, scene_from_sparse(frame), case


def _alone(scene: BlockScene, k: int) -> RenderScene:
    """Block k rendered alone: its dense RenderScene with the fire lights inside it."""
    b = copy.copy(scene.blocks[k])
    lo = np.array(b.grid.min_corner_m)
    hi = lo + np.array(b.grid.shape) * b.grid.spacing_m
    inside = np.all((scene.lights[:, :3] >= lo) & (scene.lights[:, :3] <= hi), axis=1)
    b.lights, b._index_grids = scene.lights[inside], {}
    return b


def _view(block: RenderScene) -> Camera:
    """A camera 3 m in front of a block, seeing it alone (the other is 20 m to the side)."""
    lo = np.array(block.grid.min_corner_m)
    c = lo + 0.5 * np.array(block.grid.shape) * block.grid.spacing_m
    return Camera((c[0], c[1] - 3.0, c[2]), tuple(c), 30.0, 24, 24)


EXACT = {
    "emission": {"single_scattering": False},
    "thesis, closest light": {"light_selection": "closest"},
}


@pytest.mark.parametrize("interpolation", ["nearest", "trilinear"])
@pytest.mark.parametrize("config", list(EXACT))
def test_each_view_of_a_far_apart_case_is_its_group_alone(far, config, interpolation):
    _, scene, _ = far
    assert isinstance(scene, BlockScene) and len(scene.blocks) == 2
    for k in range(2):
        camera = _view(scene.blocks[k])
        settings = {"interpolation": interpolation, **EXACT[config]}
        both, alone = _render(scene, camera, 3, **settings), _render(_alone(scene, k), camera, 3, **settings)
        assert both.image().max() > 0
        for layer in ("combined", "transmittance", "emission", "single"):
            np.testing.assert_array_equal(both.image(layer), alone.image(layer))


@pytest.mark.parametrize("mode, interpolation", [("thesis", "nearest"), ("reference", "nearest"),
                                                 ("cache", "nearest"), ("cache", "trilinear"),
                                                 ("cache_unbiased", "nearest")])
def test_scattering_views_of_a_far_apart_case_match_their_group_within_noise(far, mode, interpolation):
    """With the lights of both groups to pick from (importance selection, next-event
    estimation, photons from both fires) the noise differs, the mean does not. The scattered
    light (single + multiple layers) of the view against its group alone: for two renders of
    one mean, E|X - Y|^2 is twice the variance (independent seeds), and less for the same
    seed (both draw the same camera samples), so a bias as large as the noise shows as a
    difference past twice that of two seeds of the group alone; and the mean within four
    times the two seeds' difference."""
    _, scene, _ = far
    for k in range(2):
        camera = _view(scene.blocks[k])
        settings = {"mode": mode, "single_scattering": True, "cache_photons": 1 << 14, "interpolation": interpolation}

        def scattered(s, seed, camera=camera, settings=settings):
            m = _render(s, camera, 8, seed=seed, **settings)
            return (m.image("single") + m.image("multiple"))[..., :3].astype(np.float64)

        both, alone, other = scattered(scene, 1), scattered(_alone(scene, k), 1), scattered(_alone(scene, k), 2)
        assert alone.mean() > 1.0  # the fire lights its smoke
        spread = np.linalg.norm(alone - other)
        assert np.linalg.norm(both - alone) <= 2.0 * spread, (k, np.linalg.norm(both - alone), spread)
        assert abs(both.mean() - alone.mean()) <= 4.0 * abs(alone.mean() - other.mean()) + 1e-3 * alone.mean()


def test_the_core_holds_the_blocks_not_the_box_around_them(far):
    """stats()["grid_bytes"] (the core's own count: tracemalloc cannot see C's allocations):
    the two blocks' bytes are those of each rendered alone, added; the dense box around
    both (SparseFrame.to_dense, what the core took before) costs as many bytes a cell, for
    the 13.7 times the cells."""
    frame, scene, _ = far
    camera = _view(scene.blocks[0])
    settings = {"single_scattering": False}
    blocked = _render(scene, camera, 1, **settings).stats()
    alone = [_render(_alone(scene, k), camera, 1, **settings).stats()["grid_bytes"] for k in range(2)]
    dense_scene = scene_from_frame(frame.to_dense())
    dense = _render(dense_scene, camera, 1, **settings).stats()
    assert blocked["grid_blocks"] == 2 and dense["grid_blocks"] == 1
    assert blocked["grid_bytes"] == sum(alone)
    assert blocked["grid_cells"] == scene.cells and dense["grid_cells"] == dense_scene.cells
    assert dense["grid_cells"] > 10 * blocked["grid_cells"]
    per_cell = blocked["grid_bytes"] / blocked["grid_cells"], dense["grid_bytes"] / dense["grid_cells"]
    assert per_cell[0] == pytest.approx(per_cell[1], rel=0.02), per_cell


def test_a_sequence_renders_a_far_apart_case_from_its_blocks(far, tmp_path):
    """The headless sequence's frame (no bpy: sequence.frame_scene reads it sparse): the two
    blocks, without solid cells (the job's surfaces stand for them), rendered from the side
    of both: each half of the image holds one fire, and the frame's stats name the blocks."""
    from firesmoke_addon.pipeline.sequence import SequenceJob, frame_scene, render_image

    _, _, case = far
    t = case.times_s["slice"][1]
    mid = 0.5 * (case.meshes[0].nodes_m[0][0] + case.meshes[1].nodes_m[0][-1])
    camera = Camera((mid, -60.0, 0.5), (mid, 0.5, 0.5), 20.0, 96, 24)
    settings = {**core.defaults(), "mode": "thesis"}
    job = SequenceJob(case.smv, str(tmp_path / "far_#.npy"), [(1, t)], camera, settings, samples=2)
    scene, _ = frame_scene(job, t)
    assert isinstance(scene, BlockScene) and [b.solid for b in scene.blocks] == [None, None]
    pixels, stats = render_image(job, t)
    light = pixels[..., :3].sum(axis=(0, 2))
    assert light[:48].max() > 0 and light[48:].max() > 0
    assert stats["core"]["grid_blocks"] == 2 and stats["core"]["grid_cells"] == scene.cells


def _create(**cells):
    one = np.ones((2, 2, 2), np.float32)
    kw = {
        "sigma_t": [one, one],
        "block_offsets": [(0, 0, 0), (4, 0, 0)],
        "camera": {
            "position": (-1, 0.5, 0.5),
            "forward": (1, 0, 0),
            "up": (0, 0, 1),
            "fov_y": 0.5,
            "width": 2,
            "height": 2,
        },
        **cells,
    }
    return _core.create(**kw)


@pytest.mark.parametrize(
    "cells, error, match",
    [
        ({"block_offsets": [(0, 0, 0), (1, 1, 1)]}, ValueError, r"blocks 0 and 1 overlap"),
        ({"block_offsets": [(0, 0, 0), (-1, 0, 0)]}, ValueError, r"block_offsets\[1\] must be three integers >= 0"),
        ({"block_offsets": [(0, 0, 0)]}, ValueError, r"block_offsets must be a sequence of 2"),
        ({"block_offsets": None}, ValueError, r"block_offsets must be a sequence of 2"),
        ({"block_offsets": [(0, 0, 0), (2**28, 0, 0)]}, ValueError, r"block 1: offset .* must be >= 0 and end within"),
        ({"sigma_t": []}, ValueError, r"sigma_t holds 0 blocks"),
        ({"sigma_s": [np.ones((2, 2, 2), np.float32)]}, ValueError, r"sigma_s must be None or a list of 2 arrays"),
        ({"sigma_s": [None, np.ones((2, 2, 3), np.float32)]}, ValueError, r"sigma_s\[1\] has size 3 on axis 2"),
        ({"emission": [None, np.ones((2, 2, 2), np.float32)]}, ValueError, r"emission\[1\] must have 4 dimensions"),
        (
            {"sigma_t": [np.ones((2, 2, 2), np.float32), np.full((2, 2, 2), np.nan, np.float32)]},
            ValueError,
            r"sigma_t\[1\] holds a non-finite value",
        ),
        ({"sigma_t": [np.ones((2, 2, 2), np.float32), None]}, TypeError, r"sigma_t\[1\] is required"),
        ({"sigma_t": [np.ones((2, 2, 2), np.float64)] * 2}, TypeError, r"sigma_t\[0\] must have dtype float32"),
        (
            {"light_index": [None, np.full((2, 2, 2), 3, np.int32)]},
            ValueError,
            r"light_index\[1\]\[0\] = 3 is not -1 or a light number",
        ),
        ({"sigma_t": np.ones((2, 2, 2), np.float32)}, ValueError, r"block_offsets needs the cells as blocks"),
    ],
)
def test_bad_blocks_are_exceptions(cells, error, match):
    with pytest.raises(error, match=match):
        _create(**cells)
