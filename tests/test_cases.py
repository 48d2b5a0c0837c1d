"""Every real case through the whole importer: index, sources, peaks, time, FDS 5."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ALL_CASES, ROOT, smv_path

from firesmoke_addon.fds import FIELDS, open_case
from firesmoke_addon.fds.summary import summarise

# Peaks of the cell-centred 3D slices from the shared cases' README (3 significant
# figures, so compared at 0.5% relative), temperature in C there.
README_PEAKS = {
    "tiny_burner": {"temperature_c": 1134, "hrrpuv_kw_m3": 6685, "soot_kg_m3": 1.57e-3,
                    "absorption_per_m": 2.06, "extinction_per_m": 13.7},
    "multimesh": {"temperature_c": 1144, "hrrpuv_kw_m3": 9552, "soot_kg_m3": 1.76e-3,
                  "absorption_per_m": 2.50, "extinction_per_m": 15.3},
    "room_fire": {"temperature_c": 1436, "hrrpuv_kw_m3": 10380, "soot_kg_m3": 4.5e-3,
                  "absorption_per_m": 4.29, "extinction_per_m": 39.3},
    "tiny_burner_fds5": {"temperature_c": 1647, "hrrpuv_kw_m3": 2500, "soot_kg_m3": 1.61e-3,
                         "absorption_per_m": 2.96, "extinction_per_m": 14.0},
}


@pytest.mark.parametrize("name", ALL_CASES)
def test_every_case_imports_all_five_quantities(name):
    case = open_case(smv_path(name))
    frame = case.read(0.6 * case.times("soot_density")[-1])  # well into the fire
    assert set(frame.fields) == {f for f, _, _ in FIELDS.values()}
    for values in frame.fields.values():
        assert values.shape == case.global_grid().shape and values.dtype == np.float32
        assert np.all(np.isfinite(values))
    gas = frame.inside & (frame.solid < 0.5)
    assert frame.fields["temperature_k"][gas].min() > 250.0  # Kelvin, not Celsius
    assert frame.fields["soot_kg_m3"][gas].max() > 0.0


@pytest.mark.parametrize("name", sorted(README_PEAKS))
def test_peaks_match_the_values_the_files_hold(name):
    """Peaks over gas cells and all frames, from the preferred source (3D slices)."""
    summary = summarise(open_case(smv_path(name)))
    assert all(q["source"] == "slice" for q in summary["quantities"].values())
    want = dict(README_PEAKS[name])
    want["temperature_k"] = want.pop("temperature_c") + 273.15
    for key, value in want.items():
        assert summary["peaks"][key] == pytest.approx(value, rel=5e-3), key


def test_fds5_dialect():
    case = open_case(smv_path("tiny_burner_fds5"))
    assert case.fds_version == "FDS 5.5.3"
    slice_times = case.times("temperature", "slice")
    assert slice_times[0] > 0.3  # FDS 5 writes no t = 0 slice frame
    assert len(slice_times) == 20
    # FDS 5 Smoke3D: soot (labelled SOOT MASS FRACTION) and HRRPUV only, no temperature.
    assert case.source("soot_density", 1, "smoke3d") is not None
    assert case.source("hrrpuv", 1, "smoke3d") is not None
    assert case.source("temperature", 1, "smoke3d") is None
    assert case.source("temperature", 1, "plot3d").times_s.tolist() == pytest.approx([1.02, 2, 3, 4, 5])


def test_fds5_smoke3d_soot_agrees_with_its_slice():
    """FDS 5 encodes soot density into the bytes it labels SOOT MASS FRACTION (K = 8700).
    At t = 3 s (Smoke3D 3.000 s, slice 3.003 s) the total soot mass of the two must agree
    within 5% (averaging to nodes and back smooths peaks but keeps the total)."""
    case = open_case(smv_path("tiny_burner_fds5"))
    smoke = case.read(3.0, ["soot_density"], source="smoke3d").fields["soot_kg_m3"]
    sliced = case.read(3.0, ["soot_density"], source="slice").fields["soot_kg_m3"]
    assert smoke.sum() / sliced.sum() == pytest.approx(1.0, abs=0.05)


def test_plot3d_time_comes_from_the_file_name():
    case = open_case(smv_path("tiny_burner"))
    # The .smv says "PL3D 2.1" for tiny_burner_1_2p01.q: the dump is at t = 2.01 s.
    assert case.times("temperature", "plot3d").tolist() == pytest.approx([1.0, 2.01, 3.01, 4.0, 5.0])


def test_plot3d_solid_values_are_masked():
    """Plot3D soot reads about 1.195 kg/m3 (the gas density) inside OBSTs; after masking
    the room fire's Plot3D soot peak is a gas value (the slice peak is 4.5e-3)."""
    case = open_case(smv_path("room_fire_small"))
    frame = case.read(12.0, ["soot_density"], source="plot3d")
    assert frame.fields["soot_kg_m3"].max() < 6e-3
    assert frame.solid.sum() == case.meshes[0].solid.sum() > 0


