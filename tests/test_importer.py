"""The import's library logic without Blender: the frame schedule (clamping, stride, time
scale), cache folders that never collide, tolerant reading of files the import does not
need, linear interpolation, obstruction colours and the display emission scale."""

from __future__ import annotations

import os

import numpy as np
import pytest
from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.pipeline import importer
from firesmoke_addon.render.scene import scene_from_frame
from firesmoke_addon.render.vdb import EMISSION_GRID_W_PER_UNIT, read_vdb


def test_schedule_clamps_times_outside_the_run():
    """5..100 s of a run with frames at 0..20 s: clamped to 5..20 s (361 frames at 24 fps,
    not the 2,281 of 5..100 s) with a warning naming both ranges."""
    times = np.array([0.0, 6.0, 12.0, 18.0, 20.0])
    schedule = importer.frame_schedule(times, 24.0, 5.0, 100.0)
    assert (schedule.t_start_s, schedule.t_end_s) == (5.0, 20.0)
    assert len(schedule.times_s) == 15 * 24 + 1
    assert schedule.times_s[-1] == pytest.approx(20.0)
    assert len(schedule.warnings) == 1 and "5..100" in schedule.warnings[0] and "5..20" in schedule.warnings[0]
    below = importer.frame_schedule(times, 24.0, -10.0, -5.0 + 5.0)  # -10..0 s: the first frame only
    assert below.times_s == [0.0] and below.warnings
    assert importer.frame_schedule(times, 24.0, 6.0, 12.0).warnings == []


def test_schedule_time_scale_and_errors():
    """Time scale 2 (Blender s per FDS s): twice the frames over the same FDS time, each
    frame 1/48 FDS s apart."""
    times = np.linspace(0.0, 5.0, 21)
    one = importer.frame_schedule(times, 24.0, 1.0, 2.0)
    two = importer.frame_schedule(times, 24.0, 1.0, 2.0, time_scale=2.0)
    assert len(one.times_s) == 25 and len(two.times_s) == 49
    assert np.diff(two.times_s) == pytest.approx(np.full(48, 1 / 48))
    with pytest.raises(ValueError, match="empty"):
        importer.frame_schedule(times, 24.0, 3.0, 2.0)
    with pytest.raises(ValueError, match="time scale"):
        importer.frame_schedule(times, 24.0, time_scale=0.0)
    with pytest.raises(ValueError, match="frame rate"):
        importer.frame_schedule(times, 0.0)


def test_cache_folders_never_collide(tmp_path):
    first = importer.unique_cache_folder(str(tmp_path), "room")
    second = importer.unique_cache_folder(str(tmp_path), "room")
    assert first != second and os.path.isdir(first) and os.path.isdir(second)
    assert os.path.basename(first) == "room" and os.path.basename(second) == "room_2"
    assert os.path.dirname(first) == os.path.join(str(tmp_path), "firesmoke_cache")


def test_second_export_leaves_the_first_untouched(tmp_path):
    """Two imports of one CHID write into two folders: no file of the first changes."""
    case = open_case(smv_path("tiny_burner"))
    a = importer.export_sequence(case, importer.unique_cache_folder(str(tmp_path), case.chid), 24, 2.0, 2.5)
    def state(path):
        with open(path, "rb") as fh:
            return os.stat(path).st_mtime_ns, fh.read()

    before = {p: state(p) for p in (os.path.join(a.folder, name) for name in os.listdir(a.folder))}
    b = importer.export_sequence(case, importer.unique_cache_folder(str(tmp_path), case.chid), 24, 3.0, 3.5)
    assert a.folder != b.folder
    after = {p: state(p) for p in before}
    assert after == before and sorted(os.listdir(a.folder)) == sorted(os.path.basename(p) for p in before)


def test_zero_byte_2d_slice_and_deleted_smoke3d(copy_case, tmp_path):
    """Files the import does not use may be broken: a 0-byte 2D slice is never opened (its
    .smv line is flat), a deleted Smoke3D file is named in a warning, and a 3D-slice import
    goes on as before."""
    smv = copy_case("tiny_burner")
    folder = os.path.dirname(smv)
    open(os.path.join(folder, "tiny_burner_1_7.sf"), "wb").close()  # the 2D TEMPERATURE slice
    os.remove(os.path.join(folder, "tiny_burner_1_1.s3d"))          # Smoke3D soot
    case = open_case(smv)
    assert not any("tiny_burner_1_7.sf" in w for w in case.warnings)
    assert any("tiny_burner_1_1.s3d" in w and "missing" in w for w in case.warnings)
    assert os.path.join(folder, "tiny_burner_1_1.s3d") in case.skipped_files
    sequence = importer.export_sequence(case, str(tmp_path / "out"), 24, 3.0, 3.0, source="slice")
    reference = importer.export_sequence(open_case(smv_path("tiny_burner")), str(tmp_path / "ref"), 24, 3.0, 3.0,
                                         source="slice")
    ours, theirs = read_vdb(sequence.first_file)[0], read_vdb(reference.first_file)[0]
    assert set(ours) == set(theirs)
    for name in ours:
        np.testing.assert_array_equal(ours[name][0], theirs[name][0])
    # Asking for the broken source itself is an error that names what was left out.
    with pytest.raises(ValueError, match="tiny_burner_1_1.s3d"):
        os.remove(os.path.join(folder, "tiny_burner_1_2.s3d"))
        os.remove(os.path.join(folder, "tiny_burner_1_3.s3d"))
        importer.export_sequence(open_case(smv), str(tmp_path / "none"), 24, source="smoke3d")


