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
