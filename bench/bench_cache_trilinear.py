"""The lighting cache's finer cells at the fire (cache_refine) in a trilinear medium: error
against the reference estimator in the same mode, and time, measured in the same run.

    .venv/bin/python bench/bench_cache_trilinear.py          # about 3 minutes

Scene: room_fire_small at t = 12 s from the demo's camera, 64x64 (a trilinear reference at
200x200 takes hours: the trilinear camera march costs about 7x the nearest one). The
reference is the reference estimator at 2 x 1024 spp of different seeds, its noise half
their relative L2 difference; each cache run renders 64 uniform spp, and its error holds
the reference's noise in squares, so the table also gives sqrt(e^2 - n^2). Seconds run from
creating the renderer to its last pass (the build included), one run each after one
untimed warm-up run, with the ratio to the uncut cache at 2^16 photons measured in the
same run. Prints a markdown table
(docs/theory.md quotes it)."""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from machine import machine

from firesmoke_addon.demo import DEFAULT_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.render.images import relative_l2
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame

SMV = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
CAMERA = Camera(width=64, height=64, **DEFAULT_CAMERA)
REFERENCE_SPP = 1024  # per half
CACHE_SPP = 64
RUNS = [(1, 1 << 16), (1, 1 << 18), (1, 1 << 20), (2, 1 << 16), (2, 1 << 18), (2, 1 << 20), (4, 1 << 18),
        (4, 1 << 20)]  # (cache_refine, photons); the first is the baseline


def main() -> int:
    scene = scene_from_frame(open_case(SMV).read(12.0))
    started = time.perf_counter()
    halves = []
    for seed in (101, 202):
        m = Marcher(scene, CAMERA, mode="reference", interpolation="trilinear", seed=seed)
        m.render(REFERENCE_SPP, samples_per_pass=64)
        halves.append(m.image()[..., :3].astype(np.float64))
    reference = 0.5 * (halves[0] + halves[1])
    noise = relative_l2(halves[0], halves[1]) / 2
    print(f"machine: {machine()}; room_fire_small t = 12 s, demo camera, 64x64, trilinear; reference "
          f"{2 * REFERENCE_SPP} spp in {time.perf_counter() - started:.0f} s, its noise {100 * noise:.2f}%\n")
    print("| cells at the fire | photons | rel L2 | less ref. noise | build s | seconds | seconds / baseline |")
    print("|---|---|---|---|---|---|---|")
    baseline = None
    warm = Marcher(scene, CAMERA, mode="cache", interpolation="trilinear", cache_noise=0.0)
    warm.render(CACHE_SPP, samples_per_pass=CACHE_SPP)  # the first run's page faults are no method's
    for refine, photons in RUNS:
        t = time.perf_counter()
        m = Marcher(scene, CAMERA, mode="cache", interpolation="trilinear", cache_photons=photons, cache_noise=0.0,
                    cache_refine=refine)
        m.render(CACHE_SPP, samples_per_pass=CACHE_SPP)
        seconds = time.perf_counter() - t
        baseline = baseline or seconds
        error = relative_l2(m.image()[..., :3], reference)
        cut = "grid's cells" if refine == 1 else f"cut {refine}x{refine}x{refine}"
        print(f"| {cut} | 2^{photons.bit_length() - 1} | {100 * error:.2f}% | "
              f"{100 * math.sqrt(max(error ** 2 - noise ** 2, 0.0)):.2f}% | {m.stats()['cache_build_seconds']:.2f} | "
              f"{seconds:.2f} | {seconds / baseline:.1f}x |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
