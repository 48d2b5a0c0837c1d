"""What the Blender import operator does, without Blender: VDB sequences on disk, the
fire lights of each frame (the light-emitting voxels, T > 1000 K, with the default fire
model), the obstruction boxes, and a camera that frames the fire. The operator in blender/ turns
these plain results into Blender objects."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .. import core
from ..fds.case import AMBIENT_TEMPERATURE_K, FIELDS, FdsCase
from ..fds.summary import timeline
from ..files import safe_name
from ..render.scene import scene_from_fields
from ..render.vdb import write_frame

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

    @property
    def first_file(self) -> str:
        return self.files[0]

    def strongest_frame(self) -> int:
        """The Blender frame (0-based) whose fire lights give off the most light (0 without fire)."""
        power = {n: float(lights[:, 3:6].sum()) for n, lights in self.fire_lights.items()}
        if not self.source_frames or not any(power.values()):
            return 0
        return max(range(len(self.source_frames)), key=lambda f: (power.get(self.source_frames[f], 0.0), -f))

    @property
    def has_fire(self) -> bool:
        """Whether any imported frame has a light-emitting voxel (a fire light)."""
        return any(len(lights) for lights in self.fire_lights.values())


@dataclass
class FrameSchedule:
    """Which FDS time each Blender frame shows. Blender frame n (1-based) is at
    (n - 1) / fps seconds of playback, and shows FDS time t_start + that / time_scale."""

    times_s: list[float]              # FDS time of each Blender frame
    t_start_s: float
    t_end_s: float
    warnings: list[str] = field(default_factory=list)


def _light_objects(lights: np.ndarray) -> np.ndarray:
    """The Sequence's fire lights, (n, 6) x y z r g b, from the core's rows (core.light_fields)."""
    fields = core.light_fields()
    return np.ascontiguousarray(np.concatenate([lights[:, fields["position"].columns],
                                                lights[:, fields["rgb"].columns]], axis=1))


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
    import gets its own, so a second import of a case never overwrites the first's files.
    The CHID is the case's text: it is made a plain file name (files.safe_name) first."""
    chid = safe_name(chid)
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
    def write(name: str, time_s: float, how: str):
        """Write one frame; its path and fire lights. All meshes are read as blocks of touching
        meshes (FdsCase.read_sparse), each block's scene made and dropped in turn."""
        if mesh:
            frame = case.read(time_s, read_keys, interpolation=how, source=source, mesh=mesh)
            blocks = [frame]
        else:
            frame = case.read_sparse(time_s, read_keys, interpolation=how, source=source)
            blocks = frame.blocks
        keep = {FIELDS[k][0] for k in chosen}
        emission, lights = [], []
        for block in blocks:
            # A case without temperature or HRRPUV output is cold smoke: ambient, no heat release.
            fields = dict(block.fields)
            fields.setdefault("temperature_k", np.full(block.grid.shape, AMBIENT_TEMPERATURE_K, np.float32))
            fields.setdefault("hrrpuv_kw_m3", np.zeros(block.grid.shape, np.float32))
            if "extinction_per_m" not in fields:
                raise ValueError(f"{case.path}: neither soot density nor extinction can be read at t = {time_s:g} s "
                                 f"from source {source!r}; nothing to render")
            # The default fire model: the VDB's emission and the fire lights.
            scene = scene_from_fields(fields, block.grid, block.solid)
            emission.append(scene.emission)
            lights.append(_light_objects(scene.lights))
            del scene, fields
            block.fields = {k: v for k, v in block.fields.items() if k in keep}
        path = write_frame(os.path.join(folder, name), frame, case.chid, case.fds_version,
                           emission[0] if mesh else emission)
        return path, np.concatenate(lights) if len(lights) > 1 else lights[0]

    count = len(schedule.times_s)
    stem = safe_name(case.chid)  # the case's text, as a plain file name
    for f, t in enumerate(schedule.times_s):
        n = int(np.argmin(np.abs(strided - t)))
        index = int(np.argmin(np.abs(times - strided[n])))  # the FDS frame's index in the whole run
        path = os.path.join(folder, f"{stem}_{f + 1:04d}.vdb")
        exact = interpolation == "nearest" or abs(float(strided[n]) - t) < 1e-6
        if exact:
            if index not in written:
                written[index], lights[index] = write(f"{stem}_fds_{index:04d}.vdb", float(strided[n]), "nearest")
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
            # Its fire lights are keyed by -(Blender frame), never an FDS frame index.
            _, lights[-(f + 1)] = write(os.path.basename(path), t, "linear")
            shown.append(t)
            used.append(-(f + 1))
        files.append(path)
        if progress is not None:
            progress(f + 1, count)
    return Sequence(folder, files, shown, used, lights, list(schedule.warnings))


def obstruction_boxes(case: FdsCase) -> list[tuple[float, float, float, float, float, float]]:
    """Every obstruction with a volume, as (xmin, xmax, ymin, ymax, zmin, zmax) in metres."""
    boxes = []
    for mesh in case.meshes:
        for ob in mesh.index.obstructions:
            b = ob.bounds_m
            if b[1] > b[0] and b[3] > b[2] and b[5] > b[4]:
                boxes.append(tuple(float(v) for v in b))
    return boxes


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


