"""OpenVDB export with the module that ships in the bpy wheel: what is written reads back equal."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, smv_path

from firesmoke_addon.fds import open_case

vdb_module = pytest.importorskip("firesmoke_addon.render.vdb")
try:
    vdb_module.import_openvdb()
except ImportError as exc:  # pragma: no cover - the README's set-up installs it
    pytest.skip(f"no OpenVDB module: {exc}", allow_module_level=True)

GRIDS = {"density": "soot_kg_m3", "temperature": "temperature_k", "hrrpuv": "hrrpuv_kw_m3",
         "absorption": "absorption_per_m", "extinction": "extinction_per_m"}


@pytest.mark.parametrize("name,time_s", [("room_fire_small", 12.0), ("multimesh", 3.0)])
def test_round_trip(tmp_path, name, time_s):
    case = open_case(smv_path(name))
    frame = case.read(time_s)
    path = vdb_module.write_frame(tmp_path / "frame.vdb", frame, case.chid, case.fds_version)
    grids, metadata = vdb_module.read_vdb(path, frame.grid.shape)
    assert set(grids) == set(GRIDS) | {"solid", "emission"}
    for grid, field in GRIDS.items():
        values, world_from_index = grids[grid]
        np.testing.assert_array_equal(values, frame.fields[field])
        np.testing.assert_allclose(world_from_index, frame.grid.world_from_index(), atol=1e-12)
    np.testing.assert_array_equal(grids["solid"][0], frame.solid)
    # The derived emission: the renderer's own source term for this frame, in kW/(m3 sr)
    # (one float32 division: within 1 ulp).
    from firesmoke_addon.render.scene import scene_from_frame

    np.testing.assert_allclose(grids["emission"][0] * vdb_module.EMISSION_GRID_W_PER_UNIT,
                               scene_from_frame(frame).emission, rtol=2e-7, atol=0)
    assert metadata["chid"] == case.chid and metadata["fds_version"] == case.fds_version
    assert metadata["time_s"] == pytest.approx(time_s)
    assert json.loads(metadata["source_times_s"]) == frame.source_times_s
    # Voxel (0,0,0) sits at the centre of the first FDS cell: the FDS origin is kept.
    first = case.meshes[0].nodes_m
    np.testing.assert_allclose(grids["density"][1][:3, 3], [(n[0] + n[1]) / 2 for n in first])


def test_grids_carry_units(tmp_path):
    case = open_case(smv_path("tiny_burner"))
    path = vdb_module.write_frame(tmp_path / "t.vdb", case.read(2.0), case.chid, case.fds_version)
    vdb = vdb_module.import_openvdb()
    grids, _ = vdb.readAll(path)
    units = {g.name: g["units"] for g in grids}
    assert units.pop("emission").startswith("kW/(m3 sr)")
    assert units == {"density": "kg/m3", "temperature": "K", "hrrpuv": "kW/m3", "absorption": "1/m",
                     "extinction": "1/m", "solid": "fraction"}


def test_export_command(tmp_path):
    out = tmp_path / "vdb"
    run = subprocess.run([sys.executable, "-m", "firesmoke_addon.fds", "export", smv_path("tiny_burner"),
                          "--frames", "2:5", "--out", str(out)], capture_output=True, text=True, cwd=ROOT, check=False)
    assert run.returncode == 0, run.stderr
    assert sorted(os.listdir(out)) == ["tiny_burner_0002.vdb", "tiny_burner_0003.vdb", "tiny_burner_0004.vdb",
                                       "tiny_burner_summary.json"]
    assert "3/3" in run.stderr  # the progress bar reached the end
    with open(out / "tiny_burner_summary.json") as fh:
        summary = json.load(fh)
    assert [e["file"] for e in summary["exported"]] == ["tiny_burner_0002.vdb", "tiny_burner_0003.vdb",
                                                        "tiny_burner_0004.vdb"]
    times = open_case(smv_path("tiny_burner")).times("soot_density")
    assert [e["time_s"] for e in summary["exported"]] == pytest.approx(times[2:5].tolist())


def test_failed_export_keeps_earlier_files(tmp_path, copy_case):
    smv = copy_case("tiny_burner")
    out = tmp_path / "vdb"
    subprocess.run([sys.executable, "-m", "firesmoke_addon.fds", "export", smv, "--frames", "0:1", "--out", str(out)],
                   check=True, capture_output=True, cwd=ROOT)
    before = (out / "tiny_burner_0000.vdb").read_bytes()
    # A file the export does not need may be missing (open_case leaves it out with a warning),
    # so the failure here is the index itself, cut inside a block.
    with open(smv, "a") as fh:
        fh.write("GRID\n")
    run = subprocess.run([sys.executable, "-m", "firesmoke_addon.fds", "export", smv, "--frames", "0:1",
                          "--out", str(out)], capture_output=True, text=True, cwd=ROOT, check=False)
    assert run.returncode == 2 and "tiny_burner.smv" in run.stderr
    assert (out / "tiny_burner_0000.vdb").read_bytes() == before
