"""Frame sequences of an FDS case, one task per frame, serial or on a Dask cluster. No bpy.

    job = SequenceJob(smv, "out/room_####.exr", frames, camera, ...)   # blender/cli.py builds it
    run(job, workers=2)                  # a LocalCluster of 2 worker processes
    run(job, scheduler="tcp://host:8786")  # an existing dask.distributed cluster

What is decided once for the whole sequence lives in the `SequenceJob` (plain data, pickled
to the workers): the camera, the lamps, the scene's surfaces (obstructions and walls), the
world, the render settings and the view exposure. The headless command builds it from the
Blender scene of its import (blender/sync.py: what FIRESMOKE would render in Blender), so
a Dask worker needs no bpy: `render_frame` reads the frame from the case, builds its
volume (scene.scene_from_fields, the fire model of the job's settings), renders it with
the native core and writes it. Each frame is:

- atomic: the image, then its stats (`IMAGE.json`), each go to a unique temporary name in
  the output folder and are renamed when complete (files.atomic_output), so a killed worker
  leaves no partial file under a final name;
- resumable: a frame is complete when its stats file exists, parses and names this job
  (`SequenceJob.key`); a rerun skips complete frames and renders the others again; frames of
  a different job (other settings) in the same names are an error, not overwritten;
- deterministic: the core draws every sample from a stream keyed by (seed, pixel, sample),
  so any worker and thread count gives the same bits; the effect planner runs afresh for
  every frame (its reuse between frames would depend on which frames a worker had before),
  and a time budget (whose samples would depend on the worker's speed) is refused;
- logged: the driver appends one JSON line per frame (`NAME_frames.jsonl` beside the
  images: times, samples, planner decisions, warnings, worker) and shows a progress bar
  with an estimate (tqdm on a terminal, a plain line per frame otherwise);
- exposed once: the job's view exposure (exposure.py, from the whole run) for every frame.

Images: `.exr` (linear radiance, W/(m2 sr), RGBA float, OpenImageIO of the bpy wheel),
`.npy` (the same array), `.png` (8-bit, through Blender's OpenColorIO configuration with
the job's view transform, look and exposure, as Blender's colour management; no dither).
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import importlib.util
import json
import logging
import math
import os
import re
import socket
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..fds.case import FIELDS
from ..files import OutputError, atomic_output, output_folder
from ..render.marcher import Camera, Marcher
from ..render.passes import pass_pixels, passes
from ..render.scene import Lamp, Surfaces, scene_from_sparse, with_ambient_fields

IMAGE_TYPES = (".exr", ".png", ".npy")
# What the Blender import writes into each VDB and the FIRESMOKE engine reads back
# (render/vdb.py read_scene_fields): the same fields, so a frame here is the frame there.
READ_QUANTITIES = sorted(set(FIELDS) | {"extinction", "temperature", "hrrpuv", "soot_density", "absorption"})
SCENE_FIELDS = tuple(field for field, _grid, _units in FIELDS.values())
# Settings that change how fast a frame renders, not its pixels: left out of the job's key.
NOT_IN_KEY = {"threads", "samples_per_pass"}
MAX_FRAMES = 1_000_000


class SequenceError(ValueError):
    """A sequence that cannot be rendered as asked; the message says what and where."""


# --- Frames and names ------------------------------------------------------------------


def parse_frames(text: str, run_times_s, fps: float | None = None) -> tuple[list[tuple[int, float]], list[str]]:
    """`A:B[:STEP]` as [(frame number, FDS time in s)] and warnings.

    Without `fps`: A, B and STEP are FDS seconds; the frames are A, A + STEP, ... up to B,
    numbered 1, 2, ...; without STEP, every FDS output frame from the one nearest A to the
    one nearest B. With
    `fps`: A, B and STEP are Blender frame numbers (integers >= 0); frame n shows FDS time
    t0 + (n - 1) / fps (t0 the run's first output time: frame 1 is the start, as the
    importer's default), and is numbered n. Times outside the run are clamped to its first
    or last frame, with a warning."""
    parts = str(text).split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise SequenceError(f"--frames {text}: expected A:B or A:B:STEP (numbers)")
    start, end = values[0], values[1]
    step = values[2] if len(values) == 3 else None
    if end < start:
        raise SequenceError(f"--frames {text}: the end {end:g} is before the start {start:g}")
    if step is not None and not step > 0:
        raise SequenceError(f"--frames {text}: the step {step:g} must be > 0")
    times = np.asarray(run_times_s, np.float64)
    if times.size == 0:
        raise SequenceError("the case has no complete frames to render")
    first, last = float(times[0]), float(times[-1])
    if fps is not None:
        if not (math.isfinite(fps) and fps > 0):
            raise SequenceError(f"--fps {fps}: expected a frame rate > 0")
        if any(v != int(v) for v in values) or start < 0:
            raise SequenceError(f"--frames {text} with --fps: expected Blender frame numbers (integers >= 0)")
        numbers = list(range(int(start), int(end) + 1, int(step or 1)))
        frames = [(n, first + (n - 1) / fps) for n in numbers]
    elif step is None:
        # FDS writes at step times (12.0018 for 12): from the output frame nearest A to the one nearest B.
        near = [int(np.argmin(np.abs(times - v))) for v in (start, end)]
        picked = times[near[0] : near[1] + 1]
        frames = [(k + 1, float(t)) for k, t in enumerate(picked)]
    else:
        count = math.floor((end - start) / step + 1e-9) + 1
        frames = [(k + 1, start + k * step) for k in range(count)]
    if len(frames) > MAX_FRAMES:
        raise SequenceError(f"--frames {text}: {len(frames)} frames, more than {MAX_FRAMES:,}")
    warnings = []
    outside = [t for _, t in frames if t < first - 1e-9 or t > last + 1e-9]
    if outside:
        warnings.append(
            f"{len(outside)} of {len(frames)} frames lie outside the run's output ({first:g}..{last:g} "
            f"s); they show its first or last frame"
        )
    return [(n, min(max(t, first), last)) for n, t in frames], warnings


_HASHES = re.compile(r"#+")


def frame_name(pattern: str, number: int) -> str:
    """The file name of frame `number`: the last run of `#` in the name replaced by the
    number, zero-padded to the run's length (Blender's convention: `room_####.exr` ->
    `room_0012.exr`)."""
    runs = list(_HASHES.finditer(pattern))
    if not runs:
        raise SequenceError(f"{pattern}: the output name needs # for the frame number (e.g. NAME_####.exr)")
    run = runs[-1]
    width = run.end() - run.start()
    digits = f"-{abs(number):0{max(1, width - 1)}d}" if number < 0 else f"{number:0{width}d}"
    return pattern[: run.start()] + digits + pattern[run.end() :]


def log_name(pattern: str) -> str:
    """The frame log's name: the output name up to its frame number, + `_frames.jsonl`."""
    runs = list(_HASHES.finditer(pattern))
    stem = pattern[: runs[-1].start()].rstrip("._- ") if runs else os.path.splitext(pattern)[0]
    return f"{stem}_frames.jsonl" if stem else "frames.jsonl"


