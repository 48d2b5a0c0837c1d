"""Viewport preview of the FIRESMOKE engine: a low-resolution progressive image rendered
on a worker thread and drawn with the `gpu` module.

view_update (main thread, on depsgraph changes: a setting, the frame, an object) reads
the scene into plain data; view_draw (main thread) works out the view's camera, starts a
new job when the view, the size or the scene changed, and draws the latest image the
job has made, without waiting for it. The job (a Python thread; the native core releases
the GIL while it renders) adds one sample per pixel per pass up to the scene's samples
and stops at once when a newer job replaces it. A timer on the main thread asks for a
redraw whenever the job has a new image. The preview renders at most PREVIEW_PIXELS
pixels (the region scaled down) with the thesis marcher and the scene's settings.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from mathutils import Matrix

from ..render.from_blender import pinhole
from ..render.marcher import Camera, Marcher
from . import sync
from .final import unsupported_camera

PREVIEW_PIXELS = 160 * 120
REDRAW_INTERVAL_S = 0.1  # how often the main thread looks for a new image of the job


class SyncFailed(Exception):
    pass


def camera_from_view(view_matrix: Matrix, window_matrix: Matrix, to_local: Matrix, width: int,
                     height: int) -> Camera:
    """The pinhole camera of a perspective 3D view (its view and window matrices), in the
    volume's local frame, at width x height pixels."""
    if abs(window_matrix[3][3]) > 1e-9:
        raise SyncFailed("the FIRESMOKE preview needs a perspective view (orthographic is not supported): "
                         "View > Perspective/Orthographic, or Numpad 5")
    # window_matrix[1][1] = 1 / tan(fov_y / 2) for a symmetric perspective projection.
    fov_y = 2.0 * math.atan(1.0 / window_matrix[1][1])
    return pinhole(np.array(to_local @ view_matrix.inverted()), fov_y, width, height)


class PreviewJob(threading.Thread):
    """Progressive samples of one view on a worker thread; `latest()` is its newest image."""

    def __init__(self, scene, camera: Camera, settings: dict, samples: int, on_image=None, earlier=None):
        super().__init__(name="firesmoke preview", daemon=True)
        self.scene, self.camera, self.settings, self.target = scene, camera, settings, samples
        self.on_image = on_image
        self.cancelled = threading.Event()
        self.lock = threading.Lock()
        self.image, self.samples, self.version, self.error = None, 0, 0, None
        # The job of the same scene and settings before this view: its renderer (and its
        # lighting cache) is taken over once that job has stopped, instead of built again.
        self.earlier = earlier
        self.marcher = None

    def run(self) -> None:
        try:
            marcher = None
            if self.earlier is not None:
                self.earlier.join()  # cancelled: returns within a pass's cancel latency
                marcher, self.earlier = self.earlier.marcher, None
            if marcher is not None:
                marcher.set_camera(self.camera)
            else:
                marcher = Marcher(self.scene, self.camera, **self.settings)
            self.marcher = marcher
            while marcher.samples < self.target and not self.cancelled.is_set():
                # the core releases the GIL: the UI goes on meanwhile; a new view stops the pass
                marcher.render(1, cancel=self.cancelled.is_set)
                image = marcher.image()
                with self.lock:
                    self.image, self.samples, self.version = image, marcher.samples, self.version + 1
                if self.on_image is not None:
                    self.on_image()
        except Exception as exc:  # noqa: BLE001 - shown in the viewport's stats line, not raised on a thread
            with self.lock:
                self.error = str(exc)

    def latest(self) -> tuple[np.ndarray | None, int, int]:
        """(image or None, samples in it, version)."""
        with self.lock:
            return self.image, self.samples, self.version

    def cancel(self) -> None:
        self.cancelled.set()


