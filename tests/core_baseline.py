"""Reference images of the native core for refactoring it: every estimator and setting
combination the tests use, rendered on fixed scenes and stored as .npy (outside git), then
compared bit for bit after a change.

    .venv/bin/python tests/core_baseline.py save build/baseline      # before the change
    .venv/bin/python tests/core_baseline.py compare build/baseline   # after it

`compare` prints, per image, "same" or the largest absolute and relative L2 difference of
its layers, so a change that should be a pure move is seen to be one, and one that changes
the arithmetic is seen to change it by round-off only (or by what it says it changes)."""

from __future__ import annotations

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.pipeline.importer import obstruction_boxes
from firesmoke_addon.render.marcher import Camera, Marcher, layers
from firesmoke_addon.render.scene import Lamp, box_surfaces, scene_from_frame

LAMPS = [
    Lamp("point", (0.3, 0.2, 0.1), (0.2, 1.2, 1.0)),
    Lamp("sun", (0.5, 0.5, 0.5), direction=(0.3, -0.2, -1.0)),
    Lamp("spot", (1.0, 0.8, 0.6), (0.5, 0.5, 1.5), (0.0, 0.0, -1.0)),
    Lamp("area", (0.4, 0.4, 0.4), (0.5, 0.9, 1.2), (0.0, -0.3, -1.0)),
]
# Every setting combination the native tests exercise (light_selection x placement, single
# and multiple scattering and their options, the voxel cache, the reference estimator,
# emission-absorption, the lighting cache, lamps, the world light), in nearest mode and the
# main ones in trilinear mode.
CONFIGS = {
    "emission_absorption": {"single_scattering": False},
    "emission_absorption_noemit": {"single_scattering": False, "emission": False},
    "thesis_default": {},
    "thesis_mc_point": {"light_selection": "monte_carlo", "placement": "point"},
    "thesis_closest_sphere": {"light_selection": "closest", "placement": "sphere"},
    "thesis_strongest_voxel": {"light_selection": "strongest", "placement": "voxel"},
    "thesis_all_point_thesisfalloff": {"light_selection": "all", "placement": "point", "falloff": "thesis"},
    "thesis_power_volume": {"light_selection": "power", "placement": "volume", "lights_per_step": 2},
    "thesis_noemission": {"emission": False},
    "thesis_ms": {"ms_directions": 3, "light_selection": "power", "placement": "sphere"},
    "thesis_ms_gradient": {
        "ms_directions": 2,
        "gradient_rotation": True,
        "gradient_adaptive": True,
        "adaptive_kw_m3": 50.0,
        "adaptive_max": 4,
        "combine": "thesis",
        "direction_g": 0.3,
        "g": 0.4,
    },
    "thesis_ms_depth3": {"ms_directions": 2, "ms_depth": 3, "light_selection": "importance"},
    # one thread: the voxel cache keeps the first thread's double value for it and float for the
    # others, so with more threads the last bits depend on which thread fills a voxel first
    "thesis_cache": {"voxel_cache": True, "ms_directions": 2, "threads": 1},
    "thesis_lamps": {"lamps": True, "g": 0.3},
    "thesis_world": {"background": (0.2, 0.3, 0.4)},
    "thesis_step": {"step_m": 0.013},
    "reference": {"mode": "reference"},
    "reference_lamps": {"mode": "reference", "lamps": True, "g": 0.5},
    "reference_world": {"mode": "reference", "background": (0.2, 0.3, 0.4), "max_depth": 5},
    "reference_noemission": {"mode": "reference", "emission": False, "lamps": True},
    "cache": {"mode": "cache"},
    "cache_lamps_world": {"mode": "cache", "lamps": True, "background": (0.2, 0.3, 0.4), "cache_photons": 4096},
    "cache_refined": {"mode": "cache", "cache_refine": 3, "cache_photons": 1 << 14},
    # trilinear interpolation
    "trilinear_emission_absorption": {"interpolation": "trilinear", "single_scattering": False},
    "trilinear_thesis_default": {"interpolation": "trilinear"},
    "trilinear_thesis_ms": {"interpolation": "trilinear", "ms_directions": 2, "light_selection": "importance"},
    "trilinear_thesis_power_volume": {"interpolation": "trilinear", "light_selection": "power", "placement": "volume"},
    "trilinear_reference": {"interpolation": "trilinear", "mode": "reference"},
    "trilinear_reference_lamps_world": {"interpolation": "trilinear", "mode": "reference", "lamps": True,
                                        "background": (0.2, 0.3, 0.4)},
    "trilinear_cache": {"interpolation": "trilinear", "mode": "cache", "cache_photons": 1 << 14},
    "trilinear_cache_refined": {"interpolation": "trilinear", "mode": "cache", "cache_refine": 3,
                                "cache_photons": 1 << 14},
    "trilinear_cache_unbiased": {"interpolation": "trilinear", "mode": "cache_unbiased", "cache_refine": 2,
                                 "cache_photons": 1 << 14},
}
SCENES = {
    # name: (case, time s, camera, configs), the room seen from outside it (as the demo)
    "tiny": ("tiny_burner", 3.0, Camera((0.5, 1.6, 0.6), (0.5, 0.5, 0.5), 50.0, 16, 12), False),
    "room": ("room_fire_small", 12.0, Camera((1.5, 3.0, 0.35), (1.5, 0.45, 0.6), 60.0, 20, 20), False),
    "room_surfaces": ("room_fire_small", 12.0, Camera((1.5, 3.0, 0.35), (1.5, 0.45, 0.6), 60.0, 20, 20), True),
}
SAMPLES = 3


