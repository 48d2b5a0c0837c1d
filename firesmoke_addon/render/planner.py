"""The effect planner: render only the effects a frame calls for, within an error budget.

    plan = Planner().plan(scene, camera, settings, budget="final")
    m = Marcher(plan.scene, camera, **plan.settings)     # the planned render
    plan.decisions                                       # [{effect, decision, reason, estimated_error}]

The budget is an RMS difference in 0-255 sRGB (the thesis's measure) against the image
with every effect on, encoded at the exposure of that image (`auto_exposure`): presets
`preview` (8), `final` (2) and `reference` (0.5), or a number (0: nothing is dropped and the
samples asked for are rendered). Each
choice states the error it may add: exact choices (nothing to add: no fire, no
scattering medium, an effect whose light is zero) say 0; estimated ones are measured on a
cheap pilot render (a small image, few samples) that renders the frame with and without
the effect; the sample count comes from the pilot's noise. The estimates of the dropped
effects add up to at most half the budget; the sample count gets the other half.

What the planner decides, in order:
- fire lights: none when no voxel emits (nothing burns: optics/fire.py);
- the emission term along camera rays: off when no voxel emits;
- scattering: off when nothing scatters (albedo 0) or nothing lights the smoke (no fire
  lights and no lamps); else single scattering, and multiple scattering only when the
  pilot says that leaving it out costs more than the budget allows. The pilot is one
  small render with the reference estimator, whose layers hold each scattering order
  apart. Multiple scattering, when kept, is the reference estimator's (every order,
  unbiased): per sample it costs about what thesis-mode single scattering does, where
  the thesis's 5-direction gather costs hundreds of times more;
- with the lighting cache (`mode = "cache"`): every order from the cache, its bias
  measured on the pilot against the reference estimator's (the pilot's own noise taken
  out, the bound two standard errors above the estimate), and the whole grid (photons
  bring light from anywhere); where that bias is more than half the budget, the cache from
  more photons where its frozen photon noise (which the cache measures itself) is what
  puts it over, the cache with the cells at the fire cut 2x2x2, then 4x4x4 (each with its
  own photons), and else the cache corrected by the reference estimator (`mode =
  "cache_unbiased"`: the reference's mean, less noise per second than it); the samples
  from the cache's noise on the frame's own pixels;
- lamps: their shadow rays only when a lamp exists and something scatters;
- light selection (thesis mode): as the settings say (the default, importance, has the least
  noise per time: docs/accuracy.md);
- the in-scattering step (thesis mode): the smallest voxel spacing, so every voxel a ray
  crosses gets a sample on average (any step is unbiased; the samples per pixel set the
  noise, and half a voxel costs twice the time for no less noise per second);
- the sub-volume: the box around every voxel the camera can see (inside the view frustum
  and not hidden behind obstructions) and every fire light,
  clipped to the grid (shadow rays from what is seen to the lights stay inside it, so it
  is exact for emission and single scattering from fire lights; kept whole with lamps,
  which may shine from outside, or with multiple scattering, which may bring light
  from anywhere);
- samples per pixel: from the pilot's noise at 4 and 16 spp and the fall-off between
  them (heavy-tailed noise falls slower than 1/sqrt(spp)), for the rest of the budget; with a time
  budget (`max_seconds`), at most what the pilot's speed says fits in it, and the
  samples decision then states the larger noise that leaves.

For animations, `Planner` keeps what does not change between frames while the camera,
the settings and the budget stay the same: the visible box of the grid and the
noise calibration (samples per pixel), which it measures again every `refresh` frames.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import core
from ..core import _core
from ..fds.grid import GridSpec
from ..optics.colour import LUMINANCE_WEIGHTS
from . import images
from .marcher import Camera, Marcher
from .scene import RenderScene

PRESETS = {"preview": 8.0, "final": 2.0, "reference": 0.5}
# The modes whose mean is the transfer equation's solution (the reference estimator, alone
# or with the lighting cache as its control variate): only their samples set their error.
UNBIASED_MODES = ("reference", "cache_unbiased")
# Where the lighting cache is too biased for the budget, the planner tries its cells at the
# fire cut these many times per axis, the cheaper cut first, before the unbiased mode
# (docs/cache.md, the demo's view: 1.1% uncut, 1.0% at 2x2x2 for 1.5x the time, 0.5-0.7%
# at 4x4x4 for 2-4x).
CACHE_REFINE_TRY = (2, 4)
# The photons' noise frozen into the cache falls as 1 / sqrt(photons); its cells' bias does
# not. The pilot measures both at the photons asked for (the error against the reference,
# and the frozen noise from the cache's own measurement, `frozen_noise`) and the plan takes
# the fewest more photons (powers of 2, at most CACHE_GROWTH x as many, as far as the
# render's own growth goes) whose predicted error is within half the budget, verified by a
# pilot at those photons; the render then builds those and no more (cache_noise 0). In the
# room with its walls the cache's error is that noise on the walls (RMS 2.5 at 2^16
# photons, 1.3 at 2^18), which no cut lowers. Where no growth is predicted to be enough
# (the cells' bias alone over it), none is built.
CACHE_GROWTH = _core.CACHE_GROWTH
# The pilots keep the cache's photons as given (no growth to cache_noise): one build of
# bounded cost each (a thick, bright medium at 16x the photons took minutes); their extra
# photon noise only makes the cache's measured error an upper bound. The render grows them.
PILOT_CACHE = {"cache_noise": 0.0}
# The cache's bias is bounded by its pilot estimate plus this many standard errors (one-sided
# 98% for a normal spread), from this many samples of the cache and of its correction, and 4x
# as many up to the most where that does not decide: on the demo's view (bias RMS 0.45-0.49)
# 4 spp bound it by 1.69, 16 by 0.93, 64 by 0.51, each in 0.4-0.8 s with the cache's two builds.
CACHE_BIAS_SIGMAS = 2.0
# Where the pilot cannot decide whether growing the photons is enough (CacheError.undecided,
# at its most samples), it measures the cache at this many times the photons.
FROZEN_TRY_GROWTH = 4
CACHE_PILOT_SAMPLES = 32
CACHE_PILOT_MAX = 128
PILOT_PIXELS = 48 * 48
PILOT_SAMPLES = 4
NOISE_SAMPLES = (4, 16)  # the noise is measured at both: its fall-off with samples is fitted, not assumed
# The lighting cache's pilots sample more: its images' noise is the pixels' area (the flame's
# edges), which the camera's stratified positions resolve only past 16 spp (on the demo's
# view at 48x48: RMS 4-6 at 4, 8 and 16 spp, 1.2 at 32, 0.84 at 64, 0.2 at 128), so a fit
# between 4 and 16 asked for thousands of samples; the cache's samples cost little.
NOISE_SAMPLES_CACHE = (16, 64)
MAX_SAMPLES = 4096  # beyond this the planner says the budget is out of reach instead


@dataclass
class Decision:
    effect: str
    decision: str
    reason: str
    estimated_error: float  # RMS 0-255 this choice may add (0: exact)

    def as_dict(self) -> dict:
        return {"effect": self.effect, "decision": self.decision, "reason": self.reason,
                "estimated_error": round(float(self.estimated_error), 4)}


@dataclass
class Plan:
    scene: RenderScene
    settings: dict
    samples: int
    budget_rms: float
    decisions: list[Decision] = field(default_factory=list)
    pilot_seconds: float = 0.0
    estimated_seconds: float = 0.0  # the render's time, from the pilot's time per sample and pixel

    @property
    def estimated_error(self) -> float:
        return float(sum(d.estimated_error for d in self.decisions))

    def summary(self) -> str:
        off = [d.effect for d in self.decisions if d.decision.startswith(("off", "none", "cropped"))]
        return (f"planner: {self.samples} spp, " + (f"skipped {', '.join(off)}" if off else "all effects") +
                f", estimated RMS {self.estimated_error:.2f} of {self.budget_rms:g}, about "
                f"{self.estimated_seconds:.0f} s")


def budget_rms(budget) -> float:
    """A preset name or a number (RMS 0-255) -> the number."""
    if isinstance(budget, str):
        if budget in PRESETS:
            return PRESETS[budget]
        try:
            budget = float(budget)
        except ValueError:
            raise ValueError(f"error budget {budget!r}: a preset ({', '.join(PRESETS)}) or an RMS in 0-255") from None
    value = float(budget)
    if not (math.isfinite(value) and 0.0 <= value <= 255.0):
        raise ValueError(f"error budget {budget!r}: an RMS between 0 and 255")
    return value


def frozen_noise(probes: np.ndarray, exposure: float) -> float:
    """RMS (on 255) of the photons' noise frozen into a lighting cache, in 8-bit sRGB at
    `exposure`, from its own noise measurement ray by ray (Marcher.cache_probes): each
    ray's draw of the noise, in its light's colour, to first order in sRGB about its light.
    It falls about as 1 / sqrt(photons). On room_fire_small with its walls, the demo's view:
    2.1 at 2^16 photons and 1.0-1.2 at 2^18, where two caches from other photons differ by
    2.1-2.4 and 0.9-1.0 (over sqrt 2); without the walls 0.39-0.51 and 0.20-0.24 against
    0.36-0.43 and 0.23."""
    noise, light = probes[..., 0].astype(np.float64), probes[..., 1:4].astype(np.float64)
    luminance = light @ LUMINANCE_WEIGHTS
    colour = np.where(luminance[..., None] > 0, light / np.maximum(luminance, 1e-30)[..., None], 1.0)
    return float(np.sqrt(np.mean((images.srgb8_slope(light, exposure) * noise[..., None] * colour) ** 2)))


@dataclass(frozen=True)
class CacheError:
    """The lighting cache's error against the transfer equation on the pilot view, in RMS
    0-255 sRGB, as `_cache_error` measures it at the photons it was given."""
    squared: float     # the estimate of the squared error (bias and frozen noise), per pixel and channel
    squared_se: float  # its standard error
    noise: float       # the pilot's own noise in measuring it (taken out)
    frozen: float      # the photons' frozen noise, part of the error (`frozen_noise`)

    def bound(self, growth: int = 1) -> float:
        """The error bound (CACHE_BIAS_SIGMAS standard errors above the estimate) of the
        cache built from `growth` x the photons: the frozen noise's share falls as 1 / growth."""
        return math.sqrt(max(self.predicted_squared(growth) + CACHE_BIAS_SIGMAS * self.squared_se, 0.0))

    def predicted_squared(self, growth: int = 1) -> float:
        return self.squared - self.frozen ** 2 * (1.0 - 1.0 / growth)

    def growth_within(self, within: float, most: int = CACHE_GROWTH) -> int | None:
        """The least growth of the photons (1, 2, 4 ... most) whose bound is within, or None."""
        growth = 1
        while self.bound(growth) > within:
            if growth >= most:
                return None
            growth *= 2
        return growth

    def undecided(self, within: float, most: int = CACHE_GROWTH) -> bool:
        """No growth up to `most` brings the bound within `within`, yet the estimate could be
        within at `most`: less its CACHE_BIAS_SIGMAS standard errors, it is. More samples of
        the pilot decide (the estimate's own noise, not the cache, is what the bound is then)."""
        lowest = self.predicted_squared(most) - CACHE_BIAS_SIGMAS * self.squared_se
        return self.growth_within(within, most) is None and lowest < within ** 2