class Preview:
    """One viewport's progressive image. `redraw` (main thread) asks Blender to draw again."""

    def __init__(self, redraw=None):
        self.redraw = redraw
        self.scene = None
        self.to_local = None
        self.settings = None
        self.samples = 0
        self.camera_problem = None  # why the scene camera cannot be previewed, if it cannot
        self.generation = 0         # bumped by every update: a job of an older one is stale
        self.job: PreviewJob | None = None
        self.job_generation = -1
        self.key = None
        self.error = None
        self.drawn_version = -1
        self.texture = None
        self._timer = None

    def update(self, depsgraph) -> None:
        """Read the scene (main thread); the next draw starts a new job."""
        props = depsgraph.scene.firesmoke
        try:
            self.scene, self.to_local = sync.lit_scene(depsgraph, props)
            self.error = None
        except (sync.SyncError, ValueError, OSError) as exc:
            self.scene, self.error = None, str(exc)
        camera = depsgraph.scene.camera
        self.camera_problem = unsupported_camera(camera) if camera is not None else None
        # The preview renders with the lighting cache when the scene asks for it (built once
        # per frame and edit, kept while the view moves, then passes at the emission-absorption
        # cost); else in thesis mode.
        self.settings = dict(props.marcher_settings(), mode="cache" if props.mode in ("cache", "cache_unbiased") else "thesis")
        self.samples = props.samples
        self.generation += 1

    def request(self, region, region_data) -> None:
        """Make sure a job renders this view (main thread; never waits)."""
        if self.scene is None:
            self.stop()
            return
        if getattr(region_data, "view_perspective", "PERSP") == "CAMERA" and self.camera_problem:
            self.stop()
            self.error = self.camera_problem
            return
        scale = min(1.0, math.sqrt(PREVIEW_PIXELS / max(1, region.width * region.height)))
        width, height = max(1, int(region.width * scale)), max(1, int(region.height * scale))
        key = (tuple(map(tuple, region_data.view_matrix)), tuple(map(tuple, region_data.window_matrix)), width,
               height, self.generation)
        if self.job is not None and key == self.key:
            return
        try:
            camera = camera_from_view(region_data.view_matrix, region_data.window_matrix, self.to_local, width,
                                      height)
        except SyncFailed as exc:
            self.stop()
            self.error = str(exc)
            return
        # Only the view changed (same scene, settings and edit generation): the new job
        # takes over the old one's renderer, so the lighting cache is not built again.
        earlier = self.job if self.job is not None and self.job_generation == self.generation else None
        self.stop()
        self.error = None
        self.key = key
        self.job_generation = self.generation
        self.job = PreviewJob(self.scene, camera, self.settings, self.samples, earlier=earlier)
        self.job.start()
        self._watch()

    def latest(self) -> tuple[np.ndarray | None, int]:
        """The newest image of the current job and its samples (never waits)."""
        if self.job is None:
            return None, 0
        image, samples, _ = self.job.latest()
        if self.job.error:
            self.error = self.job.error
        return image, samples

    def stop(self) -> None:
        if self.job is not None:
            self.job.cancel()
        self.job, self.key = None, None

    def _watch(self) -> None:
        """A main-thread timer that asks for a redraw while the job makes new images."""
        import bpy

        if self.redraw is None or (self._timer is not None and bpy.app.timers.is_registered(self._timer)):
            return

        def poll():
            job = self.job
            if job is None:
                self._timer = None
                return None
            if job.latest()[2] != self.drawn_version:
                try:
                    self.redraw()
                except ReferenceError:  # the viewport's engine is gone
                    self.stop()
                    self._timer = None
                    return None
            if not job.is_alive() and job.latest()[2] == self.drawn_version:
                self._timer = None
                return None
            return REDRAW_INTERVAL_S

        self._timer = poll
        bpy.app.timers.register(poll, first_interval=REDRAW_INTERVAL_S)


def draw(engine, context, depsgraph, preview: Preview) -> None:
    """Draw the preview's latest image with Blender's display transform."""
    import gpu
    from gpu_extras.presets import draw_texture_2d

    preview.request(context.region, context.region_data)
    image, samples = preview.latest()
    if image is None:
        engine.update_stats("", f"FIRESMOKE preview: {preview.error or 'starting'}")
        return
    h, w = image.shape[:2]
    version = preview.job.latest()[2]
    if preview.texture is None or version != preview.drawn_version:
        # Blender textures run bottom to top; the core's rows top to bottom.
        buffer = gpu.types.Buffer("FLOAT", w * h * 4, np.ascontiguousarray(image[::-1]).ravel().tolist())
        preview.texture = gpu.types.GPUTexture((w, h), format="RGBA16F", data=buffer)
        preview.drawn_version = version
    gpu.state.blend_set("ALPHA_PREMULT")
    engine.bind_display_space_shader(depsgraph.scene)
    draw_texture_2d(preview.texture, (0, 0), context.region.width, context.region.height)
    engine.unbind_display_space_shader()
    gpu.state.blend_set("NONE")
    engine.update_stats("", f"FIRESMOKE preview {w}x{h} | sample {samples}/{preview.samples}")
