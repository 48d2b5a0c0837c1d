"""The effect planner: time saved against the all-effects render, and the error it costs.

Run: `.venv/bin/python bench/bench_planner.py` (part of `make bench`). For every case in
../shared/fds_cases (the shipped ones without it) and several frames of room_fire, at
48x48: the all-effects render (the reference estimator: emission, every scattering
order, lamps, the whole grid) at the samples of the `final` plan, then the planner's
render for each preset; the time of each (the planner's own pilot renders included) and
its RMS (0-255) against the all-effects image and against the RTE reference (the same
estimator at 1024 spp, two halves, so its noise is known). The ratio of the two times is
measured in the same run. Writes bench/results/planner.json and docs/planner.md.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import Counter

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from machine import machine

from firesmoke_addon.demo import DEFAULT_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.pipeline.importer import framing_camera
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera, Marcher, render_halves
from firesmoke_addon.render.planner import PRESETS, Planner
from firesmoke_addon.render.scene import scene_from_frame

SHARED = os.path.join(ROOT, "..", "shared", "fds_cases")
SHIPPED = os.path.join(ROOT, "tests", "data", "fds")
SIZE = 48
MAX_SAMPLES = 256  # the all-effects render's samples: the final plan's, at most this
REFERENCE_SAMPLES = 1024
THESIS_SAMPLES = 2
# The room cases from the demo's camera (under the hot layer, the flame in view): from the
# importer's framing camera, outside the room, every view of the fire passes through the
# hot layer and even 1024 spp leave RMS 3-15 of noise.
CAMERAS = {"room_fire": DEFAULT_CAMERA, "room_fire_small": DEFAULT_CAMERA}
# The reference preset (RMS 0.5) asks for hundreds of samples of multiple scattering per
# frame (273 s on one room_fire frame here): it runs with a time budget, and its plans
# state the larger noise that leaves.
BENCH_PRESETS = ("preview", "final", "reference")
TIME_BUDGET_S = {"reference": 15.0}
MAX_SECONDS = 60.0  # plans the planner itself estimates to take longer are listed, not run


def cases():
    found = []
    for folder in (SHARED, SHIPPED):
        if not os.path.isdir(folder):
            continue
        for name in sorted(os.listdir(folder)):
            smv = os.path.join(folder, name, f"{name}.smv")
            if os.path.exists(smv) and name not in {c[0] for c in found}:
                found.append((name, smv))
    return found


def timed(scene, camera, samples, **settings):
    t = time.perf_counter()
    m = Marcher(scene, camera, **settings)
    m.render(samples, samples_per_pass=samples)
    return m.image(), time.perf_counter() - t


def main() -> int:
    records = []
    print(f"machine: {machine()}; {SIZE}x{SIZE}")
    for name, smv in cases():
        case = open_case(smv)
        times = case.times("temperature") if case.available("temperature") else case.times("soot_density")
        picks = [float(times[len(times) // 2])]
        if name == "room_fire":
            # Four frames once the fire has grown (at a third of the run the multiple
            # scattering of the all-effects reference alone takes minutes at 48x48).
            picks = [float(times[i]) for i in (len(times) // 2, 3 * len(times) // 5, 2 * len(times) // 3,
                                                4 * len(times) // 5)]
        for t_s in picks:
            frame = case.read(t_s)
            scene = scene_from_frame(frame)
            if name in CAMERAS:
                position, target = CAMERAS[name]["position"], CAMERAS[name]["look_at"]
            else:
                position, target = framing_camera(case, t_s)
            camera = Camera(position, target, 60.0, SIZE, SIZE)
            final = Planner().plan(scene, camera, budget="final")
            samples = min(final.samples, MAX_SAMPLES)
            everything, all_s = timed(scene, camera, samples, mode="reference", seed=99)
            halves = render_halves(scene, camera, REFERENCE_SAMPLES, mode="reference", samples_per_pass=256)
            rte = 0.5 * (halves[0] + halves[1])
            exposure = images.auto_exposure(rte)
            rte_noise = 0.5 * images.rms_255(halves[0], halves[1], exposure)
            all_rms = images.rms_255(everything, rte, exposure)  # the all-effects render's own noise
            # The thesis's own way to every effect (its multiple scattering, 5 directions), timed
            # at a few samples: its time is linear in them.
            _, thesis_s = timed(scene, camera, THESIS_SAMPLES, ms_directions=5)
            thesis_per_sample = thesis_s / THESIS_SAMPLES
            for preset in BENCH_PRESETS:
                t = time.perf_counter()
                plan = Planner().plan(scene, camera, budget=preset, max_seconds=TIME_BUDGET_S.get(preset))
                if plan.estimated_seconds > MAX_SECONDS:
                    print(f"{name:16s} t={t_s:5.1f} {preset:9s} {plan.samples:4d} spp: skipped, the plan would take "
                          f"about {plan.estimated_seconds:.0f} s", flush=True)
                    records.append({"case": name, "time_s": t_s, "preset": preset, "budget_rms": PRESETS[preset],
                                    "samples": plan.samples, "skipped": True,
                                    "estimated_seconds": plan.estimated_seconds,
                                    "decisions": [d.as_dict() for d in plan.decisions]})
                    continue
                img, _ = timed(plan.scene, camera, plan.samples, **plan.settings)
                seconds = time.perf_counter() - t
                rec = {"case": name, "time_s": t_s, "preset": preset, "budget_rms": PRESETS[preset],
                       "time_budget_s": TIME_BUDGET_S.get(preset),
                       "samples": plan.samples, "seconds": seconds, "pilot_seconds": plan.pilot_seconds,
                       "all_effects_seconds": all_s, "all_effects_samples": samples,
                       "speedup": all_s / seconds,
                       "mode": plan.settings["mode"],
                       "thesis_all_effects_seconds": thesis_per_sample * plan.samples,
                       "rms_vs_all_effects": images.rms_255(img, everything, exposure),
                       "all_effects_rms_vs_rte": all_rms,
                       "rms_vs_rte": images.rms_255(img, rte, exposure), "rte_noise_rms": rte_noise,
                       "estimated_rms": plan.estimated_error, "decisions": [d.as_dict() for d in plan.decisions]}
                records.append(rec)
                print(f"{name:16s} t={t_s:5.1f} {preset:9s} {plan.samples:4d} spp {seconds:6.2f} s "
                      f"{rec['mode']:9s} (all effects {all_s:6.2f} s at {samples} spp: {rec['speedup']:5.1f}x)  "
                      f"RMS vs all effects {rec['rms_vs_all_effects']:5.2f} (its noise {all_rms:5.2f}), "
                      f"vs RTE {rec['rms_vs_rte']:5.2f} (RTE noise {rte_noise:4.2f}), "
                      f"estimated {plan.estimated_error:5.2f}, budget {PRESETS[preset]}", flush=True)
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "planner.json"), "w") as fh:
        json.dump({"machine": machine(), "date": time.strftime("%Y-%m-%d"), "size": SIZE, "runs": records}, fh,
                  indent=1)
    write_report(records)
    return 0


def write_report(records) -> None:
    lines = ["# The effect planner: time saved, error spent", "",
             (f"Written by `bench/bench_planner.py` (`make bench`) on {time.strftime('%Y-%m-%d')}, on {machine()}. "
              f"{SIZE}x{SIZE} pixels; room_fire and room_fire_small from the demo's camera (under the hot layer, "
              "the flame in view), the others from the importer's camera. For each case and frame: the "
              "all-effects render (the reference estimator: emission, every scattering order, lamps, the whole "
              "grid, at the sample count of the `final` plan) and the planner's render for each preset, timed in "
              "the same run, the planner's own pilot renders included. Errors are RMS in 0-255 sRGB against the "
              "all-effects render, with that render's own noise beside it, and against the RTE reference (the "
              f"same estimator at {REFERENCE_SAMPLES} spp) with its noise. The budget is what the planner is "
              "allowed to add; what it estimated is the sum of its decisions' estimates. A plan in thesis mode "
              "(single scattering from fire lights) also carries the thesis model's own distance from the "
              "transfer equation, which its estimate does not count; the check below does."), "",
             ("| case | t (s) | preset (budget) | mode | spp | seconds | all effects s | speed-up | "
              "thesis all effects s | RMS vs all effects | all effects noise | RMS vs RTE ref | RTE ref noise | "
              "estimated | skipped |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        if r.get("skipped"):
            lines.append(f"| {r['case']} | {r['time_s']:g} | {r['preset']} ({r['budget_rms']:g}) | | {r['samples']} | "
                         f"not run: the planner estimates {r['estimated_seconds']:.0f} s | | | | | | | | | |")
            continue
        skipped = ", ".join(d["effect"] for d in r["decisions"]
                            if d["decision"].startswith(("off", "none", "cropped"))) or "-"
        lines.append(f"| {r['case']} | {r['time_s']:g} | {r['preset']} ({r['budget_rms']:g}"
                     f"{', ' + format(r['time_budget_s'], 'g') + ' s' if r.get('time_budget_s') else ''}) | "
                     f"{r['mode']} | {r['samples']} | {r['seconds']:.2f} | {r['all_effects_seconds']:.2f} | "
                     f"{r['speedup']:.1f}x | {r['thesis_all_effects_seconds']:.1f} | "
                     f"{r['rms_vs_all_effects']:.2f} | {r['all_effects_rms_vs_rte']:.2f} | "
                     f"{r['rms_vs_rte']:.2f} | {r['rte_noise_rms']:.2f} | {r['estimated_rms']:.2f} | {skipped} |")
    ran = [r for r in records if not r.get("skipped")]

    def allowed(r):  # the budget, or what the planner said it reaches when a time budget caps it
        return max(r["budget_rms"], r["estimated_rms"])

    within = sum(r["rms_vs_all_effects"] <= allowed(r) + r["all_effects_rms_vs_rte"] for r in ran)
    within_rte = sum(r["rms_vs_rte"] <= allowed(r) + r["rte_noise_rms"] for r in ran)
    capped = [r for r in ran if r["estimated_rms"] > r["budget_rms"]]
    mode_names = {"thesis": "thesis mode (single scattering)", "reference": "the reference estimator",
                  "cache": "the lighting cache", "cache_unbiased": "the cache corrected to the reference (unbiased)"}
    chosen = ", ".join(f"{mode_names.get(m, m)} in {n}" for m, n in
                       sorted(Counter(r["mode"] for r in ran).items(), key=lambda kv: -kv[1]))
    faster = [r for r in ran if r["speedup"] > 1]
    ratio = sum(r["thesis_all_effects_seconds"] for r in ran) / sum(r["seconds"] for r in ran)
    lines += ["", (f"Within budget against the all-effects render (RMS at most the budget plus that render's own "
                   f"noise): {within} of {len(ran)} runs. Against the RTE reference (at most the budget plus the "
                   f"reference's noise): {within_rte} of {len(ran)}. The reference preset runs with a time budget "
                   f"of {TIME_BUDGET_S['reference']:g} s; {len(capped)} plans could not reach their RMS in their "
                   "time, said so, and are held to the error they stated instead. "
                   f"{len(records) - len(ran)} plans not run because the planner estimated them above "
                   f"{MAX_SECONDS:.0f} s."),
              "", (f"Modes chosen (runs): {chosen}. The planner was faster than the "
                   f"all-effects render in {len(faster)} of {len(ran)} runs: where it drops scattering, crops the "
                   "grid or needs fewer samples. Where it keeps every effect its image is the all-effects render "
                   "plus the pilots' time, so its speed-up is below 1 by what planning costs. The thesis's own "
                   "way to every effect, its multiple scattering with 5 directions, would take the 'thesis all "
                   f"effects' column at the plan's samples (timed in the same run at {THESIS_SAMPLES} spp; time is "
                   f"linear in samples): {ratio:.0f} times the planner's time over all runs. That is the time "
                   "the planner's choice of an estimator of every order (the lighting cache or the reference estimator) "
                   "saves."), ""]
    with open(os.path.join(ROOT, "docs", "planner.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)
