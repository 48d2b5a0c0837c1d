"""Speed of the native core against an earlier build of it, measured in the same run.

    .venv/bin/python bench/bench_core_split.py BASELINE_DIR

BASELINE_DIR holds another build of firesmoke_native (pip install --target DIR a wheel of
an earlier commit's native/). Each configuration is timed alternately with that build and
with the installed one, in fresh processes, best of --repeat, on one thread and in CPU
seconds (less moved by other processes on a shared machine than wall time), on room_fire_small at t = 12 s
(200x200, the camera inside the hot layer as bench_speed.py, and 100x100 from outside the
room as the demo), in nearest interpolation (the baseline's only medium), and printed as
the ratio new / baseline (below 1: faster)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

from machine import machine

RUNS = {
    "emission-absorption": ({"single_scattering": False}, 30),
    "thesis default": ({}, 2),
    "reference": ({"mode": "reference"}, 4),
}

CHILD = r"""
import json, sys, time
sys.path.insert(0, {root!r})
from firesmoke_addon.demo import IN_SMOKE_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.render import marcher
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame
if {baseline!r}:
    marcher.SETTINGS.pop("interpolation", None)  # an older core knows no such setting: its medium is nearest
else:
    marcher.SETTINGS["interpolation"] = "nearest"  # the same medium as the baseline's
scene = scene_from_frame(open_case({smv!r}).read(12.0))
cams = {{"inside": Camera(width=200, height=200, **IN_SMOKE_CAMERA),
        "outside": Camera((1.5, 3.0, 0.35), (1.5, 0.45, 0.6), 60.0, 100, 100)}}
m = Marcher(scene, cams[{camera!r}], threads=1, **{settings!r})
t = time.process_time()
m.render({spp}, samples_per_pass={spp})
print(json.dumps(time.process_time() - t))
"""


def timed(baseline: str | None, camera: str, settings: dict, spp: int) -> float:
    smv = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
    env = dict(os.environ)
    if baseline:
        env["PYTHONPATH"] = os.path.abspath(baseline)
    code = CHILD.format(root=ROOT, smv=smv, camera=camera, settings=settings, spp=spp, baseline=bool(baseline))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("baseline")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--only", default=None)
    args = parser.parse_args()
    print(f"machine: {machine()}; baseline: {args.baseline}")
    print(f"{'configuration':28s} {'camera':8s} {'baseline s':>10s} {'new s':>8s} {'new/base':>8s}")
    results = []
    for name, (settings, spp) in RUNS.items():
        if args.only and args.only not in name:
            continue
        for camera in ("inside", "outside"):
            base, new = [], []
            for _ in range(args.repeat):
                base.append(timed(args.baseline, camera, settings, spp))
                new.append(timed(None, camera, settings, spp))
            b, n = min(base), min(new)
            print(f"{name:28s} {camera:8s} {b:10.3f} {n:8.3f} {n / b:8.3f}")
            results.append({"config": name, "camera": camera, "baseline_s": b, "new_s": n, "ratio": n / b})
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
