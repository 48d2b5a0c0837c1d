"""The add-on on the bpy wheel (Blender 4.5 LTS, and 5.3 under `make test-py313`): registration, the
FDS import operator on every case, a FIRESMOKE render read back from its file, and the
extension package built by Blender's own tool. Each scenario runs in a child process
(tests/blender_driver.py) with a time limit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from conftest import ALL_CASES, ROOT, run_scenario, smv_path

pytest.importorskip("bpy", reason="the bpy wheel is installed by `make test`")
DRIVER = os.path.join(ROOT, "tests", "blender_driver.py")


def run(*args, timeout=300):
    return run_scenario(DRIVER, *args, timeout=timeout)[0]


def test_register_twice():
    assert run("register_twice") == {"engine": True, "operator": True, "settings": True}


@pytest.mark.parametrize("name", ALL_CASES)
def test_import_operator_on_every_case(name):
    """One second of each case: a Volume object with the firesmoke grids, a camera, and
    obstruction boxes where the case has obstructions."""
    times = __import__("firesmoke_addon.fds", fromlist=["open_case"]).open_case(smv_path(name)).times("soot_density")
    t0 = float(times[len(times) // 2])
    info = run("import_case", smv_path(name), t0, t0 + 1.0)
    assert info["result"] == ["FINISHED"]
    assert {"density", "temperature", "hrrpuv", "absorption", "extinction", "solid"} <= set(info["grids"])
    assert "VOLUME" in info["objects"] and "CAMERA" in info["objects"]
    assert info["obstructions"] == (name in ("multimesh", "room_fire", "room_fire_small"))
    assert info["frames"] >= 24 and os.path.exists(info["file"])
    # The light-emitting voxels: one object per FDS frame, exactly one shown at each frame.
    assert info["fire_light_objects"] >= 1 and info["fire_shown_per_frame"] == [1] * info["frames"]
    assert {"colour", "intensity_w_sr"} <= set(info["attributes"])


def test_firesmoke_render_to_file_and_back(tmp_path):
    """A 32x32 FIRESMOKE render of tiny_burner, written by Blender and read back (Render
    Result pixels cannot be read from Python): finite, and the fire in the middle of the
    frame is brighter than the edges. Rendering twice gives the same pixels."""
    out = [str(tmp_path / f"render{n}.exr") for n in range(2)]
    for path in out:
        assert run("render_case", smv_path("tiny_burner"), 2.0, 3.0, path, 12)["written"]
    a, b = (np.load(path + ".npy") for path in out)
    assert np.all(np.isfinite(a)) and a[..., :3].max() > 0
    np.testing.assert_array_equal(a, b)
    lum = a[..., :3].mean(axis=-1)
    assert lum[8:24, 8:24].mean() > 2 * np.concatenate([lum[:, :4].ravel(), lum[:, -4:].ravel()]).mean()


def test_extension_builds_and_validates(tmp_path):
    """`.ci/build_extension.py` stages the add-on with the manifest and the native wheel and
    runs Blender's blender_ext.py validate and build."""
    proc = subprocess.run([sys.executable, os.path.join(ROOT, ".ci", "build_extension.py"), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    zips = list(tmp_path.glob("firesmoke-*.zip"))
    assert len(zips) == 1
    names = zipfile.ZipFile(zips[0]).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names and "blender/engine.py" in names
    assert any(n.startswith("wheels/firesmoke_native-") and n.endswith("abi3-linux_x86_64.whl") for n in names)
    assert not any(n.startswith("tests/") or "__pycache__" in n for n in names)


def test_headless_render_command(tmp_path):
    """python -m firesmoke_addon.render: import and render in one go with the bpy module,
    any setting by --set, the stats by --json."""
    out, stats = tmp_path / "tiny.npy", tmp_path / "stats.json"
    proc = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                           "--out", str(out), "--width", "24", "--height", "16", "--spp", "2",
                           "--set", "light_selection=power", "--set", "step_m=0.02", "--json", str(stats)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    image = np.load(out)
    assert image.shape == (16, 24, 4) and np.all(np.isfinite(image)) and image[..., :3].max() > 0
    info = json.loads(stats.read_text())
    assert info["settings"]["light_selection"] == "power"
    assert info["settings"]["step_m"] == pytest.approx(0.02)
    assert info["fire_light_voxels"] > 0 and info["render_s"] > 0
    bad = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                          "--out", str(out), "--set", "no_such_setting=1"], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, check=False)
    assert bad.returncode != 0 and "no_such_setting" in bad.stderr
    # Blender would clamp max_depth=0 to 1 without a word (a Cycles run then scatters once).
    for setting, says in (("max_depth=0", "outside [1,"), ("spp_is_not=1", "no such setting"),
                          ("step_m=fast", "expected a float")):
        bad = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                              "--out", str(out), "--set", setting], capture_output=True, text=True,
                             timeout=300, cwd=ROOT, check=False)
        assert bad.returncode != 0 and says in bad.stderr, (setting, bad.stderr[-500:])