# --- The job ---------------------------------------------------------------------------


@dataclass
class ViewSettings:
    """Blender's colour management for PNG output (scene.view_settings / display_settings)."""

    exposure_ev: float = 0.0
    view_transform: str = "AgX"
    look: str = "None"
    gamma: float = 1.0
    display: str = "sRGB"


@dataclass
class SequenceJob:
    """Everything a worker needs to render any frame of the sequence (plain data).

    `out` is the output path with `#` for the frame number; `frames` [(number, FDS time s)];
    `scene_options` the fire and medium model (scene.scene_from_fields' keywords);
    `settings` the core's (marcher.SETTINGS names); `budget` None or the planner's budget;
    `surfaces` (triangles (n, 3, 3), albedo (n, 3)) in the volume's frame (metres)."""

    smv: str
    out: str
    frames: list[tuple[int, float]]
    camera: Camera
    settings: dict
    samples: int
    samples_per_pass: int = 1
    scene_options: dict = field(default_factory=dict)
    lamps: list[Lamp] = field(default_factory=list)
    surfaces: tuple[np.ndarray, np.ndarray] | None = None
    transparent: bool = False
    budget: str | float | None = None
    view: ViewSettings = field(default_factory=ViewSettings)
    source: str = "auto"
    warnings: list[str] = field(default_factory=list)
    adaptive_samples: bool = True  # Marcher.render_adaptive, as Blender's final render

    def __post_init__(self):
        self.smv = os.path.abspath(self.smv)
        self.out = os.path.abspath(self.out)
        ext = os.path.splitext(self.out)[1].lower()
        if ext not in IMAGE_TYPES:
            raise SequenceError(f"{self.out}: the image type {ext or '(none)'} is not one of {', '.join(IMAGE_TYPES)}")
        frame_name(os.path.basename(self.out), 0)  # the name has its #
        if "#" in os.path.dirname(self.out):
            raise SequenceError(f"{self.out}: # belongs in the file name, not in the folder")
        numbers = [n for n, _ in self.frames]
        if len(set(numbers)) != len(numbers):
            raise SequenceError("two frames of the sequence have the same number")

    @property
    def folder(self) -> str:
        return os.path.dirname(self.out)

    def image_name(self, number: int) -> str:
        return frame_name(os.path.basename(self.out), number)

    def log_path(self) -> str:
        return os.path.join(self.folder, log_name(os.path.basename(self.out)))

    @property
    def key(self) -> str:
        """A digest of what sets the pixels (not the frame list, threads or paths of other
        frames): a frame's stats carry it, so a rerun knows the frame is this job's."""
        settings = {k: v for k, v in self.settings.items() if k not in NOT_IN_KEY}
        digest = hashlib.sha256()
        text = json.dumps(
            [
                os.path.realpath(self.smv),
                os.path.basename(self.out),
                asdict(self.camera),
                settings,
                self.samples,
                self.adaptive_samples,
                self.scene_options,
                [asdict(lamp) for lamp in self.lamps],
                self.transparent,
                self.budget,
                asdict(self.view),
                self.source,
            ],
            sort_keys=True,
            default=_plain,
        )
        digest.update(text.encode())
        if self.surfaces is not None:
            for array in self.surfaces:
                digest.update(np.ascontiguousarray(array, np.float32).tobytes())
        return digest.hexdigest()[:16]


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


