"""The lighting cache (mode "cache", docs/theory.md "Lighting cache"): photons traced from
every emitter into a fluence per voxel, read by camera rays without Monte-Carlo noise; and
the cache as a control variate of the reference estimator (mode "cache_unbiased", Eq. C.4).

Checked against an analytic answer (an infinite emitting, scattering medium), against the
reference estimator (an independent, unbiased solution of the same transfer equation) on
lamps, the world, a lit wall and a real case, for determinism over thread counts, and for
cancel during the build. The cache is biased by its resolution (phi linear in a voxel):
where that bias is not zero the tolerance is the estimators' noise (4 standard errors from
independent seeds) plus a stated allowance, measured here and in docs/accuracy.md.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

core = pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from conftest import smv_path
from test_surfaces import CUBE, camera, mean_and_error, render, wall_x

CACHE, REFERENCE = 2, 1


def test_an_infinite_emitting_medium_is_j_over_sigma_a():
    """Deep inside a uniform medium that emits j and scatters with albedo 1/2, the radiance
    is j / sigma_a whatever the direction: emission j / sigma_t along the ray (exact in the
    core) and as much again scattered, half of it once (sigma_s j / sigma_t^2). The box is
    2.4 m from the camera, 15 diffusion lengths (1 / sqrt(3 sigma_a sigma_t) = 0.16 m): its
    edge changes nothing measurable. Three seeds at 2^19 photons: each is within 6% (their
    spread here is 3%), their mean within 3%."""
    n, d = 24, 0.2
    st = np.full((n, n, n), 5.0, np.float32)
    em = np.broadcast_to(np.float32([1.0, 0.5, 0.25]), (n, n, n, 3)).copy()
    cam = camera(position=(2.4, 2.4, 2.4), forward=(0.3, 0.2, 1.0), fov=2.5, width=32, height=32)
    means = []
    for seed in (1, 2, 3):
        out = render(st, sigma_s=st * 0.5, emission=em, spacing=(d, d, d), cam=cam, samples=2,
                     settings={"mode": CACHE, "cache_photons": 1 << 19, "max_depth": 10000, "seed": seed})
        layer = {k: v[..., :3].mean((0, 1)) / np.float32([1.0, 0.5, 0.25]) for k, v in out.items()}
        np.testing.assert_allclose(layer["emission"], 1.0 / 5.0, rtol=1e-4)  # j / sigma_t, exact
        assert abs(layer["single"][0] / 0.1 - 1) < 0.1 and abs(layer["multiple"][0] / 0.1 - 1) < 0.1
        np.testing.assert_allclose(layer["combined"], layer["combined"][0], rtol=1e-5)  # grey medium: j's colour
        means.append(layer["combined"][0] / 0.4)
        assert abs(means[-1] - 1) < 0.06, means
    assert abs(np.mean(means) - 1) < 0.03, means


def compare_with_reference(allowance, samples=(4, 2048), seeds=8, layer="combined", **scene):
    """(cache, reference) means over seeds of one pixel's layer, with their errors."""
    results = {}
    for mode, spp in ((CACHE, samples[0]), (REFERENCE, samples[1])):
        values = []
        for seed in range(seeds):
            kw = dict(scene)
            s = {"mode": mode, "cache_photons": 1 << 17, "seed": seed + 1, **kw.pop("settings", {})}
            values.append(render(samples=spp, settings=s, **kw)[layer][0, 0, 0])
        results[mode] = mean_and_error(values)
    (a, ea), (b, eb) = results[CACHE], results[REFERENCE]
    assert b > 0 and abs(a - b) < 4 * math.hypot(ea, eb) + allowance * b, (a, ea, b, eb)
    return a, b


SMOKE = np.full(CUBE, 1.0, np.float32)
LAMPS = {
    "point": [0, 0.5, 0.5, 1.6, 0, 0, -1, 20.0, 20.0, 20.0, 0, 0],
    "spot": [1, 0.5, 0.5, 1.6, 0, 0, -1, 20.0, 20.0, 20.0, math.cos(math.radians(30)), math.cos(math.radians(25))],
    "sun": [2, 0, 0, 0, 0.3, 0.2, -1, 3.0, 3.0, 3.0, 0, 0],
    "area": [3, 0.5, 0.5, 1.6, 0, 0, -1, 20.0, 20.0, 20.0, 0, 0],
}


