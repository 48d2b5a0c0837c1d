"""The lighting cache's time against its error (issue 16), on five views, beside Mitsuba 3,
Cycles and the reference estimator, and what the cache costs as the grid grows.

Run: `make bench-cache` (about 20 minutes on 2 cores, once the references are saved), or
    .venv/bin/python bench/bench_cache.py [--quick] [--views demo,in_smoke] [--methods cache,mitsuba]
                                          [--no-scale | --scale-only] [--report-only]
`--quick` (or FIRESMOKE_BENCH_QUICK=1) checks the machinery in about two minutes: a quarter
of the pixels, two points per method, throwaway references of 64 samples, small grids.

The views (VIEWS): room_fire_small at t = 12 s from the demo's camera (under the hot
layer) and from the speed benchmark's camera (inside it, demo.IN_SMOKE_CAMERA); room_fire
(the same room, output every 0.5 s; read from ../shared/fds_cases when it is there, else
those views are skipped and the report says so) at t = 5 s (the fire growing), 15 s
(burning steadily) and 20 s (the end, the room full of smoke), from the demo's camera.

The methods (METHODS, one line each; a new line puts a method on every view's curve and in
every table): emission and absorption alone (the baseline every ratio is against), the
thesis defaults, the lighting cache over photons and samples (adaptive samples, as
Blender's final render takes them; one line with uniform ones), the reference estimator,
Mitsuba 3 (tests/mitsuba_reference.py, an independent integrator) and Cycles (Blender
5.3 from .venv313 when `make venv313` made it, else this venv's bpy), each over samples.

Errors are relative L2 against a converged RTE reference per view and medium: the
reference estimator at many samples, as two independent halves whose difference gives
its own noise (printed; errors are also given less that noise, sqrt(e^2 - n^2), since
the two add in squares). References are saved in bench/results/cache_reference_<view>_
<interpolation>.npz (float16 RGB, with the samples, the noise and a fingerprint of the
scene's arrays and the settings the reference reads) and computed only by
`make bench-cache-references` (`--references`: hours for the in-smoke view; resumable,
each round is saved in build/bench/); a view whose reference is missing or stale is
skipped with a message. A change to the reference estimator's code needs `--fresh`.

Time to reach 1% and 3%: on each method's Pareto front (its runs that no other run of it
beats in both time and error), interpolated in log-log between the runs around the
target; past its last run only by the fit e^2 = a^2 + c / t (a bias floor plus noise
falling as one over time) to the front, and never where the floor a is above the target.
A target is measured at a view only when the reference's noise is at most half of it.

Scale: the cache's build time and peak memory at 64k, 1M and 10M cells (room_fire_small's
frame resampled to finer grids by nearest cells, fds/synth.cell_map) and the same fire
padded with empty space, each in a child process of its own (peak resident memory over
the process before the build, /proc/self/status VmHWM after clearing it).

Writes bench/results/cache.json (one record per run: view, scene, method, seconds,
rms_255, rel_l2, ...) and docs/cache.md with docs/images/cache_pareto.png.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))

from machine import machine

# Everything this benchmark takes from the library, in one place.
from firesmoke_addon import core
from firesmoke_addon.demo import DEFAULT_CAMERA, IN_SMOKE_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.fds.grid import GridSpec
from firesmoke_addon.fds.synth import cell_map
from firesmoke_addon.files import atomic_output
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import scene_from_fields, scene_from_frame

RESULTS = os.path.join(HERE, "results")
WORK = os.path.join(ROOT, "build", "bench")
DOCS = os.path.join(ROOT, "docs")
SMALL_CASE = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
SHARED_CASES = os.environ.get("FIRESMOKE_FDS_CASES", os.path.join(ROOT, "..", "shared", "fds_cases"))
ROOM_CASE = os.path.join(SHARED_CASES, "room_fire", "room_fire.smv")
TARGETS = (0.003, 0.01, 0.03)  # relative L2 targets of the time-to-error tables (the 0.3% in 5 s, 1% in 0.5 s)
FIT_TARGET = 0.01  # the picture draws a method's fit up to the time it predicts for this target
RESOLVED_SHARE = 0.5  # a target is measured where the reference's noise is at most this share of it
QUICK = bool(os.environ.get("FIRESMOKE_BENCH_QUICK"))


@dataclass(frozen=True)
class View:
    """One scene and camera. The reference is rendered until its noise (relative L2 of
    the mean) is at most `reference_noise` or it has `reference_max_spp` samples."""

    key: str
    label: str
    case: str
    time_s: float
    camera: dict
    size: int
    reference_noise: float = 0.0025
    reference_max_spp: int = 8192
    viewport: bool = False  # also time the viewport's 100x100 pass after the build

    def camera_for(self, size: int | None = None) -> Camera:
        return Camera(width=size or self.size, height=size or self.size, **self.camera)


VIEWS = [
    # The demo's view carries the 0.3% target, so its reference is quieter (0.15%)
    View(
        "demo",
        "room_fire_small t = 12 s, demo camera",
        SMALL_CASE,
        12.0,
        DEFAULT_CAMERA,
        200,
        reference_noise=0.0015,
        viewport=True,
    ),
    # Inside the hot layer the reference estimator's light comes by rare paths that reach the
    # flame's neighbourhood (weak by then: its roulette spares them by the light there, which
    # lowered the noise 3.7x). At 64x64 its samples cost a tenth of 200x200's (the relative
    # error hardly depends on the pixel count).
    View(
        "in_smoke",
        "room_fire_small t = 12 s, in the hot layer",
        SMALL_CASE,
        12.0,
        IN_SMOKE_CAMERA,
        64,
        reference_noise=0.005,
        # before the roulette looked at the light, 98304 samples took 40 min on 2 cores for
        # 1.7%; since, 23040 samples give 1.34% in 7 min, so 0.5% takes about 165k samples
        reference_max_spp=172032,
    ),
    View("room_t5", "room_fire t = 5 s (growing), demo camera", ROOM_CASE, 5.0, DEFAULT_CAMERA, 200),
    View("room_t15", "room_fire t = 15 s (steady), demo camera", ROOM_CASE, 15.0, DEFAULT_CAMERA, 200),
    View("room_t20", "room_fire t = 20 s (smoke-filled), demo camera", ROOM_CASE, 20.0, DEFAULT_CAMERA, 200),
]


def points(**axes) -> tuple[dict, ...]:
    """Every combination of the axes' values, the last axis fastest: points(cache_photons=(a, b),
    samples=(4, 16)) is (a, 4), (a, 16), (b, 4), (b, 16)."""
    names = list(axes)
    return tuple(dict(zip(names, values)) for values in itertools.product(*(axes[n] for n in names)))


@dataclass(frozen=True)
class Method:
    """One way to render a view: `engine` "firesmoke" (the core, `settings` by name),
    "mitsuba" or "cycles" (each point as two halves, its own noise measured); `sweep` the
    runs, each its samples per pixel and any settings that vary; the best of `repeat`.
    firesmoke's samples are adaptive (Marcher.render_adaptive), as Blender's final render
    takes them at its defaults, unless `adaptive` is false."""

    key: str
    label: str
    engine: str
    settings: dict = field(default_factory=dict)
    sweep: tuple[dict, ...] = ()
    repeat: int = 1
    adaptive: bool = True

    @property
    def interpolation(self) -> str:
        """The medium the method renders, which its reference must share."""
        return {**core.defaults(), **self.settings}["interpolation"]


PHOTONS = (1 << 14, 1 << 16, 1 << 18, 1 << 20)
SAMPLES = (4, 8, 16, 64)  # adaptive: a quarter in every pixel (at least 2), the rest where the pixels differ
# The methods, one line each. A trilinear one (e.g. {"mode": "cache", "interpolation":
# "trilinear"}) is one line too, and brings a trilinear reference per view with it.
METHODS = [
    Method(
        "ea",
        "emission and absorption alone (baseline)",
        "firesmoke",
        {"mode": "thesis", "single_scattering": False},
        points(samples=(16,)),
        3,
    ),
    Method("thesis", "thesis defaults", "firesmoke", {"mode": "thesis"}, points(samples=(15,))),
    # cache_noise 0: the photons as given (at the default the build may take more, below)
    Method(
        "cache",
        "lighting cache",
        "firesmoke",
        {"mode": "cache", "cache_noise": 0.0},
        points(cache_photons=PHOTONS, samples=SAMPLES),
        3,
    ),
    # What the adaptive samples gain: the same cache with every pixel sampled alike
    Method(
        "cache_uniform",
        "lighting cache, uniform samples",
        "firesmoke",
        {"mode": "cache", "cache_noise": 0.0},
        points(cache_photons=(1 << 16, 1 << 18), samples=(1, 4, 16, 64)),
        3,
        adaptive=False,
    ),
    Method(
        "cache_refined",
        "lighting cache, cells at the fire cut 4x4x4",
        "firesmoke",
        {"mode": "cache", "cache_noise": 0.0, "cache_refine": 4},
        points(cache_photons=(1 << 16, 1 << 17, 1 << 18, 1 << 19, 1 << 20), samples=(4, 8, 16, 64)),
        2,
    ),
    # Cut 2x2x2: the cheapest cut, for the targets' short times
    Method(
        "cache_refined2",
        "lighting cache, cells at the fire cut 2x2x2",
        "firesmoke",
        {"mode": "cache", "cache_noise": 0.0, "cache_refine": 2},
        points(cache_photons=(1 << 16, 1 << 17), samples=(4, 8, 16)),
        2,
    ),
    Method(
        "cache_default",
        "lighting cache at its defaults",
        "firesmoke",
        {"mode": "cache"},
        points(samples=SAMPLES),
        3,
    ),
    Method("reference", "reference estimator", "firesmoke", {"mode": "reference"}, points(samples=(4, 16, 64, 256))),
    Method(
        "cache_unbiased",
        "lighting cache corrected by the reference (control variate)",
        "firesmoke",
        {"mode": "cache_unbiased"},
        points(samples=(4, 16, 64, 256)),
    ),
    Method("mitsuba", "Mitsuba 3", "mitsuba", {}, points(samples=(64, 256, 1024))),
    Method("cycles", "Cycles", "cycles", {}, points(samples=(32, 128, 512))),
]
BASELINE = "ea"  # every view's "seconds / baseline" is against this method's first run
CACHE = "cache"  # the lighting cache's own sweep over photons and samples
# "The cache" of the ratios and the targets: the faster of these at each target (the cells
# at the fire cut finer cost more per photon and reach lower errors)
CACHE_METHODS = (CACHE, "cache_refined", "cache_refined2")
CACHE_DEFAULT = "cache_default"  # its runs name the photons the build took
RATIO_AGAINST = ("reference", "mitsuba", "cycles")  # the methods the cache's time to a target is compared with
# What a point's setting reads as in a run's name.
POINT_WORDS = {"samples": "{} spp", "cache_photons": "{} photons"}


def run_label(method: Method, point: dict) -> str:
    words = [POINT_WORDS.get(name, name + " {}").format(value) for name, value in point.items()]
    return ", ".join([method.label, *words])


def quick_method(method: Method) -> Method:
    """The quick check's version: the first two points, once."""
    return replace(method, sweep=method.sweep[:2], repeat=1)


