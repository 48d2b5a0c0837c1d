"""The native core: analytic answers, a second implementation, samplers, hard cases.

Seeds are fixed; images are tiny. Tolerances: float32 arithmetic gives about 1e-6
relative on deterministic estimators (emission, transmittance); Monte-Carlo estimates are
compared at several standard errors, computed in the test from independent seeds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats

core = pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from native_reference import render as reference_render

LAYERS = {name: number for number, name in enumerate(core.layers())}  # read() numbers them so


def camera(width=1, height=1, position=(0.5, 0.5, -1.0), forward=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0), fov=1e-3):
    return {"position": position, "forward": forward, "up": up, "fov_y": fov, "width": width, "height": height}


def render(sigma_t, samples=4, layer="combined", cam=None, **kw):
    # The estimators these tests check are the thesis's unless a test names another mode
    # (the core's default is the lighting cache, tests/test_cache.py).
    settings = {"mode": 0, **kw.pop("settings", {})}
    handle = core.create(sigma_t, camera=cam or camera(), settings=settings, **kw)
    core.render_pass(handle, samples)
    c = cam or camera()
    out = np.zeros((c["height"], c["width"], 4), np.float32)
    core.read(handle, LAYERS[layer], out)
    return out, handle


SLAB = (10, 10, 10)
SPACING = (0.1, 0.1, 0.1)  # a 1 m cube


@pytest.mark.parametrize("mode", [0, 1])
def test_beer_lambert_slab(mode):
    sigma = 2.5
    img, _ = render(np.full(SLAB, sigma, np.float32), spacing=SPACING,
                    settings={"mode": mode, "background": (1.0, 0.5, 0.25)})
    # fov 1e-3: the ray's path through the 1 m cube is 1 m to 1e-7.
    np.testing.assert_allclose(img[0, 0, :3], np.exp(-sigma) * np.array([1.0, 0.5, 0.25]), rtol=2e-6)
    assert img[0, 0, 3] == pytest.approx(1 - np.exp(-sigma), rel=1e-6)


@pytest.mark.parametrize("mode", [0, 1])
@pytest.mark.parametrize("sigma", [0.0, 0.7, 30.0])
def test_emission_only_slab(mode, sigma):
    """L = (e / sigma_t)(1 - exp(-sigma_t d)), or e d without absorption."""
    e = np.array([3.0, 2.0, 1.0], np.float32)
    emission = np.broadcast_to(e, SLAB + (3,)).copy()
    img, _ = render(np.full(SLAB, sigma, np.float32), emission=emission, spacing=SPACING, settings={"mode": mode})
    want = e * (1.0 if sigma == 0 else (1 - math.exp(-sigma)) / sigma)
    np.testing.assert_allclose(img[0, 0, :3], want, rtol=2e-6)


def _single_scatter_quadrature(sigma_t, sigma_s, g, light, intensity):
    """In-scattered radiance along the ray x(t) = (0.5, 0.5, t), t in [0, 1] in the unit
    cube, from a point light inside it (every path in the same homogeneous medium)."""
    light = np.asarray(light, float)

    def integrand(t):
        p = np.array([0.5, 0.5, t])
        wi = light - p
        r = np.linalg.norm(wi)
        cos_theta = wi[2] / r  # the camera ray travels +z; light comes from wi
        phase = (1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * cos_theta) ** 1.5)
        return math.exp(-sigma_t * t) * sigma_s * phase * math.exp(-sigma_t * r) / (r * r)

    value, _ = integrate.quad(integrand, 0.0, 1.0, points=[light[2]], limit=200)
    return value * intensity


@pytest.mark.parametrize("g", [0.0, 0.6])
@pytest.mark.parametrize("as_lamp", [False, True])
def test_single_scattering_from_a_point_light(g, as_lamp):
    """Thesis mode with one fire light (or one point lamp) against scipy quadrature. The
    estimator is unbiased (stratified samples), so 64 seeds give a mean and a standard
    error; the quadrature must lie within 4 standard errors and 2%."""
    sigma_t, sigma_s, intensity = 0.8, 0.6, 5.0
    light = (0.5, 0.9, 0.55)
    st = np.full(SLAB, sigma_t, np.float32)
    ss = np.full(SLAB, sigma_s, np.float32)
    kw = {}
    if as_lamp:
        kw["lamps"] = np.array([[0, *light, 0, 0, -1, intensity, intensity, intensity, 0, 0]], np.float32)
    else:
        kw["lights"] = np.array([[*light, intensity, intensity, intensity, 0.0]], np.float32)
    values = []
    for seed in range(64):
        img, _ = render(st, sigma_s=ss, spacing=SPACING, samples=4, layer="single",
                        settings={"g": g, "step_m": 0.02, "seed": seed, "placement": "point"}, **kw)
        values.append(img[0, 0, 0])
    mean, sem = np.mean(values), np.std(values, ddof=1) / math.sqrt(len(values))
    want = _single_scatter_quadrature(sigma_t, sigma_s, g, light, intensity)
    assert abs(mean - want) < max(4 * sem, 1e-12) and abs(mean - want) < 0.02 * want


def test_reference_single_scattering_from_a_lamp():
    """The reference estimator's first bounce (next-event estimation to a lamp)."""
    sigma_t, sigma_s, intensity, light = 0.8, 0.6, 5.0, (0.5, 0.9, 0.55)
    lamps = np.array([[0, *light, 0, 0, -1, intensity, intensity, intensity, 0, 0]], np.float32)
    img, _ = render(np.full(SLAB, sigma_t, np.float32), sigma_s=np.full(SLAB, sigma_s, np.float32), lamps=lamps,
                    spacing=SPACING, samples=20000, layer="single", settings={"mode": 1, "max_depth": 2, "seed": 5})
    want = _single_scatter_quadrature(sigma_t, sigma_s, 0.0, light, intensity)
    assert img[0, 0, 0] == pytest.approx(want, rel=0.03)