def test_extinction_rule_matches_fds_own_extinction():
    """The derivation rule extinction = K x soot is what FDS itself does (K = 8700 m2/kg):
    checked on the real slices where soot is not negligible."""
    case = open_case(smv_path("room_fire_small"))
    frame = case.read(12.0, ["soot_density", "extinction"], source="slice")
    soot, ext = frame.fields["soot_kg_m3"], frame.fields["extinction_per_m"]
    sooty = soot > 1e-5
    np.testing.assert_allclose(ext[sooty] / soot[sooty], case.mass_extinction_m2_kg, rtol=1e-4)


def test_missing_quantities_are_derived_and_reported():
    case = open_case(smv_path("room_fire_small"))
    # Smoke3D alone has soot, HRRPUV and temperature: extinction and absorption are derived.
    summary = summarise(case, "smoke3d", peaks=False)
    assert summary["quantities"]["extinction"]["source"] == "derived"
    assert summary["quantities"]["absorption"]["source"] == "derived"
    assert any("extinction" in w and "derived" in w for w in summary["warnings"])
    frame = case.read(12.0, source="smoke3d")
    np.testing.assert_allclose(frame.fields["extinction_per_m"], 8700.0 * frame.fields["soot_kg_m3"], rtol=1e-6)
    assert "extinction_per_m" in frame.derived and "absorption_per_m" in frame.derived


def test_soot_absorption_constant():
    """C0 = 36 pi n k / ((n^2 - k^2 + 2)^2 + 4 n^2 k^2) for the Dalzell-Sarofim index."""
    from firesmoke_addon.fds.case import SOOT_C0

    n, k = 1.57, 0.56
    c0 = 36 * np.pi * n * k / ((n * n - k * k + 2) ** 2 + 4 * n * n * k * k)
    assert SOOT_C0 == pytest.approx(c0, rel=2e-3)


def test_linear_interpolation_blends_the_two_frames():
    case = open_case(smv_path("room_fire_small"))
    times = case.times("temperature", "slice")
    a = case.read(times[1], ["temperature"]).fields["temperature_k"]
    b = case.read(times[2], ["temperature"]).fields["temperature_k"]
    t = times[1] + 0.25 * (times[2] - times[1])
    mid = case.read(t, ["temperature"], interpolation="linear")
    np.testing.assert_allclose(mid.fields["temperature_k"], 0.75 * a + 0.25 * b, rtol=1e-6)
    assert mid.source_times_s["temperature"] == pytest.approx([times[1], times[2]])
    nearest = case.read(t, ["temperature"])
    assert nearest.source_times_s["temperature"] == pytest.approx([times[1]])


def test_frame_times_are_step_times():
    case = open_case(smv_path("room_fire_small"))
    times = case.times("temperature", "slice")
    assert times[0] == 0.0 and times[1] == pytest.approx(6.0138, abs=1e-3)  # not exactly 6 s


def test_info_json_command():
    out = subprocess.run([sys.executable, "-m", "firesmoke_addon.fds", "info", smv_path("room_fire_small"), "--json"],
                         capture_output=True, text=True, cwd=ROOT, check=True).stdout
    info = json.loads(out)
    assert {"fds_version", "chid", "meshes", "quantities", "peaks", "warnings"} <= set(info)
    assert info["chid"] == "room_fire_small"
    assert info["meshes"] == [{"id": "MESH_0000001", "number": 1, "ijk": [80, 40, 20],
                               "bounds": [0.0, 8.0, 0.0, 4.0, 0.0, 2.1], "uniform": True}]
    assert set(info["quantities"]) == {"temperature", "hrrpuv", "soot_density", "absorption", "extinction"}
    for q in info["quantities"].values():
        assert {"source", "times", "complete_frames", "truncated"} <= set(q)
        assert q["complete_frames"] == len(q["times"]) == 5 and q["truncated"] is False
    assert set(info["peaks"]) == {"temperature_k", "hrrpuv_kw_m3", "soot_kg_m3", "absorption_per_m",
                                  "extinction_per_m"}


def test_info_text_and_clear_error_for_missing_case(tmp_path):
    bad = tmp_path / "nothing.smv"
    run = subprocess.run([sys.executable, "-m", "firesmoke_addon.fds", "info", str(bad)],
                         capture_output=True, text=True, cwd=ROOT, check=False)
    assert run.returncode == 2 and "nothing.smv" in run.stderr and "cannot read" in run.stderr
    assert not os.path.exists(bad)
