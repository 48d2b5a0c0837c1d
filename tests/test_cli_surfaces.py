"""The headless command's --surfaces: "black" renders the scene the library makes of a frame
(scene_from_frame: obstructions as opaque cells, no walls), which the benchmarks compare
Cycles and Mitsuba against; "imported" (the default) the room as the import builds it, grey
walls and coloured obstructions that reflect the fire's light."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, smv_path

pytest.importorskip("bpy", reason="the bpy wheel is installed by `make test`")

from firesmoke_addon.demo import DEFAULT_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame

SIZE, SPP = 32, 16


def headless(smv: str, out: str, surfaces: str) -> np.ndarray:
    cam = DEFAULT_CAMERA
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "firesmoke_addon.render",
            smv,
            "--time",
            "12",
            "--out",
            out,
            "--width",
            str(SIZE),
            "--height",
            str(SIZE),
            "--spp",
            str(SPP),
            "--camera",
            ",".join(map(str, cam["position"])),
            "--look-at",
            ",".join(map(str, cam["look_at"])),
            "--fov",
            str(cam["fov_y_deg"]),
            "--surfaces",
            surfaces,
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return np.load(out)[..., :3]


@pytest.mark.slow
def test_black_surfaces_render_the_library_scene(tmp_path):
    smv = smv_path("room_fire_small")
    library = Marcher(scene_from_frame(open_case(smv).read(12.0)), Camera(width=SIZE, height=SIZE, **DEFAULT_CAMERA))
    library.render_adaptive(SPP, samples_per_pass=SPP)  # as the headless render at its defaults
    expected = library.image()[..., :3]
    black = headless(smv, str(tmp_path / "black.npy"), "black")
    imported = headless(smv, str(tmp_path / "imported.npy"), "imported")
    # The same core, settings, seed, medium and samples: only float rounding between the two paths
    # (measured 3e-6); the walls and the floor of the import add light the library has not
    # (measured 2.9% relative L2, 7% more light), so each bound could fail the other way.
    assert images.relative_l2(black, expected) < 1e-4
    assert images.relative_l2(imported, expected) > 0.01
    assert imported.sum() > 1.02 * expected.sum()
