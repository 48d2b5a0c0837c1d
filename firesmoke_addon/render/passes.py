"""The render passes FIRESMOKE hands to Blender: one row per layer of the native core
(marcher.LAYERS), from which the engine's update_render_passes, its final render, the
View Layer's pass toggles and the docs' list all derive.

A layer the core gains becomes a pass by adding its row to PASS_TABLE (the tests fail
until every layer has one). Rows whose layer the core does not have are left out, so
the table may name a layer before the core computes it.

Pixel values (`pass_pixels`) are what Blender stores: float32, rows bottom to top, the
pass's channels interleaved. Combined is linear radiance (W/(m2 sr)) with alpha 1, or,
with Film > Transparent, the radiance without the background seen through the smoke
(premultiplied) and alpha = 1 - mean transmittance, the way Cycles' transparent film
composites over another background.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .marcher import LAYERS


@dataclass(frozen=True)
class RenderPass:
    layer: str        # the core's layer (marcher.LAYERS)
    name: str         # Blender's pass name (the Render Layers node's socket, the EXR layer)
    channels: str     # Blender's channel ids, one letter per channel: "RGBA", "RGB", "Z"
    kind: str         # Blender's pass type: "COLOR" or "VALUE"
    label: str        # the View Layer toggle's label
    description: str  # the toggle's tooltip: what the pass holds, in which unit

    @property
    def toggle(self) -> str | None:
        """The View Layer property that turns the pass on: Blender's own for Depth (Z),
        `view_layer.firesmoke.use_pass_<layer>` for the others, none for Combined."""
        if self.layer == "combined":
            return None
        return "use_pass_z" if self.channels == "Z" else f"use_pass_{self.layer}"


PASS_TABLE = (
    RenderPass("combined", "Combined", "RGBA", "COLOR", "Combined",
               "Everything: radiance (W/(m2 sr)), alpha 1, or 1 - transmittance with Film > Transparent"),
    RenderPass("emission", "Fire Emission", "RGB", "COLOR", "Fire Emission",
               "The fire's own light seen along camera rays (W/(m2 sr))"),
    RenderPass("single", "Single Scattering", "RGB", "COLOR", "Single Scattering",
               "Light of the fire and the lamps scattered once by the smoke (W/(m2 sr))"),
    RenderPass("multiple", "Multiple Scattering", "RGB", "COLOR", "Multiple Scattering",
               "Light scattered more than once (W/(m2 sr))"),
    RenderPass("surface", "Surface", "RGB", "COLOR", "Surface",
               "Light the scene's surfaces (its meshes) reflect towards the camera (W/(m2 sr))"),
    RenderPass("transmittance", "Transmittance", "RGB", "COLOR", "Transmittance",
               "Fraction of the background seen through the smoke (0 to 1; 0 on a surface)"),
    RenderPass("depth", "Depth", "Z", "VALUE", "Z",
               "Distance to the first thing the camera ray meets, in metres (Blender's Depth pass)"),
)


def passes() -> tuple[RenderPass, ...]:
    """The rows of PASS_TABLE whose layer the core computes, Combined first."""
    return tuple(p for p in PASS_TABLE if p.layer in LAYERS)


def layers_without_pass() -> list[str]:
    """Core layers PASS_TABLE has no row for (should be none)."""
    return [layer for layer in LAYERS if layer not in {p.layer for p in PASS_TABLE}]


def pass_pixels(spec: RenderPass, read: Callable[[str], np.ndarray], transparent: bool,
                background: tuple[float, float, float]) -> np.ndarray:
    """The pass's pixels as Blender stores them (flat float32, rows bottom to top).

    `read(layer)` gives a core layer as (H, W, 4), rows top to bottom (Marcher.image);
    `background` is the radiance the core added behind the smoke (W/(m2 sr))."""
    image = np.asarray(read(spec.layer), np.float32)
    if spec.layer == "combined":
        image = image.copy()
        if transparent:
            # The core added transmittance x background to every pixel; a transparent
            # film leaves that to whatever the image is composited over.
            t = np.asarray(read("transmittance"), np.float32)[..., :3]
            image[..., :3] -= t * np.asarray(background, np.float32)
        else:
            image[..., 3] = 1.0
    width = len(spec.channels)
    out = image[..., :1] if width == 1 else image[..., :width]
    return np.ascontiguousarray(out[::-1], np.float32).ravel()