@pytest.mark.parametrize("kind", list(LAMPS))
def test_smoke_lit_by_a_lamp_matches_the_reference(kind):
    """A scattering cube (albedo 0.8) lit by each kind of lamp, every order: the cache's
    photons leave the lamp as the reference's next-event estimation receives it. The
    light changes slowly across a voxel here: 3% allowance for the cache's resolution
    (measured +0.8% point, -2.1% spot, -1.0% sun, -1.0% area, -0.2% world)."""
    row = np.array([LAMPS[kind]], np.float32)
    compare_with_reference(0.03, sigma_t=SMOKE, sigma_s=SMOKE * 0.8, lamps=row,
                           cam=camera(position=(0.4, 0.6, -1.0), forward=(0.0, 0.0, 1.0)))


def test_smoke_lit_by_the_world_matches_the_reference():
    compare_with_reference(0.03, sigma_t=SMOKE * 1.5, sigma_s=SMOKE, settings={"background": (1.0, 0.8, 0.6)},
                           cam=camera(position=(0.4, 0.6, -1.0), forward=(0.0, 0.0, 1.0)))


def test_smoke_lit_by_a_wall_matches_the_reference():
    """The spot of tests/test_surfaces.py shines on a wall beside the smoke, never on the
    smoke: the cache's photons bounce off the wall (cosine, its albedo) into the smoke.
    Measured 5.4% below the reference: the light falls off fast across the voxels nearest
    the lit patch (6% allowed)."""
    spot = [1, 1.05, 0.5, 0.5, 1.0, 0.0, 0.0, 50.0, 50.0, 50.0, math.cos(math.radians(45)),
            math.cos(math.radians(40))]
    cam = camera(position=(0.7, -1.0, 0.5), forward=(0.0, 1.0, 0.0), up=(0.0, 0.0, 1.0))
    a, _ = compare_with_reference(0.06, samples=(4, 4096), sigma_t=SMOKE, sigma_s=SMOKE * 0.9,
                                  lamps=np.array([spot], np.float32), triangles=wall_x(1.2), albedo=0.8, cam=cam,
                                  layer="multiple")
    assert a > 0
    black = render(SMOKE, sigma_s=SMOKE * 0.9, lamps=np.array([spot], np.float32), triangles=wall_x(1.2),
                   albedo=0.0, cam=cam, settings={"mode": CACHE})
    assert not black["combined"][..., :3].any()


@pytest.fixture(scope="module")
def tiny():
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.pipeline.importer import framing_camera
    from firesmoke_addon.render.marcher import Camera
    from firesmoke_addon.render.scene import scene_from_frame

    case = open_case(smv_path("tiny_burner"))
    position, target = framing_camera(case, 4.0)
    return scene_from_frame(case.read(4.0)), Camera(position, target, 50.0, 24, 24)


def test_a_real_fire_matches_the_reference(tiny):
    """tiny_burner at 4 s (FDS6 output), the framing camera: the cache's scattered light
    against the reference estimator's, layer by layer (measured 0.9% and 1.2% apart, the
    reference's own noise 0.2%), and the whole image within 2% relative L2."""
    from firesmoke_addon.render.images import relative_l2
    from firesmoke_addon.render.marcher import Marcher

    scene, cam = tiny
    ref = [Marcher(scene, cam, mode="reference", seed=s) for s in (1, 2)]
    for m in ref:
        m.render(256, samples_per_pass=64)
    cached = Marcher(scene, cam, mode="cache", cache_photons=1 << 18)
    cached.render(64, samples_per_pass=64)
    for layer, allowance in (("single", 0.03), ("multiple", 0.05)):
        r = sum(m.image(layer)[..., :3].sum() for m in ref) / 2
        assert abs(cached.image(layer)[..., :3].sum() / r - 1) < allowance, layer
    reference = 0.5 * (ref[0].image() + ref[1].image())
    assert relative_l2(cached.image()[..., :3], reference[..., :3]) < 0.02
    assert cached.stats()["cache_build_seconds"] > 0


def test_max_depth_counts_the_paths_segments_as_the_reference_does(tiny):
    """max_depth is the longest path in segments, the camera's included, in the cache as in
    the reference estimator (and Mitsuba): 2 is single scattering alone, the very first
    flights of the photons the cache takes at any depth (the same bits), and 1 is emission and
    absorption alone. Against the reference at max_depth 2, the single order within 3% (as
    test_a_real_fire_matches_the_reference) and no multiple order in either."""
    from firesmoke_addon.render.marcher import Marcher

    scene, cam = tiny
    layers = {}
    for depth in (1, 2, 64):
        m = Marcher(scene, cam, mode="cache", cache_photons=1 << 16, cache_noise=0.0, max_depth=depth)
        m.render(4, samples_per_pass=4)
        layers[depth] = {name: m.image(name)[..., :3] for name in ("emission", "single", "multiple")}
    assert layers[64]["multiple"].any()  # the comparisons below can fail
    assert not layers[2]["multiple"].any() and not layers[1]["single"].any() and not layers[1]["multiple"].any()
    np.testing.assert_array_equal(layers[2]["single"], layers[64]["single"])
    np.testing.assert_array_equal(layers[1]["emission"], layers[64]["emission"])
    ref = Marcher(scene, cam, mode="reference", max_depth=2)
    ref.render(512, samples_per_pass=128)
    assert not ref.image("multiple")[..., :3].any()
    assert abs(layers[2]["single"].sum() / ref.image("single")[..., :3].sum() - 1) < 0.03


