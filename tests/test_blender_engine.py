"""The FIRESMOKE engine inside Blender the way Cycles users expect it, on the bpy wheel
(4.5 in .venv, 5.3 in .venv313): Blender's own panels, the settings' panels and RNA,
render passes and alpha, cameras the pinhole cannot render, the threaded viewport
preview, the headless command (with the extension installed and enabled, quiet, failing
cleanly). Scenarios run in a child process (tests/driver_engine.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, run_scenario, smv_path

pytest.importorskip("bpy", reason="the bpy wheel is installed by `make test`")
DRIVER = os.path.join(ROOT, "tests", "driver_engine.py")

from firesmoke_addon.render.marcher import CHOICES, LAYERS
from firesmoke_addon.render.passes import PASS_TABLE, layers_without_pass, pass_pixels, passes


def run(*args, timeout=300, env=None):
    return run_scenario(DRIVER, *args, timeout=timeout, env=env)[0]


def headless(*args, env=None):
    return subprocess.run([sys.executable, "-m", "firesmoke_addon.render", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=ROOT, check=False, env=env)


@pytest.fixture(scope="module")
def panels():
    return run("panels", smv_path("tiny_burner"))


def test_blender_panels_show_with_firesmoke(panels):
    """The panels the artist could not reach (resolution, frame range, output, colour
    management, lens, light, ...) poll True with FIRESMOKE; Cycles', EEVEE's and
    stereoscopy (one view only) do not; every listed panel exists in this Blender and
    FIRESMOKE leaves their COMPAT_ENGINES at unregister."""
    shown = {name: ok for name, ok in panels["polls"].items()}
    for name in ("RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_output", "RENDER_PT_color_management",
                 "DATA_PT_lens", "RENDER_PT_stamp", "DATA_PT_camera_dof", "OBJECT_PT_custom_props",
                 "VIEWLAYER_PT_layer"):
        assert shown[name] is True, name
    # Blender's Light panel draws only the light's type (each engine adds the rest):
    # FIRESMOKE_PT_light replaces it, as Cycles' and EEVEE's own light panels do.
    for name in ("CYCLES_RENDER_PT_sampling", "RENDER_PT_stereoscopy", "DATA_PT_light", "DATA_PT_EEVEE_light"):
        assert shown[name] is False, name
    assert panels["own_polls"]["FIRESMOKE_PT_light"] and panels["light_panel"] == ["type", "color", "energy"]
    assert set(panels["missing"]) <= set(panels["version_specific"]) and panels["without_compat"] == []
    assert panels["left_after_unregister"] == []
    assert panels["cycles_polls"] == {"RENDER_PT_format": True} and not panels["firesmoke_with_cycles"]
    assert all(panels["own_polls"].values())


def test_blender_panels_draw_what_the_artist_asked_for(panels):
    """Drawn with FIRESMOKE as the engine (into a recording layout), Blender's panels show
    the resolution, the frame range, the output path, exposure and view transform, the
    focal length and lens type. Depth of Field and Custom Properties need Blender's own
    UI context to draw (prop_data_path, the panel's RNA type) and are only polled."""
    draws = panels["blender_draws"]
    expect = {"RENDER_PT_format": {"resolution_x", "resolution_y", "resolution_percentage"},
              "RENDER_PT_frame_range": {"frame_start", "frame_end", "frame_step"},
              "RENDER_PT_output": {"filepath"}, "RENDER_PT_color_management": {"exposure", "view_transform"},
              "DATA_PT_lens": {"lens", "type", "shift_x"}, "DATA_PT_camera": {"sensor_fit"},
              "DATA_PT_spot": {"spot_size", "spot_blend"}, "OBJECT_PT_visibility": {"hide_render"}}
    for name, props in expect.items():
        assert isinstance(draws[name], list) and props <= set(draws[name]), (name, draws[name])


def test_every_setting_is_drawn_once_with_a_plain_label(panels):
    """Each Scene.firesmoke property appears in exactly one FIRESMOKE sub-panel; labels
    are words, not identifiers; the passes panel has one toggle per pass but Combined."""
    rna = panels["rna"]
    assert sorted(panels["drawn"]) == sorted(rna)
    assert len(panels["drawn"]) == len(set(panels["drawn"]))
    for name, info in rna.items():
        # The generated labels the artist saw ("Ms Depth", "Direction G", "Step M") are gone.
        words = info["label"].split()
        assert "_" not in info["label"] and not {"Ms", "G", "M", "S", "Kw", "M3"} & set(words), (name, words)
        assert info["description"], name
    assert {"firesmoke.cycles_compare", "firesmoke.cycles_setup"} <= set(panels["operators"])
    assert panels["pass_toggles"] == [p.toggle for p in passes() if p.toggle]


def test_settings_have_units_soft_limits_and_item_descriptions(panels):
    """Lengths in metres (DISTANCE), fractions as factors, times as time; a slider range
    that fits real scenes inside the hard limits the core accepts; one description per
    enum item, each its own."""
    rna = panels["rna"]
    assert rna["step_m"]["subtype"] == "DISTANCE"
    for name in ("g", "albedo", "radiative_fraction"):
        assert rna[name]["subtype"] == "FACTOR", name
    assert rna["time_budget_s"]["unit"] == "TIME_ABSOLUTE"
    assert rna["light_scale"]["soft"][1] <= 10 < rna["light_scale"]["hard"][1]
    for name, info in rna.items():
        if info["type"] in ("INT", "FLOAT") and info["hard"][1] >= 1e5:
            assert info["soft"][1] < info["hard"][1], (name, info)  # no slider up to the hard limit
    for name in CHOICES:
        items = rna[name]["items"]
        assert set(items) == set(CHOICES[name])
        assert len(set(items.values())) == len(items), name  # one description per item
        assert all(d and d != rna[name]["description"] for d in items.values()), name


def test_pass_table_covers_every_core_layer():
    """A core layer without a row in passes.PASS_TABLE would never reach Blender."""
    assert layers_without_pass() == []
    assert passes()[0].name == "Combined" and len({p.name for p in PASS_TABLE}) == len(PASS_TABLE)
    depth = [p for p in passes() if p.layer == "depth"]
    assert (len(depth) == 1 and depth[0].channels == "Z" and depth[0].toggle == "use_pass_z") == ("depth" in LAYERS)


def test_pass_pixels_alpha_and_transparency():
    """Combined's alpha: 1 with an opaque film; 1 - transmittance with a transparent one,
    whose colour is the radiance without the background seen through (T x background)."""
    rng = np.random.default_rng(1)
    t = rng.uniform(0.0, 1.0, (3, 2, 1)).repeat(4, axis=-1).astype(np.float32)
    light = rng.uniform(0.0, 5.0, (3, 2, 4)).astype(np.float32)
    background = (2.0, 1.0, 0.5)
    combined = light.copy()
    combined[..., :3] += t[..., :3] * np.float32(background)
    combined[..., 3] = 1.0 - t[..., 0]
    layers = {"combined": combined, "transmittance": t}
    spec = passes()[0]
    opaque = pass_pixels(spec, layers.__getitem__, False, background).reshape(3, 2, 4)[::-1]
    np.testing.assert_array_equal(opaque[..., :3], combined[..., :3])
    assert (opaque[..., 3] == 1.0).all()
    clear = pass_pixels(spec, layers.__getitem__, True, background).reshape(3, 2, 4)[::-1]
    np.testing.assert_allclose(clear[..., :3], light[..., :3], atol=1e-5)
    np.testing.assert_array_equal(clear[..., 3], 1.0 - t[..., 0])


def test_passes_in_a_multilayer_exr(tmp_path):
    """A FIRESMOKE render of tiny_burner with every pass on, saved as a multilayer EXR by
    Blender and read back: each pass is there; Combined = emission + single + multiple
    + T x background with an opaque film (alpha 1) and without the background term with a
    transparent one (alpha = 1 - T); T in [0, 1]; the passes are the same in both renders
    (same seed). The background (2000, 1000, 500) W/(m2 sr) is of the order of the
    flame's radiance, so a background left in or subtracted twice fails. Tolerance:
    float32 sums of values up to about 3e4 (relative 1e-6)."""
    background = (2000.0, 1000.0, 500.0)
    info = run("passes_render", smv_path("tiny_burner"), tmp_path, ",".join(map(str, background)))
    names = {p.name for p in passes()}
    assert set(info["names"]["opaque"]) == names == set(info["names"]["transparent"])
    film = {f: {n: np.load(tmp_path / f"{f}_{n}.npy") for n in names} for f in ("opaque", "transparent")}
    for f in ("opaque", "transparent"):
        for n in names - {"Combined"}:
            np.testing.assert_array_equal(film["opaque"][n], film["transparent"][n])
    p = film["opaque"]
    t = p["Transmittance"]
    assert t.min() >= 0.0 and t.max() <= 1.0 and t.min() < 0.5 < t.max()  # smoke and clear sky both in view
    light = p["Fire Emission"] + p["Single Scattering"] + p["Multiple Scattering"] + p.get("Surface", 0.0)
    scale = float(p["Combined"][..., :3].max())
    np.testing.assert_allclose(p["Combined"][..., :3], light + t * np.float32(background), atol=1e-6 * scale)
    assert (p["Combined"][..., 3] == 1.0).all()
    clear = film["transparent"]["Combined"]
    np.testing.assert_allclose(clear[..., :3], light, atol=2e-6 * scale)
    np.testing.assert_allclose(clear[..., 3], 1.0 - t.mean(axis=-1), atol=1e-6)
    if "Depth" in names:
        assert p["Depth"].shape[-1] == 1 and np.isfinite(p["Depth"]).any()


def test_cameras_the_pinhole_cannot_render_are_refused():
    """Orthographic, lens shift, depth of field: the final render reports one error
    saying what to change (and Blender's render operator raises it), the viewport looking
    through that camera shows the same message and starts no job; a plain camera
    renders."""
    info = run("camera_refusals", smv_path("tiny_burner"))
    for case, says in (("ortho", "orthographic"), ("shift", "lens shift"), ("dof", "depth of field")):
        c = info[case]
        assert says in c["final"] and "Camera Properties" in c["final"], c
        assert c["final"] == "FIRESMOKE: " + c["preview"] and c["final"] in c["raised"]
        assert not c["job"]
    assert info["fine"] == {"final": None, "raised": None, "preview": None, "job": True}


def test_viewport_preview_renders_on_a_worker_thread():
    """The preview's job runs its passes off the main thread (request() came back while
    the job's first pass was held), reaches the scene's samples, and is replaced (the old
    one cancelled) when the view moves (keeping its renderer, so the lighting cache is not
    built again) or a setting changes; an orthographic view is
    refused with a message. Looking through the scene camera, it renders the final
    render's camera."""
    info = run("viewport_thread", smv_path("tiny_burner"))
    np.testing.assert_allclose(info["preview"][0], info["final"][0], atol=1e-5)
    np.testing.assert_allclose(info["preview"][1], info["final"][1], atol=1e-5)
    assert info["preview"][2] == pytest.approx(info["final"][2], rel=1e-5)
    assert info["returned_while_held"]
    assert info["job_threads"] and info["main_thread"] not in info["job_threads"]
    assert info["image_shape"] == [120, 160, 4] and info["image_max"] > 0 and info["samples"] == 3
    assert info["same_job_again"] and info["first_cancelled"]
    assert info["second_samples"] == 3 and info["second_cancelled"] and info["third_samples"] == 5
    assert info["moved_view_kept_the_renderer"] and info["changed_setting_made_a_new_one"]
    assert not info["ortho_job"] and "perspective" in info["ortho_error"]


def test_a_camera_moving_over_one_frame_keeps_the_renderer(tmp_path):
    """Animation frames that show the same FDS frame (nearest frames at a higher frame rate,
    a moving camera) reuse the last final render's renderer and lighting cache, with the
    same image as a renderer made anew."""
    info = run("camera_moves_over_one_frame", smv_path("tiny_burner"), tmp_path)
    assert info["mode"] == "cache" and info["kept"] and info["image_max"] > 0
    assert info["same_image"]


@pytest.mark.parametrize("bad, says, code", [(("--background", "nan,0,0"), "--background", 2),
                                             (("--width", "20000"), "width", 1)])
def test_headless_failure_is_one_clear_line(tmp_path, bad, says, code):
    """A render whose Marcher cannot be made (a width above the core's 16384): exit code 1,
    not a crash (139 / -11), one error line naming what is wrong, no traceback; a NaN world
    is refused before anything is imported (exit 2)."""
    proc = headless(smv_path("tiny_burner"), "--time", "3", "--out", tmp_path / "x.png", "--height", "8", *bad)
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == code, (proc.returncode, proc.stderr[-2000:])
    assert len(errors) == 1 and says in errors[0], proc.stderr[-2000:]
    assert code == 2 or "FIRESMOKE" in errors[0]
    assert "Traceback" not in proc.stderr + proc.stdout


@pytest.mark.parametrize("engine", ["firesmoke", "cycles"])
def test_headless_output_is_its_own(tmp_path, engine):
    """The command prints its result, not Blender's per-sample render log, for FIRESMOKE
    and for Cycles; without a terminal the progress is a few plain lines with an
    estimate."""
    proc = headless(smv_path("tiny_burner"), "--time", "3", "--out", tmp_path / "x.npy", "--width", "16",
                    "--height", "16", "--spp", "8", "--engine", engine)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert not any(line.startswith(("Fra:", "Saved:", "Time:")) for line in proc.stdout.splitlines()), proc.stdout
    assert "rendered 16x16 at 8 spp" in proc.stdout
    if engine == "firesmoke":
        progress = [line for line in proc.stderr.splitlines() if line.startswith("FIRESMOKE: ")]
        assert 2 <= len(progress) <= 11 and progress[-1].startswith("FIRESMOKE: 8/8 spp") and "left" in progress[-1]


def test_headless_with_the_extension_installed_and_enabled(tmp_path, extension_zip):
    """The built zip installed with package_install_files and enabled (as a user does, in
    a Blender whose user folder is tmp_path): in that Blender the extension's own headless
    command runs (it was "already registered as a subclass 'FiresmokeSceneSettings'"),
    and so does the repository's after it (the extension is disabled in that process only;
    the preferences keep it). Without the extension: test_blender.py's headless tests."""
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender_user"))
    info = run("extension_enabled", extension_zip, smv_path("tiny_burner"), tmp_path / "x.png", env=env)
    assert info["install"] == ["FINISHED"] and info["registered_before"]
    assert info["enabled"] == ["bl_ext.user_default.firesmoke"]
    assert info["codes"] == {"extension": 0, "extension_written": True, "repository": 0, "repository_written": True}
    assert info["preferences_after"] == info["enabled"]


def test_denoise_through_blenders_compositor(tmp_path):
    """Film > Denoise puts Blender's Denoise node after Render Layers (and only then):
    the 2-spp render (thesis mode, whose scattered light is noisy at 2 spp; the default
    cache's is not) comes out closer to a 256-spp reference (measured: relative RMS 0.30
    noisy, 0.24 denoised on this 48x48 frame; 0.85x leaves room for another OIDN build
    while a node that does nothing fails), and turned off again the node is gone and the
    render is the noisy one pixel for pixel (renders are deterministic)."""
    info = run("denoise", smv_path("tiny_burner"), tmp_path)
    node = info["denoise_node"]
    assert node in info["nodes"]["denoised"]
    assert node not in info["nodes"]["off_again"] and node not in info["nodes"]["reference"]
    noisy, denoised, off, ref = (np.load(tmp_path / f"{k}.npy")[..., :3]
                                 for k in ("noisy", "denoised", "off_again", "reference"))

    def rel_rms(image):
        return float(np.sqrt(((image - ref) ** 2).mean()) / ref.mean())

    assert rel_rms(denoised) < 0.85 * rel_rms(noisy), (rel_rms(denoised), rel_rms(noisy))
    np.testing.assert_array_equal(off, noisy)


def test_a_missing_volume_file_is_one_error_and_blender_goes_on(tmp_path):
    """The VDB cache moved away: the render reports one error naming the file (Blender's
    render operator raises it), nothing crashes, and with the file back the next render
    works."""
    info = run("missing_volume_file", smv_path("tiny_burner"), tmp_path)
    assert info["error"].startswith("FIRESMOKE: ") and "tiny_burner_0001.vdb" in info["error"]
    assert info["error"] in info["raised"]
    assert info["after"] is None and info["samples_after"] == 1


def test_sync_hands_the_library_what_it_handed_before():
    """blender/sync.py reads Blender's data and the library (render/from_blender.py,
    render/vdb.py) says what it means: on the scene tests/data/sync_baseline was recorded
    from before that split, the same grid, cameras, lamps and surfaces (directions within
    mathutils' float32 rounding, the rest bit for bit; tests/test_from_blender.py)."""
    import json

    with open(os.path.join(ROOT, "tests", "data", "sync_baseline", "room_fire_small_t12.json")) as fh:
        before = json.load(fh)
    baseline = np.load(os.path.join(ROOT, "tests", "data", "sync_baseline", "room_fire_small_t12.npz"))
    now = run("sync_baseline", smv_path("room_fire_small"))
    assert now["grid"] == {k: before["grid"][k] for k in ("min_corner_m", "spacing_m", "shape")}
    for cam, old in zip(now["cameras"], before["cameras"], strict=True):
        assert cam["fov_y_deg"] == old["fov_y_deg"]
        for key in ("position", "look_at", "up"):
            np.testing.assert_allclose(cam[key], old[key], rtol=0, atol=1e-6)
    assert sorted(lamp["kind"] for lamp in now["lamps"]) == sorted(lamp["lamp"]["kind"] for lamp in before["lamps"])
    for lamp in now["lamps"]:
        (old,) = [light["lamp"] for light in before["lamps"] if light["lamp"]["kind"] == lamp["kind"]]
        assert (lamp["rgb"], lamp["spot_angle_rad"], lamp["spot_blend"]) == (
            old["rgb"], old["spot_angle_rad"], old["spot_blend"])
        np.testing.assert_allclose(lamp["position"], old["position"], rtol=0, atol=1e-6)
        np.testing.assert_allclose(lamp["direction"], old["direction"], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.float32(now["triangles"]), baseline["triangles"])
    np.testing.assert_array_equal(np.float32(now["albedo"]), baseline["albedo"])
    assert now["warnings"] == before["lamp_warnings"]