@pytest.mark.parametrize("mode", [0, 1])
def test_zero_density_changes_nothing(mode):
    lights = np.array([[0.5, 0.5, 0.5, 100.0, 100.0, 100.0, 0.05]], np.float32)
    img, _ = render(np.zeros(SLAB, np.float32), lights=lights, spacing=SPACING,
                    cam=camera(4, 3, fov=0.6), settings={"mode": mode, "background": (0.2, 0.3, 0.4)})
    np.testing.assert_array_equal(img[..., :3], np.broadcast_to(np.float32([0.2, 0.3, 0.4]), (3, 4, 3)))
    np.testing.assert_array_equal(img[..., 3], 0.0)


def test_albedo_one_furnace_conserves_energy():
    """A non-absorbing medium under a uniform sky of radiance 1 stays at radiance 1. Every
    scattered path ends in the sky with weight 1 (no Russian roulette kills weight-1
    paths); the camera segment adds its transmittance T analytically, so one sample is
    T + [the free flight collided], whose mean is 1 with standard error sqrt(T (1 - T) / N)."""
    st = np.full(SLAB, 5.0, np.float32)
    n = 40000
    kw = {"sigma_s": st, "spacing": SPACING, "cam": camera(1, 1, position=(0.5, 0.5, 0.5)), "samples": n,
          "settings": {"mode": 1, "background": (1, 1, 1), "max_depth": 100000, "g": 0.5}}
    img, _ = render(st, **kw)
    T = math.exp(-2.5)
    assert render(st, layer="transmittance", **kw)[0][0, 0, 0] == pytest.approx(T, rel=1e-5)
    assert abs(img[0, 0, 0] - 1.0) < 4 * math.sqrt(T * (1 - T) / n)


def test_reference_orders_of_scattering_in_an_infinite_medium():
    """Uniform emission j in an effectively infinite medium of albedo a: the k-th order of
    scattering is a^k j / sigma_t. Inside a cube of optical radius 10 the leak is e^-10."""
    n, a = (20, 20, 20), 0.25
    st = np.full(n, 20.0, np.float32)
    em = np.ones(n + (3,), np.float32)
    kw = {"sigma_s": st * a, "emission": em, "spacing": (0.05, 0.05, 0.05)}
    cam = camera(2, 2, position=(0.5, 0.5, 0.5), fov=1.0)
    orders = {}
    for layer in ("emission", "single", "multiple"):
        img, _ = render(st, samples=4000, layer=layer, cam=cam, settings={"mode": 1, "seed": 3}, **kw)
        orders[layer] = img[..., 0].mean() * 20.0
    assert orders["emission"] == pytest.approx(1.0, rel=1e-4)
    assert orders["single"] == pytest.approx(a, rel=0.01)
    assert orders["multiple"] == pytest.approx(a * a / (1 - a), rel=0.02)


def test_against_python_reference_sample_for_sample():
    """An 8x8 image of a heterogeneous medium with emission and three fire lights, thesis
    mode with every light per step: the C core and tests/native_reference.py (an
    independent implementation of the same estimator and random streams) agree to
    float32 rounding, sample for sample."""
    rng = np.random.default_rng(4)
    n = (4, 5, 3)
    st = (rng.random(n) * 1.2).astype(np.float32)
    ss = (st * rng.random(n) * 0.8).astype(np.float32)
    em = np.zeros(n + (3,), np.float32)
    em[1, 2, 1] = (40.0, 20.0, 5.0)
    lights = np.array([[0.375, 0.625, 0.375, 2.0, 1.0, 0.5, 0.125],
                       [0.125, 0.125, 0.625, 0.5, 0.5, 0.5, 0.125],
                       [0.875, 1.125, 0.125, 1.0, 2.0, 3.0, 0.125]], np.float32)
    lo, d = (0.0, 0.0, 0.0), (0.25, 0.25, 0.25)
    cam = {"position": (0.5, -1.0, 0.5), "forward": (0.0, 1.0, 0.0), "up": (0.0, 0.0, 1.0), "fov_y": 0.75,
           "width": 8, "height": 8}
    settings = {"light_selection": "all", "placement": "point", "step_m": 0.125, "g": 0.5, "seed": 11}
    img, _ = render(st, samples=3, cam=cam, sigma_s=ss, emission=em, lights=lights, min_corner=lo, spacing=d,
                    settings=settings)
    want = reference_render(st, ss, em, lights, lo, d, cam, 0.125, 0.5, 11, 3)
    np.testing.assert_allclose(img[..., :3], want, rtol=2e-5, atol=1e-7)