def render_all(only: str | None = None) -> dict[str, np.ndarray]:
    images = {}
    for scene_name, (case_name, time_s, camera, surfaces) in SCENES.items():
        case = open_case(smv_path(case_name))
        scene = scene_from_frame(case.read(time_s))
        if surfaces:
            scene.surfaces = box_surfaces(obstruction_boxes(case), albedo=(0.6, 0.5, 0.4))
        for name, config in CONFIGS.items():
            key = f"{scene_name}__{name}"
            if only and only not in key:
                continue
            config = dict(config)
            scene.lamps = LAMPS if config.pop("lamps", False) else []
            # the thesis estimators unless the config names a mode (the core's default mode is the cache)
            m = Marcher(scene, camera, **{"mode": "thesis", "interpolation": "nearest", **config})
            m.render(SAMPLES, samples_per_pass=2)
            images[key] = np.stack([m.image(layer) for layer in layers()])
    return images


def main() -> int:
    command, folder = sys.argv[1], sys.argv[2]
    only = sys.argv[3] if len(sys.argv) > 3 else None
    images = render_all(only)
    if command == "save":
        os.makedirs(folder, exist_ok=True)
        for key, img in images.items():
            np.save(os.path.join(folder, key + ".npy"), img)
        print(f"saved {len(images)} images to {folder}")
        return 0
    differ = 0
    names = layers()
    new = 0
    for key, img in images.items():
        path = os.path.join(folder, key + ".npy")
        if not os.path.exists(path):  # a configuration added since the baseline was saved
            print(f"new      {key}")
            new += 1
            continue
        base = np.load(path)
        if np.array_equal(img, base):
            print(f"same     {key}")
            continue
        differ += 1
        parts = []
        for li, layer in enumerate(names):
            a, b = img[li].astype(float), base[li].astype(float)
            if np.array_equal(a, b):
                continue
            rel = np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-30)
            parts.append(f"{layer} max|d| {np.abs(a - b).max():.3g} relL2 {rel:.3g}")
        print(f"DIFFERS  {key}: " + "; ".join(parts))
    print(f"{len(images) - differ - new} same, {differ} differ, {new} new")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
