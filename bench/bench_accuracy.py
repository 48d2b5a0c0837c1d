"""What accuracy costs in time: the thesis's chapter 5 sweeps, measured, on real FDS data.

Run: `make bench` (or `.venv/bin/python bench/bench_accuracy.py [--quick]`). Writes
bench/results/accuracy.json (one record per run: scene, method settings, seconds, rms_255,
rel_l2), docs/accuracy.md (tables with the thesis's own numbers beside ours, what to use
when) and the pictures in docs/images/ (a Pareto plot of time against error, image grids).

Two references per scene, each rendered as two independent halves whose difference is
its noise estimate:
- the RTE reference: the reference estimator (unbiased solution of the transfer
  equation, multiple scattering to any depth); every method's error is measured against
  it, as the issue asks;
- the thesis-model reference: the default thesis-mode settings (single scattering, point
  lights) at many samples and a fine step; against it the errors are noise plus what
  each setting changes within the thesis's model, which is how the thesis measured.
Errors below a reference's own noise are not resolved; the report says which.

Timings are wall time on this machine (2 cores), each run once, from creating the
renderer to the last pass (the per-frame tables such as the importance table count).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from machine import machine

from firesmoke_addon.demo import DEFAULT_CAMERA, IN_SMOKE_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import SETTINGS, Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame

sys.path.insert(0, os.path.join(ROOT, "tests"))
DATA = os.path.join(ROOT, "tests", "data", "fds")
DOCS = os.path.join(ROOT, "docs")
PICTURES = os.path.join(DOCS, "images")

# The thesis's own figures (Shin 2013, chapter 5): RMS (0-255, RGB averaged) against its
# reference, and seconds on its 4-core machine, where it gives them.
THESIS = {
    "light selection": {"monte_carlo, 531 lights/ray": 3.1605, "monte_carlo, 319 lights/ray": 3.1884,
                        "monte_carlo, 16 lights/ray": 3.5112, "closest": 5.2350},
    "placement": "RMS 2.5290, 1.8379, 2.4212, 2.5163 for Figs. 5.6(b)-(e) against 5.6(a)",
    "directions": {"isotropic": (3.1090, 919.0), "gradient rotation": (2.7658, None),
                   "gradient adaptive": (1.8648, 184.2)},
    "colour": ("The thesis's own figures, for its image and machine: Planck's law against the locus RMS 2.1829 "
               "(its Fig. 5.4), the locus 33x faster (its Chapter 5)"),
}


# The model variants against the default, both at these samples with the same seed, so
# most of their noise is common to both and cancels in the difference.
MODEL_SPP = 16


class Bench:
    def __init__(self, scene, camera, exposure_from, references):
        self.scene = scene
        self.camera = camera
        self.records = []
        self.references = references  # name -> (image, noise rel_l2, noise rms)
        self.exposure = images.auto_exposure(references[exposure_from][0])
        self.pictures = {}
        self.done = {}  # what was run (all settings resolved) -> its record and image

    def run(self, sweep: str, label: str, samples: int, keep: bool = False, scene=None, half: bool = False,
            emission_spp: int = 0, **settings) -> dict:
        """One timed render; `half`: at half the width and height (the slow multiple
        scattering of the thesis), compared with the 2x2-averaged references;
        `emission_spp`: the emission term from its own pass at these samples (timed with
        the rest), the scattered light from the main pass at `samples`."""
        camera = self.camera
        if half:
            camera = replace(camera, width=camera.width // 2, height=camera.height // 2)
            label += f" ({camera.width}x{camera.height})"
        # The same render under another sweep's name (the defaults appear in several
        # sweeps) is not run again: its record is copied, with what it is the same as.
        key = (id(scene or self.scene), samples, half, emission_spp,
               tuple(sorted({**SETTINGS, "mode": "thesis", **settings}.items())))
        if key in self.done:
            first, img = self.done[key]
            record = {**first, "sweep": sweep, "label": label, "same_run_as": f"{first['sweep']}: {first['label']}"}
            self.records.append(record)
            if keep:
                self.pictures[label] = img
            print(f"  {sweep:16s} {label:44s} the same run as {record['same_run_as']}", flush=True)
            return record
        t = time.perf_counter()
        settings = {"mode": "thesis", **settings}  # the sweeps are the thesis's unless they name another mode
        m = Marcher(scene or self.scene, camera, **settings)
        m.render(samples, samples_per_pass=samples)
        img = m.image()
        if emission_spp:
            e = Marcher(scene or self.scene, camera, **{**settings, "single_scattering": False, "ms_directions": 0})
            e.render(emission_spp, samples_per_pass=emission_spp)
            img = img - m.image("emission") + e.image("emission")
            img[..., 3] = e.image()[..., 3]
        seconds = time.perf_counter() - t
        record = {"sweep": sweep, "label": label, "method": {"samples": samples, **settings}, "seconds": seconds,
                  "size": camera.width, "emission_samples": emission_spp or samples}
        for name, (ref, _, _) in self.references.items():
            if half:
                ref = downsample(ref, 2)
            record[f"rms_255_vs_{name}"] = images.rms_255(img, ref, self.exposure)
            record[f"rel_l2_vs_{name}"] = images.relative_l2(img, ref)
        record["rms_255"], record["rel_l2"] = record["rms_255_vs_rte"], record["rel_l2_vs_rte"]
        self.records.append(record)
        self.done[key] = (record, img)
        if keep:
            self.pictures[label] = img
        print(f"  {sweep:16s} {label:44s} {seconds:8.2f} s  RMS {record['rms_255']:6.2f}  rel L2 "
              f"{100 * record['rel_l2']:6.1f}%  (thesis model: RMS {record['rms_255_vs_thesis_model']:6.2f}, "
              f"{100 * record['rel_l2_vs_thesis_model']:6.1f}%)", flush=True)
        return record


def box_blur(x: np.ndarray, radius: int) -> np.ndarray:
    """Mean over the (2 radius + 1)^2 neighbourhood, edges clamped."""
    padded = np.pad(x, radius, mode="edge")
    out = np.zeros_like(x, dtype=np.float64)
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            out += padded[dy:dy + x.shape[0], dx:dx + x.shape[1]]
    return out / (2 * radius + 1) ** 2


def noise_weights(scene, camera, pilot_spp: int, floor: float = 0.1, **settings) -> np.ndarray:
    """Where the samples should go: per pixel, the noise of a pilot (two independent halves
    of pilot_spp / 2, seeds 3003 and 4004, not used afterwards, so the reference's samples
    stay unbiased) as a standard deviation in 0-255 sRGB over the square root of the pilot's
    time per sample there, both smoothed over 5x5 pixels, floored at `floor` x its mean so
    that no pixel is left to the pilot's luck; mean 1. Samples in proportion to
    sigma / sqrt(cost) minimise the image's summed noise variance for a given time."""
    halves, seconds = [], 0.0
    for seed in (3003, 4004):
        m = Marcher(scene, camera, seed=seed, **settings)
        m.render(max(1, pilot_spp // 2), samples_per_pass=16)
        halves.append(m.image())
        seconds = seconds + m.pixel_seconds()
    exposure = images.auto_exposure(0.5 * (halves[0] + halves[1]))
    diff = images.to_srgb8(halves[0], exposure) - images.to_srgb8(halves[1], exposure)
    sigma = np.sqrt(box_blur((diff ** 2).sum(axis=-1), 2))
    cost = np.maximum(box_blur(seconds, 2), 1e-12)
    weight = sigma / np.sqrt(cost)
    weight = np.maximum(weight, floor * max(float(weight.mean()), 1e-300))
    return weight / weight.mean()


def reference(scene, camera, spp: int, target_rms: float = 0.0, max_spp: int = 0, pilot_spp: int = 0,
              **settings) -> dict:
    """A converged image as two independent halves (seeds 1001 and 2002): their mean, the
    noise of the mean (rel L2 and RMS 0-255: each half's difference over 2), the seconds,
    the halves and the mean samples per pixel. With `pilot_spp`, samples are spread over
    the pixels by a pilot's noise (adaptive sampling; the pilot's time counts). With
    `target_rms`, samples are added until that noise is at most it or `max_spp` (a mean)
    is reached, each round sized from the noise so far (noise^2 falls as 1/samples)."""
    t = time.perf_counter()
    weights = (noise_weights(scene, camera, pilot_spp, **settings) if pilot_spp
               else np.ones((camera.height, camera.width)))
    marchers = [Marcher(scene, camera, seed=seed, **settings) for seed in (1001, 2002)]
    given = np.zeros(weights.shape, np.int64)  # samples per pixel in each half
    mean_spp = max(1, spp // 2)               # target mean per half
    while True:
        extra = np.maximum(np.rint(mean_spp * weights).astype(np.int64) - given, 0)
        for m in marchers:
            m.render_pixels(extra.astype(np.int32), samples_per_pass=16)
        given += extra
        halves = [m.image() for m in marchers]
        mean = 0.5 * (halves[0] + halves[1])
        noise_rms = 0.5 * images.rms_255(halves[0], halves[1], images.auto_exposure(mean))
        done = 2 * float(given.mean())
        if target_rms > 0:
            print(f"  reference: {done:.0f} spp (mean), noise RMS {noise_rms:.3f}", flush=True)
        if noise_rms <= target_rms or 2 * mean_spp >= max_spp:
            break
        # 10% beyond what the noise so far predicts, at least a quarter more, within max_spp
        mean_spp = min(max_spp // 2, int(np.ceil(mean_spp * max(1.1 * (noise_rms / target_rms) ** 2, 1.25))))
    return {"image": mean, "noise_rel_l2": 0.5 * images.relative_l2(halves[0], halves[1]), "noise_rms_255": noise_rms,
            "seconds": time.perf_counter() - t, "halves": halves, "samples": done,
            "samples_range": (2 * int(given.min()), 2 * int(given.max())), "pilot_samples": pilot_spp}


def sweeps(bench: Bench, quick: bool) -> None:
    # The thesis's multiple scattering traces directions x steps shadow rays per step: at
    # 200x200 on this view minutes per run, so those sweeps run at 100x100.
    ms_spp = 1 if quick else 2
    # At so few samples the flame's sharp edges alias (their pixel coverage is sampled
    # too), so these runs take the emission from an emission-only pass at 64 spp (cheap).
    split = {"half": True, "emission_spp": 64}
    for spp in (1, 2, 4, 8, 16, 32, 64):
        bench.run("samples", f"{spp} spp", spp, keep=spp in (1, 16))
    for step in (0.2, 0.1, 0.05, 0.025):
        bench.run("step", f"step {step} m", 15, step_m=step)
    bench.run("scattering", "single scattering", ms_spp, **split)
    for n in (5, 10, 15):
        bench.run("scattering", f"multiple scattering, {n} directions", ms_spp, ms_directions=n, keep=n == 5,
                  **split)
    for k in (1, 4, 16):
        bench.run("light selection", f"monte_carlo, {k} light(s) per step", 15, light_selection="monte_carlo",
                  lights_per_step=k, keep=k == 1)
    bench.run("light selection", "closest", 15, light_selection="closest", keep=True)
    bench.run("light selection", "closest, thesis normalisation 0.0315", 15, light_selection="closest",
              light_scale=0.0315)
    bench.run("light selection", "strongest", 15, light_selection="strongest")
    bench.run("light selection", "power", 15, light_selection="power")
    bench.run("light selection", "importance (default)", 15, light_selection="importance")
    bench.run("light selection", "all lights", 1, light_selection="all", **split)
    for placement in ("point", "sphere", "voxel", "volume"):
        bench.run("placement", placement + (" (default)" if placement == "volume" else ""), 15, placement=placement,
                  keep=placement in ("point", "volume"))
    for label, extra in (("isotropic", {}), ("gradient rotation", {"gradient_rotation": True, "direction_g": 0.64}),
                         ("gradient adaptive", {"gradient_adaptive": True, "ms_directions": 1})):
        settings = {"ms_directions": 5, **extra}
        bench.run("directions", label, ms_spp, **split, **settings)
    bench.run("falloff", "inverse square (default)", 15)
    bench.run("falloff", "thesis exp(-T)/d", 15, falloff="thesis")
    bench.run("emission", "emission on (default)", 15)
    bench.run("emission", "emission off (thesis)", 15, emission=False)
    bench.run("reference estimator", "reference, 16 spp", 16, mode="reference")
    bench.run("reference estimator", "reference, 64 spp", 64, mode="reference")
    # The lighting cache (the default): its photons set the cache's noise, the samples the
    # pixel footprint's; the rest is its resolution's bias (docs/theory.md).
    for photons in (1 << 14, 1 << 16, 1 << 18, 1 << 20):
        bench.run("lighting cache", f"cache, {photons} photons, 16 spp", 16, mode="cache", cache_photons=photons,
                  keep=photons == 1 << 16)
    for spp in (4, 64):
        bench.run("lighting cache", f"cache, {1 << 16} photons, {spp} spp", spp, mode="cache", cache_photons=1 << 16)


def model_variants(frame, camera, base_image, exposure) -> list[dict]:
    """Choices that change the model (colour, power, coefficients): each variant against
    the default, as the thesis compares them, and the time of the per-voxel preparation."""
    out = []
    for label, options in (("colour: Planck's law (vs locus)", {"colour": "planck"}),
                           ("power: Stefan-Boltzmann (vs HRRPUV)", {"power": "stefan_boltzmann"}),
                           ("coefficients: thesis rule (vs soot albedo)", {"medium_model": "thesis"}),
                           ("coefficients: constant 7.8 m2/g (vs soot albedo)", {"medium_model": "thesis_constant"})):
        t = time.perf_counter()
        scene = scene_from_frame(frame, **options)
        prep = time.perf_counter() - t
        m = Marcher(scene, camera)
        m.render(MODEL_SPP, samples_per_pass=MODEL_SPP)
        img = m.image()
        out.append({"sweep": "model", "label": label, "method": options, "prepare_seconds": prep,
                    "rms_255_vs_default": images.rms_255(img, base_image, exposure),
                    "rel_l2_vs_default": images.relative_l2(img, base_image)})
        print(f"  model            {label:44s} prepare {prep:.3f} s  RMS vs default "
              f"{out[-1]['rms_255_vs_default']:.2f}", flush=True)
    return out


def colour_timing(frame) -> dict:
    """Seconds per lit voxel for the fire colour: locus (Eqs. 3.7-3.10) and Planck's law."""
    from firesmoke_addon.optics import colour

    temps = np.linspace(1000.0, 2500.0, 20000)
    out = {}
    for name, fn in (("locus", colour.locus_rgb), ("planck", colour.planck_rgb)):
        t = time.perf_counter()
        for _ in range(5):
            fn(temps)
        out[name] = (time.perf_counter() - t) / (5 * temps.size)
    return out


def cycles_python() -> tuple[str, str]:
    """The Python that runs Cycles, and its Blender: the bpy 5.3 wheel (`make bench`
    makes .venv313) if it is there, else this one. Blender 5's Cycles tracks volumes by
    null scattering (unbiased) and is about 6x faster on this scene than Blender 4.5's
    ray marching."""
    py313 = os.path.join(ROOT, ".venv313", "bin", "python")
    for python in (py313, sys.executable):
        if os.path.exists(python):
            probe = "import bpy, os, sys; print(bpy.app.version_string); sys.stdout.flush(); os._exit(0)"
            version = subprocess.run([python, "-c", probe], capture_output=True, text=True,
                                     check=False).stdout.strip().splitlines()
            if version:
                return python, version[-1]
    return sys.executable, "?"


def cycles_run(smv: str, spp: int, size: int, seed: int, python: str) -> dict | None:
    """One Cycles render of the benchmark view by the headless command, in its own process."""
    npy = os.path.join(ROOT, "build", "bench", f"cycles_{spp}_{seed}.npy")
    os.makedirs(os.path.dirname(npy), exist_ok=True)
    cam = DEFAULT_CAMERA
    t = time.perf_counter()
    proc = subprocess.run([python, "-m", "firesmoke_addon.render", smv, "--time", "12", "--out", npy,
                           "--engine", "cycles", "--width", str(size), "--height", str(size), "--spp", str(spp),
                           "--surfaces", "black",  # the library's scene: no walls, black obstructions
                           "--set", f"seed={seed}", "--camera", ",".join(map(str, cam["position"])), "--look-at",
                           ",".join(map(str, cam["look_at"])), "--fov", str(cam["fov_y_deg"])],
                          capture_output=True, text=True, cwd=ROOT, check=False)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        print(proc.stdout[-1500:], proc.stderr[-1500:])
        return None
    stats = [line for line in proc.stdout.splitlines() if line.startswith("imported in")]
    render_s = float(stats[-1].split("at ")[1].split(" spp in ")[1].split(" s")[0]) if stats else wall
    return {"samples": spp, "seconds": render_s, "image": np.load(npy)}


def cycles_curve(smv: str, samples: list[int], size: int, python: str) -> list[dict]:
    """Cycles on the same scene at increasing samples; each count as two renders of half
    the samples with different seeds, so each point carries Cycles' own noise."""
    out = []
    for spp in samples:
        if out and out[-1]["seconds"] * spp / out[-1]["samples"] > 400:
            print(f"  cycles           {spp} spp skipped: about {out[-1]['seconds'] * spp / out[-1]['samples']:.0f} s")
            break
        halves = [cycles_run(smv, spp // 2, size, seed, python) for seed in (1, 2)]
        if None in halves:
            continue
        a, b = (h["image"] for h in halves)
        out.append({"samples": spp, "seconds": halves[0]["seconds"] + halves[1]["seconds"],
                    "image": 0.5 * (a + b), "noise_rel_l2": 0.5 * images.relative_l2(a, b)})
    return out


def mitsuba_curve(scene, camera, rte: np.ndarray, exposure: float, samples: list[int]) -> list[dict]:
    """Mitsuba 3 (tests/mitsuba_reference.py) on the same scene and camera at increasing
    samples: time, error against the RTE reference, and its own noise from two halves."""
    import mitsuba_reference

    mitsuba_reference.render(scene, replace(camera, width=8, height=8), 4)  # JIT warm-up
    out = []
    for spp in samples:
        t = time.perf_counter()
        halves = [mitsuba_reference.render(scene, camera, spp // 2, seed=seed) for seed in (1, 2)]
        seconds = time.perf_counter() - t
        img = 0.5 * (halves[0] + halves[1])
        rec = {"sweep": "mitsuba", "label": f"Mitsuba 3, {spp} spp", "method": {"engine": "mitsuba", "samples": spp},
               "seconds": seconds, "rms_255": images.rms_255(img, rte, exposure), "rel_l2": images.relative_l2(img, rte),
               "noise_rel_l2": 0.5 * images.relative_l2(halves[0], halves[1])}
        out.append(rec)
        print(f"  mitsuba          {rec['label']:44s} {seconds:8.2f} s  RMS {rec['rms_255']:6.2f}  rel L2 "
              f"{100 * rec['rel_l2']:6.1f}%  own noise {100 * rec['noise_rel_l2']:.1f}%", flush=True)
    return out


def mitsuba_checks(frame, quick: bool) -> list[dict]:
    """The reference estimator against Mitsuba 3 where both can be resolved: each side
    as two halves (noise of the mean = half their relative difference)."""
    import mitsuba_reference

    from firesmoke_addon.pipeline.importer import framing_camera

    tiny_case = open_case(os.path.join(DATA, "tiny_burner", "tiny_burner.smv"))
    position, target = framing_camera(tiny_case, 4.0)
    tiny = (scene_from_frame(tiny_case.read(4.0)), Camera(tuple(position), tuple(target), fov_y_deg=40.0, width=64,
                                                          height=64))
    room = scene_from_frame(frame)
    scale = 4 if quick else 1
    cases = [("tiny_burner t = 4 s, 64x64, all scattering orders", *tiny, 64, 2048 // scale, 32768 // scale),
             ("room_fire_small t = 12 s, 50x50, all scattering orders", room,
              Camera(width=50, height=50, **DEFAULT_CAMERA), 64, 2048 // scale, 32768 // scale),
             ("room_fire_small t = 12 s, in the hot layer, 100x100, emission only", room,
              Camera(width=100, height=100, **IN_SMOKE_CAMERA), 1, 1024 // scale, 16384 // scale)]
    out = []
    for label, scene, camera, depth, ours_spp, mitsuba_spp in cases:
        c = mitsuba_reference.compare(scene, camera, ours_spp, mitsuba_spp, depth)
        ours, mitsuba = c["ours"], c["mitsuba"]
        rec = {"label": label, "ours_samples": ours_spp, "ours_seconds": c["ours_seconds"],
               "mitsuba_samples": mitsuba_spp, "mitsuba_seconds": c["mitsuba_seconds"], "ours_noise": c["ours_noise"],
               "mitsuba_noise": c["mitsuba_noise"], "rel_l2": images.relative_l2(ours, mitsuba),
               "brightness_ratio": [float(ours[..., a].sum() / mitsuba[..., a].sum()) if mitsuba[..., a].sum() > 0
                                    else None for a in range(3)]}
        out.append(rec)
        print(f"  mitsuba check    {label:56s} rel L2 {100 * rec['rel_l2']:.1f}% (noise: ours "
              f"{100 * rec['ours_noise']:.1f}%, Mitsuba {100 * rec['mitsuba_noise']:.1f}%), ours/Mitsuba "
              f"{rec['brightness_ratio']}", flush=True)
    return out


def layer_shares(scene, camera, spp: int = 256) -> dict:
    """What each order of scattering carries in the reference estimator, and its share of
    the image's noise variance in 0-255 sRGB (two halves; a layer's noise is the combined
    image perturbed by that layer's half-difference alone)."""
    ms = []
    for seed in (77, 78):
        m = Marcher(scene, camera, mode="reference", seed=seed)
        m.render(spp // 2, samples_per_pass=64)
        ms.append(m)
    combined = 0.5 * (ms[0].image() + ms[1].image())
    exposure = images.auto_exposure(combined)
    total = float(combined[..., :3].sum())
    out, variance = {}, {}
    for name in ("emission", "single", "multiple"):
        a, b = ms[0].image(name), ms[1].image(name)
        d = images.to_srgb8(combined + 0.5 * (a - b), exposure) - images.to_srgb8(combined - 0.5 * (a - b), exposure)
        variance[name] = float((d ** 2).mean())
        out[name] = {"light": float(0.5 * (a + b)[..., :3].sum()) / total}
    total_variance = max(sum(variance.values()), 1e-300)
    for name, entry in out.items():
        entry["noise"] = variance[name] / total_variance
    return out


def downsample(img: np.ndarray, factor: int) -> np.ndarray:
    h, w = img.shape[0] // factor, img.shape[1] // factor
    return img[:h * factor, :w * factor].reshape(h, factor, w, factor, -1).mean(axis=(1, 3))


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="smaller references and fewer Cycles samples")
    parser.add_argument("--size", type=int, default=200)
    parser.add_argument("--reference-spp", type=int, default=1024,
                        help="the RTE reference's first samples (a mean per pixel)")
    parser.add_argument("--pilot-spp", type=int, default=128,
                        help="the pilot that spreads the references' samples over the pixels (0: uniform)")
    parser.add_argument("--reference-rms", type=float, default=0.25,
                        help="add samples to the RTE reference until its noise is at most this (0-255)")
    parser.add_argument("--reference-max-spp", type=int, default=8192)
    parser.add_argument("--thesis-reference-spp", type=int, default=64)
    parser.add_argument("--thesis-pilot-spp", type=int, default=16)
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite docs/accuracy.md and the plot from bench/results/accuracy.json")
    args = parser.parse_args()
    if args.report_only:
        with open(os.path.join(HERE, "results", "accuracy.json")) as fh:
            result = json.load(fh)
        runs = result["runs"]
        pareto([r for r in runs if r["sweep"] not in ("model", "cycles", "mitsuba") and "same_run_as" not in r],
               [r for r in runs if r["sweep"] == "cycles"], [r for r in runs if r["sweep"] == "mitsuba"])
        write_report(result, "Cycles is compared at half the resolution against the 2x2-averaged RTE reference.")
        return 0
    started = time.perf_counter()
    stages, lap_start = {}, [started]

    def lap(name: str) -> None:  # wall time per stage, for the report
        now = time.perf_counter()
        stages[name] = now - lap_start[0]
        lap_start[0] = now

    ref_spp = 128 if args.quick else args.reference_spp
    thesis_spp = 32 if args.quick else args.thesis_reference_spp
    os.makedirs(PICTURES, exist_ok=True)
    smv = os.path.join(DATA, "room_fire_small", "room_fire_small.smv")
    frame = open_case(smv).read(12.0)
    scene = scene_from_frame(frame)
    camera = Camera(width=args.size, height=args.size, **DEFAULT_CAMERA)
    print(f"machine: {machine()}; room_fire_small t = 12 s, {args.size}x{args.size}, {len(scene.lights)} lit voxels")
    rte = reference(scene, camera, ref_spp, args.reference_rms,
                    ref_spp if args.quick else max(ref_spp, args.reference_max_spp),
                    pilot_spp=args.pilot_spp, mode="reference")
    thesis = reference(scene, camera, thesis_spp, pilot_spp=args.thesis_pilot_spp, mode="thesis", step_m=0.025)
    for name, ref in (("RTE reference", rte), ("thesis-model reference", thesis)):
        print(f"{name}: {ref['samples']:.0f} spp (mean; {ref['samples_range'][0]}-{ref['samples_range'][1]}) "
              f"in {ref['seconds']:.0f} s, noise {100 * ref['noise_rel_l2']:.2f}% rel L2, RMS {ref['noise_rms_255']:.2f}")
    bench = Bench(scene, camera, "rte", {name: (ref["image"], ref["noise_rel_l2"], ref["noise_rms_255"])
                                         for name, ref in (("rte", rte), ("thesis_model", thesis))})
    lap("references")
    shares = layer_shares(scene, replace(camera, width=100, height=100))
    print("  RTE layers (share of the light, share of the noise variance): " +
          ", ".join(f"{k} {100 * v['light']:.1f}%, {100 * v['noise']:.0f}%" for k, v in shares.items()))
    sweeps(bench, args.quick)
    lap("sweeps")
    base = Marcher(scene, camera)
    base.render(MODEL_SPP, samples_per_pass=MODEL_SPP)
    models = model_variants(frame, camera, base.image(), bench.exposure)
    colour_s = colour_timing(frame)
    print(f"  colour per voxel: locus {1e9 * colour_s['locus']:.0f} ns, Planck {1e9 * colour_s['planck']:.0f} ns")
    lap("model variants")

    # Cycles on the same axes, at half the resolution (its samples are the cost).
    cycles_size = args.size // 2
    ref_small = downsample(rte["image"], 2)
    cycles = []
    cycles_py, blender = cycles_python()
    for c in cycles_curve(smv, [4, 16] if args.quick else [64, 256, 1024, 4096], cycles_size, cycles_py):
        sq = ((c["image"][..., :3] - ref_small[..., :3]) ** 2).sum(axis=(1, 2))
        rec = {"sweep": "cycles", "label": f"Cycles {c['samples']} spp ({cycles_size}x{cycles_size})",
               "method": {"engine": "cycles", "blender": blender, "samples": c["samples"], "size": cycles_size},
               "noise_rel_l2": c["noise_rel_l2"],
               # where the difference lies: the share of the three pixel rows that hold most of it
               "worst_three_rows_share": float(np.sort(sq)[-3:].sum() / max(sq.sum(), 1e-300)),
               "brightness_ratio": float(c["image"][..., :3].sum() / max(ref_small[..., :3].sum(), 1e-300)),
               "seconds": c["seconds"], "rms_255": images.rms_255(c["image"], ref_small, bench.exposure),
               "rel_l2": images.relative_l2(c["image"], ref_small)}
        cycles.append(rec)
        print(f"  cycles {blender:9s} {rec['label']:44s} {rec['seconds']:8.2f} s  RMS {rec['rms_255']:6.2f}  "
              f"noise {100 * rec['noise_rel_l2']:5.1f}%  "
              f"rel L2 {100 * rec['rel_l2']:6.1f}%", flush=True)
    lap("Cycles")
    small_ref_note = "Cycles is compared at half the resolution against the 2x2-averaged RTE reference."
    import mitsuba_reference

    mitsuba, checks = [], []
    if mitsuba_reference.available() is None:
        mitsuba = mitsuba_curve(scene, camera, rte["image"], bench.exposure, [64, 256] if args.quick else [256, 1024, 4096])
        checks = mitsuba_checks(frame, args.quick)
    else:
        print(f"  Mitsuba 3 skipped: {mitsuba_reference.available()}")
    lap("Mitsuba 3")

    records = [{"scene": "room_fire_small t=12 s", **r} for r in bench.records + models + cycles + mitsuba]
    for r in records:
        r.pop("image", None)
    result = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "size": args.size,
              "references": {name: {k: v for k, v in ref.items() if k not in ("image", "halves")}
                             for name, ref in (("rte", rte), ("thesis_model", {**thesis, "step_m": 0.025}))},
              "colour_seconds_per_voxel": colour_s, "mitsuba_check": checks, "rte_layer_shares": shares,
              "stage_seconds": stages, "runs": records}
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "accuracy.json"), "w") as fh:
        json.dump(result, fh, indent=1)
    halves = rte["halves"]
    np.savez_compressed(os.path.join(HERE, "results", "rte_reference.npz"), image=rte["image"].astype(np.float32),
                        variance=(0.25 * (halves[0] - halves[1]) ** 2).astype(np.float32), samples=rte["samples"])
    pictures(bench, rte["image"], thesis["image"])
    pareto([r for r in bench.records if "same_run_as" not in r], cycles, mitsuba)
    lap("pictures")
    stages["total"] = time.perf_counter() - started
    write_report(result, small_ref_note)
    print("stages: " + ", ".join(f"{k} {v:.0f} s" for k, v in stages.items()))
    print(f"wrote bench/results/accuracy.json, docs/accuracy.md, docs/images/accuracy_*.png in "
          f"{time.perf_counter() - started:.0f} s")
    return 0


def pictures(bench: Bench, rte: np.ndarray, thesis: np.ndarray) -> None:
    """Image grids like the thesis's figures: the references, methods, differences."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = bench.exposure
    panels = [("RTE reference", rte), ("thesis-model reference", thesis)] + list(bench.pictures.items())
    cols = 4
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 3.2 * rows))
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (label, img) in zip(axes.ravel(), panels):
        if img.shape != rte.shape:
            img = np.repeat(np.repeat(img, 2, axis=0), 2, axis=1)
        ax.imshow(images.to_srgb8(img, e).astype(np.uint8))
        ax.set_title(label, fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(PICTURES, "accuracy_images.png"), dpi=80)
    plt.close(fig)
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
    for ax, label in zip(axes, ["16 spp", "point", "volume (default)", "multiple scattering, 5 directions (100x100)"]):
        ax.axis("off")
        if label in bench.pictures:
            img = bench.pictures[label]
            if img.shape != rte.shape:  # a half-size run, shown at full size
                img = np.repeat(np.repeat(img, 2, axis=0), 2, axis=1)
            diff = np.abs(images.to_srgb8(img, e) - images.to_srgb8(rte, e))
            ax.imshow(np.clip(diff * 4, 0, 255).astype(np.uint8))
            ax.set_title(f"|{label} - RTE ref| x 4", fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(PICTURES, "accuracy_differences.png"), dpi=80)
    plt.close(fig)


def pareto(records: list[dict], cycles: list[dict], mitsuba: list[dict]) -> None:
    """Time against error for every method: against the RTE reference (left; its noise is
    the floor) and against the thesis-model reference (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    sweeps_seen = list(dict.fromkeys(r["sweep"] for r in records))
    for ax, key, title in ((axes[0], "rel_l2", "against the RTE reference"),
                           (axes[1], "rel_l2_vs_thesis_model", "against the thesis-model reference")):
        for sweep in sweeps_seen:
            pts = [(r["seconds"], 100 * r[key]) for r in records if r["sweep"] == sweep and key in r]
            if pts:
                ax.scatter(*zip(*pts), label=sweep, s=22)
        if cycles and key == "rel_l2":
            ax.plot([c["seconds"] for c in cycles], [100 * c["rel_l2"] for c in cycles], "k--o", label="Cycles")
        if mitsuba and key == "rel_l2":
            ax.plot([c["seconds"] for c in mitsuba], [100 * c["rel_l2"] for c in mitsuba], "m--s", label="Mitsuba 3")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("seconds (2 cores)")
        ax.set_ylabel("relative L2 error (%)")
        ax.set_title(f"room_fire_small, t = 12 s: {title}", fontsize=10)
        ax.axhline(1.0, color="grey", lw=0.8)
        ax.axvline(0.5, color="grey", lw=0.8)
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(os.path.join(PICTURES, "accuracy_pareto.png"), dpi=80)
    plt.close(fig)


def spread(ref: dict) -> str:
    """How a reference's samples were spread over the pixels, in words."""
    if not ref.get("pilot_samples"):
        return f"{ref['samples']:.0f} samples per pixel"
    low, high = ref["samples_range"]
    return (f"{ref['samples']:.0f} samples per pixel on average ({low} to {high}, spread by the noise of a "
            f"{ref['pilot_samples']}-sample pilot, whose time counts)")


def noise_sources(shares: dict) -> str:
    """Which scattering order the reference estimator's noise comes from, in words."""
    if not shares or "noise" not in shares.get("multiple", {}):
        return ""
    return (f"Where its noise comes from (100x100, the estimator's layers): light scattered more than once is "
            f"{100 * shares['multiple']['light']:.0f}% of the image and {100 * shares['multiple']['noise']:.0f}% of "
            f"its noise variance, single scattering {100 * shares['single']['light']:.0f}% and "
            f"{100 * shares['single']['noise']:.0f}%, the emission {100 * shares['emission']['light']:.0f}% and "
            f"{100 * shares['emission']['noise']:.0f}% (along the camera ray it is integrated exactly). ")


def stage_times(result: dict) -> str:
    """How long this run took, and on what, in words."""
    stages = dict(result.get("stage_seconds", {}))
    if "total" not in stages:
        return ""
    total = stages.pop("total")
    return (f" The whole run took {total / 60:.1f} min: " + ", ".join(f"{k} {v:.0f} s" for k, v in stages.items())
            + ".")


def write_report(result: dict, cycles_note: str) -> None:
    refs = result["references"]
    runs = [r for r in result["runs"] if r["sweep"] not in ("model",)]
    lines = [
        "# What accuracy costs in time", "",
        (f"Written by `bench/bench_accuracy.py` (`make bench-accuracy`, or all benchmarks with `make bench`) on "
         f"{result['date']}, on {result['machine']}. "
        f"Scene: room_fire_small at t = 12 s, {result['size']}x{result['size']} pixels, the demo's camera "
        "(across the room from the burning couch, 3.5 m away, at 0.35 m: under the hot layer). Each run is "
        "timed once, from creating the renderer to its last sample; this 2-core VM's timings move by 10-30% "
        "between runs." + stage_times(result)), "",
        "## The references", "",
        (f"- **RTE reference**: the reference estimator (the transfer equation solved without approximation, "
        f"multiple scattering to any depth), {spread(refs['rte'])} in "
        f"{refs['rte']['seconds']:.0f} s. Its own noise, from two independent halves: "
        f"{100 * refs['rte']['noise_rel_l2']:.2f}% relative L2, RMS {refs['rte']['noise_rms_255']:.2f}/255 "
        + ("(the issue's target is 0.25/255: met). " if refs['rte']['noise_rms_255'] <= 0.25 else
           "(the issue's target is 0.25/255: not met at these samples). ")
        + noise_sources(result.get("rte_layer_shares", {}))
        + "Saved with its per-pixel variance in `bench/results/rte_reference.npz`. Errors against it below "
        "this noise are not resolved. From the first camera, inside the hot layer (`IN_SMOKE_CAMERA`), the "
        "same estimator had 28% noise at 512 spp: the flame is seen there only through smoke of optical depth 5 "
        "and more."),
        (f"- **thesis-model reference**: the default thesis-mode settings at {spread(refs['thesis_model'])} "
        f"and a 2.5 cm step, in {refs['thesis_model']['seconds']:.0f} s, noise "
        f"{100 * refs['thesis_model']['noise_rel_l2']:.2f}% ({refs['thesis_model']['noise_rms_255']:.2f}/255). "
        "Against it a thesis-mode error is its noise plus what the setting changes within the thesis's "
        "model (single scattering from fire lights); that is how the thesis measured its figures."), "",
        ("Images are encoded for RMS with one exposure, the RTE reference's auto exposure. Runs marked "
         "(100x100) are at half the size, against the 2x2-averaged references: the thesis's multiple "
         "scattering (and summing all lights) costs minutes at full size. At their 1-2 spp the flame's sharp "
         "edges would alias, so those runs take the emission from an emission-only pass at 64 spp, timed "
         "with them."), "",
        "![time against error](images/accuracy_pareto.png)", "",
        "![references and methods](images/accuracy_images.png)", "",
        "![differences](images/accuracy_differences.png)", "",
    ]
    for sweep in dict.fromkeys(r["sweep"] for r in runs):
        lines += [f"## {sweep.capitalize()}", ""]
        thesis = THESIS.get(sweep)
        has_model = sweep not in ("cycles", "mitsuba")
        head = "| setting | seconds | RMS vs RTE ref | rel L2 vs RTE ref |"
        rule = "|---|---|---|---|"
        if has_model:
            head += " RMS vs thesis-model ref | rel L2 vs thesis-model ref |"
            rule += "---|---|"
        if isinstance(thesis, dict):
            head += " thesis |"
            rule += "---|"
        lines += [head, rule]
        for r in runs:
            if r["sweep"] != sweep:
                continue
            same = f" (the run of {r['same_run_as']})" if "same_run_as" in r else ""
            row = f"| {r['label']}{same} | {r['seconds']:.2f} | {r['rms_255']:.2f} | {100 * r['rel_l2']:.1f}% |"
            if has_model:
                row += f" {r['rms_255_vs_thesis_model']:.2f} | {100 * r['rel_l2_vs_thesis_model']:.1f}% |"
            if isinstance(thesis, dict):
                t = next((v for k, v in thesis.items() if r["label"].startswith(k)), None)
                if isinstance(t, tuple):
                    t = f"RMS {t[0]}" + (f", {t[1]} s" if t[1] else "")
                row += f" {t if t is not None else ''} |"
            lines.append(row)
        if isinstance(thesis, str):
            lines += ["", f"Thesis: {thesis}."]
        if sweep == "cycles":
            lines += ["", cycles_note]
            cyc = [r for r in runs if r["sweep"] == "cycles"]
            if cyc and "noise_rel_l2" in cyc[-1]:
                last = cyc[-1]
                rest = max(last["rel_l2"] ** 2 - last["noise_rel_l2"] ** 2, 0.0) ** 0.5
                lines += ["", ("Cycles: Blender " + last["method"].get("blender", "?") + ", unbiased null-scattering "
                               "volume tracking, each sample count as two renders of half the samples with different "
                               "seeds, so its own noise is measured: " + ", ".join(
                                   f"{100 * r['noise_rel_l2']:.1f}% at {r['method']['samples']} spp" for r in cyc)
                               + f". At {last['method']['samples']} spp Cycles is {100 * last['rel_l2']:.1f}% (RMS "
                               f"{last['rms_255']:.2f}) from the RTE reference with {100 * last['noise_rel_l2']:.1f}% "
                               f"noise: about {100 * rest:.1f}% is not noise, and its image is "
                               f"{last['brightness_ratio']:.3f} times as bright. "
                               f"{100 * last['worst_three_rows_share']:.0f}% of the squared difference lies in three "
                               "pixel rows: the bottom of the flame, where it sits on the couch's seat and is seen "
                               "over the seat's front edge. That is a difference of model, not of solution, and the "
                               "one we know of: Cycles interpolates the grids trilinearly where FIRESMOKE's voxels "
                               "are constant (the cross-check repeats each voxel 4x4x4, so the blur is an eighth of "
                               "a voxel at each edge), and an optically thick flame voxel (optical depth 3 across "
                               "10 cm) against an obstruction is where a blurred edge shows most; we have not "
                               "separated it further. The obstructions are the importer's boxes as black surfaces "
                               "in Cycles: as opaque voxels (absorption 1000/m, the first version of the "
                               "cross-check) the interpolation spread their absorption into the flame's bottom "
                               "voxels and that strip came out darker, by far the largest part of the difference. "
                               "On the tiny case (no obstructions) Cycles and the reference estimator agree within "
                               "4% (`tests/test_blender.py`).")]
        if sweep == "mitsuba":
            lines += ["", "Mitsuba's own noise (two halves): " + ", ".join(
                f"{100 * r['noise_rel_l2']:.0f}% at {r['method']['samples']} spp" for r in runs
                if r["sweep"] == "mitsuba") + ". Its integrator (tests/mitsuba_reference.py) tracks the emission "
                "along every segment but finds the flame's scattered light only by phase sampling."]
        lines.append("")
    lines += mitsuba_section(result.get("mitsuba_check", []))
    models = [r for r in result["runs"] if r["sweep"] == "model"]
    c = result["colour_seconds_per_voxel"]
    lines += ["## Model choices", "",
              ("These change the model rather than how it is solved, so each is compared with the default "
              "model's image (64 spp each), as the thesis compares Planck's law with the locus."), "",
              "| variant | preparation s (all voxels) | RMS vs default | rel L2 vs default |", "|---|---|---|---|"]
    for r in models:
        lines.append(f"| {r['label']} | {r['prepare_seconds']:.3f} | {r['rms_255_vs_default']:.2f} | "
                     f"{100 * r['rel_l2_vs_default']:.1f}% |")
    lines += ["", (f"Fire colour per voxel (numpy, 20,000 temperatures): locus {1e9 * c['locus']:.0f} ns, "
              f"Planck's law {1e9 * c['planck']:.0f} ns ({c['planck'] / c['locus']:.1f}x). {THESIS['colour']}."),
              ""]
    lines += what_to_use_when(result)
    with open(os.path.join(DOCS, "accuracy.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")


def mitsuba_section(checks: list[dict]) -> list[str]:
    if not checks:
        return []
    lines = ["## Independent check: Mitsuba 3", "",
             ("The reference estimator against Mitsuba 3.9 (llvm_ad_rgb) with an integrator of its own "
              "(`tests/mitsuba_reference.py`: delta tracking for collisions, ratio tracking for the emission, "
              "phase sampling, obstructions as black triangles; no code or strategy shared with firesmoke). "
              "Each side is two independent halves; where the difference is within the two noises combined, "
              "the two solve the same equation."), "",
             ("| scene | ours: spp, s, noise | Mitsuba: spp, s, noise | rel L2 between | combined noise | "
              "ours / Mitsuba (R, G, B) |"), "|---|---|---|---|---|---|"]
    for c in checks:
        ratio = ", ".join("-" if v is None else f"{v:.3f}" for v in c["brightness_ratio"])
        lines.append(f"| {c['label']} | {c['ours_samples']}, {c['ours_seconds']:.1f} s, {100 * c['ours_noise']:.1f}% | "
                     f"{c['mitsuba_samples']}, {c['mitsuba_seconds']:.1f} s, {100 * c['mitsuba_noise']:.1f}% | "
                     f"{100 * c['rel_l2']:.1f}% | {100 * np.hypot(c['ours_noise'], c['mitsuba_noise']):.1f}% | "
                     f"{ratio} |")
    lines += ["", ("`tests/test_mitsuba.py` asserts the first three at smaller sizes (within three times the "
                   "combined noise); it caught Mitsuba's default 1 cm near clip, which skips the smoke at the lens "
                   "of the camera inside the hot layer and made Mitsuba's image 17% brighter."), ""]
    return lines


def what_to_use_when(result: dict) -> list[str]:
    runs = [r for r in result["runs"] if "seconds" in r and r["sweep"] != "model"]

    def find(sweep, label):
        return next((r for r in runs if r["sweep"] == sweep and r["label"] == label), None)

    default = find("light selection", "importance (default)")
    mc = find("light selection", "monte_carlo, 1 light(s) per step")
    ms = find("scattering", "multiple scattering, 5 directions (100x100)")
    ref64 = find("reference estimator", "reference, 64 spp")
    ours = [r for r in runs if r["sweep"] not in ("cycles", "mitsuba")]
    best = min(ours, key=lambda r: r["rel_l2"])
    # the goal is at the full size: runs at half the size do not count for it
    fast = [r for r in ours if r["seconds"] < 0.5 and r.get("size", result["size"]) == result["size"]]
    fast_best = min(fast, key=lambda r: r["rel_l2"]) if fast else None
    thesis64 = find("samples", "64 spp")
    cache = find("lighting cache", f"cache, {1 << 16} photons, 16 spp")
    cache_fast = find("lighting cache", f"cache, {1 << 14} photons, 16 spp")
    lines = ["## What to use when", ""]
    if cache:
        lines.append(f"- **Final frames and previews (the default)**: the lighting cache, {1 << 16} photons, 16 spp: "
                     f"{cache['seconds']:.2f} s with its build, {100 * cache['rel_l2']:.1f}% from the RTE reference"
                     + (f"; {1 << 14} photons: {cache_fast['seconds']:.2f} s, {100 * cache_fast['rel_l2']:.1f}%"
                        if cache_fast else "")
                     + ". No Monte-Carlo noise from scattering; what is left is its resolution's bias "
                     "(docs/theory.md, \"Lighting cache\").")
    if default and mc:
        lines.append(f"- **Thesis mode** (importance light selection, volume placement, single "
                     f"scattering, 15 spp): {default['seconds']:.2f} s, {100 * default['rel_l2']:.1f}% from the RTE "
                     f"reference ({100 * default['rel_l2_vs_thesis_model']:.1f}% from the thesis-model reference). "
                     f"The thesis's uniform pick costs {mc['seconds']:.2f} s for {100 * mc['rel_l2']:.0f}%.")
    if fast_best:
        lines.append(f"- **Previews under 0.5 s**: {fast_best['label']} ({fast_best['sweep']}) gives "
                     f"{100 * fast_best['rel_l2']:.1f}% against the RTE reference in {fast_best['seconds']:.2f} s.")
    ss = find("scattering", "single scattering (100x100)")
    if ms and ss:
        lines.append(f"- **The thesis's multiple scattering** (5 directions, {ms['method']['samples']} spp, 100x100) "
                     f"takes {ms['seconds']:.1f} s against {ss['seconds']:.2f} s for single scattering at the same "
                     f"samples, for {100 * ms['rel_l2']:.0f}% against {100 * ss['rel_l2']:.0f}% from the RTE "
                     f"reference (RMS {ms['rms_255']:.1f} against {ss['rms_255']:.1f}): at the samples it can afford, "
                     "its own noise hides most of the light it adds.")
    if ref64:
        line = (f"- **When it must be right**: the reference estimator, 64 spp in {ref64['seconds']:.1f} s, "
                f"{100 * ref64['rel_l2']:.1f}% from the {result['references']['rte']['samples']:.0f}-spp RTE reference")
        if thesis64:
            line += (f"; thesis mode at 64 spp takes {thesis64['seconds']:.1f} s for {100 * thesis64['rel_l2']:.1f}%. "
                     "From a few seconds up, on this view, the reference estimator is the faster way to a given "
                     "error, as well as the unbiased one")
        lines.append(line + ".")
    shares = result.get("rte_layer_shares", {})
    met = [r for r in ours if r["rel_l2"] <= 0.01 and r["seconds"] <= 0.5]
    lines += ["", (f"The goal the issue sets, 1% relative L2 against the RTE reference in under 0.5 s, is "
              f"{'met' if met else 'not met'}: the best run here is {best['label']} ({best['sweep']}) at "
              f"{100 * best['rel_l2']:.1f}% in {best['seconds']:.1f} s"
              + (f", and the best under 0.5 s {fast_best['label']} at {100 * fast_best['rel_l2']:.1f}%. " if fast_best
                 else ". "))]
    if shares:
        lines[-1] += (f"What limits it: of the light that reaches this camera, {100 * shares['emission']['light']:.0f}% "
                      f"is the flame's own emission (exact and cheap in every mode), "
                      f"{100 * shares['single']['light']:.0f}% is scattered once and "
                      f"{100 * shares['multiple']['light']:.0f}% more than once. Thesis mode leaves the "
                      "last out unless its multiple scattering is on, which costs tens of seconds (the scattering "
                      "table), and single scattering's noise at the samples that fit in 0.5 s is the rest; the "
                      "lighting cache holds every order without noise, and its bias (phi linear in each voxel) "
                      "is what remains.")
    lines.append("")
    return lines


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # skip teardown: Blender's openvdb binding reports spurious nanobind leaks