@pytest.mark.parametrize("refine, interpolation", [(1, "nearest"), (2, "nearest"), (3, "trilinear")])
def test_the_cache_is_the_same_bits_for_any_thread_count(tiny, refine, interpolation):
    from firesmoke_addon.render.marcher import Marcher

    scene, cam = tiny
    images = []
    for threads, seed in ((1, 1), (2, 1), (3, 1), (2, 2)):
        m = Marcher(scene, cam, mode="cache", cache_photons=1 << 15, threads=threads, seed=seed, cache_refine=refine,
                    interpolation=interpolation)
        m.render(2)
        images.append(m.image())
    np.testing.assert_array_equal(images[0], images[1])
    np.testing.assert_array_equal(images[0], images[2])
    assert not np.array_equal(images[0], images[3])  # another seed, other photons


@pytest.mark.parametrize("refine", [1, 2])
def test_empty_space_around_the_fire_changes_nothing_in_the_cache(refine):
    """The cache's loops visit only the cells of bricks that hold anything (fs_runs_next):
    tiny_burner at 4 s centred in empty space (13 and 20 cells each side, so its bricks
    fall differently) renders the image it renders alone. Photon i takes the same voxel and
    path either way; only the cells' corners are other floats, so a path may part at a
    face now and then: 1e-3 relative L2 (the photons' noise here is about 1e-2). Nearest
    only: a trilinear medium is another medium padded (its edge cells no longer clamp to
    the grid's faces but fall off towards the empty cells: emission alone differs by 2.7%)."""
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.pipeline.importer import framing_camera
    from firesmoke_addon.render.images import relative_l2
    from firesmoke_addon.render.marcher import Camera, Marcher
    from firesmoke_addon.render.scene import scene_from_fields

    case = open_case(smv_path("tiny_burner"))
    frame = case.read(4.0)
    padded = _bench_cache().padded_with_empty_space(frame.fields, frame.solid, frame.grid, [(13, 20)] * 3)
    scenes = [scene_from_fields(frame.fields, frame.grid, frame.solid), scene_from_fields(*padded)]
    position, target = framing_camera(case, 4.0)
    cam = Camera(position, target, 50.0, 24, 24)
    images, stats = [], []
    for scene in scenes:
        m = Marcher(scene, cam, mode="cache", cache_photons=1 << 15, cache_noise=0.0, cache_refine=refine)
        m.render(4)
        images.append(m.image()[..., :3])
        stats.append(m.stats())
    assert stats[1]["grid_cells"] > 20 * stats[0]["grid_cells"]
    assert images[0].mean() > 0 and relative_l2(images[1], images[0]) < 1e-3


@pytest.fixture(scope="module")
def sample_case():
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.render.scene import scene_from_frame

    return scene_from_frame(open_case(smv_path("room_fire_small")).read(12.0))


def _scattered_spread(scene, cam, seeds, **settings):
    """The measured noise of the cache in the image: the RMS over pairs of seeds of their
    photons' light's difference (scattered, and on the surfaces) over sqrt(2), relative to
    the whole image (as the relative L2 error), and the noise each build reported of itself."""
    from firesmoke_addon.render.marcher import Marcher

    images, reported = [], []
    for seed in seeds:
        m = Marcher(scene, cam, mode="cache", cache_noise=0.0, seed=seed, **settings)
        m.render(64, samples_per_pass=64)
        photons_light = sum(m.image(layer)[..., :3] for layer in ("single", "multiple", "surface"))
        images.append((photons_light, m.image()[..., :3]))
        reported.append(m.stats()["cache_noise"])
    pairs = [(a, b) for i, a in enumerate(images) for b in images[i + 1:]]
    measured = [np.sum((a[0] - b[0]) ** 2) / (0.5 * np.sum(a[1] ** 2 + b[1] ** 2)) / 2 for a, b in pairs]
    return math.sqrt(np.mean(measured)), float(np.mean(reported))


