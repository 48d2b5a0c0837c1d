"""Import speed: one frame and every frame of a real case, against the thesis and a raw-read baseline.

Run: `make bench` (or `.venv/bin/python bench/bench_import.py`). Prints a table and
writes bench/results/import.json. The baseline, measured in the same run, is reading the
same frame's values with numpy alone (np.fromfile), the floor any importer pays.

The thesis (Shin 2013, chapter 4) reports precomputation of 0.541 s for room_fire's
81x41x21 grid and 7.975 s for 201x101x51 (4-core i7 Q740); firesmoke's target is under
0.1 s for one frame of room_fire, and time linear in cells.
"""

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

THESIS_ROOM_FIRE_S = 0.541
SHARED = os.path.normpath(os.path.join(ROOT, "..", "shared", "fds_cases"))
SAMPLES = os.path.join(ROOT, "tests", "data", "fds")


def find(name: str) -> str | None:
    for folder in (SAMPLES, SHARED):
        path = os.path.join(folder, name, f"{name}.smv")
        if os.path.exists(path):
            return path
    return None


def best_of(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def raw_read(case, time_s: float) -> None:
    """The same frame's values of every quantity and mesh, read with np.fromfile alone."""
    for key in ("temperature", "hrrpuv", "soot_density", "absorption", "extinction"):
        for m in case.meshes:
            src = case.source(key, m.number)
            reader = src._reader
            n = int(np.argmin(np.abs(src.times_s - time_s)))
            offset = reader._header_bytes + n * reader._frame_bytes + 16
            np.fromfile(src.paths[0], dtype="<f4", count=reader._values_bytes // 4, offset=offset)


def main() -> int:
    rows = []
    for name in ("tiny_burner", "multimesh", "room_fire_small", "room_fire"):
        smv = find(name)
        if smv is None:
            print(f"{name}: not found, skipped")
            continue
        case = open_case(smv)
        cells = int(np.prod(case.global_grid().shape))
        times = case.times("soot_density")
        t12 = min(12.0, float(times[len(times) // 2]))
        open_s = best_of(lambda smv=smv: open_case(smv))
        one_s = best_of(lambda case=case, t12=t12: case.read(t12))
        all_s = best_of(lambda case=case, times=times: [case.read(float(t)) for t in times], repeat=2)
        raw_s = best_of(lambda case=case, t12=t12: raw_read(case, t12))
        rows.append({"case": name, "cells": cells, "frames": len(times), "open_s": open_s,
                     "one_frame_s": one_s, "all_frames_s": all_s, "raw_read_one_frame_s": raw_s,
                     "us_per_cell_frame": 1e6 * one_s / cells})
    print(f"machine: {machine()}")
    print(f"{'case':16s} {'cells':>7s} {'frames':>6s} {'open s':>8s} {'1 frame s':>10s} {'all s':>8s} "
          f"{'raw 1 fr s':>10s} {'us/cell':>8s}")
    for r in rows:
        print(f"{r['case']:16s} {r['cells']:7d} {r['frames']:6d} {r['open_s']:8.4f} {r['one_frame_s']:10.4f} "
              f"{r['all_frames_s']:8.3f} {r['raw_read_one_frame_s']:10.4f} {r['us_per_cell_frame']:8.3f}")
    room = next((r for r in rows if r["case"] == "room_fire"), None) or next(
        (r for r in rows if r["case"] == "room_fire_small"), None)
    if room:
        total = room["open_s"] + room["one_frame_s"]
        print(f"\n{room['case']} at t = 12 s, five quantities (open + read): {total:.4f} s; thesis "
              f"precomputation {THESIS_ROOM_FIRE_S} s: {THESIS_ROOM_FIRE_S / total:.0f}x faster; "
              f"target 0.1 s: {'met' if total < 0.1 else 'NOT met'}")
        print(f"one frame against reading the same frame's bytes with numpy alone (baseline, same run): "
              f"{room['one_frame_s'] / room['raw_read_one_frame_s']:.2f}x")
    if len(rows) > 1:
        per_cell = [r["us_per_cell_frame"] for r in rows]
        print(f"time per cell and frame across cases: {min(per_cell):.3f}..{max(per_cell):.3f} us "
              "(linear in cells if roughly constant; small cases pay fixed overhead)")
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "import.json"), "w") as fh:
        json.dump({"machine": machine(), "date": time.strftime("%Y-%m-%d"), "runs": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