@pytest.mark.parametrize("name", ["tiny_burner", "room_fire_small"])
def test_sample_blends_open_and_render(tmp_path, name):
    """sample_blends/*.blend (made by sample_blends/make_sample_blends.py) open with their
    VDB cache found by relative path and render with FIRESMOKE."""
    info = run("render_blend", os.path.join(ROOT, "sample_blends", f"{name}.blend"), str(tmp_path / "s.exr"))
    assert info["engine"] == "FIRESMOKE" and info["finite"] and info["max"] > 0


def test_cycles_crosscheck_on_the_tiny_case(tmp_path):
    """Cycles from the cross-check's grids against FIRESMOKE's reference estimator (both
    solve the same transfer equation) on tiny_burner at t = 4 s, 32x32.

    Tolerances, from the measured parts of the difference: Cycles' own noise at 128 spp
    is about 3.5% relative L2 between two seeds (so about 1.8% for their mean), the
    reference's at 256 spp about 1%, and Cycles' trilinear interpolation of the (4x
    nearest-upsampled) grids about 3% at the flame's edges; 8% and RMS 10/255 leave room
    for the noise of one run while a wrong unit (pi, the absorption colour), a half-voxel
    shift or a lost emission scale (all seen while building this) fail by 10-180%.
    The fire made 10x stronger must give 10x the image: K follows the fire."""
    info = run("cycles_crosscheck", smv_path("tiny_burner"), 4.0, tmp_path, 32, 256, 128, timeout=600)
    assert info["engine_after"] == "FIRESMOKE" and not any("Cycles" in n for n in info["objects_after"])
    scales = info["scales"]
    assert scales["cycles1"] > 1e3 and scales["cycles10"] == pytest.approx(10 * scales["cycles1"], rel=1e-6)
    from firesmoke_addon.render.crosscheck import compare

    fs, c1, c2, c10 = (np.load(tmp_path / f"{n}.npy") for n in ("firesmoke", "cycles1", "cycles2", "cycles10"))
    mean = 0.5 * (c1 + c2)
    assert compare(c1, c2).rel_l2 > 1e-3  # two seeds really are two renders
    result = compare(mean, fs)
    assert result.rel_l2 < 0.08 and result.rms_255 < 10.0, (result.rel_l2, result.rms_255)
    assert mean[..., :3].sum() / fs[..., :3].sum() == pytest.approx(1.0, abs=0.03)
    stronger = compare(c10 / 10.0, fs, result.exposure)
    assert stronger.rel_l2 < 0.1, stronger.rel_l2


def test_cancel_mid_render_keeps_what_was_rendered(tmp_path):
    """Esc during a FIRESMOKE render (test_break turning true after the third pass): the
    render stops within one pass and the image written is what the passes so far gave,
    pixel for pixel the image of a three-sample render (renders are deterministic)."""
    info = run("cancel_mid_render", smv_path("tiny_burner"), tmp_path)
    assert info["samples_done"] == 3
    cancelled, three = np.load(tmp_path / "cancelled.npy"), np.load(tmp_path / "three.npy")
    assert cancelled[..., :3].max() > 0
    np.testing.assert_array_equal(cancelled, three)


def test_fire_lights_object_controls_the_fire(tmp_path):
    """The light-emitting voxels' object drives the FIRESMOKE engine's fire: its
    `intensity` scales the emission (doubled exactly: the render is linear in it and
    deterministic), and hiding it from renders leaves smoke without fire."""
    sums = run("fire_lights_control", smv_path("tiny_burner"), tmp_path)
    assert sums["as_imported"] > 0
    assert sums["doubled"] == pytest.approx(2 * sums["as_imported"], rel=1e-5)
    assert sums["hidden"] < 1e-6 * sums["as_imported"]


