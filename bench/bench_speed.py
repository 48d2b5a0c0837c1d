"""Speed of the native marcher against the thesis's own tables and a plain C loop.

Run: `make bench` (or `.venv/bin/python bench/bench_speed.py [--ms-spp N]`). Scene: the
thesis's room fire at t = 12 s (room_fire from ../shared/fds_cases if present, else the
shipped room_fire_small, the same input with sparser output), 200x200, the camera inside
the hot layer (demo.IN_SMOKE_CAMERA).

For each configuration it prints the time on this machine, the thesis's time for the
same configuration (Shin 2013, Tables 5.1 and 5.2; 4-core i7 Q740, 2013) and the ratio,
and for single scattering and emission-absorption the time of `baseline_loop.c`, a plain
C loop doing the same work, built and run in the same run (the baseline). Results go to
bench/results/speed.json.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from machine import machine

from firesmoke_addon.demo import DEFAULT_CAMERA, IN_SMOKE_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame

THESIS_S = {"single scattering": 471.9, "multiple scattering, 5 directions": 44046.4,
            "multiple scattering, 10 directions": 75247.7, "multiple scattering, 15 directions": 113934.9,
            "closest light, 1 spp": 380.9, "Monte-Carlo light, 1 spp": 5470.0}
TARGET_S = {"single scattering": 1.0, "multiple scattering, 5 directions": 30.0, "closest light, 1 spp": 0.3,
            "emission and absorption": 0.1, "multiple scattering, 5 directions, voxel cache": 30.0}


class Job(ctypes.Structure):
    _fields_ = [("st", ctypes.c_void_p), ("ss", ctypes.c_void_p), ("em", ctypes.c_void_p),
                ("lights", ctypes.c_void_p)] + [(n, ctypes.c_int) for n in (
                    "nx", "ny", "nz", "n_lights", "w", "h", "spp", "emission_only")] + [
                (n, ctypes.c_float * 3) for n in ("lo", "d", "cam", "fwd", "right", "up")] + [
                ("tan_half", ctypes.c_float), ("step", ctypes.c_float), ("out", ctypes.c_void_p),
                ("next_row", ctypes.c_int), ("lock", ctypes.c_byte * 64)]


def build_baseline() -> ctypes.CDLL:
    out = os.path.join(ROOT, "build", "bench", "baseline_loop.so")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-pthread", "-o", out, os.path.join(HERE, "baseline_loop.c"),
                    "-lm"], check=True)
    return ctypes.CDLL(out)


def run_baseline(lib, scene, camera: Camera, spp: int, emission_only: bool, threads: int = 2) -> float:
    c = camera.as_dict()
    fwd, right, up = camera.basis()
    out = np.zeros((camera.height, camera.width, 3), np.float32)
    keep = [np.ascontiguousarray(a, np.float32) for a in (scene.sigma_t, scene.sigma_s, scene.emission,
                                                           scene.lights)]
    job = Job(*(a.ctypes.data for a in keep), *scene.sigma_t.shape, len(scene.lights), camera.width,
              camera.height, spp, int(emission_only), (ctypes.c_float * 3)(*scene.grid.min_corner_m),
              (ctypes.c_float * 3)(*scene.grid.spacing_m), (ctypes.c_float * 3)(*c["position"]),
              (ctypes.c_float * 3)(*fwd), (ctypes.c_float * 3)(*right), (ctypes.c_float * 3)(*up),
              np.tan(c["fov_y"] / 2), 0.05, out.ctypes.data, 0)
    t = time.perf_counter()
    lib.baseline_render(ctypes.byref(job), threads)
    return time.perf_counter() - t


def timed(scene, camera, spp, **settings) -> float:
    """Seconds of the passes (with the lighting cache, its build in the first pass). The
    configurations are the thesis's unless they name another mode."""
    m = Marcher(scene, camera, **{"mode": "thesis", **settings})
    t = time.perf_counter()
    m.render(spp, samples_per_pass=spp)
    return time.perf_counter() - t


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--ms-spp", type=int, default=15, help="samples per pixel of the multiple-scattering runs")
    args = parser.parse_args()
    smv = os.path.join(ROOT, "..", "shared", "fds_cases", "room_fire", "room_fire.smv")
    if not os.path.exists(smv):
        smv = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
    case = open_case(smv)
    scene = scene_from_frame(case.read(12.0))
    cam = Camera(width=200, height=200, **IN_SMOKE_CAMERA)
    small = Camera(width=100, height=100, **IN_SMOKE_CAMERA)
    lib = build_baseline()
    threads = os.cpu_count() or 1
    mc = {"light_selection": "monte_carlo"}  # the thesis's configurations pick one light uniformly
    runs = [
        ("emission and absorption", 15, {"single_scattering": False}),
        ("single scattering", 15, {**mc}),
        ("closest light, 1 spp", 1, {"light_selection": "closest"}),
        ("Monte-Carlo light, 1 spp", 1, {**mc}),
        ("single scattering, power light selection", 15, {"light_selection": "power"}),
        ("single scattering, importance light selection (default)", 15, {"light_selection": "importance"}),
        ("single scattering, voxel cache", 15, {**mc, "voxel_cache": True}),
        ("multiple scattering, 5 directions", args.ms_spp, {**mc, "ms_directions": 5}),
        ("multiple scattering, 5 directions, voxel cache", args.ms_spp, {**mc, "ms_directions": 5,
                                                                         "voxel_cache": True}),
        ("multiple scattering, 10 directions", args.ms_spp, {**mc, "ms_directions": 10}),
        ("multiple scattering, 15 directions", args.ms_spp, {**mc, "ms_directions": 15}),
        ("reference estimator, 16 spp", 16, {"mode": "reference"}),
        ("lighting cache (default), 15 spp", 15, {"mode": "cache"}),
        # the photons as asked, without the growth to cache_noise: what that growth costs
        ("lighting cache, 2^16 photons as given, 15 spp", 15, {"mode": "cache", "cache_noise": 0.0}),
    ]
    # The demo's view, under the hot layer: rays cross the whole room there, so every
    # estimator costs more than in the smoke (issue 16 measured 6x).
    demo_cam = Camera(width=200, height=200, **DEFAULT_CAMERA)
    demo_runs = [("emission and absorption", 15, {"single_scattering": False}),
                 ("single scattering, importance light selection (default)", 15, {"light_selection": "importance"}),
                 ("reference estimator, 16 spp", 16, {"mode": "reference"}),
                 ("lighting cache (default), 15 spp", 15, {"mode": "cache"}),
                 ("lighting cache, 2^16 photons as given, 15 spp", 15, {"mode": "cache", "cache_noise": 0.0})]
    records = []
    print(f"machine: {machine()}; scene: {case.chid} t = 12 s, 200x200, {len(scene.lights)} lit voxels")
    print(f"{'configuration':46s} {'spp':>4s} {'seconds':>9s} {'thesis s':>10s} {'thesis/ours':>11s} "
          f"{'baseline s':>10s} {'ours/base':>9s} {'target':>8s}")
    for name, spp, settings in runs:
        seconds = min(timed(scene, cam, spp, **settings) for _ in range(5 if spp <= 15 and "multiple" not in name
                                                                           else 1))
        base = None
        if name in ("emission and absorption", "single scattering"):
            base = min(run_baseline(lib, scene, cam, spp, name.startswith("emission"), threads) for _ in range(2))
        thesis = THESIS_S.get(name)
        target = TARGET_S.get(name)
        print(f"{name:46s} {spp:4d} {seconds:9.3f} {thesis if thesis else '':>10} "
              f"{(f'{thesis / seconds:.0f}x' if thesis else ''):>11s} {(f'{base:.3f}' if base else ''):>10s} "
              f"{(f'{seconds / base:.2f}' if base else ''):>9s} "
              f"{(('met' if seconds < target else 'missed') + f' <{target}' if target else ''):>8s}")
        records.append({"config": name, "spp": spp, "seconds": seconds, "thesis_seconds": thesis,
                        "baseline_seconds": base, "target_seconds": target, "threads": threads,
                        "machine": machine(), "view": "in the smoke"})
    demo_records = []
    for name, spp, settings in demo_runs:
        seconds = min(timed(scene, demo_cam, spp, **settings) for _ in range(3))
        smoke = next(r["seconds"] for r in records if r["config"] == name)
        print(f"demo view: {name:46s} {spp:4d} {seconds:9.3f} s ({seconds / smoke:.1f}x the in-smoke view)")
        demo_records.append({"config": name, "spp": spp, "seconds": seconds, "in_smoke_seconds": smoke,
                             "threads": threads, "machine": machine(), "view": "demo"})
    # Best of three: this 2-core VM's timings move by tens of percent from run to run.
    one = min(timed(scene, cam, 15, threads=1, **mc) for _ in range(5))
    two = min(timed(scene, cam, 15, threads=2, **mc) for _ in range(5))
    quarter = min(timed(scene, small, 15, **mc) for _ in range(3))
    print(f"\nthread scaling, single scattering: 1 thread {one:.2f} s, 2 threads {two:.2f} s: {one / two:.2f}x "
          f"(target 1.8x)")
    print(f"pixels: 100x100 {quarter:.2f} s, 200x200 {two:.2f} s: {two / quarter:.2f}x for 4x the pixels")
    records.append({"config": "single scattering, 1 thread", "seconds": one, "thesis_seconds": None, "threads": 1,
                    "machine": machine()})
    records.append({"config": "single scattering, 100x100", "seconds": quarter, "thesis_seconds": None,
                    "threads": threads, "machine": machine()})
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "speed.json"), "w") as fh:
        json.dump({"machine": machine(), "date": time.strftime("%Y-%m-%d"), "case": case.chid,
                   "runs": records + demo_records}, fh, indent=1)
    write_report(records, case.chid, len(scene.lights), one, two, quarter, demo_records)
    return 0