@pytest.mark.parametrize("photons, refine", [(1 << 14, 1), (1 << 16, 1), (1 << 16, 4)])
def test_the_cache_measures_its_own_noise_in_the_image(sample_case, photons, refine):
    """The sample case from the demo's camera: the noise a build reports of itself (the
    march of its two halves' difference) against the noise measured between five builds
    of other seeds. Measured here 0.68% against 0.64% (2^14 photons) and 0.31% against
    0.30% (2^16); with the cells at the fire cut 4x4x4, whose sub-cells are shrunk towards
    their cell's linear light and carry their halves along, 0.48% against 0.38%. One
    build's report varies by about 30% from seed to seed, so their mean is held within
    35%. A report off by its factor (the halves' variance is the whole cache's, not half
    or twice it) fails; so would halves that were not independent (the photons' Sobol'
    points are two scramblings, one per half, for this). The photons drawn from their own
    random streams alone (before 2026-12-25) gave 1.27% and 0.63% here: the Sobol' points
    must keep 2^16 photons under 0.45%."""
    from firesmoke_addon.demo import DEFAULT_CAMERA
    from firesmoke_addon.render.marcher import Camera

    measured, reported = _scattered_spread(sample_case, Camera(width=48, height=48, **DEFAULT_CAMERA), range(1, 6),
                                           cache_photons=photons, cache_refine=refine)
    assert 0.002 < measured < 0.03
    assert abs(reported / measured - 1) < 0.35, (reported, measured)
    if (photons, refine) == (1 << 16, 1):
        assert measured < 0.0045, measured


def test_the_cache_measures_the_noise_on_the_surfaces_too():
    """room_fire_small at 12 s with its walls and obstructions as surfaces, the demo's
    camera: a ray that ends on a surface adds the surface's light from the halves' difference
    of the half-range fluxes to the noise (Eq. C.6). At 2^16 photons the report is within 35%
    of the noise between five builds (measured 0.78% against 0.86%; with the photons'
    random streams alone, before their Sobol' points, 0.99% against 1.07%); without the
    surfaces' part it reported 0.65% (of 1.07%), the medium's alone, and took no more
    photons for the walls."""
    from firesmoke_addon.demo import DEFAULT_CAMERA
    from firesmoke_addon.render.marcher import Camera

    measured, reported = _scattered_spread(room_with_surfaces(), Camera(width=48, height=27, **DEFAULT_CAMERA),
                                           range(1, 6))
    assert 0.004 < measured < 0.03, measured
    assert abs(reported / measured - 1) < 0.35, (reported, measured)


@pytest.mark.parametrize("interpolation", ["nearest", "trilinear"])
def test_the_camera_march_integrates_the_light_the_cache_holds(interpolation):
    """tiny_burner at 4 s, one camera ray through the flame (a 1-pixel camera of a 0.006
    degree field, the emission off): the cached march (Eq. C.3; in trilinear mode the
    Gauss-Legendre nodes on each half cell or each sub-cell's piece of it) equals the integral
    of T sigma_s phi / 4pi along the ray, with phi / 4pi read point by point
    (Marcher.cache_light_at, the value the control variate subtracts at a collision) and the
    medium interpolated by scipy, by 20,000-step midpoint quadrature: within 1% for each
    order, with the grid's cells and with the cells at the fire cut 3x3x3 (measured
    0.002-0.5%). A march that ignored the sub-cells was 3.6-4.1% off here, and passed the
    control variate's test above."""
    from scipy.interpolate import RegularGridInterpolator

    from firesmoke_addon.fds import open_case
    from firesmoke_addon.pipeline.importer import framing_camera
    from firesmoke_addon.render.marcher import Camera, Marcher
    from firesmoke_addon.render.scene import scene_from_frame

    case = open_case(smv_path("tiny_burner"))
    position, _ = framing_camera(case, 4.0)
    scene = scene_from_frame(case.read(4.0))
    g = scene.grid
    lo, h, shape = np.asarray(g.min_corner_m), np.asarray(g.spacing_m), np.asarray(g.shape)
    hi = lo + h * shape
    assert scene.solid is None or not np.any(scene.solid > 0)
    emission = scene.emission.max(-1)
    flame = lo + (np.argwhere(emission > 0.3 * emission.max()).mean(0) + 0.5) * h
    origin = np.asarray(position, float)
    direction = (flame - origin) / np.linalg.norm(flame - origin)
    with np.errstate(divide="ignore"):
        ends = np.stack([(lo - origin) / direction, (hi - origin) / direction])
    t0, t1 = max(ends.min(0).max(), 0.0), ends.max(0).min()
    steps = 20000
    dt = (t1 - t0) / steps
    x = origin + (t0 + (np.arange(steps) + 0.5) * dt)[:, None] * direction
    if interpolation == "trilinear":  # between the cells' centres, clamped at the outer ones
        centres = [lo[a] + (np.arange(shape[a]) + 0.5) * h[a] for a in range(3)]
        inside = np.clip(x, lo + 0.5 * h, hi - 0.5 * h)
        sigma_t, sigma_s = (RegularGridInterpolator(centres, f)(inside) for f in (scene.sigma_t, scene.sigma_s))
    else:
        cell = tuple(np.clip(np.floor((x - lo) / h).astype(int), 0, shape - 1).T)
        sigma_t, sigma_s = scene.sigma_t[cell], scene.sigma_s[cell]
    weight = np.exp(-(np.cumsum(sigma_t * dt) - 0.5 * sigma_t * dt)) * sigma_s * dt
    for refine in (1, 3):
        m = Marcher(scene, Camera(tuple(origin), tuple(flame), 0.006, 1, 1), mode="cache", emission=False,
                    interpolation=interpolation, cache_refine=refine, cache_photons=1 << 15, cache_noise=0.0)
        assert m.cache_light_at(x[:2]) is None  # not built yet
        m.render(4, samples_per_pass=4)
        light = m.cache_light_at(x).astype(np.float64)
        integral = (weight[:, None, None] * light).sum(0)
        for k, layer in enumerate(("single", "multiple")):
            marched = m.image(layer)[0, 0, :3]
            assert integral[k].max() > 0
            np.testing.assert_allclose(marched, integral[k], rtol=0.01, atol=1e-6 * integral[k].max(),
                                       err_msg=f"{layer}, cut {refine}")


