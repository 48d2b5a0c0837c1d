"""The FDS import an artist meets, on the bpy wheel (4.5 here, 5.3 with .venv313): the case
visible in Cycles and EEVEE straight from the import, the fire-light objects invisible to
both, the Cycles cross-check leaving the scene exactly as it was however often it runs,
import options, cache folders, relative paths, the parent empty, and the default light
for a case without fire. Scenarios run in a child process (tests/driver_import.py)."""

from __future__ import annotations

import os
import shutil

import pytest
from conftest import ROOT, case_dir, run_scenario, smv_path

pytest.importorskip("bpy", reason="the bpy wheel is installed by `make test`")
DRIVER = os.path.join(ROOT, "tests", "driver_import.py")


def run(*args, timeout=300):
    return run_scenario(DRIVER, *args, timeout=timeout)


@pytest.mark.parametrize("name,time_s", [("tiny_burner", 3.0), ("room_fire_small", 12.0)])
def test_cycles_and_eevee_see_the_import(tmp_path, name, time_s):
    """96x96 (EEVEE's volume froxels are 8 pixels: at 32x32 its flame is lost), 8 samples,
    nothing changed after the import: at the exposure the import set,
    the Cycles image is not black (the flame or the smoke it lights reaches at least 0.15 of
    white) and not clipped (under 1% of pixels at the white of Blender's default view
    transform, AgX, the one the case exposure is made for). The material's
    emission is physical (the grid's kW x 1000), as FIRESMOKE's. The fire-light octahedra add nothing to a Cycles
    image (rendered alone in a black world, with and without them). EEVEE is tried; where
    it renders (it does headless in both wheels) it must not be black either, and the
    octahedra add nothing to its image."""
    import bpy

    info, _ = run("engines_from_import", smv_path(name), time_s, tmp_path, 96, 8)
    assert info["result"] == ["FINISHED"]
    known_dark = name == "room_fire_small" and bpy.app.version >= (5, 0, 0)
    material = info["material"]
    assert material["density_attribute"] == "extinction" and material["density"] == 1.0
    assert material["emission_linked"] and material["emission_strength"] > 0
    assert any("1/m" in label for label in material["labels"])
    assert any("W/(m3 sr)" in label for label in material["labels"]) and material["emission_strength"] == 1000.0
    assert info["fire_objects"] >= 1 and info["fire_ray_visibility"] == [False] * info["fire_objects"]
    assert info["fire_objects_add"] == 0.0
    for engine in ("cycles", "eevee"):
        if engine == "eevee" and "eevee_error" in info:
            pytest.skip(f"EEVEE does not render headless here: {info['eevee_error']}")
        stats = info[engine]
        assert os.path.exists(stats["png"])
        if engine == "eevee":
            assert info["eevee_fire_objects_add"] == 0.0
            if stats["max"] <= 0.15 and name == "room_fire_small":
                # docs/blender.md, "Cycles and EEVEE from the import": EEVEE's froxels
                # average the room's thin flame sheet with the smoke around it.
                pytest.xfail(f"EEVEE's coarse volume froxels lose the room's flame at this size: {stats}")
        if engine == "cycles" and known_dark and stats["max"] <= 0.15:
            # docs/blender.md: Cycles 5 collects volume emission far above the extinction only
            # on rare paths (j about 1e4 times sigma_t here): unconverged at artist samples.
            pytest.xfail(f"Cycles 5 renders the room's flame dark: {stats}")
        assert stats["max"] > 0.15, f"{engine} image is black: {stats}"
        if engine == "cycles":
            assert stats["clipped"] < 0.01, f"{engine} image is clipped: {stats}"


def test_crosscheck_twice_leaves_the_scene_as_it_was(tmp_path):
    """Compare with Cycles twice, then the cross-check scene made twice: every object's
    visibility and materials, the lamp energy (1000 W), the world and its colour, the
    exposure (+0.5), the engine and the one volume are as before; one cross-check scene
    with one Cycles volume, its lamp 1000 W / K and its exposure 0.5 + log2 K; every surface
    FIRESMOKE renders (the obstructions, the walls, the artist's cube; not the hidden cube)
    is there, diffuse in its own base colour (the obstructions' not black); FIRESMOKE still
    renders the scene."""
    info, _ = run("crosscheck_twice", smv_path("room_fire_small"), 12.0, tmp_path)
    assert info["reports"] == [["FINISHED"]] * 4
    assert info["same_after_compare"], (info["before"], info["after"])
    assert info["same_after_setup"], (info["before"], info["after"])
    assert info["before"]["lamps"] == {"artist lamp": 1000.0} and info["before"]["exposure"] == 0.5
    assert info["crosscheck_scenes"] == 1 and info["check_volumes"] == 1 and info["volumes_in_data"] == 2
    k = info["emission_scale"]
    (energy,) = info["check_lamps"].values()
    assert energy == pytest.approx(1000.0 / k, rel=1e-5)
    assert info["check_exposure"] == pytest.approx(0.5 + __import__("math").log2(k), abs=1e-4)
    assert len(info["twin_names"]) == len(info["surface_names"]) >= 3
    assert not any("hidden" in name for name in info["twin_names"])
    assert info["twin_colours"] == info["source_colours"]
    assert any(max(colour) > 0.3 for colours in info["twin_colours"] for colour in colours)
    assert info["firesmoke_after_max"] > 0


def test_crosscheck_warns_when_both_images_are_black(tmp_path):
    """Fire lights hidden, no lamp, black world: both engines render black (the Cycles side
    honours the hidden fire lights too), and the comparison says so."""
    warnings, _ = run("black_crosscheck", smv_path("tiny_burner"), tmp_path)
    assert any("both images are black" in w for w in warnings)