AIM_FRAMES = 24  # output frames of the run the sequence camera's aim is chosen among


def aim_time(case, source: str = "auto", max_frames: int = AIM_FRAMES) -> float:
    """The FDS time the sequence camera aims at (importer.import_camera): the output frame
    that releases the most heat (the sum of positive HRRPUV) among up to `max_frames` spread
    evenly over the whole run, as the importer aims at its strongest frame. From the whole
    run, not the frames asked for, so every range or chunk of a case (Flamenco's tasks) gets
    the same camera; the run's first time when nothing burns."""
    from ..fds.summary import timeline

    times = np.asarray(timeline(case, source), np.float64)
    if times.size == 0:
        raise SequenceError(f"{case.path}: no complete frames to render")
    picks = times[np.unique(np.linspace(0, times.size - 1, min(max_frames, times.size)).round().astype(int))]
    best, best_heat = float(picks[0]), 0.0
    for t in picks:
        q = case.read(float(t), ["hrrpuv"], source=source).fields.get("hrrpuv_kw_m3")
        heat = float(np.maximum(q, 0.0).sum()) if q is not None else 0.0
        if heat > best_heat:
            best, best_heat = float(t), heat
    return best


# --- One frame (runs in a worker) --------------------------------------------------------

_CASES: dict = {}


def _case(smv: str):
    """The worker's opened case (its files memory-mapped once per process)."""
    from ..fds import open_case

    if smv not in _CASES:
        _CASES[smv] = open_case(smv)
    return _CASES[smv]


def frame_scene(job: SequenceJob, time_s: float):
    """The render scene of the FDS frame nearest `time_s` (the importer's nearest frame), with
    the job's lamps and surfaces; and the FDS time it shows."""
    case = _case(job.smv)
    # Sparse: meshes far apart are blocks of their own (a case whose meshes touch is one, its dense grid).
    frame = case.read_sparse(time_s, READ_QUANTITIES, interpolation="nearest", source=job.source)

    def fields(block):
        values = {k: v for k, v in block.fields.items() if k in SCENE_FIELDS}
        if "extinction_per_m" not in values:
            raise SequenceError(
                f"{case.path}: neither soot density nor extinction can be read at t = {time_s:g} s; nothing to render"
            )
        return with_ambient_fields(values, block.grid.shape)

    # The solids are the job's surfaces (the scene's meshes), not the grid's solid cells, as in Blender.
    scene = scene_from_sparse(frame, solid=False, fields=fields, **job.scene_options)
    scene.lamps = list(job.lamps)
    if job.surfaces is not None:
        scene.surfaces = Surfaces(*job.surfaces)
    return scene, float(frame.time_s)


