"""The artist's path, as the artist meets it: the built extension zip installed through
Blender's extension machinery (bpy.ops.extensions.package_install_files, in a Blender
whose user folder is a temporary one), File > Import > FDS with the dialog's defaults, and
F12 with the scene's defaults (FIRESMOKE's settings untouched; Blender's 1920x1080 at a
small percentage, to keep CI short). Each check is what a person looks at: the image is
neither black nor blown out, a frame range keeps one exposure, and in the room the fire
lights the room and a cube in front of it hides it. Scenarios: tests/driver_artist.py."""

from __future__ import annotations

import os

import numpy as np
import pytest
from conftest import ALL_CASES, ROOT, run_scenario, smv_path

pytest.importorskip("bpy", reason="the bpy wheel is installed by `make test`")
DRIVER = os.path.join(ROOT, "tests", "driver_artist.py")


def run(name, *args, tmp_path, timeout=900):
    # No repository on the path: the child imports firesmoke only from the installed zip.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "blender_user")
    return run_scenario(DRIVER, name, *args, timeout=timeout, env=env, cwd=str(tmp_path))[0]


@pytest.mark.parametrize("name", ALL_CASES)
def test_import_and_f12_at_default_settings(extension_zip, tmp_path, name):
    """Every case, shipped and shared: F12 right after the import shows the fire at the
    frame where it is strongest, exposed by the case's own exposure (exposure.py): the 99th
    percentile of the display values is above black (0.1) and below white (0.98), under
    2% of the pixels clip; rendering the import's frame range (start, middle, end) keeps
    that one exposure, and no frame is blown out."""
    out = tmp_path / "renders"
    out.mkdir()
    info = run("f12", extension_zip, smv_path(name), out, 10, tmp_path=tmp_path)
    assert info["module"] == "bl_ext.user_default.firesmoke" and info["result"] == ["FINISHED"]
    assert info["shape"] == [108, 192, 3] and info["engine"] == "FIRESMOKE"
    assert {"case", "volume", "fire_lights"} <= set(info["roles"])
    # the default mode's lighting cache, built from enough photons for its noise in this view
    photons, noise = info["cache"]["cache_photons"], info["cache"]["cache_noise"]
    assert photons >= 1 << 16 and 0 <= noise and (noise <= 0.01 or photons == 16 << 16), info["cache"]
    # adaptive samples at the defaults: 15 per pixel on average, the pilot's 3 the fewest
    assert info["cache"]["samples_mean"] == pytest.approx(15) and info["cache"]["samples"] == 3, info["cache"]
    still, *sequence = info["stats"]
    assert 0.1 < still["p99"] < 0.98 and still["clipped"] < 0.02, still
    assert info["exposure_after"] == info["exposure"] != 0.0
    assert len(sequence) >= 2
    for frame in sequence:
        assert frame["clipped"] < 0.02 and frame["p99"] < 0.98, (info["frames"], sequence)


def test_the_room_is_seen_and_lit_by_the_fire(extension_zip, tmp_path):
    """room_fire_small at its import (t = 12 s, the strongest fire): the floor, the couch and
    the walls below the smoke layer are visible (most of the lower half of the frame is not
    black; the smoke layer above is dark, as thick soot is) and the floor is brighter near
    the flame than near the camera; a cube in front of the camera hides the fire (the middle
    of the frame goes dark); hiding the walls' mesh takes the room out of the image, as it
    would in Cycles."""
    out = tmp_path / "renders"
    out.mkdir()
    run("room", extension_zip, smv_path("room_fire_small"), out, 10, tmp_path=tmp_path)
    imported, cube, no_walls = np.load(out / "images.npy")
    lum, lum_no_walls = imported.mean(axis=-1), no_walls.mean(axis=-1)
    h, w = lum.shape
    lower = slice(h // 2, h)
    assert (lum[lower] > 2 / 255).mean() > 0.4, "the room is black"
    # The flame is in the middle of the frame; the floor's near edge is the bottom rows.
    floor_near_camera = lum[-h // 10:, :].mean()
    floor_near_fire = lum[h // 2 + h // 10:h // 2 + h // 5, w // 3:2 * w // 3].mean()
    assert floor_near_fire > 1.5 * floor_near_camera > 0
    middle = (slice(h // 3, 2 * h // 3), slice(w // 3, 2 * w // 3))
    assert cube[middle].mean() < 0.1 * imported[middle].mean()
    assert (lum_no_walls[lower] > 2 / 255).mean() < 0.6 * (lum[lower] > 2 / 255).mean()