def test_deterministic_across_threads_and_passes():
    rng = np.random.default_rng(0)
    st = rng.random((6, 6, 6)).astype(np.float32) * 3
    lights = np.array([[0.3, 0.3, 0.3, 5, 5, 5, 0.05], [0.7, 0.4, 0.6, 3, 2, 1, 0.05]], np.float32)
    kw = {"sigma_s": st * 0.5, "lights": lights, "spacing": (1 / 6,) * 3}
    cam = camera(9, 7, position=(0.5, 0.5, -1.0), fov=0.8)
    results = []
    for threads, passes in [(1, [8]), (2, [8]), (2, [1] * 8), (2, [3, 5])]:
        handle = core.create(st, camera=cam, settings={"mode": 0, "threads": threads, "seed": 9, "ms_directions": 2}, **kw)
        for p in passes:
            core.render_pass(handle, p)
        out = np.zeros((7, 9, 4), np.float32)
        core.read(handle, 0, out)
        results.append(out)
    for other in results[1:]:
        np.testing.assert_array_equal(other, results[0])
    handle = core.create(st, camera=cam, settings={"mode": 0, "seed": 10, "ms_directions": 2}, **kw)
    core.render_pass(handle, 8)
    other_seed = np.zeros((7, 9, 4), np.float32)
    core.read(handle, 0, other_seed)
    assert not np.array_equal(other_seed, results[0])


# ------------------------------------------------------------------ samplers
@pytest.mark.parametrize("g", [-0.9, 0.0, 0.01, 0.64, 0.9])
def test_hg_sampling_chi_squared(g):
    """Directions from Eqs. 3.14-3.18 (with the square the thesis's Eq. 3.14 omits) follow
    the HG pdf of Eq. 3.19: chi-squared over 40 bins of cos(theta) and 8 of azimuth."""
    rng = np.random.default_rng(42)
    uv = rng.random((40000, 2))
    dirs = np.array([core.sample_hg(g, u, v) for u, v in uv])
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, rtol=1e-5)
    mu_edges = np.linspace(-1, 1, 41)

    def cdf(mu):  # integral of Eq. 3.19 from -1 to mu
        if abs(g) < 1e-9:
            return (mu + 1) / 2
        return (1 - g * g) / (2 * g) * (1 / np.sqrt(1 + g * g - 2 * g * mu) - 1 / (1 + g))

    expected_mu = np.diff(cdf(mu_edges)) * len(dirs)
    counts_mu, _ = np.histogram(dirs[:, 2], mu_edges)
    keep = expected_mu > 5
    chi = stats.chisquare(counts_mu[keep], expected_mu[keep] * counts_mu[keep].sum() / expected_mu[keep].sum())
    assert chi.pvalue > 1e-3
    phi = np.arctan2(dirs[:, 1], dirs[:, 0])
    counts_phi, _ = np.histogram(phi, np.linspace(-np.pi, np.pi, 9))
    assert stats.chisquare(counts_phi).pvalue > 1e-3
    # The pdf the core uses for weights integrates to 1 over the sphere.
    total, _ = integrate.quad(lambda mu: core.hg_pdf(g, mu) * 2 * np.pi, -1, 1, points=[1.0], limit=200)
    assert total == pytest.approx(1.0, rel=1e-3)


def test_sobol_and_van_der_corput_match_scipy():
    """The core indexes Sobol points directly; scipy walks them in Gray-code order, so
    scipy's point k is the core's point k ^ (k >> 1). scipy keeps 30 bits."""
    sobol = stats.qmc.Sobol(d=2, scramble=False).random_base2(10)
    ours = np.array([[core.sequence("van_der_corput", k ^ (k >> 1)), core.sequence("sobol2", k ^ (k >> 1))]
                     for k in range(1024)])
    np.testing.assert_array_equal(ours >> 2, np.round(sobol * 2**30).astype(np.int64))


def test_the_photons_sobol_points_match_scipy_and_stay_nets_when_scrambled():
    """The cache's photons draw their first 16 numbers from Sobol' points (Joe & Kuo's
    direction numbers, which scipy uses): all 16 dimensions equal scipy's points (Gray-code
    order, 30 bits). Owen scrambling must keep each point uniform and the points a net: of
    2^10 scrambled points, every dimension has one point in each interval of 1/1024, and the
    first two dimensions (a (0,2)-sequence) one in each box of 1/2^i x 1/2^(10-i); other
    seeds give other points."""
    n, dims = 1 << 10, 16
    sobol = stats.qmc.Sobol(d=dims, scramble=False).random_base2(10)
    ours = np.array([[core.sequence("sobol", k ^ (k >> 1), d) for d in range(dims)] for k in range(n)])
    np.testing.assert_array_equal(ours >> 2, np.round(sobol * 2**30).astype(np.int64))
    for seed in (1, 0x9E3779B9):
        x = np.array([[core.sequence("sobol_owen", k, d, seed + d) for d in range(dims)] for k in range(n)]) / 2.0**32
        for d in range(dims):
            assert sorted((x[:, d] * n).astype(int)) == list(range(n)), d
        for i in range(11):
            boxes = (x[:, 0] * 2**i).astype(int) * 2 ** (10 - i) + (x[:, 1] * 2 ** (10 - i)).astype(int)
            assert len(set(boxes)) == n, i
        plain = np.array([[core.sequence("sobol", k, d) for d in range(dims)] for k in range(n)]) / 2.0**32
        assert np.mean(np.abs(x - plain)) > 0.2  # a scrambling, not the identity (1/3 for independent points)
    other = np.array([core.sequence("sobol_owen", k, 3, 7) for k in range(n)])
    assert not np.array_equal(other, np.array([core.sequence("sobol_owen", k, 3, 8) for k in range(n)]))
    with pytest.raises(ValueError, match="dimension 16"):
        core.sequence("sobol", 1, 16)