def test_second_import_and_relative_paths(tmp_path):
    """Two imports of tiny_burner into a saved .blend: //firesmoke_cache/tiny_burner and
    .../tiny_burner_2, no file of the first changed (bytes and modification times), two
    parent empties; after save and reopen both volumes load their grids from // paths. An
    unsaved file's import into a chosen folder is absolute, and // once the file is saved."""
    info, _ = run("two_imports", smv_path("tiny_burner"), tmp_path)
    assert info["first_path"].startswith("//firesmoke_cache/tiny_burner/")
    assert info["first_folder"] != info["second_folder"]
    assert info["second_folder"].endswith("tiny_burner_2")
    assert info["first_unchanged"] and info["first_files"] > 1
    assert info["parents"] == 2
    assert all(path.startswith("//") and grids >= 6 for path, grids in info["reopened"].values())
    assert os.path.isabs(info["unsaved_path"])
    assert info["saved_path"].startswith("//")
    assert info["saved_resolves_to"] == os.path.normpath(info["unsaved_path"])


def test_import_options():
    """Times 3..100 s on a 5 s run: clamped (49 frames at 24 fps), with the warning in the
    report. Stride 4, time scale 2, first frame 10 on 1..3 s: frames 10..106, three FDS
    frames, one fire-light object shown on every frame. Linear interpolation with two
    quantities and nothing else created: those grids (plus solid and emission), 7 frames
    for 0.25 s, no camera. Mesh 2 of multimesh on its own grid from x = 0.8 m; mesh 5 is an
    error naming the file. Re-timing at 12 fps halves the frames, fire lights still shown;
    a re-time whose case has moved away fails naming it and keeps every file."""
    multimesh = os.path.join(case_dir("multimesh"), "multimesh.smv")
    info, stdout = run("import_options", smv_path("tiny_burner"), multimesh)
    assert info["clamped"] == ["FINISHED"] and info["clamped_frames"] == [1, 49]
    assert "clamped to 3..5 s" in stdout
    strided = info["strided"]
    assert strided["frames"] == [10, 106] and strided["volume_start"] == 10
    assert strided["fire_objects"] == 3 and strided["shown"] == [1] * 97
    linear = info["linear"]
    assert linear["objects"] == ["EMPTY", "VOLUME"] and not linear["camera"]
    assert linear["grids"] == ["density", "emission", "solid", "temperature"] and linear["frames"] == 7
    assert info["mesh2"] == ["FINISHED"] and info["mesh2_shape"] == [16, 16, 24]
    assert info["mesh2_x0"] == pytest.approx(0.8 + 0.025)
    assert info["bad_mesh"][0] == "ERROR" and "multimesh.smv" in info["bad_mesh"][1] and "mesh 5" in info["bad_mesh"][1]
    assert info["retime"] == ["FINISHED"]
    assert info["retimed"]["before"] == 25 and info["retimed"]["after"] == 13
    assert info["retimed"]["volume_frames"] == 13 and info["retimed"]["shown"] == [1] * 13
    assert info["retime_failed"][0] == "ERROR" and "moved_away.smv" in info["retime_failed"][1]
    assert info["retime_failed_kept"]


def test_moving_the_parent_moves_the_case(tmp_path):
    """The parent empty holds the volume, the fire lights and the camera; moved by (5, -3, 2)
    m and turned 30 degrees, the FIRESMOKE image is the same to float round-off (1e-4 of
    its peak; the engine renders in the volume's local frame)."""
    info, _ = run("parent_moves", smv_path("tiny_burner"), tmp_path)
    assert {"tiny_burner smoke", "tiny_burner camera"} <= set(info["children"])
    assert info["volume_moved"] == pytest.approx([5.0, -3.0, 2.0])
    assert info["max_a"] > 0 and info["max_diff"] < 1e-4 * info["max_a"]


def test_case_without_fire_gets_a_default_light(tmp_path):
    """tiny_burner without its HRRPUV slice, imported from 3D slices: cold smoke. The import
    adds one sun tagged default_light and says so; the smoke is visible (not black, not
    clipped) in Cycles and FIRESMOKE, and black in FIRESMOKE once the sun is deleted."""
    folder = tmp_path / "cold"
    shutil.copytree(case_dir("tiny_burner"), folder)
    os.remove(folder / "tiny_burner_1_2.sf")
    info, stdout = run("cold_case", folder / "tiny_burner.smv", tmp_path)
    assert info["result"] == ["FINISHED"] and info["default_lights"] == 1 and info["type"] == "SUN"
    assert "default light" in stdout and "tiny_burner_1_2.sf" in stdout
    for engine in ("cycles", "firesmoke"):
        assert info[engine]["max"] > 0.1 and info[engine]["clipped"] == 0.0, (engine, info[engine])
    assert info["unlit_max"] == 0.0


def test_panels_offer_the_crosscheck_and_retiming(tmp_path):
    """Render Properties > FIRESMOKE Cycles Cross-Check shows for the FIRESMOKE engine only,
    with Compare with Cycles, the cross-check scene and the last comparison's numbers;
    Object Properties > FDS Import offers Re-time; the import dialog draws every option."""
    info, _ = run("panels", smv_path("tiny_burner"), tmp_path)
    assert info["poll_firesmoke"] and not info["poll_cycles"]
    assert info["crosscheck_operators"] == ["firesmoke.cycles_compare", "firesmoke.cycles_setup"]
    assert any("RMS" in label for label in info["crosscheck_labels"])
    assert info["import_poll"] and info["import_operators"] == ["firesmoke.retime_import"]
    assert set(info["dialog_props"]) == {"source", "time_start", "time_end", "stride", "time_scale", "frame_start",
                                         "interpolation", "mesh", "quantities", "import_fire_lights",
                                         "import_obstructions", "import_camera", "cache_location", "cache_directory"}