def write_report(records, chid, lights, one, two, quarter, demo_records) -> None:
    """docs/speed.md, regenerated by every run of this benchmark."""
    lines = ["# Speed of the native marcher", "",
             (f"Written by `bench/bench_speed.py` (`make bench`) on {time.strftime('%Y-%m-%d')}, on "
             f"{machine()}. Scene: {chid} at t = 12 s, 200x200 pixels, {lights} lit voxels, the camera inside the hot layer (IN_SMOKE_CAMERA, where the speed targets were first measured)."),
             "The thesis's times are from its Tables 5.1 and 5.2 (4-core i7 Q740, 2013). The baseline is",
             "`bench/baseline_loop.c`, a plain C loop doing the same work, built and timed in the same run.",
             "Each figure is the best of five runs (one for multiple scattering), but this 2-core VM's speed moves by 10-30% between runs",
             "(the baseline moves with it); targets within that of their limit are met in one run and missed in",
             "the next. The Monte-Carlo configurations pick one light uniformly, as the thesis does; the",
             "default (importance selection) is listed separately.", "",
             "| configuration | spp | seconds | thesis s | thesis / ours | baseline s | ours / baseline | target |",
             "|---|---|---|---|---|---|---|---|"]
    for r in records[:-2]:
        thesis = r["thesis_seconds"]
        base = r["baseline_seconds"]
        target = r["target_seconds"]
        sec = r["seconds"]
        ratio = f"{thesis / sec:.0f}x" if thesis else ""
        vs_base = f"{sec / base:.2f}" if base else ""
        verdict = (("met" if sec < target else "missed") + f" (< {target} s)") if target else ""
        lines.append(f"| {r['config']} | {r['spp']} | {sec:.3f} | {thesis or ''} | {ratio} | "
                     f"{f'{base:.3f}' if base else ''} | {vs_base} | {verdict} |")
    lines += ["", "The lighting cache at its defaults measures its own noise in the image after its build and",
              "builds again from more photons while that is above `cache_noise` (1%; docs/theory.md, Eq. C.6):",
              "in the hot layer 2^16 photons leave it 6-10% noisy (few reach the smoke beside the camera), so",
              "it takes 2^20 there; the line \"2^16 photons as given\" is the cache without that growth."]
    lines += ["", (f"Thread scaling (single scattering): 1 thread {one:.2f} s, 2 threads {two:.2f} s, "
              f"{one / two:.2f}x (target 1.8x). Pixels: 100x100 {quarter:.2f} s, 200x200 {two:.2f} s, "
              f"{two / quarter:.2f}x for 4x the pixels."), "",
              "## The demo's view", "",
              "The same frame from the demo's camera (DEFAULT_CAMERA, under the hot layer), where rays cross",
              "the whole room: what an artist's render of this case costs. Best of three.", "",
              "| configuration | spp | seconds | in-smoke view s | demo / in-smoke |", "|---|---|---|---|---|"]
    for r in demo_records:
        lines.append(f"| {r['config']} | {r['spp']} | {r['seconds']:.3f} | {r['in_smoke_seconds']:.3f} | "
                     f"{r['seconds'] / r['in_smoke_seconds']:.1f}x |")
    lines.append("")
    with open(os.path.join(ROOT, "docs", "speed.md"), "w") as fh:
        fh.write("\n".join(lines))


if __name__ == "__main__":
    raise SystemExit(main())
