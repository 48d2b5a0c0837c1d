"""The public face of the native ray marcher: settings by name, progressive passes.

    m = Marcher(scene, Camera(...), mode="thesis", ms_directions=5)
    m.render(samples=15, progress=lambda done, total: ..., cancel=lambda: False)
    rgba = m.image("combined")          # float32 (height, width, 4), linear

Every setting is the core's (core.settings(): name, default, range, description, enum
items; the table in docs/settings.md, the meaning in docs/theory.md) and is passed to it
by name; the core checks ranges and raises ValueError, never crashes. The native module
is core.py's one plain import (`_core`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import core
from ..core import _core
from . import adaptive
from .scene import BlockScene, RenderScene

# Above this many shadow-ray walks per camera-ray step the thesis estimators take minutes
# per pass on the sample cases (64 directions at depth 3: 262144); a warning says so first.
COSTLY_WALKS_PER_STEP = 10_000


def cost_warning(settings: dict) -> str | None:
    """A warning before the render when the settings make the thesis estimators' cost explode:
    its multiple scattering traces ms_directions new directions at every scattering point
    down to ms_depth (Eq. 3.6 recursively), each with lights_per_step shadow rays, so a camera
    step costs about lights_per_step x ms_directions^ms_depth walks. None when it is sane."""
    merged = {**core.defaults(), **settings}
    if merged["mode"] != "thesis":
        return None
    directions = int(merged["ms_directions"])
    walks = int(merged["lights_per_step"]) * (directions ** int(merged["ms_depth"]) if directions else 1)
    if walks <= COSTLY_WALKS_PER_STEP:
        return None
    return (f"ms_directions {directions} at ms_depth {merged['ms_depth']} with lights_per_step "
            f"{merged['lights_per_step']} make about {walks:.3g} shadow-ray walks per camera step (over "
            f"{COSTLY_WALKS_PER_STEP:,}): a pass may take minutes; Esc stops it at once. The reference estimator "
            f"gathers every order far faster (docs/planner.md)")


def layers() -> tuple[str, ...]:
    """The output layers' names, from the native core (the one list of them): combined,
    transmittance, emission, single, multiple, surface, depth."""
    return core.layers()


def __getattr__(name: str):
    # Read from the core's tables on first use. SETTINGS:
    # the defaults by name; CHOICES: each enum setting's item names and values.
    if name == "LAYERS":
        return layers()
    if name == "SETTINGS":
        return core.defaults()
    if name == "CHOICES":
        return {n: {i.name: i.value for i in s.items} for n, s in core.settings().items() if s.kind == "enum"}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass
class Camera:
    """A pinhole camera: position (m), the point it looks at, vertical field of view."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov_y_deg: float = 60.0
    width: int = 200
    height: int = 200
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit forward, right = forward x up, and the true up = right x forward (as the core)."""
        fwd = np.subtract(self.look_at, self.position).astype(float)
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, self.up)
        right /= np.linalg.norm(right)
        return fwd, right, np.cross(right, fwd)

    def as_dict(self) -> dict:
        forward = np.subtract(self.look_at, self.position)
        return {"position": tuple(map(float, self.position)), "forward": tuple(map(float, forward)),
                "up": tuple(map(float, self.up)), "fov_y": float(np.radians(self.fov_y_deg)),
                "width": int(self.width), "height": int(self.height)}


class Marcher:
    def __init__(self, scene: RenderScene | BlockScene, camera: Camera, **settings):
        specs = core.settings()
        unknown = set(settings) - set(specs)
        if unknown:
            raise KeyError(f"unknown setting(s) {', '.join(sorted(unknown))}; known: {', '.join(specs)}")
        self.settings = {**core.defaults(), **settings}
        for name, value in self.settings.items():
            # Enums by name here (the core also takes values, but closest and strongest share one).
            if specs[name].kind == "enum" and value not in specs[name].item_names:
                raise ValueError(f"{name} = {value!r} is not one of {', '.join(specs[name].item_names)}")
        selection = self.settings["light_selection"]
        light_rule = selection if selection in ("closest", "strongest") else None
        needs_gradient = self.settings["gradient_rotation"] or self.settings["gradient_adaptive"]
        surfaces = scene.surfaces if scene.surfaces is not None and len(scene.surfaces) else None
        self.camera = camera
        self._core = _core
        self._handle = self._core.create(
            **scene.core_cells(light_rule, needs_gradient),  # one dense grid, or a BlockScene's blocks
            lights=scene.lights if len(scene.lights) else None,
            placement=_placement() if self.settings["placement"] == "voxel" else None,
            lamps=scene.lamp_array(), camera=camera.as_dict(), settings=self.settings,
            triangles=surfaces.triangles if surfaces else None, triangle_albedo=surfaces.albedo if surfaces else None)
        self.samples = 0

    def set_camera(self, camera: Camera) -> None:
        """Start the image again from `camera`, keeping what does not depend on it (the
        lighting cache, the light tables, the surfaces' BVH): an orbiting viewport or a
        camera moving over one frame builds them once."""
        self._core.set_camera(self._handle, camera.as_dict())
        self.camera = camera
        self.samples = 0

    def render(self, samples: int, samples_per_pass: int = 1, progress=None, cancel=None) -> int:
        """Add `samples` camera samples per pixel in passes; between passes call
        progress(done, total) and stop early if cancel() is true. cancel() is also asked
        every 0.05 s while a pass runs, and a true answer stops the pass after the pixels
        being rendered (each pixel keeps all of a pass's samples or none). Returns the
        fewest samples any pixel has."""
        if samples < 1 or samples_per_pass < 1:
            raise ValueError("samples and samples_per_pass must be >= 1")
        target = self.samples + samples
        while self.samples < target:
            if cancel is not None and cancel():
                break
            self.samples = self._core.render_pass(self._handle, min(samples_per_pass, target - self.samples), cancel)
            if progress is not None:
                progress(self.samples - (target - samples), samples)
        return self.samples

    def render_pixels(self, samples_per_pixel: np.ndarray, samples_per_pass: int = 16, progress=None,
                      cancel=None) -> int:
        """Adaptive sampling: add samples_per_pixel[row, column] (>= 0, rows top to bottom)
        camera samples to each pixel, in passes of at most `samples_per_pass` per pixel, with
        progress(done, total) and cancel() as in render(). Each pixel's mean is over its own
        samples. Returns the fewest samples any pixel has."""
        remaining = np.asarray(samples_per_pixel)
        if remaining.shape != (self.camera.height, self.camera.width):
            raise ValueError(f"samples_per_pixel has shape {remaining.shape}, expected "
                             f"({self.camera.height}, {self.camera.width})")
        if not np.issubdtype(remaining.dtype, np.integer) or (remaining < 0).any():
            raise ValueError("samples_per_pixel must be non-negative integers")
        if samples_per_pass < 1:
            raise ValueError("samples_per_pass must be >= 1")
        remaining = remaining.astype(np.int64)
        total, done = int(remaining.max(initial=0)), 0
        while done < total:
            if cancel is not None and cancel():
                break
            step = np.minimum(remaining, samples_per_pass).astype(np.int32)
            self.samples = self._core.render_pixels(self._handle, np.ascontiguousarray(step), cancel)
            remaining -= step
            done += samples_per_pass
            if progress is not None:
                progress(min(done, total), total)
        return self.samples

    def render_adaptive(self, samples: int, samples_per_pass: int = 1, progress=None, cancel=None) -> int:
        """Add `samples` camera samples per pixel on average, placed where they lower the
        image's error most (render/adaptive.py): a uniform pilot of a quarter of them (at least
        2; all of them below 4), then the rest in proportion to each pixel's measured noise.
        progress(done, total) and cancel() as in render(), done and total in samples per pixel
        on average. Returns the samples per pixel taken, on average (whole samples; what
        render() returns where every pixel has as many).

        Slightly biased where a pixel's noise is rare bright samples (one the pilot missed
        leaves the pixel fewer samples); not in the lighting cache's images, whose noise is
        the pixel's area (docs/theory.md, "Camera samples: where they go")."""
        if samples < 1 or samples_per_pass < 1:
            raise ValueError("samples and samples_per_pass must be >= 1")
        pilot = adaptive.pilot_samples(samples)

        def pilot_progress(done, _total):
            if progress is not None:
                progress(done, samples)

        start = self.samples
        self.render(pilot, samples_per_pass, progress=pilot_progress, cancel=cancel)
        if pilot == samples or self.samples < start + pilot:  # nothing to place, or cancelled
            return self.mean_samples()
        pixels = self.camera.width * self.camera.height
        spent = np.full((self.camera.height, self.camera.width), pilot, np.int64)
        extra = adaptive.allocate(adaptive.spread(np.sqrt(self.pixel_variance())), spent,
                                  (samples - pilot) * pixels)

        def rest_progress(done, _total):
            if progress is not None:  # the extra samples placed so far, per pixel on average
                progress(pilot + int(np.minimum(extra, done).sum()) // pixels, samples)

        self.render_pixels(extra, max(samples_per_pass, -(-int(extra.max(initial=0)) // 64)),
                           progress=rest_progress, cancel=cancel)
        return self.mean_samples()

    def mean_samples(self) -> int:
        """The camera samples per pixel so far, on average over the pixels (whole samples)."""
        return int(self.stats()["samples_mean"] + 1e-9)

    def image(self, layer: str = "combined") -> np.ndarray:
        """A layer's mean so far, float32 (height, width, 4). "depth": metres along the camera
        ray to the first surface (mean over the samples that hit one, 1e10 where none did),
        alpha the share of samples that hit."""
        names = layers()
        if layer not in names:
            raise ValueError(f"unknown layer {layer!r}; known: {', '.join(names)}")
        out = np.zeros((self.camera.height, self.camera.width, 4), np.float32)
        self._core.read(self._handle, names.index(layer), out)
        return out

    def pixel_seconds(self) -> np.ndarray:
        """Wall seconds spent on each pixel's samples so far, (H, W): where the time goes."""
        out = np.zeros((self.camera.height, self.camera.width), np.float32)
        self._core.read_seconds(self._handle, out)
        return out

    def pixel_variance(self) -> np.ndarray:
        """The variance of one camera sample's combined luminance in each pixel, (H, W)
        float32 (0 where a pixel has fewer than two samples)."""
        out = np.zeros((self.camera.height, self.camera.width), np.float32)
        self._core.read_variance(self._handle, out)
        return out

    def cache_light_at(self, points) -> np.ndarray | None:
        """The lighting cache's in-scattered radiance per unit scattering coefficient, phi /
        (4 pi) (W/(m2 sr)), at points (n, 3) in metres: (n, 2, 3) float32, the single then
        the multiple order in linear RGB; what camera rays integrate against sigma_s T (0
        outside the grid and in solid cells). None before a cache is built."""
        points = np.ascontiguousarray(points, np.float32).reshape(-1, 3)
        light = self._core.cache_light_at(self._handle, points)
        return None if light is None else np.frombuffer(light, np.float32).reshape(-1, 2, 3).copy()

    def cache_probes(self) -> np.ndarray | None:
        """The lighting cache's noise measurement (Eq. C.6), ray by ray: (ny, nx, 4) float32
        over at most 32 x 32 rays through pixel centres of the camera it was built for (rows
        top to bottom), each one draw of the cached light's noise along the ray (its
        luminance, W/(m2 sr); the spread of such draws is the cache's noise) and the ray's
        light (linear RGB). None before a cache is built (cache modes build it in the first
        pass)."""
        probes = self._core.cache_probes(self._handle)
        if probes is None:
            return None
        ny, nx, data = probes
        return np.frombuffer(data, np.float32).reshape(ny, nx, 4).copy()

    def stats(self) -> dict:
        return self._core.stats(self._handle)


def render_halves(scene: RenderScene, camera: Camera, samples: int, seeds=(1001, 2002), samples_per_pass: int = 16,
                  **settings) -> tuple[np.ndarray, np.ndarray]:
    """Two independent renders of samples / 2 each (different seeds): their mean is the
    image, and half the relative difference of the two measures the mean's noise."""
    halves = []
    for seed in seeds:
        m = Marcher(scene, camera, seed=seed, **settings)
        m.render(max(1, samples // 2), samples_per_pass=samples_per_pass)
        halves.append(m.image())
    return halves[0], halves[1]


_PLACEMENT = None


def _placement():
    global _PLACEMENT
    if _PLACEMENT is None:
        from ..optics.fire import voxel_placement

        _PLACEMENT = voxel_placement()
    return _PLACEMENT
