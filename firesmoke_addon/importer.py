"""What the Blender import operator does, without Blender: VDB sequences on disk, the
fire lights of each frame (the light-emitting voxels, T > 1000 K, with the default fire
model), the obstruction boxes, and a camera that frames the fire. The operator in blender/ turns
these plain results into Blender objects."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .fds.case import AMBIENT_TEMPERATURE_K, FdsCase
from .fds.summary import timeline
from .scene import scene_from_fields, scene_from_frame
from .vdb import write_frame

INTERPOLATIONS = ("nearest", "linear")
# The grids a render needs whatever the artist picks: the medium (extinction) and the fire
# (temperature, HRRPUV) give the emission grid and the fire lights.
RENDER_QUANTITIES = ("extinction", "temperature", "hrrpuv")


@dataclass
class Sequence:
    """One `.vdb` per Blender frame 1..frame_count (CHID_0001.vdb ...), each a hard link (or
    copy) of the file of the FDS frame nearest that frame's time (nearest interpolation), or
    its own file blended from the two FDS frames around it (linear)."""

    folder: str
    files: list[str]
    frame_times_s: list[float]       # FDS time shown at each Blender frame
    source_frames: list[int] = field(default_factory=list)
    # FDS frame index -> its fire lights, (n, 6) float32: x y z (m), r g b intensity (W/sr)
    fire_lights: dict[int, np.ndarray] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    emission_max_w_m3_sr: float = 0.0   # the largest source term j over the imported frames
    extinction_max_per_m: float = 0.0   # the largest extinction over the imported frames

    @property
    def first_file(self) -> str:
        return self.files[0]

    @property
    def has_fire(self) -> bool:
        """Whether any imported frame has a light-emitting voxel (a fire light)."""
        return any(len(lights) for lights in self.fire_lights.values())

    @property
    def emission_scale(self) -> float:
        """K = max(j) / max(max extinction, 1 /m), at least 1: the import's Cycles/EEVEE
        material shows j / K per metre (see crosscheck.emission_scale for why)."""
        return max(self.emission_max_w_m3_sr / max(self.extinction_max_per_m, 1.0), 1.0)


@dataclass
class FrameSchedule:
    """Which FDS time each Blender frame shows. Blender frame n (1-based) is at
    (n - 1) / fps seconds of playback, and shows FDS time t_start + that / time_scale."""

    times_s: list[float]              # FDS time of each Blender frame
    t_start_s: float
    t_end_s: float
    warnings: list[str] = field(default_factory=list)


def frame_schedule(fds_times_s: np.ndarray, fps: float, t_start_s: float | None = None,
                   t_end_s: float | None = None, time_scale: float = 1.0) -> FrameSchedule:
    """The Blender frames of an import (FrameSchedule). Times outside the run are clamped
    to its first and last frame, with a warning. `time_scale` is Blender seconds per FDS
    second (2: the fire plays at half speed)."""
    if not fps > 0:
        raise ValueError(f"frame rate {fps} must be > 0")
    if not (np.isfinite(time_scale) and time_scale > 0):
        raise ValueError(f"time scale {time_scale} (Blender s per FDS s) must be > 0")
    times = np.asarray(fds_times_s, np.float64)
    if len(times) == 0:
        raise ValueError("no complete frames to import")
    first, last = float(times[0]), float(times[-1])
    t0 = first if t_start_s is None else float(t_start_s)
    t1 = last if t_end_s is None else float(t_end_s)
    if not (np.isfinite(t0) and np.isfinite(t1)):
        raise ValueError(f"time range {t0}..{t1} s is not finite")
    if t1 < t0:
        raise ValueError(f"time range {t0:g}..{t1:g} s is empty (the end is before the start)")
    warnings = []
    c0, c1 = min(max(t0, first), last), min(max(t1, first), last)
    if (c0, c1) != (t0, t1):
        warnings.append(f"time range {t0:g}..{t1:g} s lies partly outside the run's frames ({first:g}..{last:g} s); "
                        f"clamped to {c0:g}..{c1:g} s")
    count = int(np.floor((c1 - c0) * time_scale * fps + 1e-9)) + 1
    return FrameSchedule([c0 + f / (fps * time_scale) for f in range(count)], c0, c1, warnings)


def unique_cache_folder(base: str, chid: str) -> str:
    """A new folder base/firesmoke_cache/CHID, or CHID_2, CHID_3, ... if that exists: every
    import gets its own, so a second import of a case never overwrites the first's files."""
    root = os.path.join(base, "firesmoke_cache")
    os.makedirs(root, exist_ok=True)
    for n in range(1, 100_000):
        folder = os.path.join(root, chid if n == 1 else f"{chid}_{n}")
        try:
            os.mkdir(folder)  # atomic: two imports at once cannot both get one name
        except FileExistsError:
            continue
        return folder
    raise OSError(f"{root}: no free cache folder name for {chid}")


