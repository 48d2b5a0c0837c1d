"""Viewport preview of the FIRESMOKE engine: a low-resolution progressive image, drawn with
the `gpu` module, that starts again when the view, the frame or a setting changes.

view_update (main thread, on depsgraph changes) rebuilds the render scene; view_draw adds
one sample to every preview pixel and draws the image, then asks for another redraw
until the scene's sample count is reached, so the viewport stays responsive. The preview
renders at most PREVIEW_PIXELS pixels (the region scaled down) with the thesis marcher
and the scene's settings.
"""

import math

import numpy as np
from mathutils import Matrix

from ..marcher import Camera, Marcher
from . import sync

PREVIEW_PIXELS = 160 * 120


class SyncFailed(Exception):
    pass


def camera_from_view(view_matrix: Matrix, window_matrix: Matrix, to_local: Matrix, width: int,
                     height: int) -> Camera:
    """The pinhole camera of a perspective 3D view (its view and window matrices), in the
    volume's local frame, at width x height pixels."""
    if abs(window_matrix[3][3]) > 1e-9:
        raise SyncFailed("the FIRESMOKE preview needs a perspective view (orthographic is not supported)")
    # window_matrix[1][1] = 1 / tan(fov_y / 2) for a symmetric perspective projection.
    fov_y = 2.0 * math.atan(1.0 / window_matrix[1][1])
    return sync.pinhole(to_local @ view_matrix.inverted(), fov_y, width, height)


class Preview:
    """One viewport's progressive image."""

    def __init__(self):
        self.scene = None
        self.to_local = None
        self.marcher = None
        self.key = None
        self.error = None

    def update(self, depsgraph) -> None:
        try:
            self.scene, self.to_local = sync.lit_scene(depsgraph, depsgraph.scene.firesmoke)
            self.error = None
        except (sync.SyncError, ValueError, OSError) as exc:
            self.scene, self.error = None, str(exc)
        self.marcher = None  # the scene or a setting changed: start again

    def step(self, depsgraph, region, region_data) -> np.ndarray | None:
        """Add a sample and return the preview (h, w, 4) image, or None if nothing to show."""
        if self.scene is None:
            return None
        scale = min(1.0, math.sqrt(PREVIEW_PIXELS / max(1, region.width * region.height)))
        width, height = max(1, int(region.width * scale)), max(1, int(region.height * scale))
        key = (tuple(map(tuple, region_data.view_matrix)), tuple(map(tuple, region_data.window_matrix)), width,
               height)
        props = depsgraph.scene.firesmoke
        if self.marcher is None or key != self.key:
            try:
                camera = camera_from_view(region_data.view_matrix, region_data.window_matrix, self.to_local, width,
                                          height)
            except SyncFailed as exc:
                self.error = str(exc)
                return None
            settings = dict(props.marcher_settings(), mode="thesis")
            self.marcher, self.key = Marcher(self.scene, camera, **settings), key
        if self.marcher.samples < props.samples:
            self.marcher.render(1)
        return self.marcher.image()


def draw(engine, context, depsgraph, preview: Preview) -> None:
    """Draw the preview with Blender's display transform; ask for more until converged."""
    import gpu
    from gpu_extras.presets import draw_texture_2d

    image = preview.step(depsgraph, context.region, context.region_data)
    if image is None:
        engine.update_stats("", f"FIRESMOKE preview: {preview.error or 'nothing to render'}")
        return
    h, w = image.shape[:2]
    # Blender textures run bottom to top; the core's rows top to bottom.
    buffer = gpu.types.Buffer("FLOAT", w * h * 4, np.ascontiguousarray(image[::-1]).ravel().tolist())
    texture = gpu.types.GPUTexture((w, h), format="RGBA16F", data=buffer)
    gpu.state.blend_set("ALPHA_PREMULT")
    engine.bind_display_space_shader(depsgraph.scene)
    draw_texture_2d(texture, (0, 0), context.region.width, context.region.height)
    engine.unbind_display_space_shader()
    gpu.state.blend_set("NONE")
    samples, target = preview.marcher.samples, depsgraph.scene.firesmoke.samples
    engine.update_stats("", f"FIRESMOKE preview {w}x{h} | sample {samples}/{target}")
    if samples < target:
        engine.tag_redraw()
