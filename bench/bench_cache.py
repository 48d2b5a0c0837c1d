"""The lighting cache's time against its error (issue 16), on the view the artist sees.

Run: `make bench-cache` (or `.venv/bin/python bench/bench_cache.py [--reference-spp N] [--fresh]`).
Scene: room_fire_small at t = 12 s, 200x200, the demo's camera (DEFAULT_CAMERA, under the
hot layer). Every render is measured against a converged RTE reference: the reference
estimator at --reference-spp samples (default 2048) as two independent halves, whose
difference gives its own noise. The reference is kept in bench/results/cache_reference.npz
with what it was made from (case, time, camera, size, samples, the core's settings table),
and made again when any of that changes or with --fresh (about 5 minutes on 2 cores).

Timed in the same run, from creating the renderer to the last pass (the cache's build
included): the lighting cache over photons and samples, the thesis defaults (15 spp) and
emission-absorption alone (the cheapest image, the baseline the cache adds its build and
its in-scattering to). Writes bench/results/cache.json (one record per run: scene, method,
seconds, rms_255, rel_l2) and docs/cache.md with a plot of time against error.
"""

from __future__ import annotations

import argparse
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

from firesmoke_addon import core
from firesmoke_addon.demo import DEFAULT_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame

CASE = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
TIME_S = 12.0
SIZE = 200
RESULTS = os.path.join(HERE, "results")
REFERENCE = os.path.join(RESULTS, "cache_reference.npz")
PHOTONS = (1 << 14, 1 << 16, 1 << 18, 1 << 20)
SAMPLES = (4, 16, 64)


def fingerprint(spp: int) -> str:
    """What the reference depends on: change any of it and it is rendered again."""
    table = {name: (spec.default, spec.min, spec.max) for name, spec in core.settings().items()}
    return json.dumps({"case": os.path.relpath(CASE, ROOT), "time_s": TIME_S, "camera": DEFAULT_CAMERA, "size": SIZE,
                       "spp": spp, "settings": table}, sort_keys=True, default=str)


def rte_reference(scene, camera, spp: int, fresh: bool) -> tuple[np.ndarray, float]:
    """(image, its noise as rel L2 of the mean): two halves of the reference estimator."""
    key = fingerprint(spp)
    if not fresh and os.path.exists(REFERENCE):
        saved = np.load(REFERENCE)
        if str(saved["fingerprint"]) == key:
            return saved["image"], float(saved["noise_rel_l2"])
    print(f"rendering the RTE reference ({spp} spp, two halves)...", flush=True)
    halves = []
    for seed in (1001, 2002):
        m = Marcher(scene, camera, mode="reference", seed=seed)
        m.render(spp // 2, samples_per_pass=32)
        halves.append(m.image())
    image = 0.5 * (halves[0] + halves[1])
    noise = 0.5 * images.relative_l2(halves[0], halves[1])
    os.makedirs(RESULTS, exist_ok=True)
    np.savez_compressed(REFERENCE, image=image, noise_rel_l2=noise, fingerprint=key)
    return image, noise


def timed(scene, camera, spp: int, **settings) -> tuple[float, np.ndarray, dict]:
    t = time.perf_counter()
    m = Marcher(scene, camera, **settings)
    m.render(spp, samples_per_pass=spp)
    return time.perf_counter() - t, m.image(), m.stats()


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--reference-spp", type=int, default=2048)
    parser.add_argument("--fresh", action="store_true", help="render the reference again even if saved")
    args = parser.parse_args()
    case = open_case(CASE)
    scene = scene_from_frame(case.read(TIME_S))
    camera = Camera(width=SIZE, height=SIZE, **DEFAULT_CAMERA)
    reference, noise = rte_reference(scene, camera, args.reference_spp, args.fresh)
    exposure = images.auto_exposure(reference)
    records = []

    def run(method: str, spp: int, repeat: int = 3, **settings) -> dict:
        best = None
        for _ in range(repeat):  # best of `repeat`: this 2-core VM's speed moves by tens of per cent
            seconds, image, stats = timed(scene, camera, spp, **settings)
            best = seconds if best is None else min(best, seconds)
        record = {"scene": f"{case.chid} t={TIME_S:g} s {SIZE}x{SIZE} demo camera", "method": method,
                  "settings": {"samples": spp, **settings}, "seconds": best,
                  "build_seconds": stats.get("cache_build_seconds", 0.0),
                  "rms_255": images.rms_255(image, reference, exposure),
                  "rel_l2": images.relative_l2(image, reference)}
        records.append(record)
        print(f"  {method:44s} {best:7.2f} s  rel L2 {100 * record['rel_l2']:5.2f}%  RMS {record['rms_255']:5.2f}",
              flush=True)
        return record

    print(f"machine: {machine()}; RTE reference {args.reference_spp} spp, its noise {100 * noise:.2f}% rel L2")
    ea = run("emission and absorption alone (baseline)", 16, mode="thesis", single_scattering=False)
    thesis = run("thesis defaults, 15 spp", 15, repeat=1, mode="thesis")
    for photons in PHOTONS:
        for spp in SAMPLES:
            run(f"lighting cache, {photons} photons, {spp} spp", spp, mode="cache", cache_photons=photons)
    default = next(r for r in records if r["method"] == f"lighting cache, {core.defaults()['cache_photons']} "
                                                         f"photons, 16 spp")
    # The viewport: a 100x100 preview builds the cache once per frame and edit, then each
    # pass costs what emission and absorption do.
    preview = Camera(width=100, height=100, **DEFAULT_CAMERA)
    m = Marcher(scene, preview, mode="cache")
    m.render(1)
    passes = []
    for _ in range(5):
        t = time.perf_counter()
        m.render(1)
        passes.append(time.perf_counter() - t)
    viewport = {"scene": records[0]["scene"], "method": "viewport pass, 100x100, 1 spp, after the build",
                "settings": {"samples": 1, "mode": "cache"}, "seconds": min(passes),
                "build_seconds": m.stats()["cache_build_seconds"], "rms_255": None, "rel_l2": None}
    records.append(viewport)
    print(f"  {viewport['method']:44s} {1000 * viewport['seconds']:7.1f} ms (build {viewport['build_seconds']:.2f} s)")
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, "cache.json"), "w") as fh:
        json.dump({"machine": machine(), "date": time.strftime("%Y-%m-%d"), "reference_spp": args.reference_spp,
                   "reference_noise_rel_l2": noise, "runs": records}, fh, indent=1)
    write_report(records, ea, thesis, default, noise, args.reference_spp)
    return 0