def test_the_caches_noise_measurement_is_kept_ray_by_ray(sample_case):
    """Marcher.cache_probes: None before the build; after it, per ray of the noise
    measurement (32 x 32 at most, the camera's pixels where fewer) one draw of the noise and
    the ray's light, whose ratio of root sums of squares is the noise the build reports
    (Eq. C.6, the same sums in double precision: 1e-4), and whose light is the image's there
    (the probe through the centre of a pixel against that pixel's mean, whose samples spread
    over its area: where the light is smooth, their median difference within 10%); the
    draws have mean about zero (they are differences of independent halves)."""
    from firesmoke_addon.demo import DEFAULT_CAMERA
    from firesmoke_addon.render.marcher import Camera, Marcher

    for width, height in ((48, 20), (16, 40)):
        m = Marcher(sample_case, Camera(width=width, height=height, **DEFAULT_CAMERA), mode="cache",
                    cache_noise=0.0)
        assert m.cache_probes() is None
        m.render(64, samples_per_pass=64)
        probes = m.cache_probes()
        assert probes.shape == (min(height, 32), min(width, 32), 4)
        noise, light = probes[..., 0].astype(np.float64), probes[..., 1:4].astype(np.float64)
        luminance = light @ np.array([0.2126, 0.7152, 0.0722])
        reported = m.stats()["cache_noise"]
        assert abs(np.sqrt((noise ** 2).sum() / (luminance ** 2).sum()) / reported - 1) < 1e-4
        assert abs(noise.mean()) < 4 * noise.std() / np.sqrt(noise.size)
        # The probe's pixel: probe (j, i) passes through ((i + 0.5) W / nx, (j + 0.5) H / ny).
        rows = ((np.arange(probes.shape[0]) + 0.5) * height / probes.shape[0]).astype(int)
        columns = ((np.arange(probes.shape[1]) + 0.5) * width / probes.shape[1]).astype(int)
        image = m.image()[..., :3].astype(np.float64).mean(-1)
        pixel = image[np.ix_(rows, columns)]
        smooth = (np.abs(np.gradient(image, axis=1)) < 0.05 * image)[np.ix_(rows, columns)] & (pixel > 0)
        assert smooth.sum() > 20
        assert np.median(np.abs(light.mean(-1)[smooth] / pixel[smooth] - 1)) < 0.1  # measured 0.7-1.9%


def test_the_cache_grows_its_photons_until_its_noise_is_allowed(sample_case):
    """Inside the hot layer (the speed benchmark's camera) 2^16 photons leave the cache 4-60%
    noisy in the image (few reach the smoke beside the camera, which fills the view): at the
    default cache_noise (1%) the build is done again from more photons, at most 16 x, and
    the second build's noise is at most half the first's (16 x the photons would quarter
    it, but here the noise is a few rare deposits beside the camera: between seeds one
    build's report varies 2-10x, measured 4.2 / 16 / 64% at 2^16 photons and 1.5 / 1.8 /
    6.5% at 2^20). cache_noise 0 keeps the photons asked for; the demo's view (0.3%) needs
    no more."""
    from firesmoke_addon.demo import DEFAULT_CAMERA, IN_SMOKE_CAMERA
    from firesmoke_addon.render.marcher import Camera, Marcher

    def build(camera, **settings):
        m = Marcher(sample_case, Camera(width=32, height=32, **camera), mode="cache", **settings)
        m.render(1)
        return m.stats()

    fixed = build(IN_SMOKE_CAMERA, cache_noise=0.0)
    assert fixed["cache_photons"] == 1 << 16 and fixed["cache_noise"] > 0.03
    grown = build(IN_SMOKE_CAMERA)
    assert 1 << 16 < grown["cache_photons"] <= 16 << 16
    assert grown["cache_noise"] < fixed["cache_noise"] / 2
    assert grown["cache_noise"] <= 0.01 or grown["cache_photons"] == 16 << 16
    demo = build(DEFAULT_CAMERA)
    assert demo["cache_photons"] == 1 << 16 and 0 < demo["cache_noise"] < 0.01