def render_image(job: SequenceJob, time_s: float) -> tuple[np.ndarray, dict]:
    """Frame `time_s` rendered as the job says: (RGBA float32 (H, W, 4) top row first,
    linear W/(m2 sr), Combined as Blender's pass holds it; stats)."""
    started = time.perf_counter()
    scene, shown_s = frame_scene(job, time_s)
    read = time.perf_counter()
    settings, samples, decisions = dict(job.settings), job.samples, []
    if job.budget is not None:
        from ..render.planner import Planner

        plan = Planner().plan(scene, job.camera, settings, job.budget)  # afresh: the same plan on any worker
        scene, settings, samples = plan.scene, plan.settings, plan.samples
        decisions = [d.as_dict() for d in plan.decisions]
    marcher = Marcher(scene, job.camera, **settings)
    done = (marcher.render_adaptive if job.adaptive_samples else marcher.render)(samples, job.samples_per_pass)
    combined = next(p for p in passes() if p.layer == "combined")
    flat = pass_pixels(combined, marcher.image, job.transparent, tuple(settings["background"]))
    h, w = job.camera.height, job.camera.width
    pixels = np.ascontiguousarray(flat.reshape(h, w, 4)[::-1])
    finished = time.perf_counter()
    stats = {
        "fds_time_s": shown_s,
        "samples": int(done),
        "plan": decisions,
        "fire_light_voxels": len(scene.lights),
        "core": {k: marcher.stats()[k] for k in ("grid_blocks", "grid_cells", "grid_bytes")},
        "read_s": read - started,
        "render_s": finished - read,
    }
    return pixels, stats


def render_frame(job: SequenceJob, number: int, time_s: float) -> dict:
    """The task of one frame: read, build, render, write the image and then its stats, each
    atomically; returns the stats (the log line)."""
    started = time.perf_counter()
    folder = output_folder(job.folder)
    name = job.image_name(number)
    pixels, stats = render_image(job, time_s)
    with atomic_output(folder, name, overwrite=True) as temporary:
        write_image(temporary, pixels, os.path.splitext(name)[1].lower(), job.view)
    stats = {
        "frame": int(number),
        "time_s": float(time_s),
        "image": os.path.join(folder, name),
        "job": job.key,
        **stats,
        "width": job.camera.width,
        "height": job.camera.height,
        "exposure_ev": job.view.exposure_ev,
        "warnings": list(job.warnings),
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "seconds": time.perf_counter() - started,
    }
    with atomic_output(folder, name + ".json", overwrite=True) as temporary, open(temporary, "w") as fh:
        json.dump(stats, fh, indent=1)
    return stats


# --- Image files -------------------------------------------------------------------------


def _bpy_site_packages() -> None:
    """Put the bpy wheel's own site-packages (OpenImageIO, PyOpenColorIO) on sys.path."""
    from ..render.vdb import import_openvdb

    with contextlib.suppress(ImportError):
        import_openvdb()


def write_image(path: str, pixels: np.ndarray, kind: str, view: ViewSettings) -> None:
    """Write RGBA float32 (H, W, 4), top row first, to `path` as `kind` (.exr, .npy, .png)."""
    if kind == ".npy":
        with open(path, "wb") as fh:  # a file object: np.save would add .npy to the temporary name
            np.save(fh, pixels)
        return
    if kind == ".png":
        from ..render.images import write_png

        write_png(path, display_rgb(pixels, view) * 255.0)
        return
    _bpy_site_packages()
    import OpenImageIO as oiio

    h, w = pixels.shape[:2]
    out = oiio.ImageOutput.create("openexr")
    if out is None:
        raise OutputError(f"{path}: no OpenEXR writer ({oiio.geterror()})")
    spec = oiio.ImageSpec(w, h, 4, "float")
    spec.attribute("compression", "zip")
    spec.attribute("DateTime", "")  # none: OpenImageIO would stamp the time, and a frame is the same bits anywhere
    if not out.open(path, spec) or not out.write_image(np.ascontiguousarray(pixels, np.float32)):
        raise OutputError(f"{path}: cannot write the EXR ({out.geterror()})")
    out.close()


def read_exr(path: str) -> np.ndarray:
    """An RGBA EXR as float32 (H, W, 4), top row first (OpenImageIO)."""
    _bpy_site_packages()
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(path)
    if image is None:
        raise OSError(f"{path}: cannot open as an EXR ({oiio.geterror()})")
    try:
        return np.asarray(image.read_image(0, 0, 0, 4, "float"), np.float32)
    finally:
        image.close()


