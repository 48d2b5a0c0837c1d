"""Nearest against trilinear interpolation of the FDS cells: how far apart the images are,
and what each costs, measured in the same run.

    .venv/bin/python bench/bench_interpolation.py

Scene: room_fire_small at t = 12 s from outside the room (the demo's compare camera),
100x100. For the reference estimator (unbiased in both modes) and the thesis default:
the relative L2 difference between the two modes' images, each the mean of two halves of
different seeds, with each mode's own noise (half the halves' relative L2 difference), so
the difference can be told from the noise; and the wall time per sample of each mode (CPU
seconds on one thread, best of three; the ratio is the figure that carries over). Writes
bench/results/interpolation.json."""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from machine import machine

from firesmoke_addon.fds import open_case
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera, Marcher, render_halves
from firesmoke_addon.render.scene import scene_from_frame

SMV = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
CAMERA = Camera((1.5, 3.0, 0.35), (1.5, 0.45, 0.6), 60.0, 100, 100)
RUNS = {
    "reference": ({"mode": "reference"}, 512),
    "thesis default": ({}, 128),
    "emission-absorption": ({"single_scattering": False}, 64),
}


def cpu_seconds(scene, settings: dict, spp: int) -> float:
    best = float("inf")
    for _ in range(3):
        m = Marcher(scene, CAMERA, threads=1, **settings)
        t = time.process_time()
        m.render(spp, samples_per_pass=spp)
        best = min(best, time.process_time() - t)
    return best


def main() -> int:
    scene = scene_from_frame(open_case(SMV).read(12.0))
    print(f"machine: {machine()}; room_fire_small t = 12 s, 100x100, camera outside the room")
    print(
        f"{'estimator':22s} {'spp':>5s} {'near noise':>10s} {'tri noise':>9s} {'near vs tri':>11s} "
        f"{'near s/spp':>10s} {'tri s/spp':>9s} {'tri/near':>8s}"
    )
    records = []
    for name, (settings, spp) in RUNS.items():
        means, noise = {}, {}
        for interpolation in ("nearest", "trilinear"):
            a, b = (h[..., :3] for h in render_halves(scene, CAMERA, spp, interpolation=interpolation, **settings))
            means[interpolation] = 0.5 * (a + b)
            noise[interpolation] = 0.5 * images.relative_l2(a, b)
        difference = images.relative_l2(means["trilinear"], means["nearest"])
        timing_spp = max(1, spp // 32)
        cost = {
            i: cpu_seconds(scene, {**settings, "interpolation": i}, timing_spp) / timing_spp
            for i in ("nearest", "trilinear")
        }
        print(
            f"{name:22s} {spp:5d} {noise['nearest']:10.4f} {noise['trilinear']:9.4f} {difference:11.4f} "
            f"{cost['nearest']:10.4f} {cost['trilinear']:9.4f} {cost['trilinear'] / cost['nearest']:8.2f}"
        )
        records.append(
            {
                "estimator": name,
                "spp": spp,
                "noise": noise,
                "relative_l2_nearest_vs_trilinear": difference,
                "cpu_seconds_per_spp": cost,
                "trilinear_over_nearest": cost["trilinear"] / cost["nearest"],
            }
        )
        np.save(
            os.path.join(ROOT, "build", f"interp_{name.replace(' ', '_')}.npy"),
            np.stack([means["nearest"], means["trilinear"]]),
        )
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "interpolation.json"), "w") as fh:
        json.dump({"machine": machine(), "date": time.strftime("%Y-%m-%d"), "runs": records}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