# ------------------------------------------------------------------ hard cases
def test_optical_depth_over_a_thousand():
    img, _ = render(np.full(SLAB, 5000.0, np.float32), spacing=SPACING,
                    lights=np.array([[0.5, 0.5, 0.5, 1e9, 1e9, 1e9, 0.05]], np.float32),
                    emission=np.full(SLAB + (3,), 1e5, np.float32), settings={"background": (1, 1, 1)})
    assert np.all(np.isfinite(img))
    np.testing.assert_allclose(img[0, 0, :3], 1e5 / 5000.0, rtol=1e-5)  # emission saturates at j / sigma_t


def test_negative_scattering_is_clamped_and_counted():
    st = np.full(SLAB, 1.0, np.float32)
    ss = np.full(SLAB, -0.5, np.float32)
    ss[0] = 0.5
    img, handle = render(st, sigma_s=ss, spacing=SPACING,
                         lights=np.array([[0.5, 0.5, 0.5, 10, 10, 10, 0.05]], np.float32))
    assert core.stats(handle)["negative_sigma_s"] == 9 * 10 * 10
    assert np.all(np.isfinite(img)) and np.all(img >= 0)


def test_light_exactly_at_a_scattering_point_stays_finite():
    """The camera ray passes through the light's position (distance 0)."""
    img, _ = render(np.full(SLAB, 1.0, np.float32), sigma_s=np.full(SLAB, 1.0, np.float32), spacing=SPACING,
                    lights=np.array([[0.5, 0.5, 0.5, 1.0, 1.0, 1.0, 0.0]], np.float32), samples=16,
                    settings={"step_m": 0.05})
    assert np.all(np.isfinite(img)) and img[0, 0, 0] > 0


@pytest.mark.parametrize("forward", [(0.0, 0.0, 1.0), (-0.0, -0.0, 1.0), (1.0, 0.0, 0.0), (0.0, -1.0, -0.0)])
def test_rays_along_axes(forward):
    pos = tuple(0.5 - 1.5 * f for f in forward)
    up = (0.0, 0.0, 1.0) if abs(forward[2]) < 0.5 else (0.0, 1.0, 0.0)
    for mode in (0, 1):
        img, _ = render(np.full(SLAB, 2.0, np.float32), spacing=SPACING, cam=camera(1, 1, pos, forward, up),
                        settings={"mode": mode, "background": (1, 1, 1)})
        assert img[0, 0, 0] == pytest.approx(math.exp(-2.0), rel=1e-5)


@pytest.mark.parametrize("mode", [0, 1])
def test_camera_inside_the_volume_and_tiny_inputs(mode):
    one = np.full((1, 1, 1), 1.0, np.float32)
    img, _ = render(one, emission=np.ones((1, 1, 1, 3), np.float32), cam=camera(1, 1, (0.5, 0.5, 0.5)),
                    samples=1, settings={"mode": mode})
    assert img[0, 0, 0] == pytest.approx(1 - math.exp(-0.5), rel=1e-5)  # half the cube ahead


def test_many_lights_and_no_lights():
    rng = np.random.default_rng(1)
    many = np.zeros((1_000_000, 7), np.float32)
    many[:, :3] = rng.random((1_000_000, 3))
    many[:, 3:6] = 1e-6
    img, _ = render(np.full(SLAB, 1.0, np.float32), sigma_s=np.full(SLAB, 0.5, np.float32), lights=many,
                    spacing=SPACING, samples=2)
    assert np.all(np.isfinite(img)) and img[0, 0, 0] > 0
    img, _ = render(np.full(SLAB, 1.0, np.float32), sigma_s=np.full(SLAB, 0.5, np.float32), spacing=SPACING)
    assert img[0, 0, 0] == 0.0


def test_g_extremes_and_zero():
    for g in (-0.999, 0.0, 0.999):
        img, _ = render(np.full(SLAB, 1.0, np.float32), sigma_s=np.full(SLAB, 1.0, np.float32), spacing=SPACING,
                        lights=np.array([[0.5, 0.9, 0.5, 1, 1, 1, 0.05]], np.float32),
                        settings={"g": g, "ms_directions": 3, "direction_g": g})
        assert np.all(np.isfinite(img))