def ocio_config_path() -> str:
    """Blender's OpenColorIO configuration, from the bpy wheel (without importing bpy)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.origin:
        raise ImportError("PNG output needs the bpy wheel's colour management (OpenColorIO configuration)")
    found = sorted(
        glob.glob(os.path.join(os.path.dirname(spec.origin), "*", "datafiles", "colormanagement", "config.ocio"))
    )
    if not found:
        raise ImportError(f"no OpenColorIO configuration under {os.path.dirname(spec.origin)}")
    return found[-1]


def display_rgb(pixels: np.ndarray, view: ViewSettings) -> np.ndarray:
    """Linear radiance -> display RGB in 0..1 as Blender's colour management does it: times
    2^exposure, the view transform and look of the display, then the gamma."""
    _bpy_site_packages()
    import PyOpenColorIO as ocio

    config = ocio.Config.CreateFromFile(ocio_config_path())
    rgba = np.ascontiguousarray(pixels, np.float32).copy()
    rgba[..., :3] *= np.float32(2.0**view.exposure_ev)
    rgba[..., 3] = 1.0
    transform = ocio.DisplayViewTransform(src=ocio.ROLE_SCENE_LINEAR, display=view.display, view=view.view_transform)
    if view.look and view.look != "None":
        look = ocio.LookTransform(src=ocio.ROLE_SCENE_LINEAR, dst=ocio.ROLE_SCENE_LINEAR, looks=view.look)
        transform = ocio.GroupTransform([look, transform])
    config.getProcessor(transform).getDefaultCPUProcessor().applyRGBA(rgba)
    rgb = np.clip(rgba[..., :3], 0.0, 1.0)
    if view.gamma != 1.0:
        rgb = rgb ** np.float32(1.0 / view.gamma)
    return rgb


# --- The sequence (runs in the driver) --------------------------------------------------


def frame_stats(job: SequenceJob, number: int) -> dict | None:
    """The stats of a complete frame of this job, None if the frame is to be rendered. A
    complete frame of another job under the same name is an error (not overwritten)."""
    name = job.image_name(number)
    path = os.path.join(job.folder, name + ".json")
    try:
        with open(path, encoding="utf-8") as fh:
            stats = json.load(fh)
    except (OSError, ValueError):
        return None
    if not isinstance(stats, dict) or not os.path.isfile(os.path.join(job.folder, name)):
        return None
    if stats.get("job") != job.key:
        raise SequenceError(
            f"{path}: frame {number} was rendered by another job (other settings, camera or case: "
            f"{stats.get('job')} against {job.key}); write to another folder or name, or remove the "
            "frames to render them again"
        )
    return stats


def _logged_frames(path: str, key: str) -> set[int]:
    frames = set()
    with contextlib.suppress(OSError), open(path, encoding="utf-8") as fh:
        for line in fh:
            with contextlib.suppress(ValueError, TypeError, AttributeError):
                entry = json.loads(line)
                if entry.get("job") == key:
                    frames.add(int(entry["frame"]))
    return frames


class _Log:
    """The sequence's JSON-lines log, appended by the driver only (one writer)."""

    def __init__(self, path: str):
        self.path = path
        if os.path.exists(path) and os.path.getsize(path):
            with open(path, "rb") as fh:
                fh.seek(-1, os.SEEK_END)
                broken = fh.read(1) != b"\n"  # a driver killed mid-line
            if broken:
                with open(path, "a", encoding="utf-8") as fh:
                    fh.write("\n")

    def append(self, stats: dict) -> None:
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(stats, separators=(",", ":")) + "\n")
            fh.flush()
            os.fsync(fh.fileno())


