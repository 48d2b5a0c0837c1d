"""Writes tests/data/native_baseline/tiny_burner.npz: images of the native core on
tiny_burner (t = 3 s) in each estimator, for tests/test_surfaces.py's check that a scene
without triangles renders bit for bit as before surfaces existed. Run once, with the
core built from the commit before surfaces (6fe361c's native/) and the fire model of the
Python side at the time of recording (the emission rule without flicker); rerunning it
later would only record the current core."""

from __future__ import annotations

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import Lamp, scene_from_frame

CAMERA = Camera((0.5, 1.6, 0.6), (0.5, 0.5, 0.5), 50.0, 16, 12)
CONFIGS = {
    "emission_absorption": {"mode": "thesis", "single_scattering": False},
    "thesis": {"mode": "thesis"},
    "thesis_lamps": {"mode": "thesis", "lamps": True},
    "thesis_ms": {"mode": "thesis", "ms_directions": 3, "light_selection": "power", "placement": "sphere"},
    # one thread: the voxel cache keeps the first thread's double value for it and float for the
    # others, so with more threads the last bits depend on which thread fills a voxel first
    "thesis_cache": {"mode": "thesis", "voxel_cache": True, "ms_directions": 2, "threads": 1},
    "reference": {"mode": "reference"},
    "reference_lamps": {"mode": "reference", "lamps": True, "g": 0.5},
}
LAMPS = [Lamp("point", (0.3, 0.2, 0.1), (0.2, 1.2, 1.0)), Lamp("sun", (0.5, 0.5, 0.5), direction=(0.3, -0.2, -1.0)),
         Lamp("spot", (1.0, 0.8, 0.6), (0.5, 0.5, 1.5), (0.0, 0.0, -1.0))]


def render_all() -> dict[str, np.ndarray]:
    scene = scene_from_frame(open_case(smv_path("tiny_burner")).read(3.0))
    images = {}
    for name, config in CONFIGS.items():
        config = dict(config)
        scene.lamps = LAMPS if config.pop("lamps", False) else []
        m = Marcher(scene, CAMERA, **{"interpolation": "nearest", **config})  # as recorded
        m.render(3, samples_per_pass=3)
        images[name] = np.stack([m.image(layer) for layer in ("combined", "transmittance", "emission", "single",
                                                               "multiple")])
    scene.lamps = []
    return images


if __name__ == "__main__":
    out = os.path.join(os.path.dirname(__file__), "data", "native_baseline", "tiny_burner.npz")
    np.savez_compressed(out, **render_all())
    print("wrote", out)