@pytest.mark.parametrize("bad,error", [
    ({"sigma_t": np.full(SLAB, np.nan, np.float32)}, (ValueError, "non-finite")),
    ({"sigma_t": np.full(SLAB, np.inf, np.float32)}, (ValueError, "non-finite")),
    ({"sigma_t": np.ones(SLAB, np.float64)}, (TypeError, "float32")),
    ({"sigma_t": np.ones((4, 4), np.float32)}, (ValueError, "3 dimensions")),
    ({"sigma_t": np.ones((0, 4, 4), np.float32)}, (ValueError, "shape")),
    ({"sigma_t": np.ones((4, 4, 8), np.float32)[:, :, ::2]}, (TypeError, "C-contiguous")),
    ({"sigma_s": np.ones((3, 3, 3), np.float32)}, (ValueError, "sigma_s has size 3")),
    ({"emission": np.ones(SLAB, np.float32)}, (ValueError, "emission must have 4 dimensions")),
    ({"lights": np.ones((2, 6), np.float32)}, (ValueError, "lights has size 6")),
    ({"lights": -np.ones((2, 7), np.float32)}, (ValueError, "negative")),
    ({"light_index": np.full(SLAB, 5, np.int32)}, (ValueError, "light_index")),
    ({"settings": {"g": 1.0}}, (ValueError, "g")),
    ({"settings": {"step_m": 0.0}}, (ValueError, "step_m")),
    ({"settings": {"typo": 1}}, (KeyError, "typo")),
    ({"settings": {"seed": "x"}}, (TypeError, "seed")),
    ({"camera": {"position": (0, 0, 0), "forward": (0, 0, 0), "up": (0, 1, 0), "fov_y": 1.0, "width": 2,
                 "height": 2}}, (ValueError, "forward")),
    ({"camera": {"position": (0, 0, 0), "forward": (0, 0, 1), "up": (0, 0, 1), "fov_y": 1.0, "width": 2,
                 "height": 2}}, (ValueError, "parallel")),
    ({"camera": {"position": (0, 0, 0), "forward": (0, 0, 1), "up": (0, 1, 0), "fov_y": 1.0, "width": 10**5,
                 "height": 10**5}}, (ValueError, "width")),
    ({"spacing": (0.1, 0.0, 0.1)}, (ValueError, "spacing")),
    ({"lamps": np.array([[7, 0, 0, 0, 0, 0, 1, 1, 1, 1, 0, 0]], np.float32)}, (ValueError, "lamp 0 type")),
    # Finite but beyond 1e20: one such input times a 1/r^2 or a scale overflowed to Inf pixels.
    ({"lamps": np.array([[0, 0.5, 0.5, 2, 0, 0, -1, 3e38, 1, 1, 1, 1]], np.float32)},
     (ValueError, "lamps holds 3e\\+38 at flat index 7, beyond the core's limit of 1e20")),
    ({"lights": np.array([[0.5, 0.5, 0.5, 1e30, 1, 1, 0.05]], np.float32)}, (ValueError, "lights holds 1e\\+30")),
    ({"emission": np.full((*SLAB, 3), 1e21, np.float32)}, (ValueError, "emission holds 1e\\+21")),
    ({"settings": {"background": (1e21, 0, 0)}}, (ValueError, "background = 1e\\+21 is outside \\[0, 1e\\+20\\]")),
])
def test_bad_inputs_raise_precise_errors(bad, error):
    kwargs = {"sigma_t": np.ones(SLAB, np.float32), "spacing": SPACING, "camera": camera()}
    kwargs.update(bad)
    exc, text = error
    with pytest.raises(exc, match=text):
        core.create(**kwargs)


def test_an_image_beyond_float32_is_an_error_naming_the_layer():
    """Inputs at the 1e20 limit times the largest legal light_scale (1e30): the mean
    overflows float32, and reading it raises instead of handing out Inf pixels."""
    lights = np.array([[0.5, 0.5, 0.5, 1e20, 1e20, 1e20, 0.05]], np.float32)
    settings = {"mode": 0, "light_scale": 1e30, "light_selection": 2}
    handle = core.create(np.full(SLAB, 1.0, np.float32), sigma_s=np.full(SLAB, 0.5, np.float32), lights=lights,
                         spacing=SPACING, camera=camera(), settings=settings)
    core.render_pass(handle, 1)
    out = np.zeros((camera()["height"], camera()["width"], 4), np.float32)
    with pytest.raises(OverflowError, match=r"the combined layer overflowed float32 at pixel \(row \d+"):
        core.read(handle, 0, out)
    tame = core.create(np.full(SLAB, 1.0, np.float32), sigma_s=np.full(SLAB, 0.5, np.float32), lights=lights,
                       spacing=SPACING, camera=camera(), settings={"mode": 0, "light_selection": 2})
    core.render_pass(tame, 1)
    core.read(tame, 0, out)
    assert np.isfinite(out).all() and out[..., 0].max() > 1e10


def test_handle_misuse():
    _, handle = render(np.ones(SLAB, np.float32))
    with pytest.raises(TypeError):
        core.render_pass("not a handle", 1)
    with pytest.raises(ValueError):
        core.render_pass(handle, 0)
    with pytest.raises(ValueError):
        core.read(handle, 99, np.zeros((1, 1, 4), np.float32))
    with pytest.raises(ValueError):
        core.read(handle, 0, np.zeros((2, 2, 4), np.float32))
    with pytest.raises(TypeError):
        core.read(handle, 0, np.zeros((1, 1, 4), np.float32)[..., ::1].astype(np.float64))
    # None is "not given" to the binding's array reader; these outputs and counts are
    # required (before, the core wrote into or read from an unset buffer).
    with pytest.raises(TypeError, match="out must be .* not None"):
        core.read(handle, 0, None)
    with pytest.raises(TypeError, match="out must be .* not None"):
        core.read_seconds(handle, None)
    with pytest.raises(TypeError, match="samples_per_pixel must be .* not None"):
        core.render_pixels(handle, None)