def _bench_cache():
    """bench/bench_cache.py, for its views and saved references."""
    import importlib.util
    import os
    import sys

    if "bench_cache" not in sys.modules:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        spec = importlib.util.spec_from_file_location("bench_cache", os.path.join(root, "bench", "bench_cache.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules["bench_cache"] = module  # its dataclasses look their module up
        spec.loader.exec_module(module)
    return sys.modules["bench_cache"]


def test_finer_cells_at_the_fire_lower_the_cache_bias(sample_case):
    """The demo's view at 200x200 against its converged reference (bench/results, the
    reference estimator at 1536 spp, noise 0.24%): the grid's cells leave a floor of about
    1.1% (the light's change inside the cells at the flame), which 2^20 photons do not
    lower; the cells in and beside the fire cut 4 x 4 x 4 take it to 0.75% at 2^18 photons
    and 64 spp (measured 1.11% and 0.75%), and at 2^16, where the sub-cells' own noise is
    most of it, their shrinking towards the cell's linear light takes it under 1.15%
    (measured 1.07%; 1.32% unshrunk). The cut also holds in an infinite emitting
    medium, where every cell is cut: still j / sigma_a (within 6%, as one seed above)."""
    from firesmoke_addon.render.images import relative_l2
    from firesmoke_addon.render.marcher import Marcher

    bench_cache = _bench_cache()
    view = bench_cache.VIEWS[0]
    reference = bench_cache.load_reference(view, sample_case, "nearest")
    if reference is None:
        pytest.skip("the demo's reference is stale: make bench-cache-references")
    errors = {}
    for refine, photons in ((1, 1 << 18), (4, 1 << 18), (4, 1 << 16)):
        m = Marcher(sample_case, view.camera_for(), mode="cache", cache_photons=photons, cache_noise=0.0,
                    cache_refine=refine)
        m.render(64, samples_per_pass=64)
        errors[refine, photons] = relative_l2(m.image()[..., :3], reference["image"])
    assert errors[4, 1 << 18] < 0.009 and errors[4, 1 << 18] < errors[1, 1 << 18] - 0.002, errors
    assert errors[4, 1 << 16] < 0.0115, errors

    n, d = 12, 0.2
    st = np.full((n, n, n), 5.0, np.float32)
    em = np.broadcast_to(np.float32([1.0, 0.5, 0.25]), (n, n, n, 3)).copy()
    cam = camera(position=(1.2, 1.2, 1.2), forward=(0.3, 0.2, 1.0), fov=2.5, width=16, height=16)
    out = render(st, sigma_s=st * 0.5, emission=em, spacing=(d, d, d), cam=cam, samples=2,
                 settings={"mode": CACHE, "cache_photons": 1 << 18, "max_depth": 10000, "cache_refine": 2})
    combined = out["combined"][..., :3].mean((0, 1)) / np.float32([1.0, 0.5, 0.25])
    assert abs(combined[0] / 0.4 - 1) < 0.06, combined


def test_finer_cells_at_the_fire_lower_the_cache_bias_in_trilinear_mode(sample_case):
    """The demo's view in a trilinear medium at 32x32 against the reference estimator in the
    same mode (2048 spp in two halves: noise 0.26%): the cells cut 2 x 2 x 2 (in trilinear
    mode the walker's half cells) take the cache at 2^18 photons from the grid's cells' floor
    to about half, as in nearest mode (measured 1.21% and 0.60%; with the photons' random
    streams before their Sobol' points 1.28% and 0.67%)."""
    from firesmoke_addon.demo import DEFAULT_CAMERA
    from firesmoke_addon.render.images import relative_l2
    from firesmoke_addon.render.marcher import Camera, Marcher

    cam = Camera(width=32, height=32, **DEFAULT_CAMERA)
    halves = []
    for seed in (1, 2):
        m = Marcher(sample_case, cam, mode="reference", interpolation="trilinear", seed=seed)
        m.render(1024, samples_per_pass=256)
        halves.append(m.image()[..., :3].astype(np.float64))
    reference = 0.5 * (halves[0] + halves[1])
    noise = relative_l2(halves[0], halves[1]) / 2
    errors = {}
    for refine in (1, 2):
        m = Marcher(sample_case, cam, mode="cache", interpolation="trilinear", cache_photons=1 << 18,
                    cache_noise=0.0, cache_refine=refine)
        m.render(64, samples_per_pass=64)
        errors[refine] = relative_l2(m.image()[..., :3], reference)
    assert noise < 0.004, noise
    assert errors[1] > 0.01 and errors[2] < 0.65 * errors[1], errors


def test_cancel_stops_the_cache_build_at_once(tiny):
    """2^30 photons (minutes): cancelled 0.2 s in, the pass returns within 0.1 s with no
    samples, the cache is not kept, and the next pass builds it afresh."""
    from firesmoke_addon.render.marcher import Marcher

    scene, cam = tiny
    m = Marcher(scene, cam, mode="cache", cache_photons=1 << 30)
    said_yes = []
    started = time.perf_counter()

    def cancel():
        if time.perf_counter() - started > 0.2 and not said_yes:
            said_yes.append(time.perf_counter())
        return bool(said_yes)

    assert m.render(1, cancel=cancel) == 0
    assert time.perf_counter() - said_yes[0] < 0.1
    assert not m.image()[..., :3].any()


def test_the_cache_on_a_trilinear_medium_matches_the_trilinear_reference(tiny):
    """tiny_burner with interpolation trilinear: the photons fly through the interpolated
    medium (and leave the fire from each cell's trilinear basis function), the camera rays
    integrate it by Gauss-Legendre on each half cell; layer by layer against the reference
    estimator in the same mode (measured 0.7% and 0.5% apart; allowances as in nearest)."""
    from firesmoke_addon.render.marcher import Marcher

    scene, cam = tiny
    ref = [Marcher(scene, cam, mode="reference", interpolation="trilinear", seed=s) for s in (1, 2)]
    for m in ref:
        m.render(256, samples_per_pass=64)
    cached = Marcher(scene, cam, mode="cache", interpolation="trilinear", cache_photons=1 << 18)
    cached.render(16, samples_per_pass=16)
    for layer, allowance in (("single", 0.03), ("multiple", 0.05), ("emission", 0.01)):
        r = sum(m.image(layer)[..., :3].sum() for m in ref) / 2
        assert abs(cached.image(layer)[..., :3].sum() / r - 1) < allowance, layer
    nearest = Marcher(scene, cam, mode="cache", cache_photons=1 << 18)
    nearest.render(16, samples_per_pass=16)
    assert not np.allclose(nearest.image(), cached.image(), rtol=1e-3)  # the mode changes the picture


def room_with_surfaces():
    """room_fire_small at 12 s with its walls and obstructions as surfaces, as the importer
    makes them (the grid's solid cells left to the meshes)."""
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.fds.boundary import boundary_walls
    from firesmoke_addon.pipeline.importer import obstruction_boxes
    from firesmoke_addon.render.scene import box_surfaces, scene_from_frame

    case = open_case(smv_path("room_fire_small"))
    scene = scene_from_frame(case.read(12.0))
    scene.solid = None
    walls = [w.bounds_m() for w in boundary_walls(case.index)]
    scene.surfaces = box_surfaces(obstruction_boxes(case) + walls, albedo=(0.5, 0.5, 0.5))
    return scene


def layer_sums(scene, cam, mode, spp, seeds, **settings):
    """Per layer: (mean over seeds, its standard error) of the image's sum."""
    from firesmoke_addon.render.marcher import Marcher

    sums = {layer: [] for layer in ("combined", "single", "multiple", "surface")}
    for seed in seeds:
        m = Marcher(scene, cam, mode=mode, seed=seed, **settings)
        m.render(spp, samples_per_pass=spp)
        for layer, values in sums.items():
            values.append(float(m.image(layer)[..., :3].sum(dtype=np.float64)))
    return {layer: mean_and_error(values) for layer, values in sums.items()}


def assert_same_mean(a, b):
    """Layer by layer within 4 combined standard errors (independent seeds), no allowance."""
    for layer, (x, ex) in a.items():
        y, ey = b[layer]
        assert abs(x - y) <= 4 * math.hypot(ex, ey) + 1e-9 * abs(y), (layer, x, ex, y, ey)


@pytest.mark.parametrize("photons, interpolation, refine", [(1 << 16, "nearest", 1), (1 << 6, "nearest", 1),
                                                           (1 << 16, "trilinear", 1), (1 << 16, "nearest", 3),
                                                           (1 << 16, "trilinear", 3)])
def test_the_control_variate_keeps_the_reference_mean_on_a_real_fire(tiny, photons, interpolation, refine):
    """Mode "cache_unbiased" on tiny_burner at 4 s: its mean is the reference estimator's,
    layer by layer, with the default cache, with a cache of 64 photons (far from the
    light: an unbiased control variate must not care how good it is) and in a trilinear
    medium (where the known part is integrated by quadrature: its error would show here),
    with the cells at the fire cut 3 x 3 x 3 in either mode (the collision's value is the
    sub-cell's; at these samples a march that ignored the sub-cells still passed: that the
    march integrates what the collision reads is tested deterministically, in
    test_the_camera_march_integrates_the_light_the_cache_holds), and its noise is lower than the reference's at the same samples with the default
    cache (measured 3x lower variance of the combined image)."""
    scene, cam = tiny
    spp = 64 if interpolation == "nearest" else 16
    reference = layer_sums(scene, cam, "reference", spp, range(1, 9), interpolation=interpolation)
    corrected = layer_sums(scene, cam, "cache_unbiased", spp, range(11, 19), cache_photons=photons,
                           interpolation=interpolation, cache_refine=refine)
    assert_same_mean(corrected, reference)
    if photons == 1 << 16:
        assert corrected["combined"][1] < 0.8 * reference["combined"][1]


def test_the_control_variate_keeps_the_reference_mean_on_the_sample_case():
    """room_fire_small at 12 s (the demo's frame) from the demo's camera at 24x24, with the
    room's walls and obstructions as surfaces, as the importer makes them: the same check,
    with the surfaces' layer (light the cache does not hold: the path's own estimate)."""
    from firesmoke_addon.demo import DEFAULT_CAMERA
    from firesmoke_addon.render.marcher import Camera

    scene = room_with_surfaces()
    cam = Camera(width=24, height=24, **DEFAULT_CAMERA)
    reference = layer_sums(scene, cam, "reference", 32, range(1, 7))
    corrected = layer_sums(scene, cam, "cache_unbiased", 32, range(11, 17))
    assert_same_mean(corrected, reference)
    assert corrected["surface"][0] > 0


def test_a_new_camera_keeps_the_cache(tiny):
    """set_camera starts the image again from another view without building the cache
    again (its build time is not measured a second time), and gives the same bits as a
    renderer made for that view (the same photons, the same camera streams), at the same
    size and at another."""
    from firesmoke_addon.render.marcher import Camera, Marcher

    scene, cam = tiny
    m = Marcher(scene, cam, mode="cache")
    m.render(2)
    built = m.stats()["cache_build_seconds"]
    for other in (Camera(cam.position, cam.look_at, 35.0, 24, 24), Camera(cam.look_at, cam.position, 50.0, 16, 20)):
        m.set_camera(other)
        assert m.samples == 0 and not m.image().any()
        m.render(2)
        fresh = Marcher(scene, other, mode="cache")
        fresh.render(2)
        np.testing.assert_array_equal(m.image(), fresh.image())
        assert m.stats()["cache_build_seconds"] == built
    with pytest.raises(ValueError, match="fov_y"):
        m.set_camera(Camera(cam.position, cam.look_at, 179.0, 8, 8))
    m.render(1)  # still the last good camera
    assert m.image().shape == (20, 16, 4)


def test_surfaces_lit_by_the_photons_match_the_reference_on_the_sample_case():
    """room_fire_small at 12 s with its walls and obstructions as surfaces, the demo's
    camera at 32x32: in cache mode the surfaces' light is the photons' (Eq. C.5, the
    half-range fluxes), every order and noise-free. Against the reference estimator the
    surfaces' layer is measured 7% dark (the cell's light rather than the surface's, and
    2^16 photons' noise; 15% dark to 8% bright allowed: the first-moment reconstruction it
    replaced was 15% bright here) and the whole image 3.8% off (5% allowed, the reference's
    own noise included); thesis-style shading, which the cache replaced, was 28% dark with
    fireflies (16% off)."""
    from firesmoke_addon.demo import DEFAULT_CAMERA
    from firesmoke_addon.render.images import relative_l2
    from firesmoke_addon.render.marcher import Camera, Marcher

    scene = room_with_surfaces()
    cam = Camera(width=32, height=32, **DEFAULT_CAMERA)
    ref = Marcher(scene, cam, mode="reference")
    ref.render(256, samples_per_pass=64)
    cached = Marcher(scene, cam, mode="cache")
    cached.render(16, samples_per_pass=16)
    ratio = cached.image("surface")[..., :3].sum() / ref.image("surface")[..., :3].sum()
    assert 0.85 < ratio < 1.08, ratio
    assert relative_l2(cached.image(), ref.image()) < 0.05
    black = Marcher(scene, cam, mode="cache", single_scattering=False)  # no cache: the thesis's shading
    black.render(1)
    assert black.image("surface")[..., :3].sum() > 0