def _cache_error(scene, pilot: Camera, settings: dict, exposure: float,
                 within: float | None = None, most: int = CACHE_GROWTH) -> CacheError:
    """The lighting cache's error against the transfer equation on the pilot view, with its
    standard error, the pilot's noise in measuring it, and the part of it that is the
    photons' frozen noise (`frozen_noise`).
    The error is measured as the cache corrected by the reference estimator (mode
    cache_unbiased) less the cache alone. With the same seed both read the same cache (the
    one the render will use) at the same pixel positions, so their difference is the
    correction alone, whose mean is the cache's error and whose noise is far below the
    reference's; two halves of the samples (the second pass draws new streams from the same
    cache) give that noise.

    The pilot's samples leave the mean difference noisier than the cache's bias (on the
    demo's view at 4 spp, RMS 2.2 where the bias is about 0.5), and that noise is no part of
    the render's error: per pixel and channel the squared mean difference less the squared
    half difference of the halves has the bias squared as its mean (the halves are
    independent), so the bias is bounded by that mean plus CACHE_BIAS_SIGMAS of its standard
    errors, which the pixels' spread sets (a few noisy pixels widen it). Where no growth of
    the photons (up to `most` x these) brings the bound within `within` but the estimate
    could be within (`CacheError.undecided`), the pilots take 4x the samples (up to
    CACHE_PILOT_MAX) to decide: on room_fire_small with its walls at 2^16 photons the
    estimate at 32 spp was RMS 2.9 +- 0.7 (squared 8.2 +- 2.1) where 256 spp measure 2.4."""
    pair = [Marcher(scene, pilot, **{**settings, **PILOT_CACHE, "mode": mode}) for mode in ("cache", "cache_unbiased")]
    samples = CACHE_PILOT_SAMPLES
    frozen = None
    while True:
        first = []
        for m in pair:  # the first half of the samples, then the second
            m.render(samples // 2 - m.samples, samples_per_pass=samples // 2 - m.samples)
            first.append(m.image())
            m.render(samples // 2, samples_per_pass=samples // 2)
        if frozen is None:
            probes = pair[0].cache_probes()
            frozen = frozen_noise(probes, exposure) if probes is not None else 0.0
        both = [m.image() for m in pair]
        second = [2.0 * b - a for a, b in zip(first, both)]
        # In 8-bit sRGB (the budget's measure) about the cache's image, to first order: a
        # rare bright sample saturates sRGB in one half and its mean alike, which would count
        # as bias (at 32 spp on room_fire at 20 s 1.05 where 128 and 512 spp measure 0.6).
        slope = images.srgb8_slope(both[0], exposure)
        mean_difference = slope * (both[1] - both[0])[..., :3]
        half_difference = slope * (0.5 * ((first[1] - first[0]) - (second[1] - second[0])))[..., :3]
        bias_squared = (mean_difference ** 2 - half_difference ** 2).ravel()
        error = CacheError(float(bias_squared.mean()), float(bias_squared.std() / math.sqrt(bias_squared.size)),
                           float(np.sqrt(np.mean(half_difference ** 2))), frozen)
        if within is None or not error.undecided(within, most) or samples >= CACHE_PILOT_MAX:
            return error
        samples *= 4


def _pilot_camera(camera: Camera) -> Camera:
    """The pilot's image: at most PILOT_PIXELS and an eighth of the frame's pixels, so the
    planning costs a fraction of the render it plans."""
    pixels = min(PILOT_PIXELS, camera.width * camera.height / 8)
    scale = min(1.0, math.sqrt(pixels / (camera.width * camera.height)))
    return replace(camera, width=max(2, round(camera.width * scale)), height=max(2, round(camera.height * scale)))


def _render(scene, camera, samples, **settings) -> tuple[np.ndarray, float, float]:
    """The image, the seconds to set the renderer up and the seconds to render it."""
    t = time.perf_counter()
    m = Marcher(scene, camera, **{**settings, **PILOT_CACHE})
    setup = time.perf_counter() - t
    m.render(samples, samples_per_pass=samples)
    return m.image(), setup, time.perf_counter() - t - setup


@dataclass(frozen=True)
class NoiseModel:
    """Pilot noise (RMS 0-255 of one image) as noise_at_16 x (16 / spp)^falloff, and the time.

    The fall-off is measured, not taken as 1/2: in 0-255 sRGB the heavy-tailed noise of
    light that is rarely found (a flame seen through smoke) falls as slowly as spp^-0.25
    (room_fire at t = 10 s: RMS 10 at 4 spp, 3.9 at 256), because a firefly saturates its
    pixel until enough samples dilute it."""
    noise: float  # at samples[1] spp
    falloff: float
    setup_s: float
    seconds_per_sample_pixel: float
    samples: tuple[int, int] = NOISE_SAMPLES  # the pilots' samples per pixel

    def samples_for(self, rms: float) -> float:
        """Never fewer than the pilot's least (below it the fit is not measured: at 1 spp
        the flame's edges alias), unless the image has no noise at all."""
        if self.noise <= 0:
            return 1.0
        return max(self.samples[0], self.samples[1] * (self.noise / rms) ** (1.0 / self.falloff))

    def noise_at(self, samples: int) -> float:
        return self.noise * (self.samples[1] / samples) ** self.falloff


def _frame_pixels(frame: Camera, count: int, seed: int = 7) -> np.ndarray:
    """`count` pixels of the frame drawn at random without replacement, as a (H, W) mask."""
    pixels = frame.width * frame.height
    mask = np.zeros(pixels, bool)
    mask[np.random.default_rng(seed).choice(pixels, size=min(count, pixels), replace=False)] = True
    return mask.reshape(frame.height, frame.width)


def _noise_model(scene, pilot: Camera, settings: dict, frame: Camera | None = None) -> NoiseModel:
    """The noise of one image against the samples per pixel, measured at two sample counts.
    In cache mode on pixels of the frame itself (`frame`, else the pilot), as many as the
    pilot's drawn at random: its noise is the pixels' area where an edge crosses them (the
    flame's foot), which depends on the pixels' size and falls unevenly with it (on the
    demo's view at 16 spp, RMS 2.0, 6.4, 3.8, 0.25 and 0.10 at 17, 24, 48, 100 and 200
    pixels a side), so a smaller image's noise says little about the frame's."""
    noise, seconds, setup = [], 0.0, 0.0
    cached = settings["mode"] == "cache"
    pilot_samples = NOISE_SAMPLES_CACHE if cached else NOISE_SAMPLES
    frame = frame or pilot
    mask = _frame_pixels(frame, pilot.width * pilot.height) if cached else None
    measured_pixels = int(mask.sum()) if cached else pilot.width * pilot.height
    for k, spp in enumerate(pilot_samples):
        if cached:
            # Two passes over one cache: the noise that falls with the samples. Two seeds
            # would be two caches, whose photons' difference (frozen into each, and counted
            # in its error by _cache_error) does not fall, and would ask for samples in vain.
            counts = mask.astype(np.int32) * spp
            t = time.perf_counter()
            m = Marcher(scene, frame, **{**settings, **PILOT_CACHE, "seed": 11 + 2 * k})
            m.render_pixels(counts, samples_per_pass=spp)
            a = m.image()[mask]
            ta = time.perf_counter() - t
            t = time.perf_counter()
            m.render_pixels(counts, samples_per_pass=spp)
            tb = time.perf_counter() - t
            b = 2.0 * m.image()[mask] - a
            setup = ta - tb  # the first pass's time beyond the second's: the cache's build
        else:
            a, setup, ta = _render(scene, pilot, spp, **{**settings, "seed": 11 + 2 * k})
            b, _, tb = _render(scene, pilot, spp, **{**settings, "seed": 12 + 2 * k})
        noise.append(images.rms_255(a, b, images.auto_exposure(0.5 * (a + b))) / math.sqrt(2.0))
        seconds = 0.5 * (ta + tb)  # the time per sample comes from the larger pilot
    ratio = noise[0] / noise[1] if noise[1] > 0 else 2.0
    # Between 0.2 (slower would ask for more samples than any budget allows) and 0.5 (noise
    # without fireflies; faster is pilot noise).
    falloff = min(0.5, max(0.2, math.log(max(ratio, 1.0)) / math.log(pilot_samples[1] / pilot_samples[0])))
    return NoiseModel(noise[1], falloff, setup, seconds / (pilot_samples[1] * measured_pixels), pilot_samples)


def _blocked(scene: RenderScene, origin, points: np.ndarray) -> np.ndarray:
    """For each point (n, 3), whether the segment from `origin` to it passes through a
    solid voxel (other than the point's own): the native core's grid walker, the one that
    camera and shadow rays take, so a segment only grazing a solid along a face or an edge
    (a crossing of zero length) counts as open, which keeps more."""
    g = scene.grid
    out = _core.segments_blocked(np.ascontiguousarray(scene.solid, np.float32), tuple(g.min_corner_m),
                                    tuple(g.spacing_m), tuple(map(float, origin)),
                                    np.ascontiguousarray(points, np.float32).reshape(-1, 3))
    return np.frombuffer(out, np.uint8).astype(bool)


def hidden_by_solids(scene: RenderScene, camera: Camera, candidates: np.ndarray) -> np.ndarray:
    """Which voxels of a boolean mask the camera cannot see past the obstructions: the
    segments to the voxel's centre and to its eight corners (pulled in by 1%) all pass a
    solid. Obstructions are whole voxels, so a gap the camera could see the voxel through
    is at least a voxel wide and, nearer the camera than the voxel, catches one of those
    nine rays."""
    hidden = np.zeros(candidates.shape, bool)
    if scene.solid is None or not np.any(scene.solid > 0):
        return hidden
    g = scene.grid
    lo, d = np.asarray(g.min_corner_m), np.asarray(g.spacing_m)
    origin = np.asarray(camera.position, float)
    cam_ijk = np.floor((origin - lo) / d).astype(int)
    if np.all((cam_ijk >= 0) & (cam_ijk < g.shape)) and scene.solid[tuple(cam_ijk)] > 0:
        return hidden  # a camera inside an obstruction: nothing is judged hidden
    idx = np.argwhere(candidates)
    centres = lo + (idx + 0.5) * d
    maybe = _blocked(scene, origin, centres)
    for corner in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T:
        if not maybe.any():
            break
        sub = np.nonzero(maybe)[0]
        maybe[sub] &= _blocked(scene, origin, centres[sub] + 0.495 * corner * d)
    hidden[tuple(idx[maybe].T)] = True
    return hidden


def visible_box(scene: RenderScene, camera: Camera, margin_voxels: int = 1) -> tuple[slice, slice, slice] | None:
    """Index ranges of the box around the voxels the camera can see (a voxel counts if
    any part of it may be seen: its centre within the frustum widened by its
    half-diagonal, and not hidden behind obstructions) and every fire light; None when
    that is the whole grid."""
    g = scene.grid
    c = camera.as_dict()
    fwd, right, up = camera.basis()
    tan_y = math.tan(c["fov_y"] / 2)
    tan_x = tan_y * c["width"] / c["height"]
    axes = [g.min_corner_m[a] + (np.arange(g.shape[a]) + 0.5) * g.spacing_m[a] for a in range(3)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    rel = np.stack([x, y, z], axis=-1) - np.asarray(c["position"])
    depth = rel @ fwd
    half = 0.5 * float(np.linalg.norm(g.spacing_m))
    # A point is in the frustum if |lateral| <= tan * depth; widen by the voxel's size.
    seen = (depth > -half) & (np.abs(rel @ right) <= tan_x * np.maximum(depth, 0) + half * math.hypot(1, tan_x)) & (
        np.abs(rel @ up) <= tan_y * np.maximum(depth, 0) + half * math.hypot(1, tan_y))
    seen &= (scene.sigma_t > 0) | (scene.emission.max(axis=-1) > 0 if scene.emission is not None else False)
    seen &= ~hidden_by_solids(scene, camera, seen)
    idx = [np.nonzero(seen.any(axis=tuple(b for b in range(3) if b != a)))[0] for a in range(3)]
    if len(scene.lights):
        position = scene.lights[:, core.light_fields()["position"].columns]
        lit = np.floor((position - np.asarray(g.min_corner_m)) / np.asarray(g.spacing_m)).astype(int)
        idx = [np.concatenate([idx[a], np.clip(lit[:, a], 0, g.shape[a] - 1)]) for a in range(3)]
    if any(len(i) == 0 for i in idx):
        return (slice(0, 1),) * 3  # nothing visible: any one voxel will do
    box = tuple(slice(max(0, int(i.min()) - margin_voxels), min(g.shape[a], int(i.max()) + 1 + margin_voxels))
                for a, i in enumerate(idx))
    if all(b.start == 0 and b.stop == n for b, n in zip(box, g.shape)):
        return None
    return box


def crop(scene: RenderScene, box: tuple[slice, slice, slice]) -> RenderScene:
    """The scene restricted to an index box (the fire lights are kept; they lie inside)."""
    g = scene.grid
    corner = tuple(g.min_corner_m[a] + box[a].start * g.spacing_m[a] for a in range(3))
    shape = tuple(box[a].stop - box[a].start for a in range(3))
    return RenderScene(
        GridSpec(corner, g.spacing_m, shape), np.ascontiguousarray(scene.sigma_t[box]),
        np.ascontiguousarray(scene.sigma_s[box]),
        None if scene.emission is None else np.ascontiguousarray(scene.emission[box]),
        None if scene.solid is None else np.ascontiguousarray(scene.solid[box]),
        None if scene.hrrpuv_kw_m3 is None else np.ascontiguousarray(scene.hrrpuv_kw_m3[box]),
        scene.lights, list(scene.lamps))


class Planner:
    def __init__(self, refresh: int = 10):
        self.refresh = refresh
        self._key = None
        self._frames = 0
        self._box = None
        self._noise_model: NoiseModel | None = None

    def plan(self, scene: RenderScene, camera: Camera, settings: dict | None = None, budget="final",
             max_seconds: float | None = None, samples: int | None = None) -> Plan:
        """`budget`: a preset or an RMS (0-255); `max_seconds`: the render's time budget
        (None or 0: none), which caps the samples; `samples`: the samples per pixel asked
        for without the planner, which a budget of 0 (nothing dropped, nothing chosen)
        renders as they are and which it needs."""
        started = time.perf_counter()
        if not isinstance(scene, RenderScene):
            raise TypeError(f"the effect planner takes one dense grid; this scene's cells are {len(scene.blocks)} "
                            "blocks far apart (a BlockScene): render it without an error budget")
        budget = budget_rms(budget)
        if max_seconds is not None and not (math.isfinite(max_seconds) and max_seconds >= 0):
            raise ValueError(f"time budget {max_seconds!r} must be a number of seconds >= 0")
        if samples is not None and not (isinstance(samples, int) and samples >= 1):
            raise ValueError(f"samples {samples!r} must be an integer >= 1")
        if budget == 0.0 and samples is None:
            raise ValueError("an error budget of 0 drops nothing and renders the samples asked for: pass samples")
        settings = {**core.defaults(), **(settings or {})}
        key = (camera, tuple(sorted((k, str(v)) for k, v in settings.items())), budget, scene.grid)
        reuse = key == self._key and self._frames % self.refresh != 0
        if key != self._key:
            self._key, self._frames, self._box, self._noise_model = key, 0, None, None
        self._frames += 1
        decisions: list[Decision] = []
        emits = scene.emission is not None and float(np.max(scene.emission, initial=0.0)) > 0
        scatters = float(np.max(scene.sigma_s, initial=0.0)) > 0
        has_fire = len(scene.lights) > 0
        has_lamps = len(scene.lamps) > 0

        if budget == 0.0:
            decisions.append(Decision("all", "on", "reference budget: nothing is dropped", 0.0))
            return Plan(scene, settings, samples, budget, decisions, time.perf_counter() - started)

        # Exact decisions first: effects whose light is zero.
        decisions.append(Decision("fire lights", "on" if has_fire else "none",
                                  f"{len(scene.lights)} emitting voxels" if has_fire else
                                  "no voxel emits (nothing burns)", 0.0))
        if not emits:
            settings["emission"] = False
            decisions.append(Decision("emission", "off", "no voxel emits", 0.0))
        else:
            decisions.append(Decision("emission", "on", "the fire is seen along camera rays (cheap, exact)", 0.0))
        lit = has_fire or has_lamps
        if not scatters or not lit:
            settings["single_scattering"] = False
            settings["ms_directions"] = 0
            why = "the medium does not scatter (albedo 0)" if not scatters else "nothing lights the smoke"
            decisions.append(Decision("scattering", "off", why, 0.0))
        decisions.append(Decision("lamps", "on" if has_lamps and scatters else "none",
                                  (f"{len(scene.lamps)} lamp(s), shadow rays through the smoke" if has_lamps and
                                   scatters else "no lamps" if not has_lamps else "nothing scatters their light"),
                                  0.0))

        pilot = _pilot_camera(camera)
        half = 0.5 * budget
        spent = 0.0
        if settings["single_scattering"] and scatters and lit:
            # One pilot with the reference estimator gives every scattering order as its own
            # layer: the share of each order is the image with and without it.
            m = Marcher(scene, pilot, **{**settings, "mode": "reference"})
            m.render(PILOT_SAMPLES, samples_per_pass=PILOT_SAMPLES)
            full = m.image()
            no_ms = full - m.image("multiple")
            no_ss = no_ms - m.image("single")
            exposure = images.auto_exposure(full)
            ms_err = images.rms_255(no_ms, full, exposure)
            ss_err = images.rms_255(no_ss, no_ms, exposure)
            if settings["mode"] in UNBIASED_MODES:
                decisions.append(Decision("multiple scattering", f"on ({settings['mode']} estimator, every order)",
                                          f"an unbiased estimator was asked for; its share is RMS {ms_err:.2f}",
                                          0.0))
            elif settings["mode"] == "cache":
                # The lighting cache holds every order for the cost of one build: its error is
                # its resolution's bias (and its photons' frozen noise), bounded here against
                # the reference pilot, that pilot's own noise taken out.
                refine, photons = settings["cache_refine"], settings["cache_photons"]
                chosen, asked = None, None
                for finer in (refine, *(r for r in CACHE_REFINE_TRY if r > refine)):
                    # As asked, then (its bias mostly the light's change inside the cells at the
                    # flame: docs/cache.md) with those cells cut finer, the cheaper cut first;
                    # each with the fewest more photons its frozen noise asks for, if any are
                    # enough, verified at those photons.
                    trial = {**settings, "cache_refine": finer}
                    measured = first = _cache_error(scene, pilot, trial, exposure, half)
                    asked, factor = asked or measured, 1
                    # (a pilot at the grown photons that does not bear its prediction out,
                    # the frozen noise being one draw, predicts again from there)
                    while True:
                        more = measured.growth_within(half, CACHE_GROWTH // factor)
                        if factor == 1 and measured.undecided(half, CACHE_GROWTH):
                            # the pilot's samples (at their most) could not decide whether more
                            # photons are enough: measured at a few times the photons instead
                            more = min(FROZEN_TRY_GROWTH, CACHE_GROWTH)
                        if more in (None, 1):
                            break
                        factor *= more
                        measured = _cache_error(scene, pilot, {**trial, "cache_photons": factor * photons}, exposure,
                                                half, CACHE_GROWTH // factor)
                    if more == 1:
                        chosen = (finer, factor, first, measured)
                        break
                if chosen:
                    refine, factor, first, measured = chosen
                else:
                    factor, first, measured = 1, asked, asked
                cache_err, cache_noise = measured.bound(), measured.noise
                if chosen:
                    spent += cache_err
                    settings["cache_refine"] = refine
                    grown = ""
                    if factor > 1:
                        # The photons are the plan's: the render builds these and no more (its
                        # own growth to cache_noise would add photons the plan did not measure).
                        settings["cache_photons"], settings["cache_noise"] = factor * photons, 0.0
                        grown = (f"; {factor * photons} photons ({factor}x), for their frozen noise (RMS "
                                 f"{first.frozen:.2f} at {photons}, {measured.frozen:.2f} at these)")
                    cut = f", cells at the fire cut {refine}x{refine}x{refine}" if refine > 1 else ""
                    decisions.append(Decision("scattering", f"lighting cache, every order{cut}",
                                              f"scattered light read from a per-frame cache (no scattering noise); "
                                              f"the pilot puts it within RMS {cache_err:.2f} of the reference (its own "
                                              f"noise, RMS {cache_noise:.2f}, taken out){grown}", cache_err))
                else:
                    # Too biased for this budget: the cache corrected by the reference estimator
                    # converges to the reference, with less noise per second than the reference
                    # alone (docs/cache.md), so it is the faster way to a tight budget.
                    settings["mode"] = "cache_unbiased"
                    decisions.append(Decision("scattering", "lighting cache corrected to the reference (unbiased)",
                                              f"the pilot puts the cache alone RMS {cache_err:.2f} from the "
                                              f"reference, more than half the budget ({half:.2f}): its control-variate "
                                              "mode removes that bias", 0.0))
            elif ms_err + spent <= half:
                settings["ms_directions"] = 0
                spent += ms_err
                decisions.append(Decision("multiple scattering", "off", f"the pilot measures its share at RMS "
                                          f"{ms_err:.2f}, within the budget", ms_err))
            else:
                # The reference estimator gathers every order for about the time of thesis-mode
                # single scattering; the thesis's 5-direction gather costs hundreds of times
                # more per sample (48x48 on room_fire_small: 2.5 s against 0.01 s).
                settings["mode"] = "reference"
                decisions.append(Decision("multiple scattering", "on (reference estimator, every order)",
                                          f"leaving it out would cost RMS {ms_err:.2f}; the reference estimator "
                                          "gathers every order unbiased, far faster than the thesis's directions",
                                          0.0))
            if settings["mode"] == "cache":
                pass  # the cache is every order or nothing: single_scattering stays as asked
            elif settings["mode"] not in UNBIASED_MODES and ss_err + spent <= half:
                settings["single_scattering"] = False
                spent += ss_err
                decisions.append(Decision("single scattering", "off", f"the pilot measures its share at RMS "
                                          f"{ss_err:.2f}, within the budget", ss_err))
            else:
                decisions.append(Decision("single scattering", "on", f"its share is RMS {ss_err:.2f}", 0.0))
        reference = settings["mode"] in UNBIASED_MODES
        cached = settings["mode"] == "cache"
        if reference or cached:
            settings["ms_directions"] = 0
        elif settings["single_scattering"] and scatters and lit:
            step = float(min(scene.grid.spacing_m))
            settings["step_m"] = step
            decisions.append(Decision("step", f"{100 * step:.3g} cm", "the smallest voxel spacing: each voxel a ray "
                                      "crosses gets an in-scattering sample on average (unbiased for any step; the "
                                      "samples set the noise, and per second of rendering half a voxel is no "
                                      "better)", 0.0))
        if not reference and not cached:
            decisions.append(Decision("light selection", settings["light_selection"],
                                      "least noise per second on the benchmarks (docs/accuracy.md)", 0.0))

        # The sub-volume the camera can see, with every fire light.
        if has_lamps or reference or cached or settings["ms_directions"] > 0:
            decisions.append(Decision("sub-volume", "whole grid", "lamps or multiple scattering may bring light "
                                      "from anywhere", 0.0))
        else:
            box = self._box if reuse and self._box is not None else visible_box(scene, camera)
            self._box = box
            if box is None:
                decisions.append(Decision("sub-volume", "whole grid", "the camera sees all of it", 0.0))
            else:
                kept = np.prod([b.stop - b.start for b in box]) / np.prod(scene.grid.shape)
                scene = crop(scene, box)
                decisions.append(Decision("sub-volume", f"cropped to {100 * kept:.0f}% of the voxels",
                                          "outside the view and away from every fire light (exact for emission "
                                          "and single scattering)", 0.0))

        # Samples: the pilot's noise at two sample counts, extrapolated along its fitted
        # fall-off, for what is left of the budget.
        if not (reuse and self._noise_model is not None):
            self._noise_model = _noise_model(scene, pilot, settings, camera)
        model = self._noise_model
        left = max(budget - spent, 1e-3)
        wanted = max(1, math.ceil(model.samples_for(left)))
        samples = int(min(MAX_SAMPLES, wanted))
        reason = (f"pilot noise RMS {model.noise:.2f} at {model.samples[1]} spp, falling as spp^-{model.falloff:.2f} "
                  "(measured)")
        if reuse:
            reason += " (calibration of an earlier frame)"
        if wanted > MAX_SAMPLES:
            reason += f"; the budget would need {wanted} spp, more than the {MAX_SAMPLES} allowed: out of reach"
        seconds_per_sample = model.seconds_per_sample_pixel * camera.width * camera.height
        if max_seconds and model.setup_s + samples * seconds_per_sample > max_seconds:
            fit = max(1, int((max_seconds - model.setup_s) / seconds_per_sample))
            reason += (f"; {samples} spp would take about {model.setup_s + samples * seconds_per_sample:.1f} s, the "
                       f"time budget {max_seconds:g} s fits {fit}")
            samples = min(samples, fit)
        decisions.append(Decision("samples", f"{samples} spp", reason, model.noise_at(samples)))
        plan = Plan(scene, settings, samples, budget, decisions, time.perf_counter() - started)
        plan.estimated_seconds = model.setup_s + seconds_per_sample * samples
        return plan
