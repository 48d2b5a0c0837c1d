"""What the Blender import operator does, without Blender: VDB sequences on disk, the
fire lights of each frame (the light-emitting voxels, T > 1000 K, with the default fire
model), the obstruction boxes, and a camera that frames the fire. The operator in blender/ turns
these plain results into Blender objects."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .fds.case import FdsCase
from .fds.summary import timeline
from .scene import scene_from_frame
from .vdb import write_frame


@dataclass
class Sequence:
    """One `.vdb` per Blender frame 1..frame_count (CHID_0001.vdb ...), each a hard link (or
    copy) of the file of the FDS frame nearest that frame's time."""

    folder: str
    files: list[str]
    frame_times_s: list[float]       # FDS time shown at each Blender frame
    source_frames: list[int] = field(default_factory=list)
    # FDS frame index -> its fire lights, (n, 6) float32: x y z (m), r g b intensity (W/sr)
    fire_lights: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def first_file(self) -> str:
        return self.files[0]


def export_sequence(case: FdsCase, folder: str, fps: float, t_start: float | None = None,
                    t_end: float | None = None, source: str = "auto", progress=None) -> Sequence:
    """Write the frames of [t_start, t_end] (FDS seconds) as a VDB sequence at `fps`."""
    if not fps > 0:
        raise ValueError(f"frame rate {fps} must be > 0")
    times = timeline(case, source)
    if len(times) == 0:
        raise ValueError(f"{case.path}: no quantity with complete frames to import")
    t0 = float(times[0]) if t_start is None else float(t_start)
    t1 = float(times[-1]) if t_end is None else float(t_end)
    if t1 < t0:
        raise ValueError(f"time range {t0}..{t1} s is empty")
    count = int(np.floor((t1 - t0) * fps + 1e-9)) + 1
    os.makedirs(folder, exist_ok=True)
    written: dict[int, str] = {}
    lights: dict[int, np.ndarray] = {}
    files, shown, used = [], [], []
    for f in range(count):
        t = t0 + f / fps
        n = int(np.argmin(np.abs(times - t)))
        if n not in written:
            frame = case.read(float(times[n]), source=source)
            scene = scene_from_frame(frame)  # the default fire model: the VDB's emission and the fire lights
            written[n] = write_frame(os.path.join(folder, f"{case.chid}_fds_{n:04d}.vdb"), frame, case.chid,
                                     case.fds_version, scene.emission)
            lights[n] = np.ascontiguousarray(scene.lights[:, :6])
        path = os.path.join(folder, f"{case.chid}_{f + 1:04d}.vdb")
        if os.path.lexists(path):
            os.remove(path)
        try:
            os.link(written[n], path)
        except OSError:  # file systems without hard links
            import shutil

            shutil.copyfile(written[n], path)
        files.append(path)
        shown.append(float(times[n]))
        used.append(n)
        if progress is not None:
            progress(f + 1, count)
    return Sequence(folder, files, shown, used, lights)


def obstruction_boxes(case: FdsCase) -> list[tuple[float, float, float, float, float, float]]:
    """Every obstruction with a volume, as (xmin, xmax, ymin, ymax, zmin, zmax) in metres."""
    boxes = []
    for mesh in case.meshes:
        for ob in mesh.index.obstructions:
            b = ob.bounds_m
            if b[1] > b[0] and b[3] > b[2] and b[5] > b[4]:
                boxes.append(tuple(float(v) for v in b))
    return boxes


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
    from .fds.boundary import boundary_walls

    frame = case.read(time_s, ["hrrpuv"])
    g = frame.grid
    q = np.maximum(frame.fields["hrrpuv_kw_m3"], 0.0)
    centres = [g.min_corner_m[a] + (np.arange(g.shape[a]) + 0.5) * g.spacing_m[a] for a in range(3)]
    lo, hi = np.array(g.min_corner_m, float), np.array(g.max_corner_m, float)
    if q.max() > 0:
        w = q / q.sum()
        target = np.array([(w.sum(axis=tuple(b for b in range(3) if b != a)) * centres[a]).sum() for a in range(3)])
        burning = np.nonzero(q > 0.1 * q.max())
        size = max(float(centres[a][burning[a]].max() - centres[a][burning[a]].min() + g.spacing_m[a])
                   for a in range(3))
        # Level with the middle of the flame's height, not its heat-weighted centre (its base).
        target[2] = 0.5 * (centres[2][burning[2]].min() + centres[2][burning[2]].max())
    else:
        target = 0.5 * (lo + hi)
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