def test_frame_range_of_a_sample_blend(tmp_path):
    """A frame range rendered with FIRESMOKE from a saved .blend (the bpy module's
    equivalent of `blender -b FILE -E FIRESMOKE -s 1 -e 13 -j 6 -a`): one file per frame,
    and the frames differ, because each shows its own FDS frame (0.25 s apart, 6 frames at
    24 fps) of the growing fire."""
    sums = run("render_frame_range", os.path.join(ROOT, "sample_blends", "tiny_burner.blend"), tmp_path)
    assert sorted(sums) == ["frame_0001.exr", "frame_0007.exr", "frame_0013.exr"]
    values = list(sums.values())
    assert all(v > 0 for v in values) and len(set(values)) == 3


def test_headless_command_with_an_error_budget(tmp_path):
    """--budget lets the planner choose: the JSON lists its decisions as {effect,
    decision, reason, estimated_error} and the samples it rendered; --max-seconds caps the
    samples; a bad budget is a clear error."""
    out, stats = tmp_path / "tiny.npy", tmp_path / "stats.json"
    proc = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                           "--out", str(out), "--width", "24", "--height", "24", "--budget", "preview",
                           "--json", str(stats)], capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    info = json.loads(stats.read_text())
    effects = {d["effect"]: d for d in info["plan"]}
    assert {"fire lights", "emission", "samples", "sub-volume"} <= set(effects)
    assert all(set(d) == {"effect", "decision", "reason", "estimated_error"} for d in info["plan"])
    assert effects["fire lights"]["decision"] == "on" and info["samples_rendered"] >= 1
    assert np.isfinite(np.load(out)).all()
    bad = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                          "--out", str(out), "--budget", "loose"], capture_output=True, text=True, timeout=300,
                         cwd=ROOT, check=False)
    assert bad.returncode != 0 and "--budget" in bad.stderr
    # A time budget far below what the reference budget needs: the planner takes one sample.
    capped = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                             "--out", str(out), "--width", "24", "--height", "24", "--budget", "reference",
                             "--max-seconds", "1e-6", "--json", str(stats)], capture_output=True, text=True,
                            timeout=300, cwd=ROOT, check=False)
    assert capped.returncode == 0, capped.stdout[-2000:] + capped.stderr[-2000:]
    info = json.loads(stats.read_text())
    assert info["samples_rendered"] == 1
    assert "time budget" in {d["effect"]: d for d in info["plan"]}["samples"]["reason"]
    lone = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                           "--out", str(out), "--max-seconds", "5"], capture_output=True, text=True, timeout=300,
                          cwd=ROOT, check=False)
    assert lone.returncode != 0 and "--max-seconds" in lone.stderr
    # A custom budget of 0 drops nothing and renders the samples asked for (it rendered 64).
    zero = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                           "--out", str(out), "--width", "8", "--height", "8", "--spp", "3", "--budget", "0",
                           "--json", str(stats)], capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
    assert zero.returncode == 0, zero.stderr[-2000:]
    info = json.loads(stats.read_text())
    assert info["samples_rendered"] == 3 and [d["effect"] for d in info["plan"]] == ["all"]


def test_headless_world_and_lamps(tmp_path):
    """--background is the world (seen behind the thin smoke in the frame's top corners, at its
    radiance), --sun and --lamp add Blender lamps that FIRESMOKE renders (they light the
    floor and the smoke: the image, deterministic for a seed, gains light); bad values are
    one error line each, before anything renders."""
    def render(*extra):
        out = tmp_path / f"r{len(list(tmp_path.iterdir()))}.npy"
        proc = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time", "3",
                               "--out", str(out), "--width", "24", "--height", "24", "--spp", "2", *extra],
                              capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return np.load(out)[..., :3].astype(np.float64)

    dark = render()
    world = render("--background", "20,20,20")
    corner = (slice(0, 3), slice(0, 3))
    assert dark[corner].max() < 1e-3 and world[corner].mean() == pytest.approx(20.0, rel=0.02)
    for lit in (render("--sun", "200,0,60"), render("--lamp", "0.5,0.1,0.5,50000")):
        assert lit.sum() > 1.005 * dark.sum() and (lit >= dark - 1e-3 * dark.max()).all()
    for bad, says in ((("--sun", "5,0,100"), "--sun"), (("--lamp", "1,2,3"), "--lamp"),
                      (("--background", "-1,0,0"), "--background"), (("--exposure", "nan"), "--exposure"),
                      (("--width", "0"), "--width")):  # Blender made it 4 pixels without a word
        proc = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", smv_path("tiny_burner"), "--time",
                               "3", "--out", str(tmp_path / "bad.npy"), *bad], capture_output=True, text=True,
                              timeout=300, cwd=ROOT, check=False)
        assert proc.returncode == 2 and says in proc.stderr and "Traceback" not in proc.stderr, proc.stderr[-800:]
