"""The big-case generator (fds/synth.py): cases made from real FDS output, resampled and
tiled, in FDS's own formats. What it writes must read back, through firesmoke's readers
and through fdsreader (an independent reader), to exactly the source values it was made
from; small sizes here (a few 10^5 cells), the big ones in bench/bench_scale.py."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.fds import synth as sy
from firesmoke_addon.fds.case import FIELDS, quantity_key, to_si
from firesmoke_addon.fds.smoke3d import rle_decode


@pytest.fixture(scope="module")
def tiled(tmp_path_factory):
    """room_fire_small as 3 x 1 x 1 touching meshes, 2e5 cells, frames t = 12 and 18 s."""
    out = tmp_path_factory.mktemp("tiled")
    return sy.synthesise(smv_path("room_fire_small"), out, 2e5, (3, 1, 1), 0.0, [2, 3])


def test_rle_round_trip_with_runs_of_every_length():
    """Runs of 1 to 600 equal bytes (longer than one count byte holds) encode to FDS's
    triples and decode back, through the reader's own decoder, byte for byte."""
    rng = np.random.default_rng(7)
    lengths = rng.integers(1, 600, 300)
    values = np.repeat(rng.integers(0, 255, 300).astype(np.uint8), lengths)
    encoded = sy.rle_encode(values)
    assert encoded.size < values.size
    np.testing.assert_array_equal(rle_decode(encoded, values.size, "test", "frame"), values)
    with pytest.raises(ValueError, match="below 255"):
        sy.rle_encode(np.array([1, 255], np.uint8))


def test_resampling_maps_pick_the_source_cell_and_node_that_hold_each_target():
    np.testing.assert_array_equal(sy.cell_map(4, 8), [0, 0, 1, 1, 2, 2, 3, 3])
    np.testing.assert_array_equal(sy.cell_map(4, 4), [0, 1, 2, 3])
    np.testing.assert_array_equal(sy.cell_map(4, 2), [1, 3])  # centres at 1 and 3 source cells
    np.testing.assert_array_equal(sy.node_map(4, 8), [0, 0, 1, 2, 2, 2, 3, 4, 4])  # rint: halves to even


def test_every_mesh_reads_back_to_the_source_values_it_was_made_from(tiled):
    case = open_case(tiled.smv)
    assert len(case.meshes) == 3 and not case.warnings
    assert abs(tiled.cells - 2e5) / 2e5 < 0.05
    compared = 0
    for label in tiled.slice_files:
        key = quantity_key(label)
        for mesh in case.meshes:
            src = case.source(key, mesh.number, "slice")
            np.testing.assert_allclose(src.times_s, tiled.times_s["slice"], rtol=0, atol=1e-6)
            for f in range(len(src.times_s)):
                expected = tiled.expected_cells(label, mesh.number, f)
                np.testing.assert_array_equal(src._reader.cells(f), expected)
                np.testing.assert_array_equal(src.cells(f), to_si(key, expected, src._units))
                compared += 1
    for label in tiled.smoke3d_files:
        key = quantity_key(label)
        for mesh in case.meshes:
            src = case.source(key, mesh.number, "smoke3d")
            for f in range(len(src.times_s)):
                np.testing.assert_array_equal(src._reader.frame_bytes(f), tiled.expected_bytes(label, mesh.number, f))
                compared += 1
    assert compared == 3 * 2 * (5 + 3)
    # The meshes differ: tile t holds the source's frame (f + t) mod 2.
    temperature = case.source("temperature", 1, "slice")
    assert not np.array_equal(temperature.cells(0), case.source("temperature", 2, "slice").cells(0))
    np.testing.assert_array_equal(temperature.cells(0), case.source("temperature", 3, "slice").cells(0))


def test_obstructions_are_the_sources_resampled_like_the_cells(tiled):
    """Each mesh's solid mask (from its OBST index boxes) is the source's mask picked by the
    same cell map as the values: the obstructions sit where the data say they are."""
    source = open_case(smv_path("room_fire_small")).meshes[0]
    for mesh in open_case(tiled.smv).meshes:
        maps = [sy.cell_map(source.ijk[a], mesh.ijk[a]) for a in range(3)]
        np.testing.assert_array_equal(mesh.solid, source.solid[np.ix_(*maps)])
        assert mesh.solid.any()