def test_thesis_point_lights_approximate_the_reference_emission():
    """One emitting voxel, small and far from where the light scatters: its point light
    (intensity j V) in thesis mode and the reference's next-event estimation towards the
    emitting volume give the same single scattering within a few percent (the point
    light is exact in the far field; the difference is the voxel's size, 1/16 of the
    distance)."""
    n = (16, 16, 16)
    d = (1 / 16,) * 3
    st = np.full(n, 0.5, np.float32)
    st[2, 8, 8] = 1e-3  # a nearly transparent emitter
    ss = np.where(st > 0.1, 0.4, 0.0).astype(np.float32)
    em = np.zeros(n + (3,), np.float32)
    em[2, 8, 8] = (2000.0, 1000.0, 500.0)
    lights = np.zeros((1, 7), np.float32)
    lights[0, :3] = (2.5 / 16, 8.5 / 16, 8.5 / 16)
    lights[0, 3:6] = em[2, 8, 8] * np.prod(d) * np.exp(-0.5 * 1e-3 / 16)
    lights[0, 6] = 0.5 / 16
    cam = camera(1, 1, position=(0.8, 0.5, -1.0), fov=1e-3)
    common = {"sigma_s": ss, "emission": em, "spacing": d, "cam": cam, "layer": "single"}
    thesis, _ = render(st, lights=lights, samples=4096, settings={"step_m": 0.01, "seed": 1}, **common)
    reference, _ = render(st, samples=20000, settings={"mode": 1, "max_depth": 2, "seed": 2}, **common)
    np.testing.assert_allclose(thesis[0, 0, :3], reference[0, 0, :3], rtol=0.05)


def test_sphere_placement_is_uniform_in_the_ball():
    """Spherical placement (Section 3.3.3): chi-squared of the radius (r^3 uniform) and of
    the direction (octants), 20000 points."""
    pts = np.array([core.sample_ball(7, 3, i) for i in range(20000)])
    r = np.linalg.norm(pts, axis=1)
    assert r.max() <= 1.0
    counts, _ = np.histogram(r**3, np.linspace(0, 1, 21))
    assert stats.chisquare(counts).pvalue > 1e-3
    octant = (pts[:, 0] > 0) * 4 + (pts[:, 1] > 0) * 2 + (pts[:, 2] > 0)
    assert stats.chisquare(np.bincount(octant, minlength=8)).pvalue > 1e-3