# ---------------------------------------------------------------------------------- scenes

_SCENES: dict = {}


def view_scene(view: View):
    """The view's render scene (read once per case and time)."""
    key = (view.case, view.time_s)
    if key not in _SCENES:
        _SCENES[key] = scene_from_frame(open_case(view.case).read(view.time_s))
    return _SCENES[key]


def case_label(path: str) -> str:
    """Where a case was read from, relative to the repository (../shared when it is outside)."""
    return os.path.relpath(os.path.realpath(path), os.path.realpath(ROOT))


# ------------------------------------------------------------------------------ references

# The settings the reference estimator reads, besides its mode: a change in their defaults
# makes the saved references stale (the others belong to the other modes).
REFERENCE_READS = ("max_depth", "g", "interpolation", "emission", "background", "step_m")
REFERENCE_ROUND_SPP = 128  # samples per half per round: each round is saved
REFERENCE_SEEDS = (1001, 2002)  # half h, round k: seed REFERENCE_SEEDS[h] + 7919 k


def scene_digest(scene) -> str:
    """SHA-1 of the arrays the reference renders: a new importer or optics rule changes it."""
    h = hashlib.sha1()
    for array in (scene.sigma_t, scene.sigma_s, scene.emission, scene.solid):
        if array is not None:
            a = np.ascontiguousarray(array)
            h.update(str((a.shape, a.dtype.str)).encode())
            h.update(a.tobytes())
    return h.hexdigest()


def reference_settings(interpolation: str) -> dict:
    return {"mode": "reference", "interpolation": interpolation}


def reference_fingerprint(view: View, scene, interpolation: str) -> str:
    defaults = core.defaults()
    return json.dumps(
        {
            "case": case_label(view.case),
            "time_s": view.time_s,
            "camera": view.camera,
            "size": view.size,
            "scene_sha1": scene_digest(scene),
            "settings": {**{n: defaults.get(n) for n in REFERENCE_READS}, **reference_settings(interpolation)},
        },
        sort_keys=True,
        default=str,
    )


def reference_name(view: View, interpolation: str) -> str:
    return f"cache_reference_{view.key}_{interpolation}.npz"