class _Progress:
    """Frames done, with an estimate: tqdm on a terminal, a plain line per frame otherwise."""

    def __init__(self, total: int, done: int, stream=None):
        self.stream = stream or sys.stderr
        self.total, self.done, self.bar, self.started, self.at_start = total, done, None, time.perf_counter(), done
        if self.stream.isatty():
            with contextlib.suppress(ImportError):
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=done, desc="frames", unit="frame", file=self.stream)

    def update(self, stats: dict) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            return
        elapsed = time.perf_counter() - self.started
        rate = elapsed / max(1, self.done - self.at_start)
        print(
            f"frame {stats['frame']} (t = {stats['time_s']:g} s) done: {self.done}/{self.total}, {elapsed:.1f} s, "
            f"about {rate * (self.total - self.done):.0f} s left",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class SequenceResult:
    rendered: list[int]
    skipped: list[int]
    log: str
    seconds: float


def run(
    job: SequenceJob, workers: int = 0, scheduler: str | None = None, retries: int = 3, progress: bool = True
) -> SequenceResult:
    """Render every frame of the job that is not complete: in this process (`workers` 0 and
    no `scheduler`), on a LocalCluster of `workers` processes, or on the cluster at
    `scheduler`. A task whose worker dies, or that fails, is run again up to `retries` times."""
    started = time.perf_counter()
    output_folder(job.folder)
    done = {n: s for n, s in ((n, frame_stats(job, n)) for n, _ in job.frames) if s is not None}
    log = _Log(job.log_path())
    logged = _logged_frames(log.path, job.key)
    for n in sorted(set(done) - logged):  # complete, but the driver stopped before its line
        log.append(done[n])
    todo = [(n, t) for n, t in job.frames if n not in done]
    bar = _Progress(len(job.frames), len(done)) if progress else None
    rendered, failed = [], {}
    try:
        if not todo:
            results = []
        elif workers <= 0 and scheduler is None:
            results = _serial(job, todo)
        else:
            results = _distributed(job, todo, workers, scheduler, retries)
        for number, outcome in results:
            if isinstance(outcome, BaseException):  # the other frames go on; the failures are reported at the end
                failed[number] = outcome
                continue
            log.append(outcome)
            rendered.append(number)
            if bar:
                bar.update(outcome)
    finally:
        if bar:
            bar.close()
    if failed:
        listed = "; ".join(f"frame {n}: {type(e).__name__}: {e}" for n, e in sorted(failed.items())[:5])
        raise SequenceError(
            f"{len(failed)} of {len(todo)} frames failed ({listed}); the others are written, and "
            "running the command again renders only what is missing"
        )
    if len(done) + len(rendered) == len(job.frames):
        _remove_stale_parts(job)
    return SequenceResult(rendered, sorted(done), log.path, time.perf_counter() - started)


def _serial(job: SequenceJob, todo):
    """(frame number, stats or the exception it raised) for each frame, in this process."""
    for n, t in todo:
        try:
            yield n, render_frame(job, n, t)
        except Exception as exc:  # noqa: BLE001 - reported with the frame's number by run()
            yield n, exc


def _remove_stale_parts(job: SequenceJob) -> None:
    """Temporary files that killed workers left beside the frames (files.atomic_output's
    `.NAME.*.part`): removed once every frame is complete, when no task of the job runs."""
    for n, _ in job.frames:
        name = job.image_name(n)
        for stale in glob.glob(os.path.join(glob.escape(job.folder), f".{glob.escape(name)}.*.part")):
            with contextlib.suppress(OSError):
                os.remove(stale)


def _distributed(job: SequenceJob, todo, workers: int, scheduler: str | None, retries: int):
    """(frame number, stats or the exception it raised) for each frame as its task ends on a
    Dask cluster."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise SequenceError("--workers and --scheduler need dask.distributed: pip install 'dask[distributed]'") from exc
    import dask

    cluster = None
    # A worker that dies mid-task makes its task "suspicious"; after this many deaths it
    # fails instead of running again (dask's allowed-failures).
    with dask.config.set({"distributed.scheduler.allowed-failures": retries}):
        if scheduler is None:
            threads = max(1, (os.cpu_count() or 1) // workers)
            if not job.settings.get("threads"):
                job = _with_threads(job, threads)
            # One task at a time per worker process; the core's own threads share the cores.
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        else:
            client = Client(scheduler)
        try:
            futures = [
                client.submit(render_frame, job, n, t, key=f"firesmoke-{job.key}-{n}", retries=retries, pure=False)
                for n, t in todo
            ]
            numbers = {future.key: n for future, (n, _) in zip(futures, todo)}
            for future in as_completed(futures):
                try:
                    yield numbers[future.key], future.result()
                except Exception as exc:  # noqa: BLE001 - the task's own error, or KilledWorker after retries
                    yield numbers[future.key], exc
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def _with_threads(job: SequenceJob, threads: int) -> SequenceJob:
    from dataclasses import replace

    return replace(job, settings={**job.settings, "threads": threads})