def _fire_centre(case: FdsCase, time_s: float):
    """The case's global grid, the heat-release-weighted centre of the fire at `time_s` (the
    domain's centre where nothing burns) and the span (lo, hi per axis, m) of the cell
    centres burning at more than a tenth of the peak HRRPUV (None without fire): what both
    cameras aim at. Read block by block (meshes far apart: only their cells)."""
    sparse = case.read_sparse(time_s, ["hrrpuv"])
    g = case.global_grid()
    total, moment, peak = 0.0, np.zeros(3), 0.0
    for block in sparse.blocks:
        q = np.maximum(block.fields["hrrpuv_kw_m3"], 0.0)
        peak = max(peak, float(q.max(initial=0.0)))
        mass = float(q.sum(dtype=np.float64))
        if mass > 0:
            centres = _centres(block.grid)
            total += mass
            moment += [float((q.sum(axis=tuple(b for b in range(3) if b != a), dtype=np.float64) * centres[a]).sum())
                       for a in range(3)]
    if total <= 0:
        return g, np.array([0.5 * (g.min_corner_m[a] + g.max_corner_m[a]) for a in range(3)]), None
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for block in sparse.blocks:
        burning = np.nonzero(block.fields["hrrpuv_kw_m3"] > 0.1 * peak)
        if burning[0].size:
            centres = _centres(block.grid)
            for a in range(3):
                lo[a] = min(lo[a], float(centres[a][burning[a]].min()))
                hi[a] = max(hi[a], float(centres[a][burning[a]].max()))
    return g, moment / total, (lo, hi)


def _centres(g) -> list[np.ndarray]:
    return [g.min_corner_m[a] + (np.arange(g.shape[a]) + 0.5) * g.spacing_m[a] for a in range(3)]


def framing_camera(case: FdsCase, time_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at): looking at the heat-release-weighted centre of the fire from
    inside the domain, towards -y, from 90% of the way to the far +y side."""
    g, centre, _ = _fire_centre(case, time_s)
    target = [float(v) for v in centre]
    y_far = g.max_corner_m[1]
    z_mid = 0.5 * (g.min_corner_m[2] + g.max_corner_m[2])
    position = (target[0], target[1] + 0.9 * (y_far - target[1]), max(target[2], z_mid))
    return position, tuple(target)


# The imported camera's horizontal field of view: a 21 mm lens on Blender's 36 mm sensor,
# wide enough to show a room's fire with the furniture around it.
IMPORT_CAMERA_FOV_DEG = 80.0


def import_camera(case: FdsCase, time_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at) of the camera the importer makes: a person's view of the fire.

    It looks at the heat-release-weighted centre of the fire at `time_s`, level with it or
    lower, from the horizontal direction (+-x, +-y) with the most room. In a closed room
    (the domain's walls, fds/boundary.py) it stands inside, a tenth of the way from the far
    wall and low (a sixth of the room's height up, under the hot layer a fire makes); where
    that side is open it stands outside, far enough back (1.6 times the flame's size
    over the tangent of half the field of view) to show the whole flame."""
    from ..fds.boundary import boundary_walls

    g, target, burning = _fire_centre(case, time_s)
    lo, hi = np.array(g.min_corner_m, float), np.array(g.max_corner_m, float)
    if burning is not None:
        b_lo, b_hi = burning
        size = max(float(b_hi[a] - b_lo[a] + g.spacing_m[a]) for a in range(3))
        # Level with the middle of the flame's height, not its heat-weighted centre (its base).
        target[2] = 0.5 * (b_lo[2] + b_hi[2])
    else:
        size = float(np.max(hi - lo)) / 2
    walls = [w.bounds_m() for w in boundary_walls(case.index)]

    def closed(point) -> bool:
        return any(b[0] - 1e-6 <= point[0] <= b[1] + 1e-6 and b[2] - 1e-6 <= point[1] <= b[3] + 1e-6
                   and b[4] - 1e-6 <= point[2] <= b[5] + 1e-6 for b in walls)

    height = hi[2] - lo[2]
    roof = closed((target[0], target[1], hi[2]))
    eye_z = min(lo[2] + height / 6, target[2]) if roof else target[2]
    back = 1.6 * max(size, 0.25) / np.tan(np.radians(IMPORT_CAMERA_FOV_DEG) / 2)
    boxes = np.array(obstruction_boxes(case), float).reshape(-1, 6)
    best = None
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            edge = hi[axis] if sign > 0 else lo[axis]
            room = abs(edge - target[axis])
            wall_point = target.copy()
            wall_point[axis], wall_point[2] = edge, eye_z
            distance = 0.9 * room if closed(wall_point) else max(back, room + 0.5 * back)
            # Step closer until nothing stands between the camera and the fire (the last
            # fifth of the way, the burning object itself, does not count).
            for d in np.linspace(distance, 0.2 * distance, 9):
                eye = target.copy()
                eye[axis] += sign * d
                eye[2] = eye_z
                if not _segment_blocked(eye, eye + 0.8 * (target - eye), boxes):
                    break
            else:
                d = 0.0
            if best is None or d > best[0]:
                best = (d, eye)
    position = best[1] if best[0] > 0 else target + np.array([0.0, back, 0.0])
    return tuple(float(v) for v in position), tuple(float(v) for v in target)


def _segment_blocked(a: np.ndarray, b: np.ndarray, boxes: np.ndarray) -> bool:
    """Does the segment a-b pass through any (xmin, xmax, ymin, ymax, zmin, zmax) box (slabs)?"""
    if len(boxes) == 0:
        return False
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (boxes[:, 0::2] - a) / d
        t1 = (boxes[:, 1::2] - a) / d
    near = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1)).max(axis=1)
    far = np.where(np.isnan(t1), np.inf, np.maximum(t0, t1)).min(axis=1)
    # Axes along which the segment does not move: inside the slab or not at all.
    flat = d == 0
    outside = (flat & ((a < boxes[:, 0::2]) | (a > boxes[:, 1::2]))).any(axis=1)
    return bool(np.any(~outside & (near <= far) & (far >= 0.0) & (near <= 1.0)))