def test_unreadable_fds5_slice_is_skipped(copy_case):
    """FDS 5 slice lines carry no extents, so a 0-byte slice is opened, found unreadable
    and left out with a warning naming it; the case still opens and reads."""
    smv = copy_case("tiny_burner_fds5")
    path = os.path.join(os.path.dirname(smv), "tiny_burner_fds5_07.sf")
    open(path, "wb").close()
    case = open_case(smv)
    assert path in case.skipped_files and any("tiny_burner_fds5_07.sf" in w for w in case.warnings)
    assert case.read(float(case.times("soot_density")[3])).fields["soot_kg_m3"].max() > 0


def test_stride_and_linear_interpolation(tmp_path):
    """Stride 4 on tiny_burner's 0.25 s slices uses FDS frames 1 s apart; linear
    interpolation halfway between two FDS frames writes the mean of their grids."""
    case = open_case(smv_path("tiny_burner"))
    times = case.times("soot_density")
    strided = importer.export_sequence(case, str(tmp_path / "s"), 24, 1.0, 3.0, stride=4)
    assert sorted(set(strided.source_frames)) == [4, 8, 12]
    t_mid = 0.5 * float(times[8] + times[9])
    fps = 1.0 / (t_mid - float(times[8]))  # two Blender frames: FDS frame 8 and halfway to 9
    linear = importer.export_sequence(case, str(tmp_path / "l"), fps, float(times[8]), t_mid,
                                      interpolation="linear", quantities=["soot_density"])
    assert len(linear.files) == 2 and linear.frame_times_s[1] == pytest.approx(t_mid)
    grids = read_vdb(linear.files[1])[0]
    assert set(grids) == {"density", "solid", "emission"}  # only the chosen quantity, plus solid and emission
    a, b = (case.read(float(times[n]), ["soot_density"]).fields["soot_kg_m3"] for n in (8, 9))
    np.testing.assert_allclose(grids["density"][0], 0.5 * (a + b), rtol=1e-5, atol=1e-12)


def test_cold_smoke_case_has_no_fire(copy_case, tmp_path):
    """Without the HRRPUV slice a 3D-slice import is cold smoke: it imports (ambient
    temperature where missing) and says it has no fire, so the add-on adds a light."""
    smv = copy_case("tiny_burner")
    os.remove(os.path.join(os.path.dirname(smv), "tiny_burner_1_2.sf"))
    sequence = importer.export_sequence(open_case(smv), str(tmp_path / "c"), 24, 3.0, 3.0, source="slice")
    assert not sequence.has_fire and read_vdb(sequence.first_file)[0]["extinction"][0].max() > 1.0
    case = open_case(smv_path("tiny_burner"))
    hot = importer.export_sequence(case, str(tmp_path / "h"), 24, 3.0, 3.0)
    assert hot.has_fire
    grids = read_vdb(hot.first_file)[0]
    # The emission grid holds kW/(m3 sr): below half-float's 65504 for a real flame.
    assert 1.0 < grids["emission"][0].max() < 65504
    j_max = float(scene_from_frame(case.read(3.0)).emission.max())  # the default fire model, W/(m3 sr)
    assert grids["emission"][0].max() * EMISSION_GRID_W_PER_UNIT == pytest.approx(j_max, rel=1e-6)


def test_obstruction_colours_follow_the_smv():
    """room_fire_small: the partition wall's own colour (OBST colour index -3, WHITE), the
    couch the UPHOLSTERY surface's BROWN (0.647, 0.165, 0.165), the wooden chair TAN."""
    case = open_case(smv_path("room_fire_small"))
    colours = importer.obstruction_colours(case)
    assert len(colours) == len(importer.obstruction_boxes(case))
    assert colours[0] == (1.0, 1.0, 1.0)
    assert colours[1] == pytest.approx((0.64706, 0.16471, 0.16471))
    assert colours[10] == pytest.approx((0.82353, 0.70588, 0.54902))
    assert importer.srgb_to_linear((1.0, 0.5, 0.0)) == pytest.approx((1.0, 0.21404, 0.0), abs=1e-5)