def export_sequence(case: FdsCase, folder: str, fps: float, t_start: float | None = None,
                    t_end: float | None = None, source: str = "auto", progress=None, *, stride: int = 1,
                    time_scale: float = 1.0, interpolation: str = "nearest", mesh: int | None = None,
                    quantities: list[str] | None = None) -> Sequence:
    """Write the frames of [t_start, t_end] (FDS seconds, clamped to the run) as a VDB
    sequence at `fps` into `folder` (frame_schedule for the timing). `mesh` picks one mesh
    (on its own grid; None: all meshes on the global grid); `quantities` the grids written
    (FIELDS keys; the emission grid and fire lights always come from extinction,
    temperature and HRRPUV, read whatever is picked)."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation {interpolation!r} is not one of {', '.join(INTERPOLATIONS)}")
    from .fds.case import FIELDS

    chosen = list(FIELDS) if quantities is None else list(quantities)
    unknown = [q for q in chosen if q not in FIELDS]
    if unknown or not chosen:
        raise ValueError(f"quantities {chosen} must be some of {', '.join(FIELDS)}")
    times = timeline(case, source)
    if len(times) == 0:
        skipped = "; ".join(f"{os.path.basename(p)}: {why}" for p, why in case.skipped_files.items())
        raise ValueError(f"{case.path}: no quantity with complete frames to import from source {source!r}"
                         + (f" (left out: {skipped})" if skipped else ""))
    if int(stride) < 1:
        raise ValueError(f"stride {stride} must be 1 or more")
    strided = times[::int(stride)]
    schedule = frame_schedule(strided, fps, t_start, t_end, time_scale)
    os.makedirs(folder, exist_ok=True)
    read_keys = sorted(set(chosen) | set(RENDER_QUANTITIES) | {"soot_density", "absorption"})
    written: dict = {}
    lights: dict[int, np.ndarray] = {}
    files, shown, used = [], [], []
    j_max = sigma_max = 0.0

    def write(name: str, time_s: float, how: str) -> str:
        nonlocal j_max, sigma_max
        frame = case.read(time_s, read_keys, interpolation=how, source=source, mesh=mesh)
        # A case without temperature or HRRPUV output is cold smoke: ambient, no heat release.
        fields = dict(frame.fields)
        fields.setdefault("temperature_k", np.full(frame.grid.shape, AMBIENT_TEMPERATURE_K, np.float32))
        fields.setdefault("hrrpuv_kw_m3", np.zeros(frame.grid.shape, np.float32))
        if "extinction_per_m" not in fields:
            raise ValueError(f"{case.path}: neither soot density nor extinction can be read at t = {time_s:g} s "
                             f"from source {source!r}; nothing to render")
        # The default fire model: the VDB's emission and the fire lights.
        scene = scene_from_fields(fields, frame.grid, frame.solid)
        j_max = max(j_max, float(scene.emission.max()) if scene.emission.size else 0.0)
        sigma_max = max(sigma_max, float(scene.sigma_t.max()) if scene.sigma_t.size else 0.0)
        keep = {FIELDS[k][0] for k in chosen}
        frame.fields = {k: v for k, v in frame.fields.items() if k in keep}
        path = write_frame(os.path.join(folder, name), frame, case.chid, case.fds_version, scene.emission)
        return path, scene

    count = len(schedule.times_s)
    for f, t in enumerate(schedule.times_s):
        n = int(np.argmin(np.abs(strided - t)))
        index = int(np.argmin(np.abs(times - strided[n])))  # the FDS frame's index in the whole run
        path = os.path.join(folder, f"{case.chid}_{f + 1:04d}.vdb")
        exact = interpolation == "nearest" or abs(float(strided[n]) - t) < 1e-6
        if exact:
            if index not in written:
                written[index], scene = write(f"{case.chid}_fds_{index:04d}.vdb", float(strided[n]), "nearest")
                lights[index] = np.ascontiguousarray(scene.lights[:, :6])
            if os.path.lexists(path):
                os.remove(path)
            try:
                os.link(written[index], path)
            except OSError:  # file systems without hard links
                import shutil

                shutil.copyfile(written[index], path)
            shown.append(float(strided[n]))
            used.append(index)
        else:
            # Linear: this frame's own file, each quantity blended from its two FDS frames around t.
            _, scene = write(os.path.basename(path), t, "linear")
            # Its fire lights are keyed by -(Blender frame), never an FDS frame index.
            lights[-(f + 1)] = np.ascontiguousarray(scene.lights[:, :6])
            shown.append(t)
            used.append(-(f + 1))
        files.append(path)
        if progress is not None:
            progress(f + 1, count)
    return Sequence(folder, files, shown, used, lights, list(schedule.warnings), j_max, sigma_max)


def obstruction_boxes(case: FdsCase) -> list[tuple[float, float, float, float, float, float]]:
    """Every obstruction with a volume, as (xmin, xmax, ymin, ymax, zmin, zmax) in metres."""
    boxes = []
    for mesh in case.meshes:
        for ob in mesh.index.obstructions:
            b = ob.bounds_m
            if b[1] > b[0] and b[3] > b[2] and b[5] > b[4]:
                boxes.append(tuple(float(v) for v in b))
    return boxes


BLENDER_DEFAULT_FOV_Y_DEG = 39.6  # a 50 mm lens on Blender's 36 mm sensor, square image


def display_emission_scale(case: FdsCase, time_s: float, position, target, size: int = 24,
                           samples: int = 4, mesh: int | None = None, source: str = "auto") -> float:
    """K_display >= 1: the 99.5th percentile of the brightest channel (W/(m2 sr)) of a small FIRESMOKE
    render (thesis marcher, size x size, `samples` spp) of the frame at `time_s` from the
    import camera. The import's Cycles/EEVEE material divides the fire's source term by
    it, so the brightest part of what that camera sees lands near 1 at exposure 0 (a flame
    seen directly, j around 1e5 W/(m3 sr), is otherwise white; smoke lit by a fire it
    hides is dark but not divided by more than 1)."""
    from .marcher import Camera, Marcher

    frame = case.read(time_s, list(RENDER_QUANTITIES) + ["soot_density"], source=source, mesh=mesh)
    scene = scene_from_frame(frame)
    camera = Camera(tuple(map(float, position)), tuple(map(float, target)), BLENDER_DEFAULT_FOV_Y_DEG, size, size)
    marcher = Marcher(scene, camera, seed=7)
    marcher.render(samples, samples)
    # The brightest channel, not luminance: a flame's red is about three times its luminance.
    peak = np.asarray(marcher.image(), np.float64)[..., :3].max(axis=-1)
    high = float(np.percentile(peak, 99.5)) if peak.size else 0.0
    return max(high, 1.0) if np.isfinite(high) else 1.0


NEUTRAL_GREY_RGB = (0.6, 0.6, 0.6)  # display (sRGB) 0..1, for obstructions without a colour


def obstruction_colours(case: FdsCase) -> list[tuple[float, float, float]]:
    """The Smokeview colour (display sRGB, 0..1) of each box of `obstruction_boxes`, in the
    same order: the obstruction's own colour (OBST colour index -3), else that of the
    surface most of its six faces carry, else NEUTRAL_GREY_RGB."""
    surfaces = case.index.surfaces
    colours = []
    for mesh in case.meshes:
        for ob in mesh.index.obstructions:
            b = ob.bounds_m
            if not (b[1] > b[0] and b[3] > b[2] and b[5] > b[4]):
                continue
            colour = ob.colour_rgb
            if colour is None and ob.surface_indices:
                counts = {i: ob.surface_indices.count(i) for i in ob.surface_indices}
                top = max(counts, key=lambda i: (counts[i], -i))
                if 0 <= top < len(surfaces):
                    colour = surfaces[top].colour_rgb
            colours.append(tuple(float(c) for c in (colour or NEUTRAL_GREY_RGB)))
    return colours


def srgb_to_linear(rgb) -> tuple[float, ...]:
    """Display sRGB (0..1) to the linear values Blender's colour sockets hold."""
    c = np.clip(np.asarray(rgb, np.float64), 0.0, 1.0)
    return tuple(float(v) for v in np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4))


def framing_camera(case: FdsCase, time_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at): looking at the heat-release-weighted centre of the fire from
    inside the domain, towards -y, from 90% of the way to the far +y side."""
    frame = case.read(time_s, ["hrrpuv"])
    q = np.maximum(frame.fields["hrrpuv_kw_m3"], 0.0)
    g = frame.grid
    centres = [g.min_corner_m[a] + (np.arange(g.shape[a]) + 0.5) * g.spacing_m[a] for a in range(3)]
    if q.sum() > 0:
        w = q / q.sum()
        target = [float((w.sum(axis=tuple(b for b in range(3) if b != a)) * centres[a]).sum()) for a in range(3)]
    else:
        target = [0.5 * (g.min_corner_m[a] + g.max_corner_m[a]) for a in range(3)]
    y_far = g.max_corner_m[1]
    z_mid = 0.5 * (g.min_corner_m[2] + g.max_corner_m[2])
    position = (target[0], target[1] + 0.9 * (y_far - target[1]), max(target[2], z_mid))
    return position, tuple(target)
