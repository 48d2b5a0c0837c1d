"""The public face of the native ray marcher: settings by name, progressive passes.

    m = Marcher(scene, Camera(...), mode="thesis", ms_directions=5)
    m.render(samples=15, progress=lambda done, total: ..., cancel=lambda: False)
    rgba = m.image("combined")          # float32 (height, width, 4), linear

Every setting (names and defaults in SETTINGS, meaning in docs/theory.md) is passed to
the core by name; the core checks ranges and raises ValueError, never crashes. The
native module is imported on first use, so the rest of firesmoke works without it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import numpy as np

from .scene import RenderScene

CHOICES = {
    "mode": {"thesis": 0, "reference": 1},
    "light_selection": {"monte_carlo": 0, "closest": 1, "strongest": 1, "all": 2, "power": 3, "importance": 4},
    "placement": {"point": 0, "sphere": 1, "voxel": 2, "volume": 3},
    "falloff": {"inverse_square": 0, "thesis": 1},
    "combine": {"unbiased": 0, "thesis": 1},
    "interpolation": {"nearest": 0, "trilinear": 1},
}
SETTINGS = {
    "mode": "thesis", "step_m": 0.05, "emission": True, "single_scattering": True,
    "light_selection": "importance", "lights_per_step": 1, "light_scale": 1.0, "placement": "volume",
    "falloff": "inverse_square", "ms_directions": 0, "ms_depth": 2, "g": 0.0, "direction_g": 0.0,
    "gradient_rotation": False, "gradient_adaptive": False, "adaptive_kw_m3": 100.0, "adaptive_max": 10,
    "combine": "unbiased", "max_depth": 64, "background": (0.0, 0.0, 0.0), "seed": 1, "threads": 0,
    "voxel_cache": False, "interpolation": "trilinear",
}

# Each setting's user documentation: Blender shows it as the property's tooltip.
DESCRIPTIONS = {
    "mode": "Thesis: ray marching with fire voxels as point lights (fast). Reference: unbiased solution of "
            "the same transfer equation (slow, converges to the truth)",
    "step_m": "Distance between in-scattering samples along a ray (m); smaller is less noisy and slower",
    "emission": "Show the fire's own light along camera rays (the thesis leaves it out for most images)",
    "single_scattering": "Light from the fire and lamps scattered once by the smoke towards the camera",
    "light_selection": "Which fire lights each sample uses: a Monte-Carlo pick, the closest lit voxel, the "
                       "strongest light per voxel, all of them, a pick in proportion to power, or a pick in "
                       "proportion to what each light gives at the sample (importance: least noise)",
    "lights_per_step": "Fire lights sampled at each in-scattering sample (Monte-Carlo and power selection)",
    "light_scale": "Multiplier on the light of the fire lights (the thesis normalises closest-light images)",
    "placement": "Where a fire light sits in its voxel: the centre, a random point in the inscribed sphere, "
                 "one of 1000 stratified points (the thesis's three), or spread through the voxel as the "
                 "transfer equation has it (volume: the default; the centre underestimates the light of thick "
                 "flames)",
    "falloff": "Light falloff: physical inverse square, or the thesis's exp(-T)/distance",
    "ms_directions": "Multiple scattering: directions traced per in-scattering sample (0 = single scattering "
                     "only; the thesis uses 5, 10 and 15)",
    "ms_depth": "Scattering depth limit of the thesis's multiple scattering (it uses 2)",
    "g": "Henyey-Greenstein asymmetry of the smoke's phase function (0 isotropic, > 0 forward)",
    "direction_g": "Henyey-Greenstein parameter of the sampled multiple-scattering directions",
    "gradient_rotation": "Turn the multiple-scattering directions towards rising heat release (thesis 3.4)",
    "gradient_adaptive": "More multiple-scattering directions where the heat release changes fast (thesis 3.4)",
    "adaptive_kw_m3": "One more direction per this much heat-release gradient (kW/m3)",
    "adaptive_max": "Most multiple-scattering directions per sample with adaptive directions",
    "combine": "How multiple-scattering directions are combined: unbiased importance weights, or the "
               "thesis's Eq. 3.20",
    "max_depth": "Reference mode: longest light path (scattering events)",
    "background": "Radiance of the world behind the smoke (W/(m2 sr))",
    "seed": "Random seed; the same seed gives the same image",
    "threads": "Render threads (0 = one per CPU)",
    "voxel_cache": "Compute in-scattering once per voxel and reuse it (thesis 4.1.1): much faster with multiple "
                   "scattering, but blocky",
    "interpolation": "How smoke and fire vary inside an FDS cell: each cell's own value (nearest: the simulation's "
                     "cells as they are, 10 cm cubes in the image) or interpolated between cell centres (trilinear, "
                     "as Cycles, Mitsuba and PBRT do)",
}


# One description per choice of each enum setting: Blender shows it as the item's tooltip.
CHOICE_DESCRIPTIONS = {
    "mode": {"thesis": "Ray marching with fire voxels as point lights (Shin 2013): fast, slightly biased",
             "reference": "Unbiased solution of the same transfer equation: slow, converges to the truth"},
    "light_selection": {
        "monte_carlo": "One fire light picked uniformly at random per in-scattering sample",
        "closest": "The light in the nearest lit voxel (thesis Section 3.3.2; biased)",
        "strongest": "The light giving the most at each voxel, luminance / distance squared (thesis "
                     "Algorithm 6; biased)",
        "all": "Every fire light at every sample: no selection noise, slowest",
        "power": "A pick in proportion to each light's power",
        "importance": "A pick in proportion to what each light gives at the sample: least noise (default)"},
    "placement": {"point": "The voxel's centre (the thesis's first placement)",
                  "sphere": "A random point in the sphere inscribed in the voxel",
                  "voxel": "One of 1000 stratified points in the voxel",
                  "volume": "Spread through the voxel as the transfer equation has it (default)"},
    "falloff": {"inverse_square": "Physical inverse-square falloff with distance (default)",
                "thesis": "The thesis's exp(-T) / distance"},
    "combine": {"unbiased": "Multiple-scattering directions weighted by unbiased importance weights (default)",
                "thesis": "The thesis's Eq. 3.20"},
    "interpolation": {"nearest": "Each FDS cell's value, constant over the cell (the simulation's own cells)",
                      "trilinear": "Interpolated between the cell centres: smooth smoke, as Cycles, Mitsuba and PBRT"},
}


# Above this many shadow-ray walks per camera-ray step the thesis estimators take minutes
# per pass on the sample cases (64 directions at depth 3: 262144); a warning says so first.
COSTLY_WALKS_PER_STEP = 10_000


def cost_warning(settings: dict) -> str | None:
    """A warning before the render when the settings make the thesis estimators' cost explode:
    its multiple scattering traces ms_directions new directions at every scattering point
    down to ms_depth (Eq. 3.6 recursively), each with lights_per_step shadow rays, so a camera
    step costs about lights_per_step x ms_directions^ms_depth walks. None when it is sane."""
    merged = {**SETTINGS, **settings}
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


def native():
    try:
        return importlib.import_module("firesmoke_native._core")
    except ImportError as exc:
        raise ImportError("the firesmoke native core is not installed: run `make test` or `make demo` once "
                          "(they build native/ into the venv)") from exc


def layers() -> tuple[str, ...]:
    """The output layers' names, from the native core (the one list of them): combined,
    transmittance, emission, single, multiple, surface, depth."""
    return tuple(native().layers())


def __getattr__(name: str):
    # LAYERS reads the core's list on first use, so importing this module needs no core.
    if name == "LAYERS":
        return layers()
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
    def __init__(self, scene: RenderScene, camera: Camera, **settings):
        unknown = set(settings) - set(SETTINGS)
        if unknown:
            raise KeyError(f"unknown setting(s) {', '.join(sorted(unknown))}; known: {', '.join(SETTINGS)}")
        self.settings = {**SETTINGS, **settings}
        native_settings = {}
        for key, value in self.settings.items():
            if key in CHOICES:
                if value not in CHOICES[key]:
                    raise ValueError(f"{key} = {value!r} is not one of {', '.join(CHOICES[key])}")
                value = CHOICES[key][value]
            elif isinstance(value, bool):
                value = int(value)
            native_settings[key] = value
        selection = self.settings["light_selection"]
        light_index = scene.light_index(selection) if selection in ("closest", "strongest") else None
        needs_gradient = self.settings["gradient_rotation"] or self.settings["gradient_adaptive"]
        surfaces = scene.surfaces if scene.surfaces is not None and len(scene.surfaces) else None
        self.camera = camera
        self._core = native()
        self._handle = self._core.create(
            scene.sigma_t, sigma_s=scene.sigma_s, emission=scene.emission, solid=scene.solid,
            gradient=scene.gradient() if needs_gradient else None, light_index=light_index,
            lights=scene.lights if len(scene.lights) else None,
            placement=_placement() if self.settings["placement"] == "voxel" else None,
            lamps=scene.lamp_array(), min_corner=scene.grid.min_corner_m, spacing=scene.grid.spacing_m,
            camera=camera.as_dict(), settings=native_settings,
            triangles=surfaces.triangles if surfaces else None, triangle_albedo=surfaces.albedo if surfaces else None)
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
        from .optics.fire import voxel_placement

        _PLACEMENT = voxel_placement()
    return _PLACEMENT