@pytest.mark.parametrize("n_lights", [1, 7, 312, 100_000])
def test_monte_carlo_light_selection_is_uniform(n_lights):
    """Light numbers from the rotated van der Corput sequence: every light equally likely
    (chi-squared over 64 groups of lights), and any 2^k consecutive picks stratified."""
    rng = np.random.default_rng(n_lights)
    picks = np.array([core.select_light(i, float(rng.random()), n_lights) for i in range(4096)])
    assert picks.min() >= 0 and picks.max() < n_lights
    groups = min(n_lights, 64)
    counts = np.bincount(picks * groups // n_lights, minlength=groups)
    if groups > 1:
        assert stats.chisquare(counts).pvalue > 1e-3
    rotation = 0.3
    run = np.array([core.select_light(i, rotation, n_lights) for i in range(256)])
    strata = np.bincount(run * 16 // n_lights, minlength=16) if n_lights >= 16 else None
    if strata is not None:
        assert strata.min() >= 16 - 1 and strata.max() <= 16 + 1  # 256 picks, 16 per 1/16 of the lights


def test_voxel_cache_is_deterministic_counts_hits_and_approximates():
    """Section 4.1.1: with the cache, in-scattering is computed once per voxel. The image
    is the same for 1 and 2 threads; the hit rate is reported; with g = 0 and a smooth
    light field the result stays within 10% of the uncached render."""
    n = (12, 12, 12)
    st = np.full(n, 1.0, np.float32)
    lights = np.array([[0.5, 0.5, 1.5, 50, 50, 50, 0.05]], np.float32)  # above the cube
    kw = {"sigma_s": st * 0.5, "lights": lights, "spacing": (1 / 12,) * 3}
    cam = camera(6, 6, position=(0.5, 0.5, -1.0), fov=0.6)
    images = []
    for threads in (1, 2):
        img, handle = render(st, samples=8, cam=cam, settings={"voxel_cache": 1, "threads": threads}, **kw)
        images.append(img)
        s = core.stats(handle)
        assert s["cache_lookups"] > 0 and 0.5 < s["cache_hits"] / s["cache_lookups"] < 1.0
    np.testing.assert_array_equal(images[0], images[1])
    plain, handle = render(st, samples=64, cam=cam, **kw)
    assert core.stats(handle)["cache_lookups"] == 0
    np.testing.assert_allclose(images[0][..., 0].mean(), plain[..., 0].mean(), rtol=0.1)


def test_sun_lamp_single_scattering_is_analytic():
    """A sun shining straight down (-z) on a homogeneous cube; the camera ray runs along +x
    at height z. Single scattering (g = 0):
    sigma_s E/(4 pi) e^{-sigma_t (1 - z)} (1 - e^{-sigma_t}) / sigma_t."""
    sigma_t, sigma_s, e, z = 1.5, 0.9, 3.0, 0.40625
    lamps = np.array([[2, 0, 0, 0, 0, 0, -1, e, e, e, 0, 0]], np.float32)
    cam = camera(1, 1, position=(-1.0, 0.5, z), forward=(1.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))
    st, ss = np.full(SLAB, sigma_t, np.float32), np.full(SLAB, sigma_s, np.float32)
    want = sigma_s * e / (4 * np.pi) * math.exp(-sigma_t * (1 - z)) * (1 - math.exp(-sigma_t)) / sigma_t
    for settings, samples in (({"step_m": 0.01}, 256), ({"mode": 1, "max_depth": 2}, 20000)):
        img, _ = render(st, sigma_s=ss, lamps=lamps, spacing=SPACING, cam=cam, samples=samples, layer="single",
                        settings=settings)
        assert img[0, 0, 0] == pytest.approx(want, rel=0.02)


def test_spot_lamp_cone():
    """Inside its cone a spot lights like a point lamp; outside it adds nothing. The
    camera ray runs 0.1 m beside the spot's axis, so near the lamp it leaves a narrow
    cone (half-angle 0.15 rad) and far below it is inside."""
    st, ss = np.full(SLAB, 1.0, np.float32), np.full(SLAB, 0.5, np.float32)
    point = [0, 0.5, 0.5, 1.5, 0, 0, -1, 4, 4, 4, 0, 0]
    narrow = [1, 0.5, 0.5, 1.5, 0, 0, -1, 4, 4, 4, math.cos(0.15), math.cos(0.12)]
    wide = [1, 0.5, 0.5, 1.5, 0, 0, -1, 4, 4, 4, math.cos(1.2), math.cos(1.1)]
    away = [1, 0.5, 0.5, 1.5, 1, 0, 0, 4, 4, 4, math.cos(0.3), math.cos(0.2)]  # points along +x
    values = []
    for lamp in (point, narrow, wide, away):
        img, _ = render(st, sigma_s=ss, lamps=np.array([lamp], np.float32), spacing=SPACING, samples=64,
                        layer="single", cam=camera(1, 1, position=(0.6, 0.5, -1.0)),
                        settings={"step_m": 0.01, "seed": 4})
        values.append(img[0, 0, 0])
    assert values[0] > values[1] > 0
    assert values[2] == pytest.approx(values[0], rel=1e-6)  # the whole ray inside a wide cone
    assert values[3] == 0.0


def test_thesis_falloff_is_exp_over_distance():
    """falloff = thesis: e^{-T} / distance (Algorithm 5) instead of e^{-T} / distance^2."""
    sigma_t, sigma_s, intensity, light = 0.8, 0.6, 5.0, (0.5, 0.9, 0.55)
    lights = np.array([[*light, intensity, intensity, intensity, 0.0]], np.float32)
    kw = {"sigma_s": np.full(SLAB, sigma_s, np.float32), "lights": lights, "spacing": SPACING, "layer": "single"}
    img, _ = render(np.full(SLAB, sigma_t, np.float32), samples=1024,
                    settings={"falloff": "thesis", "placement": "point", "step_m": 0.01}, **kw)

    def integrand(t):
        r = math.dist((0.5, 0.5, t), light)
        return math.exp(-sigma_t * t) * sigma_s / (4 * math.pi) * math.exp(-sigma_t * r) / r

    want, _ = integrate.quad(integrand, 0, 1, points=[light[2]])
    assert img[0, 0, 0] == pytest.approx(want * intensity, rel=0.02)


@pytest.mark.parametrize("mode", [0, 1])
def test_empty_space_skipping_keeps_the_answer(mode):
    """A 64^3 grid, empty but for a dense 4^3 block at the far end: most 8^3 bricks are
    empty and skipped, and the ray through the block still gets its exact Beer-Lambert
    attenuation and emission."""
    n = (64, 64, 64)
    st = np.zeros(n, np.float32)
    st[32:36, 32:36, 56:60] = 10.0  # inside one 8^3 brick
    em = np.zeros(n + (3,), np.float32)
    em[32:36, 32:36, 56:60] = 7.0
    cam = camera(1, 1, position=(0.53125, 0.53125, -1.0))
    img, handle = render(st, emission=em, spacing=(1 / 64,) * 3, cam=cam,
                         settings={"mode": mode, "background": (1, 1, 1)})
    s = core.stats(handle)
    assert s["empty_bricks"] == s["total_bricks"] - 1
    tau = 10.0 * 4 / 64
    np.testing.assert_allclose(img[0, 0, :3], math.exp(-tau) + 7.0 / 10.0 * (1 - math.exp(-tau)), rtol=2e-6)


def test_importance_light_selection_is_unbiased_and_less_noisy():
    """Importance selection (a mixture of near, per-cell and power parts, weighted by the
    mixture's exact pmf) against summing every light: the same expected image, compared
    at 4 standard errors estimated from 12 independent seeds. Lights sit inside the smoke
    (some behind an opaque wall, so the cell table's transmittance matters) with a 40x
    spread of power; the importance estimate must also have less variance than the
    uniform Monte-Carlo pick."""
    rng = np.random.default_rng(3)
    n = (12, 12, 12)
    st = np.full(n, 2.0, np.float32)
    solid = np.zeros(n, np.float32)
    solid[6, :, :8] = 1.0  # a wall with a gap
    lights = np.zeros((24, 7), np.float32)
    lights[:, :3] = (rng.integers(0, 12, (24, 3)) + 0.5) / 12
    lights[:, 3:6] = rng.uniform(0.5, 20.0, (24, 1))
    lights[:, 6] = 0.5 / 12
    cam = camera(4, 4, position=(0.5, 0.5, -1.0), fov=0.6)
    common = {"sigma_s": np.full(n, 1.5, np.float32), "solid": solid, "lights": lights, "spacing": (1 / 12,) * 3,
              "cam": cam, "layer": "single", "samples": 8}

    def seeds(selection):
        imgs = [render(st, settings={"light_selection": selection, "seed": s, "step_m": 0.02}, **common)[0][..., 0]
                for s in range(1, 13)]
        return np.mean(imgs, axis=0), np.std(imgs, axis=0, ddof=1) / np.sqrt(len(imgs)), np.var(imgs, axis=0, ddof=1)

    truth, truth_se, _ = seeds(2)  # all lights at every sample: no selection noise
    mean, se, var = seeds(4)
    _, _, var_mc = seeds(0)
    assert truth.min() > 0
    assert np.all(np.abs(mean - truth) < 4 * np.sqrt(se ** 2 + truth_se ** 2) + 1e-7 * truth)
    assert var.sum() < 0.5 * var_mc.sum()


def test_reference_guided_collisions_keep_the_answer():
    """The reference estimator samples collisions half by free flight and half guided by
    the importance table (built from the fire lights it is given); both halves carry the
    mixture's density, so the expected image is the free-flight-only one (no lights
    given, no table). An emitting voxel in scattering smoke, scattered light only,
    compared at 4 standard errors over 12 seeds each; guiding must also lower the
    variance, which is what it is for."""
    n = (12, 12, 12)
    st = np.full(n, 3.0, np.float32)
    em = np.zeros(n + (3,), np.float32)
    em[3, 6, 6] = (5000.0, 2000.0, 500.0)
    lights = np.zeros((1, 7), np.float32)
    lights[0, :3] = (3.5 / 12, 6.5 / 12, 6.5 / 12)
    lights[0, 3:6] = em[3, 6, 6] / 12 ** 3
    lights[0, 6] = 0.5 / 12
    cam = camera(3, 3, position=(0.75, 0.5, -1.0), fov=0.4)
    common = {"sigma_s": np.full(n, 1.5, np.float32), "emission": em, "spacing": (1 / 12,) * 3, "cam": cam,
              "layer": "single", "samples": 64}

    def seeds(**kw):
        imgs = [render(st, settings={"mode": 1, "seed": s}, **common, **kw)[0][..., 0] for s in range(1, 13)]
        return np.mean(imgs, axis=0), np.std(imgs, axis=0, ddof=1) / np.sqrt(len(imgs))

    plain, plain_se = seeds()
    guided, guided_se = seeds(lights=lights)
    assert plain.min() > 0
    assert np.all(np.abs(guided - plain) < 4 * np.sqrt(plain_se ** 2 + guided_se ** 2))
    assert guided_se.sum() < plain_se.sum()


def test_reference_in_the_hot_layer_is_not_ruled_by_fireflies():
    """From the camera in room_fire_small's hot layer the reference estimator's light comes
    by rare paths that reach the flame's neighbourhood, weak by then: the plain roulette
    killed most and made the survivors fireflies (two seeds at 24x24 and 128 spp differed by
    0.35-0.40 relative L2 over three pairs); sparing them by the light there measured
    0.08-0.18. Asserted: the mean of three pairs below 0.25. (The roulette only changes
    chances, and divides a survivor's weight by its own, so the mean stays: the reference's
    tests against Mitsuba 3 and the analytic cases check it.)"""
    from conftest import smv_path

    from firesmoke_addon.demo import IN_SMOKE_CAMERA
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.render.marcher import Camera, Marcher
    from firesmoke_addon.render.scene import scene_from_frame

    scene = scene_from_frame(open_case(smv_path("room_fire_small")).read(12.0))
    differences = []
    for pair in ((1, 2), (3, 4), (5, 6)):
        a, b = (Marcher(scene, Camera(width=24, height=24, **IN_SMOKE_CAMERA), mode="reference", seed=s)
                for s in pair)
        for m in (a, b):
            m.render(128, samples_per_pass=128)
        ia, ib = a.image()[..., :3].astype(float), b.image()[..., :3].astype(float)
        differences.append(np.linalg.norm(ia - ib) / np.linalg.norm(ia + ib) * np.sqrt(2))
    assert np.mean(differences) < 0.25, differences