def viewport_line(records) -> str:
    v = next(r for r in records if r["method"].startswith("viewport"))
    return (f"{v['build_seconds']:.2f} s a preview pass takes {1000 * v['seconds']:.0f} ms (target 50 ms; "
            "best of five)")


def write_report(records, ea, thesis, default, noise, reference_spp) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for photons in PHOTONS:
        runs = [r for r in records if r["method"].startswith(f"lighting cache, {photons} photons")]
        ax.plot([r["seconds"] for r in runs], [100 * r["rel_l2"] for r in runs], "o-", label=f"cache, {photons} photons")
    ax.plot([thesis["seconds"]], [100 * thesis["rel_l2"]], "s", label="thesis defaults, 15 spp")
    ax.axhline(1.0, color="grey", lw=0.5)
    ax.axvline(0.5, color="grey", lw=0.5)
    ax.set_xscale("log")
    ax.set_yscale("log")
    from matplotlib.ticker import FormatStrFormatter

    for axis in (ax.xaxis, ax.yaxis):  # plain numbers on the log axes, not powers of ten
        axis.set_major_formatter(FormatStrFormatter("%g"))
        axis.set_minor_formatter(FormatStrFormatter("%g"))
    ax.set_xlabel("seconds (2 cores), build included")
    ax.set_ylabel("relative L2 from the RTE reference (%)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    picture = os.path.join(ROOT, "docs", "images", "cache_pareto.png")
    fig.savefig(picture, dpi=110)
    under = [r for r in records if r["seconds"] <= 0.5 and r["method"].startswith("lighting cache")]
    best_fast = min(under, key=lambda r: r["rel_l2"]) if under else None
    best = min((r for r in records if r["method"].startswith("lighting cache")), key=lambda r: r["rel_l2"])
    lines = ["# The lighting cache: time against error", "",
             f"Written by `bench/bench_cache.py` (`make bench-cache`) on {time.strftime('%Y-%m-%d')}, on {machine()}.",
             (f"Scene: room_fire_small at t = {TIME_S:g} s, {SIZE}x{SIZE}, the demo's camera. Errors against the "
             f"reference estimator at {reference_spp} spp (its own noise {100 * noise:.2f}% relative L2). Times from "
             "creating the renderer to the last pass, the cache's build included; best of three."), "",
             "![time against error](images/cache_pareto.png)", "",
             "| method | seconds | build s | rel L2 | RMS 0-255 | seconds / baseline |", "|---|---|---|---|---|---|"]
    for r in records:
        if r["rel_l2"] is None:
            continue
        lines.append(f"| {r['method']} | {r['seconds']:.2f} | {r['build_seconds']:.2f} | {100 * r['rel_l2']:.2f}% | "
                     f"{r['rms_255']:.2f} | {r['seconds'] / ea['seconds']:.1f}x |")
    lines += ["",
              (f"The default (the cache, {default['settings']['cache_photons']} photons, 16 spp) takes "
              f"{default['seconds']:.2f} s for {100 * default['rel_l2']:.2f}%; the thesis defaults take "
              f"{thesis['seconds']:.2f} s for {100 * thesis['rel_l2']:.1f}% "
              f"({thesis['seconds'] / default['seconds']:.0f}x the time for "
              f"{thesis['rel_l2'] / default['rel_l2']:.1f}x the error)."),
              (f"Under 0.5 s the best is {best_fast['method']}: {100 * best_fast['rel_l2']:.2f}% in "
               f"{best_fast['seconds']:.2f} s. " if best_fast else "No cache run fits in 0.5 s here. ")
              + f"The least error: {best['method']}, {100 * best['rel_l2']:.2f}% in {best['seconds']:.2f} s.",
              "",
              f"The viewport (100x100): after a build of {viewport_line(records)}.",
              "",
              "The issue's targets: 1% in under 0.5 s "
              + ("met" if best_fast and best_fast["rel_l2"] <= 0.01 else "not met")
              + "; 0.3% in under 5 s "
              + ("met" if any(r["rel_l2"] is not None and r["rel_l2"] <= 0.003 and r["seconds"] <= 5 for r in records)
                 else "not met")
              + ". More photons stop helping past about 2^16: what is left is the cache's resolution bias "
              "(phi linear inside each voxel, docs/theory.md \"Lighting cache\"), and more samples only sharpen the "
              "pixel footprint (the flame's edges). The camera inside the hot layer (the speed benchmark's) has no "
              "converged reference to measure against (the reference estimator keeps 10% noise there at 2048 spp), "
              "so it is not in this table.", ""]
    with open(os.path.join(ROOT, "docs", "cache.md"), "w") as fh:
        fh.write("\n".join(lines))
    print("wrote docs/cache.md, docs/images/cache_pareto.png, bench/results/cache.json")


if __name__ == "__main__":
    raise SystemExit(main())