def save_npz(folder: str, name: str, **arrays) -> None:
    os.makedirs(folder, exist_ok=True)
    with atomic_output(folder, name, overwrite=True) as temporary, open(temporary, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def load_reference(view: View, scene, interpolation: str) -> dict | None:
    """The saved reference if it was made from this view, scene and settings, else None."""
    path = os.path.join(RESULTS, reference_name(view, interpolation))
    if not os.path.exists(path):
        return None
    saved = np.load(path)
    if str(saved["fingerprint"]) != reference_fingerprint(view, scene, interpolation):
        return None
    return {
        "image": saved["image"].astype(np.float32),
        "noise_rel_l2": float(saved["noise_rel_l2"]),
        "samples": int(saved["samples"]),
        "seconds": float(saved["seconds"]),
        "date": str(saved["date"]),
        "machine": str(saved["machine"]),
        "file": os.path.relpath(path, ROOT),
    }


def render_reference(
    view: View,
    scene,
    interpolation: str,
    camera: Camera | None = None,
    noise: float | None = None,
    max_spp: int | None = None,
    round_spp: int = REFERENCE_ROUND_SPP,
    save: bool = True,
    extend: dict | None = None,
) -> dict:
    """The reference estimator in rounds of `round_spp` samples per half (each round a new
    renderer with its own seed), until the mean's noise is at most `noise` (after two rounds)
    or it has `max_spp` samples. With `save`, every round goes to build/bench/ (a cut-off
    run continues from there) and the result to bench/results/ as float16 RGB.

    `extend`: a saved reference (load_reference) to make quieter. Its rounds' seeds are not
    drawn again; the new samples' two halves give their own noise b, and the whole is the
    mean weighted by samples, of noise sqrt((n_old a)^2 + (n_new b)^2) / (n_old + n_new)."""
    camera = camera or view.camera_for()
    noise = view.reference_noise if noise is None else noise
    max_spp = view.reference_max_spp if max_spp is None else max_spp
    fingerprint = reference_fingerprint(view, scene, interpolation)
    partial = reference_name(view, interpolation).replace(".npz", ".partial.npz")
    shape = (camera.height, camera.width, 3)
    old_spp = extend["samples"] if extend else 0
    first_round = old_spp // (2 * round_spp)  # the seeds the saved reference used
    sums, rounds, seconds = np.zeros((2, *shape)), 0, extend["seconds"] if extend else 0.0
    if save and os.path.exists(os.path.join(WORK, partial)):
        saved = np.load(os.path.join(WORK, partial))
        if (
            str(saved["fingerprint"]) == fingerprint
            and int(saved["round_spp"]) == round_spp
            and int(saved.get("extends", 0)) == old_spp
        ):
            sums, rounds, seconds = saved["sums"], int(saved["rounds"]), float(saved["seconds"])
            print(f"  {view.key}: continuing from {old_spp + 2 * rounds * round_spp} samples", flush=True)

    def whole() -> tuple[np.ndarray, float]:
        """The mean of every sample so far and its noise (relative L2)."""
        halves = sums / (rounds * round_spp)
        new_spp = 2 * rounds * round_spp
        b = 0.5 * images.relative_l2(halves[0], halves[1])
        mean = 0.5 * (halves[0] + halves[1])
        if not extend:
            return mean, b
        total = old_spp + new_spp
        a = extend["noise_rel_l2"]
        return (old_spp * extend["image"] + new_spp * mean) / total, math.hypot(old_spp * a, new_spp * b) / total

    settings = reference_settings(interpolation)
    while True:
        done = old_spp + 2 * rounds * round_spp
        if rounds >= 2:
            image, measured = whole()
            if measured <= noise or done >= max_spp:
                break
        started = time.perf_counter()
        for h, seed in enumerate(REFERENCE_SEEDS):
            m = Marcher(scene, camera, seed=seed + 7919 * (first_round + rounds), **settings)
            m.render(round_spp, samples_per_pass=32)
            sums[h] += m.image()[..., :3] * round_spp
        rounds += 1
        seconds += time.perf_counter() - started
        if save:
            save_npz(
                WORK,
                partial,
                sums=sums,
                rounds=rounds,
                seconds=seconds,
                round_spp=round_spp,
                fingerprint=fingerprint,
                extends=old_spp,
            )
        if rounds >= 2:
            print(
                f"  {view.key} reference ({interpolation}): {old_spp + 2 * rounds * round_spp} spp, {seconds:.0f} s,"
                f" noise {100 * whole()[1]:.2f}%",
                flush=True,
            )
    ref = {
        "image": image.astype(np.float32),
        "noise_rel_l2": measured,
        "samples": done,
        "seconds": seconds,
        "date": time.strftime("%Y-%m-%d"),
        "machine": machine(),
        "file": os.path.relpath(os.path.join(RESULTS, reference_name(view, interpolation)), ROOT),
    }
    if save:
        # float16 keeps 11 bits: 0.05% per pixel at most, about 0.03% relative L2
        save_npz(
            RESULTS,
            reference_name(view, interpolation),
            image=image.astype(np.float16),
            noise_rel_l2=measured,
            samples=done,
            seconds=seconds,
            date=ref["date"],
            machine=ref["machine"],
            fingerprint=fingerprint,
        )
        os.remove(os.path.join(WORK, partial))
        ref["image"] = image.astype(np.float16).astype(np.float32)  # what a later run loads
    return ref


# ------------------------------------------------------------------------------- renderers


def render_firesmoke(method: Method, point: dict, scene, camera: Camera) -> dict:
    """One timed render, from creating the renderer to the last pass (the cache's build included)."""
    settings = {**method.settings, **{k: v for k, v in point.items() if k != "samples"}}
    started = time.perf_counter()
    m = Marcher(scene, camera, **settings)
    (m.render_adaptive if method.adaptive else m.render)(point["samples"], samples_per_pass=point["samples"])
    seconds = time.perf_counter() - started
    stats = m.stats()
    out = {"seconds": seconds, "image": m.image()[..., :3], "build_seconds": stats.get("cache_build_seconds", 0.0)}
    if stats.get("cache_photons"):  # what the cache was built from, and its own noise as it measured it
        out.update(cache_photons=stats["cache_photons"], cache_noise=stats["cache_noise"])
    return out


_MITSUBA_WARM = []


def render_mitsuba(method: Method, point: dict, scene, camera: Camera) -> dict | None:
    """Mitsuba 3 as two halves of half the samples (seeds 1, 2), after a JIT warm-up that is
    not timed; None where Mitsuba cannot run here (the reason is printed once)."""
    import mitsuba_reference

    reason = mitsuba_reference.available()
    if reason:
        if not _MITSUBA_WARM:
            print(f"  Mitsuba 3 skipped: {reason}")
            _MITSUBA_WARM.append(False)
        return None
    interpolation = method.interpolation
    if not _MITSUBA_WARM:
        mitsuba_reference.render(scene, replace(camera, width=8, height=8), 4, interpolation=interpolation)
        _MITSUBA_WARM.append(True)
    started = time.perf_counter()
    halves = [
        mitsuba_reference.render(scene, camera, max(1, point["samples"] // 2), seed=seed, interpolation=interpolation)
        for seed in (1, 2)
    ]
    return {
        "seconds": time.perf_counter() - started,
        "image": 0.5 * (halves[0] + halves[1]),
        "own_noise_rel_l2": 0.5 * images.relative_l2(halves[0], halves[1]),
    }


def cycles_python() -> tuple[str, str]:
    """The Python that runs Cycles and its Blender version: .venv313's bpy 5.3 (null-
    scattering volumes, unbiased, about 6x faster here) if `make venv313` made it, else ours."""
    for python in (os.path.join(ROOT, ".venv313", "bin", "python"), sys.executable):
        if os.path.exists(python):
            probe = "import bpy, os, sys; print(bpy.app.version_string); sys.stdout.flush(); os._exit(0)"
            out = subprocess.run([python, "-c", probe], capture_output=True, text=True, check=False).stdout
            if out.strip():
                return python, out.strip().splitlines()[-1]
    return sys.executable, "?"


_CYCLES: dict = {}


def cycles_command(
    view: View, camera: Camera, samples: int, seed: int, settings: dict
) -> tuple[float, np.ndarray] | None:
    """One Cycles render by the headless command (`python -m firesmoke_addon.render --engine
    cycles --surfaces black`: the library's scene, no walls and black obstructions, where the
    import's grey walls and floor made the demo's view 12% brighter) in a process of its own:
    the command's render time (the grids made into a Blender volume, Cycles' set-up and its
    samples; Blender's start-up and the import not counted) and the image (linear RGB)."""
    if "python" not in _CYCLES:
        _CYCLES["python"], _CYCLES["blender"] = cycles_python()
    os.makedirs(WORK, exist_ok=True)
    npy, stats = (os.path.join(WORK, f"cycles_{view.key}_{seed}{ext}") for ext in (".npy", ".json"))
    args = [
        _CYCLES["python"],
        "-m",
        "firesmoke_addon.render",
        view.case,
        "--time",
        str(view.time_s),
        "--out",
        npy,
        "--json",
        stats,
        "--engine",
        "cycles",
        "--width",
        str(camera.width),
        "--height",
        str(camera.height),
        "--spp",
        str(samples),
        "--camera",
        ",".join(map(str, view.camera["position"])),
        "--look-at",
        ",".join(map(str, view.camera["look_at"])),
        "--fov",
        str(view.camera["fov_y_deg"]),
        "--surfaces",
        "black",
        "--set",
        f"seed={seed}",
    ]
    for name, value in settings.items():
        args += ["--set", f"{name}={value}"]
    proc = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, check=False)
    if proc.returncode != 0:
        print(f"  Cycles failed ({view.key}, {samples} spp): {proc.stderr.strip()[-500:]}")
        return None
    with open(stats) as fh:
        return json.load(fh)["render_s"], np.load(npy)[..., :3]


def render_cycles(method: Method, point: dict, view: View, camera: Camera) -> dict | None:
    """Cycles as two halves (seeds 1, 2). Its time is the sampling alone: a half of n
    samples that took t(n) counts (t(n) - t(1)) n / (n - 1), with t(1) a 1-sample render of
    the view (made once per view and size): a fixed set-up (the grids made into a Blender
    volume, Cycles' scene) plus a time per sample, the set-up being what a scene already in
    Blender would not spend."""
    setup_key = (view.key, camera.width, json.dumps(method.settings, sort_keys=True))
    if setup_key not in _CYCLES:
        one = cycles_command(view, camera, 1, 3, method.settings)
        if one is None:
            return None
        _CYCLES[setup_key] = one[0]
    one_sample = _CYCLES[setup_key]
    halves, seconds, sampling = [], 0.0, 0.0
    n = max(1, point["samples"] // 2)
    for seed in (1, 2):
        run = cycles_command(view, camera, n, seed, method.settings)
        if run is None:
            return None
        seconds += run[0]
        sampling += max(run[0] - one_sample, 0.0) * n / max(n - 1, 1)
        halves.append(run[1])
    return {
        "seconds": max(sampling, 1e-3),
        "seconds_with_setup": seconds,
        "image": 0.5 * (halves[0] + halves[1]),
        "own_noise_rel_l2": 0.5 * images.relative_l2(halves[0], halves[1]),
        "blender": _CYCLES["blender"],
    }


def viewport_pass(scene, view: View) -> dict:
    """The viewport: a 100x100 preview builds the cache once per frame and edit, then each
    pass costs what emission and absorption do (best of five passes)."""
    m = Marcher(scene, view.camera_for(100), mode="cache")
    m.render(1)
    passes = []
    for _ in range(5):
        started = time.perf_counter()
        m.render(1)
        passes.append(time.perf_counter() - started)
    return {"seconds": min(passes), "build_seconds": m.stats()["cache_build_seconds"]}


# ------------------------------------------------------------------------------ one view


def bench_view(view: View, methods: list[Method], size: int, quick: bool) -> dict:
    """Every method's runs on one view, each against the reference of its medium."""
    scene = view_scene(view)
    camera = view.camera_for(size)
    refs, records = {}, []
    for interpolation in dict.fromkeys(m.interpolation for m in methods):
        ref = None if quick else load_reference(view, scene, interpolation)
        if ref is None and quick:  # a throwaway reference: checks the machinery, measures nothing
            ref = render_reference(view, scene, interpolation, camera, noise=0.0, max_spp=64, round_spp=16, save=False)
        if ref is None:
            print(
                f"  {view.key}: no reference for {interpolation} (make bench-cache-references); its methods are skipped"
            )
            continue
        refs[interpolation] = ref
        print(
            f"  {view.key} reference ({interpolation}): {ref['samples']} spp, noise "
            f"{100 * ref['noise_rel_l2']:.2f}% rel L2",
            flush=True,
        )
    for method in methods:
        ref = refs.get(method.interpolation)
        if ref is None:
            continue
        exposure = images.auto_exposure(ref["image"])
        for point in method.sweep:
            best = None
            for _ in range(method.repeat):  # best of `repeat`: this 2-core VM's speed moves by tens of per cent
                if method.engine == "firesmoke":
                    run = render_firesmoke(method, point, scene, camera)
                elif method.engine == "mitsuba":
                    run = render_mitsuba(method, point, scene, camera)
                else:
                    run = render_cycles(method, point, view, camera)
                if run is None:
                    break
                best = run if best is None or run["seconds"] < best["seconds"] else best
            if best is None:
                break
            error = images.relative_l2(best["image"], ref["image"])
            agreement = pixel_agreement(best["image"], ref["image"])
            record = {
                "view": view.key,
                "scene": f"{view.label}, {camera.width}x{camera.height}",
                "method_key": method.key,
                "method": run_label(method, point),
                "engine": method.engine,
                "settings": {**method.settings, **point},
                "interpolation": method.interpolation,
                "seconds": best["seconds"],
                "repeat": method.repeat,
                "build_seconds": best.get("build_seconds", 0.0),
                "rms_255": images.rms_255(best["image"], ref["image"], exposure),
                "rel_l2": error,
                "rel_l2_less_reference_noise": float(np.sqrt(max(error**2 - ref["noise_rel_l2"] ** 2, 0.0))),
                "own_noise_rel_l2": best.get("own_noise_rel_l2"),
                **agreement,
                **{k: best[k] for k in ("seconds_with_setup", "blender", "cache_photons", "cache_noise") if k in best},
            }
            if method.key == CACHE_DEFAULT and "cache_photons" in best:
                record["method"] += (
                    f" (built from {best['cache_photons']} photons, its noise {pct(best['cache_noise'])})"
                )
            records.append(record)
            own = (
                f"  own noise {100 * record['own_noise_rel_l2']:5.2f}%"
                if record["own_noise_rel_l2"] is not None
                else ""
            )
            print(
                f"  {view.key:9s} {record['method']:48s} {best['seconds']:8.2f} s  rel L2 {100 * error:6.2f}%  "
                f"RMS {record['rms_255']:5.2f}{own}",
                flush=True,
            )
    viewport = viewport_pass(scene, view) if view.viewport and not quick else None
    if viewport:
        print(
            f"  {view.key:9s} viewport pass 100x100 after the build  {1000 * viewport['seconds']:.1f} ms "
            f"(build {viewport['build_seconds']:.2f} s)"
        )
    return {
        "view": view.key,
        "label": view.label,
        "case": case_label(view.case),
        "time_s": view.time_s,
        "camera": view.camera,
        "size": camera.width,
        "references": {k: {n: v for n, v in r.items() if n != "image"} for k, r in refs.items()},
        "records": records,
        "viewport": viewport,
    }


# ------------------------------------------------------------------------- time to error


def pareto_front(records: list[dict], key: str) -> list[dict]:
    """The runs no other run beats in both time and error, by increasing time."""
    front = []
    for r in sorted(records, key=lambda r: (r["seconds"], r[key])):
        if not front or r[key] < front[-1][key]:
            front.append(r)
    return front


FIT_RUNS = 3  # the fit is of the front's last (slowest, most accurate) runs: the tail it extrapolates


def fit_floor(front: list[dict], key: str) -> tuple[float, float] | None:
    """(a, c) of e^2 = a^2 + c / t fitted to the front's last FIT_RUNS runs in relative
    terms (each point's squared error weighted by its inverse), a^2 >= 0; None below
    FIT_RUNS runs."""
    if len(front) < FIT_RUNS:
        return None
    front = front[-FIT_RUNS:]
    t = np.array([r["seconds"] for r in front])
    e2 = np.array([r[key] for r in front]) ** 2
    w = 1.0 / np.maximum(e2, 1e-30)
    design = np.stack([np.ones_like(t), 1.0 / t], axis=1) * w[:, None]
    (a2, c), *_ = np.linalg.lstsq(design, e2 * w, rcond=None)
    if a2 < 0:  # no floor: noise alone
        a2, c = 0.0, float(np.sum(w * w * e2 / t) / np.sum(w * w / t**2))
    if c <= 0:
        return None
    return float(np.sqrt(a2)), float(c)


def time_to(records: list[dict], target: float, key: str) -> dict:
    """When the method's front first reaches `target`: "measured" (interpolated in log-log
    between the run before it and the first run at or under it), "at most" (its fastest run
    is already under it), "extrapolated" by the fit, "never" (the fit's floor is above it)
    or "not reached" (no fit)."""
    front = pareto_front(records, key)
    if not front:
        return {"how": "no runs"}
    for i, r in enumerate(front):
        if r[key] <= target:
            if i == 0:
                return {"how": "at most", "seconds": r["seconds"]}
            p = front[i - 1]
            if r[key] <= 0:
                return {"how": "at most", "seconds": r["seconds"]}
            u = np.log(target / p[key]) / np.log(r[key] / p[key])
            seconds = np.exp(np.log(p["seconds"]) + u * np.log(r["seconds"] / p["seconds"]))
            return {"how": "measured", "seconds": float(seconds)}
    fit = fit_floor(front, key)
    best = front[-1]
    if fit is None:
        return {"how": "not reached", "best": best[key], "best_seconds": best["seconds"]}
    a, c = fit
    if a >= target:
        return {"how": "never", "floor": a, "c": c, "best": best[key], "best_seconds": best["seconds"]}
    if c / (target**2 - a**2) <= best["seconds"]:  # the fit passes under the last run, which is above the target
        return {"how": "not reached", "best": best[key], "best_seconds": best["seconds"], "floor": a, "c": c}
    return {
        "how": "extrapolated",
        "seconds": c / (target**2 - a**2),
        "floor": a,
        "c": c,
        "best": best[key],
        "best_seconds": best["seconds"],
    }


def time_to_error(view_result: dict, methods: list[Method]) -> dict:
    """Per method and target: the time to reach it (time_to), or why not; with the
    reference's noise too large for the target, "not resolved"."""
    out = {}
    for method in methods:
        runs = [r for r in view_result["records"] if r["method_key"] == method.key]
        ref = view_result["references"].get(method.interpolation)
        if not runs or ref is None:
            continue
        out[method.key] = {}
        for target in TARGETS:
            if ref["noise_rel_l2"] > RESOLVED_SHARE * target:
                out[method.key][f"{target:g}"] = {"how": "not resolved", "reference_noise": ref["noise_rel_l2"]}
            else:
                out[method.key][f"{target:g}"] = time_to(runs, target, "rel_l2_less_reference_noise")
    return out


def derive(result: dict) -> None:
    """Each view's times to the targets and the cache's ratios, from its runs (made again
    whenever the report is, so a change of these rules needs no new run)."""
    result["time_to_error"], result["ratios"] = {}, {}
    for v in result["views"]:
        times = time_to_error(v, METHODS)
        result["time_to_error"][v["view"]] = times
        result["ratios"][v["view"]] = {
            m.key: {f"{t:g}": ratio(times, m.key, t) for t in TARGETS} for m in METHODS if m.key not in CACHE_METHODS
        }


def cache_time(times: dict, target: float) -> dict | None:
    """The time to `target` of the fastest of CACHE_METHODS that reaches it (its key in
    "method"), else the first one's why not."""
    entries = [{**times[k][f"{target:g}"], "method": k} for k in CACHE_METHODS if f"{target:g}" in times.get(k, {})]
    reached = [e for e in entries if "seconds" in e]
    return min(reached, key=lambda e: e["seconds"]) if reached else (entries[0] if entries else None)


def ratio(times: dict, other: str, target: float) -> dict:
    """How many times faster the cache reaches `target` than `other` (t_other / t_cache);
    "bound" says which way the ratio is only a bound (a time that is "at most")."""
    a, b = cache_time(times, target), times.get(other, {}).get(f"{target:g}")
    if not a or not b:
        return {"ratio": None, "why": "not run"}
    if "seconds" not in a or "seconds" not in b:
        return {"ratio": None, "why": f"cache {a['how']}, {other} {b['how']}"}
    cache_bound, other_bound = a["how"] == "at most", b["how"] == "at most"
    if cache_bound and other_bound:
        return {"ratio": None, "why": "both under it at their fastest run"}
    bound = "at least" if cache_bound else "at most" if other_bound else None
    how = f"cache{'' if a['method'] == CACHE else ' cut finer'} {a['how']}, {other} {b['how']}"
    return {"ratio": b["seconds"] / a["seconds"], "bound": bound, "how": how}


# ----------------------------------------------------------------------------------- scale

SCALE_CELLS = (64_000, 1_000_000, 10_000_000)
SCALE_PADDED = (1_000_000, 2)  # the 1M grid, padded by this factor per axis with empty cells
QUICK_SCALE_CELLS = (64_000, 256_000)
QUICK_SCALE_PADDED = (64_000, 2)


def resampled_scene(cells: int, pad: int = 1):
    """room_fire_small at t = 12 s on a grid of about `cells` cells (each finer cell takes
    the value of the source cell holding its centre: fds/synth.cell_map), then centred in
    `pad` times as many cells along each axis of empty space (no smoke, no heat release,
    ambient temperature)."""
    frame = open_case(SMALL_CASE).read(12.0)
    grid = frame.grid
    factor = (cells / np.prod(grid.shape)) ** (1.0 / 3.0)
    shape = tuple(max(1, round(n * factor)) for n in grid.shape)
    index = np.ix_(*(cell_map(n, m) for n, m in zip(grid.shape, shape)))
    fields = {name: np.ascontiguousarray(values[index]) for name, values in frame.fields.items()}
    solid = np.ascontiguousarray(frame.solid[index])
    spacing = tuple(span / m for span, m in zip(np.subtract(grid.max_corner_m, grid.min_corner_m), shape))
    spec = GridSpec(tuple(grid.min_corner_m), spacing, shape)
    if pad > 1:
        fields, spec, solid = padded_with_empty_space(
            fields, solid, spec, [((pad - 1) * m // 2, (pad - 1) * m - (pad - 1) * m // 2) for m in shape]
        )
    return scene_from_fields(fields, spec, solid)


def padded_with_empty_space(fields: dict, solid: np.ndarray, grid: GridSpec, width) -> tuple:
    """The fields, the grid and the solid flags (scene_from_fields' arguments) with `width`
    ((before, after) cells per axis) of empty space around them: no smoke, no heat release,
    the floor's air temperature."""
    ambient = {"temperature_k": float(np.median(fields["temperature_k"][..., 0]))}
    fields = {name: np.pad(values, width, constant_values=ambient.get(name, 0.0)) for name, values in fields.items()}
    lo = tuple(c - w[0] * d for c, w, d in zip(grid.min_corner_m, width, grid.spacing_m))
    solid = np.pad(solid, width)
    return fields, GridSpec(lo, grid.spacing_m, tuple(int(n) for n in solid.shape)), solid


def _memory_kib(field_name: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field_name + ":"):
                return int(line.split()[1])
    return 0


def scale_child(cells: int, pad: int) -> dict:
    """In a process of its own: the cache built once on the resampled grid (a 16x16 camera,
    one sample: the build is nearly all of the pass), its time and the peak resident memory
    it added over the process before the pass."""
    scene = resampled_scene(cells, pad)
    m = Marcher(scene, Camera(width=16, height=16, **DEFAULT_CAMERA), mode="cache", cache_noise=0.0)
    before = _memory_kib("VmRSS")
    with open("/proc/self/clear_refs", "w") as fh:  # the peak (VmHWM) starts again from here
        fh.write("5")
    started = time.perf_counter()
    m.render(1)
    seconds = time.perf_counter() - started
    stats = m.stats()
    return {
        "cells": int(np.prod(scene.grid.shape)),
        "shape": list(scene.grid.shape),
        "pad": pad,
        "scattering_cells": int((scene.sigma_s > 0).sum()),
        "first_pass_seconds": seconds,
        "build_seconds": stats["cache_build_seconds"],
        "photons": core.defaults()["cache_photons"],
        "peak_extra_bytes": 1024 * (_memory_kib("VmHWM") - before),
        "kept_extra_bytes": 1024 * (_memory_kib("VmRSS") - before),
    }


def scale(quick: bool) -> dict:
    cells = QUICK_SCALE_CELLS if quick else SCALE_CELLS
    padded_cells, pad = QUICK_SCALE_PADDED if quick else SCALE_PADDED
    runs = []
    for n, p in [(n, 1) for n in cells] + [(padded_cells, pad)]:
        best = None
        for _ in range(1 if quick else 3):  # best of three builds, each in a fresh process
            proc = subprocess.run(
                [sys.executable, os.path.abspath(__file__), "--scale-child", f"{n},{p}"],
                capture_output=True,
                text=True,
                cwd=ROOT,
                check=False,
            )
            line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
            if proc.returncode != 0 or not line:
                print(f"  scale {n} cells x{p}: failed: {proc.stderr.strip()[-800:]}")
                break
            run = json.loads(line[-1][7:])
            if best is None or run["build_seconds"] < best["build_seconds"]:
                best = {**run, "peak_extra_bytes": max(run["peak_extra_bytes"], (best or run)["peak_extra_bytes"])}
        if best is None:
            continue
        runs.append(best)
        print(
            f"  scale {best['cells']:>10,} cells ({'x'.join(map(str, best['shape']))}{', padded' if p > 1 else ''}): "
            f"build {best['build_seconds']:.2f} s, peak +{best['peak_extra_bytes'] / 2**20:.0f} MiB, kept "
            f"+{best['kept_extra_bytes'] / 2**20:.0f} MiB",
            flush=True,
        )
    dense = [r for r in runs if r["pad"] == 1]
    growth = None
    if len(dense) >= 2:  # least squares: seconds = s0 + s1 cells, bytes = b0 + b1 cells
        n = np.array([r["cells"] for r in dense], float)
        A = np.stack([np.ones_like(n), n], axis=1)
        s = np.linalg.lstsq(A, np.array([r["build_seconds"] for r in dense]), rcond=None)[0]
        b = np.linalg.lstsq(A, np.array([r["peak_extra_bytes"] for r in dense], float), rcond=None)[0]
        k = np.linalg.lstsq(A, np.array([r["kept_extra_bytes"] for r in dense], float), rcond=None)[0]
        growth = {
            "seconds_fixed": s[0],
            "seconds_per_cell": s[1],
            "peak_bytes_fixed": b[0],
            "peak_bytes_per_cell": b[1],
            "kept_bytes_per_cell": k[1],
        }
    empty = None
    base = next((r for r in dense if r["cells"] == padded_cells or abs(r["cells"] / padded_cells - 1) < 0.01), None)
    padded = next((r for r in runs if r["pad"] > 1), None)
    if base and padded:
        empty = {
            "cells_ratio": padded["cells"] / base["cells"],
            "seconds_ratio": padded["build_seconds"] / base["build_seconds"],
            "peak_bytes_ratio": padded["peak_extra_bytes"] / base["peak_extra_bytes"],
            "peak_bytes_per_empty_cell": (padded["peak_extra_bytes"] - base["peak_extra_bytes"])
            / (padded["cells"] - base["cells"]),
        }
    return {"runs": runs, "growth": growth, "empty": empty}


# ---------------------------------------------------------------------------------- report


def target_text(target: float) -> str:
    """0.003 -> '0.3%', 0.01 -> '1%'."""
    return f"{100 * target:g}%"


def plot(results: list[dict], methods: list[Method], picture: str, times: dict | None = None) -> str:
    """One figure, a panel per view: seconds against relative L2 (log-log), each method's
    runs as points and its Pareto front as a line, the reference's noise dashed, and where a
    time to 1% is extrapolated (`times`: time_to_error per view), the fit dotted up to it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter

    cols = min(3, len(results))
    rows = -(-len(results) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.2 * rows), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax in axes.ravel()[len(results) :]:
        ax.axis("off")
    for ax, result in zip(axes.ravel(), results):
        for i, method in enumerate(methods):
            runs = [r for r in result["records"] if r["method_key"] == method.key]
            if not runs:
                continue
            colour = colours[i % len(colours)]
            ax.scatter([r["seconds"] for r in runs], [100 * r["rel_l2"] for r in runs], s=14, color=colour, alpha=0.6)
            front = pareto_front(runs, "rel_l2")
            ax.plot(
                [r["seconds"] for r in front],
                [100 * r["rel_l2"] for r in front],
                "-",
                color=colour,
                label=method.label,
            )
            fit = (times or {}).get(result["view"], {}).get(method.key, {}).get(f"{FIT_TARGET:g}", {})
            if fit.get("how") == "extrapolated":  # e = sqrt(a^2 + c / t), from the last run to the target
                t = np.geomspace(front[-1]["seconds"], fit["seconds"], 32)
                ref_noise = result["references"][method.interpolation]["noise_rel_l2"]
                # the fit is of the errors less the reference's noise: drawn with it added back
                ax.plot(t, 100 * np.sqrt(fit["floor"] ** 2 + fit["c"] / t + ref_noise**2), ":", color=colour)
        for interpolation, ref in result["references"].items():
            ax.axhline(
                100 * ref["noise_rel_l2"], color="black", ls="--", lw=0.7, label=f"reference's noise ({interpolation})"
            )
        for target in TARGETS:
            ax.axhline(100 * target, color="grey", lw=0.5)
        ax.axvline(0.5, color="grey", lw=0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        for axis in (ax.xaxis, ax.yaxis):  # plain numbers on the log axes, not powers of ten
            axis.set_major_formatter(FormatStrFormatter("%g"))
        ax.set_title(f"{result['label']}, {result['size']}x{result['size']}", fontsize=9)
        ax.set_xlabel("seconds (2 cores)")
        ax.set_ylabel("relative L2 from the RTE reference (%)")
        ax.legend(fontsize=6)
    fig.tight_layout()
    os.makedirs(os.path.dirname(picture), exist_ok=True)
    fig.savefig(picture, dpi=90)
    plt.close(fig)
    return picture


def pct(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{100 * x:.{digits}f}%"


def when(t: dict) -> str:
    """A time_to result in words."""
    how = t.get("how")
    if how == "measured":
        return f"{t['seconds']:.2f} s"
    if how == "at most":
        return f"<= {t['seconds']:.2f} s"
    if how == "extrapolated":
        return f"~{t['seconds']:.3g} s (fit)"
    if how == "never":
        return f"never (floor {pct(t['floor'])})"
    if how == "not reached":
        return f"not reached ({pct(t['best'])} at {t['best_seconds']:.1f} s)"
    if how == "not resolved":
        return "not resolved"
    return "-"


def ratio_text(r: dict) -> str:
    if not r.get("ratio"):
        return f"- ({r.get('why', 'not run')})"
    sign = {"at least": ">= ", "at most": "<= "}.get(r.get("bound"), "")
    fit = " (fit)" if "extrapolated" in r.get("how", "") else ""
    return f"{sign}{r['ratio']:.3g}x{fit}"


HEAVY_TAILED = 0.8  # a typical pixel below this share of the image's mean ratio: heavy-tailed noise


def pixel_agreement(image: np.ndarray, reference: np.ndarray) -> dict:
    """The image's mean over the reference's, and its typical pixel's ratio to the reference:
    the pixels taken by increasing ratio (RGB summed), the ratio of the one that brings the
    count to half of the reference's light. Noise spread over every pixel leaves the two
    alike; an estimator whose light comes by rare bright paths has the right mean while
    most of the light's pixels have not yet met one (the typical pixel far below the mean),
    and its two halves, both missing those paths, agree better than either does with the truth."""
    a = np.asarray(image, np.float64)[..., :3].sum(-1).ravel()
    b = np.asarray(reference, np.float64)[..., :3].sum(-1).ravel()
    lit = b > 0
    if not lit.any():
        return {"mean_ratio": None, "typical_pixel_ratio": None}
    ratio, light = a[lit] / b[lit], b[lit]
    order = np.argsort(ratio)
    half = np.searchsorted(np.cumsum(light[order]), 0.5 * light.sum())
    return {"mean_ratio": float(a.mean() / b.mean()), "typical_pixel_ratio": float(ratio[order][half])}


def unexplained_error(record: dict, ref_noise: float) -> str:
    """The sentence on what of an engine's error is neither its own noise nor the reference's,
    unless its noise is heavy-tailed (pixel_agreement), where its own noise from two halves
    understates it and the rest tells nothing of the model."""
    rest = np.sqrt(max(record["rel_l2"] ** 2 - record["own_noise_rel_l2"] ** 2 - ref_noise**2, 0.0))
    head = (
        f"{record['method']}: {pct(record['rel_l2'])} from the reference, its own noise "
        f"{pct(record['own_noise_rel_l2'])} and the reference's {pct(ref_noise)}, "
    )
    typical, mean = record.get("typical_pixel_ratio"), record.get("mean_ratio")
    if typical is not None and mean and typical < HEAVY_TAILED * mean:
        return head + (
            f"but its noise is heavy-tailed: its typical pixel (by the reference's light) is {typical:.2g} of the "
            f"reference's while its image's mean is {mean:.2f} of it (most pixels have not yet met the rare bright "
            "paths that carry their light, and a few have met one), so the two halves, alike in missing them, "
            "understate its noise, and the rest of its error is not to be read as a difference of model."
        )
    return head + (
        f"so about {pct(rest)} is neither (a difference of model or a bias; none is expected of Mitsuba, whose "
        "medium is the core's, while Cycles reads the voxels repeated 4x4x4 and interpolated)."
    )


def write_report(result: dict, methods: list[Method], folder: str = DOCS) -> None:
    """docs/cache.md and its plot (in `folder` and folder/images)."""
    views = result["views"]
    picture = os.path.join(folder, "images", "cache_pareto.png")
    if views:
        plot(views, methods, picture, result.get("time_to_error"))
    lines = [
        "# The lighting cache: time against error",
        "",
        (
            f"Written by `bench/bench_cache.py` (`make bench-cache`) on {result['date']}, on {result['machine']}"
            + (
                ", in the quick check's settings (throwaway references: these numbers measure nothing)"
                if result["quick"]
                else ""
            )
            + ". "
            + (
                "(The run's load was not recorded.) "
                if "load_before" not in result
                else f"**The machine was not quiet (a load of {result['load_before']:.1f} before the run began, "
                f"{os.cpu_count()} cores): the seconds are noisy (tens of per cent) and to be taken again on a quiet "
                "machine; the errors are not affected.** "
                if result["load_before"] > 0.5
                else f"The machine was quiet (a load of {result['load_before']:.2f} before the run began). "
            )
            + "Times run from creating the renderer to its last pass (the cache's build included); the firesmoke "
            "runs of the cache and the baseline are the best of three, the others run once. Mitsuba 3 and Cycles "
            "render each point as two halves of half the samples (their own noise, printed), at the view's size; "
            "Cycles' time is its command's render time (Blender's start-up and the import not counted). "
            "firesmoke's samples per pixel are adaptive, as Blender's final render takes them at its defaults "
            "(a quarter in every pixel, at least 2, the rest in proportion to each pixel's measured noise; "
            "docs/theory.md), except the line 'uniform samples'. Errors: relative L2 over the RGB pixels against the view's RTE reference (the reference estimator "
            "at many samples, two independent halves; its noise is the halves' relative difference over 2)."
        ),
        "",
        f"![time against error](images/{os.path.basename(picture)})",
        "",
        "## The views and their references",
        "",
        "| view | case | size | reference spp | its noise (rel L2) | rendered in | file |",
        "|---|---|---|---|---|---|---|",
    ]
    for v in views:
        for interpolation, ref in v["references"].items():
            lines.append(
                f"| {v['label']} ({interpolation}) | `{v['case']}` | {v['size']}x{v['size']} | "
                f"{ref['samples']} | {pct(ref['noise_rel_l2'])} | {ref['seconds'] / 60:.0f} min "
                f"({ref.get('date', '')}) | `{ref.get('file', '')}` |"
            )
    for skipped in result.get("skipped_views", []):
        lines.append(f"| {skipped['label']} | `{skipped['case']}` | skipped: {skipped['why']} | | | | |")
    lines += [
        "",
        (
            "A method's error holds the reference's own noise in squares (e^2 = e_true^2 + n^2), so the "
            "tables also give sqrt(e^2 - n^2). Inside the hot layer the reference estimator's light comes by rare "
            "paths that reach the flame's neighbourhood, weak by then: since its roulette spares them by the light "
            "there (docs/theory.md, the reference estimator) its noise falls as 1 / sqrt(samples), and that view's "
            "reference reached 0.5% (before, 1.69% at 98304 samples in 43 minutes, falling slower; the two agree "
            "within that noise, 1.56%). A target counts at a view where the reference's noise is at most "
            f"{RESOLVED_SHARE:g} of it. The control-variate mode does not help there (noisier than the reference "
            "estimator alone): the likely cause, not measured apart, is the cache's frozen noise beside the camera "
            "(few photons reach it), which its correction must undo. The 0.3% "
            "target needs a reference of 0.15%: the demo's view has one (rendered in two runs, the second "
            "made it quieter with samples of new seeds, `make bench-cache-references`); at the other views "
            "0.3% is not resolved."
        ),
        "",
    ]
    lines += [
        "## Time to reach " + ", ".join(target_text(t) for t in TARGETS),
        "",
        (
            "On each method's Pareto front, errors less the reference's noise: measured (interpolated in "
            "log-log between the runs around the target), else '~' from the fit e^2 = a^2 + c / t to the front "
            "(a: the floor the method tends to), 'never' where the floor is above the target, 'not reached' "
            "below three runs."
        ),
        "",
        "| view | method | " + " | ".join(f"to {target_text(t)}" for t in reversed(TARGETS)) + " | least error | fit: floor a, c |",
        "|---|---|" + "---|" * len(TARGETS) + "---|---|",
    ]
    for v in views:
        for key, per_target in result["time_to_error"][v["view"]].items():
            method = next(m for m in methods if m.key == key)
            runs = [r for r in v["records"] if r["method_key"] == key]
            best = min(runs, key=lambda r: r["rel_l2"])
            fits = [t for t in per_target.values() if "floor" in t]
            fit = f"{pct(fits[0]['floor'])}, {fits[0]['c']:.3g}" if fits else "-"
            reached = " | ".join(when(per_target.get(f"{t:g}", {})) for t in reversed(TARGETS))
            lines.append(
                f"| {v['view']} | {method.label} | {reached} | {pct(best['rel_l2'])} in {best['seconds']:.2f} s | "
                f"{fit} |"
            )
    others = [m for m in methods if m.key in RATIO_AGAINST]
    lines += [
        "",
        (
            "Ratios of the time to reach each target, the other method's over the cache's (how many times "
            "faster the cache is; the cache is the faster at that target of its sweep and its sweep with the "
            "cells at the fire cut finer, said in the ratio's note; '-' where either does not reach it, and why):"
        ),
        "",
        "| view | " + " | ".join(f"{m.label} / cache at {target_text(t)}" for m in others for t in TARGETS) + " |",
        "|---|" + "---|" * (len(others) * len(TARGETS)),
    ]
    for v in views:
        cells = []
        for m in others:
            for t in TARGETS:
                r = result["ratios"][v["view"]].get(m.key, {}).get(f"{t:g}", {})
                cells.append(ratio_text(r))
        lines.append(f"| {v['view']} | " + " | ".join(cells) + " |")
    for v in views:
        base = next((r for r in v["records"] if r["method_key"] == BASELINE), None)
        lines += [
            "",
            f"## {v['label']}, {v['size']}x{v['size']}",
            "",
            f"Measured {v.get('date', '?')}"
            + (
                f" at {v['started']}, a load of {v['load_before']:.2f} before its run began."
                if "load_before" in v
                else " (an earlier run: its load was not recorded)."
            ),
            "",
            "| method | seconds | build s | rel L2 | less ref. noise | RMS 0-255 | own noise | seconds / baseline |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in v["records"]:
            lines.append(
                f"| {r['method']} | {r['seconds']:.2f} | {r['build_seconds']:.2f} | {pct(r['rel_l2'])} | "
                f"{pct(r['rel_l2_less_reference_noise'])} | {r['rms_255']:.2f} | "
                f"{pct(r['own_noise_rel_l2'])} | " + (f"{r['seconds'] / base['seconds']:.1f}x |" if base else "- |")
            )
        for method in methods:  # what of an engine's error is neither its noise nor the reference's
            own = [r for r in v["records"] if r["method_key"] == method.key and r["own_noise_rel_l2"] is not None]
            if not own:
                continue
            last = max(own, key=lambda r: r["settings"]["samples"])
            ref_noise = v["references"][last["interpolation"]]["noise_rel_l2"]
            lines += ["", unexplained_error(last, ref_noise)]
        if v.get("viewport"):
            vp = v["viewport"]
            lines += [
                "",
                (
                    f"The viewport (100x100): after a build of {vp['build_seconds']:.2f} s a preview pass takes "
                    f"{1000 * vp['seconds']:.0f} ms (target 50 ms; best of five)."
                ),
            ]
    lines += ["", "## Targets of issue 16", ""]
    for v in views:
        cache = [r for r in v["records"] if r["method_key"] in CACHE_METHODS]
        if not cache:
            continue
        fast = [r for r in cache if r["seconds"] <= 0.5]
        best_fast = min(fast, key=lambda r: r["rel_l2"]) if fast else None
        under5 = [r for r in cache if r["seconds"] <= 5]
        best5 = min(under5, key=lambda r: r["rel_l2"]) if under5 else None
        lines.append(
            f"- {v['label']}: 1% in under 0.5 s "
            + ("met" if best_fast and best_fast["rel_l2"] <= 0.01 else "not met")
            + (
                f" (best under 0.5 s: {best_fast['method']}, {pct(best_fast['rel_l2'])})"
                if best_fast
                else " (no cache run under 0.5 s)"
            )
            + "; 0.3% in under 5 s "
            + ("met" if best5 and best5["rel_l2"] <= 0.003 else "not met")
            + (f" (best under 5 s: {pct(best5['rel_l2'])})" if best5 else "")
            + "."
        )
    lines += scale_report(result.get("scale"))
    lines += [
        "",
        "## Adding a method",
        "",
        (
            "`METHODS` in `bench/bench_cache.py` is the list of methods, one line each: a line such as "
            '`Method("cache_unbiased", "lighting cache, control variate", "firesmoke", {"mode": "cache_unbiased"}, '
            "points(samples=(4, 16, 64)), 3)` (key, label, engine, the core's settings, the runs, best of 3) puts "
            "it on every view's curve and in every table. A method whose settings say "
            '`"interpolation": "trilinear"` is measured against trilinear references, which '
            "`make bench-cache-references` renders once (the view in the hot layer takes hours). The ratios compare "
            f'`CACHE_METHODS` ({", ".join(CACHE_METHODS)}) with `RATIO_AGAINST` ({", ".join(RATIO_AGAINST)}); '
            "`--views` and `--methods` "
            "take a subset (the views not taken keep their last results)."
        ),
    ]
    os.makedirs(folder, exist_ok=True)
    with atomic_output(folder, "cache.md", overwrite=True) as temporary, open(temporary, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {os.path.relpath(folder, ROOT)}/cache.md and its plot")


def scale_report(s: dict | None) -> list[str]:
    if not s or not s.get("runs"):
        return []
    mib = 2**20
    lines = [
        "",
        "## Scale: the cache's build on finer grids",
        "",
        (
            f"room_fire_small at t = 12 s resampled to finer grids (each cell the value of the source cell holding "
            f"its centre), {s['runs'][0]['photons']} photons (the default), the build alone (its first pass on a "
            "16x16 camera), best of three fresh processes. Memory: the peak resident memory the build added over "
            "the process before it (VmHWM after clearing it), and what stays with the renderer afterwards."
        ),
        "",
        "| cells | grid | scattering cells | build s | peak memory added | kept afterwards |",
        "|---|---|---|---|---|---|",
    ]
    for r in s["runs"]:
        lines.append(
            f"| {r['cells']:,}{' (padded)' if r['pad'] > 1 else ''} | {'x'.join(map(str, r['shape']))} | "
            f"{r['scattering_cells']:,} | {r['build_seconds']:.2f} | {r['peak_extra_bytes'] / mib:.0f} MiB | "
            f"{r['kept_extra_bytes'] / mib:.0f} MiB |"
        )
    g, e = s.get("growth"), s.get("empty")
    if g:
        lines += [
            "",
            (
                f"Growth (least squares over the dense grids): build {g['seconds_fixed']:.2f} s + "
                f"{1e9 * g['seconds_per_cell']:.0f} ns per cell; peak memory {g['peak_bytes_per_cell']:.0f} bytes "
                f"per cell (+ {max(g['peak_bytes_fixed'], 0.0) / mib:.1f} MiB), of which "
                f"{g['kept_bytes_per_cell']:.0f} bytes per cell stay with the renderer (the in-scattering and its "
                "slopes, 12 floats in every scattering cell; the photons' 64-bit sums, 88 bytes in every cell they "
                "reach, and the fluence, flux and halves as floats, 44 bytes, are freed once the slopes are made)."
            ),
        ]
    if e:
        lines += [
            "",
            (
                f"Empty cells: the 1M-cell fire centred in {e['cells_ratio']:.1f} times as many cells of empty "
                f"space builds in {e['seconds_ratio']:.2f} times the time with {e['peak_bytes_ratio']:.2f} times "
                f"the peak memory ({e['peak_bytes_per_empty_cell']:.0f} bytes per empty cell)."
                + (
                    " Empty cells cost nothing measurable in time (within this machine's noise)"
                    if e["seconds_ratio"] < 1.15
                    else " Empty cells cost time"
                )
                + (
                    " nor in memory."
                    if e["peak_bytes_ratio"] < 1.15
                    else ", and memory. The cache's loops and the pages of its arrays that are written are only "
                    "those of the grid's bricks (8^3 cells) that hold anything; what an empty cell still costs is the "
                    "memory page it shares with such cells (the arrays are in the grid's storage order, z fastest, "
                    "so an active brick's rows along z bring the rest of their pages with them) and the photons' "
                    "walk across the empty bricks."
                )
            ),
        ]
    return lines


# ------------------------------------------------------------------------------------ main


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", default=QUICK, help="check the machinery in a few minutes")
    parser.add_argument("--views", help="comma-separated view keys (default: all)")
    parser.add_argument("--methods", help="comma-separated method keys (default: all)")
    parser.add_argument(
        "--references",
        action="store_true",
        help="render the missing or stale references (hours) and save them; nothing else",
    )
    parser.add_argument("--fresh", action="store_true", help="with --references: render them again even if saved")
    parser.add_argument("--no-scale", action="store_true", help="leave out the scale measurements")
    parser.add_argument(
        "--scale-only", action="store_true", help="only the scale measurements (merged into cache.json)"
    )
    parser.add_argument(
        "--report-only", action="store_true", help="rewrite docs/cache.md from bench/results/cache.json"
    )
    parser.add_argument("--scale-child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.scale_child:
        cells, pad = (int(x) for x in args.scale_child.split(","))
        print("RESULT " + json.dumps(scale_child(cells, pad)))
        sys.stdout.flush()
        os._exit(0)
    views = [v for v in VIEWS if not args.views or v.key in args.views.split(",")]
    methods = [m for m in METHODS if not args.methods or m.key in args.methods.split(",") or m.key == BASELINE]
    if args.quick:
        methods = [quick_method(m) for m in methods]
    saved_path = os.path.join(RESULTS, "cache.json")
    if args.report_only:
        with open(saved_path) as fh:
            result = json.load(fh)
        derive(result)
        write_report(result, METHODS)
        return 0
    present = [v for v in views if os.path.exists(v.case)]
    skipped = [
        {"view": v.key, "label": v.label, "case": case_label(v.case), "why": "case not found"}
        for v in views
        if v not in present
    ]
    for s in skipped:
        print(f"  {s['view']}: skipped, {s['case']} is not there")
    print(f"machine: {machine()}")
    if args.references:
        for view in present:
            scene = view_scene(view)
            for interpolation in dict.fromkeys(m.interpolation for m in METHODS):
                saved = None if args.fresh else load_reference(view, scene, interpolation)
                if saved is None:
                    print(f"rendering the reference of {view.key} ({interpolation})...", flush=True)
                    render_reference(view, scene, interpolation)
                elif saved["noise_rel_l2"] > view.reference_noise and saved["samples"] < view.reference_max_spp:
                    print(
                        f"making the reference of {view.key} ({interpolation}) quieter: "
                        f"{100 * saved['noise_rel_l2']:.2f}% at {saved['samples']} spp...",
                        flush=True,
                    )
                    render_reference(view, scene, interpolation, extend=saved)
        return 0
    started = time.perf_counter()
    result = {
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d"),
        "quick": args.quick,
        # what else ran on the machine: the 1-minute load average before this run began
        "load_before": os.getloadavg()[0],
        "started": time.strftime("%H:%M"),
        "views": [],
        "skipped_views": skipped,
        "time_to_error": {},
        "ratios": {},
    }
    selected = set() if args.scale_only else {v.key for v in views}
    if not args.scale_only:
        for view in present:
            size = max(16, view.size // 4) if args.quick else view.size
            print(f"{view.label}, {size}x{size}:", flush=True)
            v = bench_view(view, methods, size, args.quick)
            if not v["records"]:
                why = "no reference (make bench-cache-references)"
                result["skipped_views"].append({"view": view.key, "label": view.label, "case": v["case"], "why": why})
                continue
            v.update({"date": result["date"], "machine": result["machine"], "load_before": result["load_before"],
                      "started": result["started"]})
            result["views"].append(v)
    # The views not selected this time (--views, --scale-only) keep their last results, and
    # the scale its last with --no-scale.
    previous = {}
    if os.path.exists(saved_path) and not args.quick:
        with open(saved_path) as fh:
            previous = json.load(fh)
    order = [v.key for v in VIEWS]
    for v in previous.get("views", []):
        if v["view"] not in selected and v["view"] in order:
            result["views"].append(v)
    result["views"].sort(key=lambda v: order.index(v["view"]))
    result["skipped_views"] += [
        s
        for s in previous.get("skipped_views", [])
        if s["view"] not in selected and s["view"] not in {v["view"] for v in result["views"]}
    ]
    if not args.no_scale:
        print("scale:", flush=True)
        result["scale"] = scale(args.quick)
    elif "scale" in previous:
        result["scale"] = previous["scale"]
    derive(result)
    result["seconds"] = time.perf_counter() - started
    records = [r for v in result["views"] for r in v["records"]]
    result["runs"] = records
    # The quick check measures nothing worth keeping: its results go to build/bench/quick/.
    folder = os.path.join(WORK, "quick") if args.quick else RESULTS
    os.makedirs(folder, exist_ok=True)
    with atomic_output(folder, "cache.json", overwrite=True) as temporary, open(temporary, "w") as fh:
        json.dump(result, fh, indent=1, default=float)
    write_report(result, METHODS, os.path.join(WORK, "quick") if args.quick else DOCS)
    print(f"done in {result['seconds'] / 60:.1f} min")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # skip teardown: Blender's openvdb binding reports spurious nanobind leaks