def test_the_global_grid_holds_each_tile_where_it_stands(tiled):
    case = open_case(tiled.smv)
    t = tiled.times_s["slice"][1]
    frame = case.read(t, ["temperature", "soot_density"])
    ni = tiled.meshes[0].ijk[0]
    assert frame.grid.shape == (3 * ni, *tiled.meshes[0].ijk[1:])
    for mesh in case.meshes:
        block = frame.fields["temperature_k"][(mesh.number - 1) * ni : mesh.number * ni]
        expected = tiled.expected_cells("TEMPERATURE", mesh.number, 1) + np.float32(273.15)
        gas = ~mesh.solid
        np.testing.assert_array_equal(block[gas], expected[gas])


def test_fdsreader_reads_the_same_values(tiled):
    """fdsreader parses the generated index and files: meshes, obstruction masks, every 3D
    slice frame and every Smoke3D frame equal firesmoke's (float32 and byte equality)."""
    fdsreader = pytest.importorskip("fdsreader")
    import os

    fdsreader.settings.ENABLE_CACHING = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = fdsreader.Simulation(os.path.dirname(tiled.smv))
    case = open_case(tiled.smv)
    assert len(sim.meshes) == len(case.meshes) and not getattr(sim, "load_errors", [])
    by_id = {m.id: m for m in case.meshes}
    for fm in sim.meshes:
        mesh = by_id[fm.id]
        for a, axis in enumerate("xyz"):
            np.testing.assert_allclose(mesh.nodes_m[a], fm.coordinates[axis], rtol=0, atol=1e-5)
        np.testing.assert_array_equal(mesh.solid, ~fm.get_obstruction_mask([0.0], cell_centered=True)[0])
    slices = 0
    for sl in sim.slices:
        key = quantity_key(sl.quantity.name)
        for mesh_id, sub in sl._subslices.items():
            reader = case.source(key, by_id[mesh_id].number, "slice")._reader
            for n in range(len(sl.times)):
                np.testing.assert_array_equal(reader.cells(n), sub.data[n])
                slices += 1
    smokes = 0
    for sm in sim.smoke_3d:
        key = quantity_key(sm.quantity.name)
        for fm in sim.meshes:
            reader = case.source(key, by_id[fm.id].number, "smoke3d")._reader
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                raw = sm[fm].data
            for n in range(len(sm.times)):
                np.testing.assert_array_equal(reader.frame_bytes(n), raw[n])
                smokes += 1
    assert slices == 5 * 3 * 2 and smokes == 3 * 3 * 2


def test_meshes_far_apart_and_bad_arguments(tmp_path):
    far = sy.synthesise(smv_path("tiny_burner"), tmp_path / "far", 2e4, (2, 1, 1), 100.0, [1], smoke3d=False)
    first, second = (m.nodes_m[0] for m in far.meshes)
    assert second[0] - first[0] == pytest.approx(first[-1] - first[0] + 100.0)  # the domain, then 100 m of nothing
    with pytest.raises(ValueError, match="one mesh"):
        sy.synthesise(far.smv, tmp_path / "again", 1e4)
    with pytest.raises(ValueError, match="slice frames"):
        sy.synthesise(smv_path("tiny_burner"), tmp_path / "x", 1e4, slice_frames=[99])
    assert set(FIELDS) >= {quantity_key(label) for label in far.slice_files}


@pytest.mark.parametrize("name", ["tiny_burner", "room_fire_small"])
def test_the_domain_walls_are_the_sources(tmp_path, name):
    """The source's vents are resampled with its obstructions: one tile has the source's walls
    (FDS's solid mesh faces: every face not under an OPEN vent), so tiny_burner's open sides
    stay open and room_fire_small's door stays a door."""
    from firesmoke_addon.fds.boundary import boundary_walls
    from firesmoke_addon.fds.smv import parse_smv

    one = sy.synthesise(smv_path(name), tmp_path, 2 * 6144, (1, 1, 1), 0.0, [1], smoke3d=False)

    def walls(smv):
        return sorted(tuple(round(v, 3) for v in w.bounds_m()) for w in boundary_walls(parse_smv(smv)))

    def area(boxes):
        return sum(max(b[1] - b[0], 1e-9) * max(b[3] - b[2], 1e-9) * max(b[5] - b[4], 1e-9) for b in boxes)

    source, made = walls(smv_path(name)), walls(one.smv)
    assert len(parse_smv(one.smv).meshes[0].vents) == len(parse_smv(smv_path(name)).meshes[0].vents)
    assert area(made) == pytest.approx(area(source), rel=0.05)
    if name == "tiny_burner":
        assert len(made) == len(source) == 1  # the floor only: the sides and the top are OPEN
