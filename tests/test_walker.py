"""The core's one grid walker (native/src/fs_walk.h) and the medium's interpolation.

The walker is checked through what uses it: the planner's visibility test against an
independent dense sampling of each segment, and the transmittance of analytic media in
both interpolations (docs/theory.md, Eqs. M.1-M.3)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

core = pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")


def sampled_blocked(solid, lo, d, origin, points, per_cell=64):
    """Independent answer: sample each segment every 1/per_cell of the smallest spacing and
    look for a solid cell other than the end point's own."""
    solid = solid > 0.5
    shape = np.array(solid.shape)
    out = np.zeros(len(points), bool)
    for i, q in enumerate(points):
        own = tuple(np.floor((q - lo) / d).astype(int))
        n = int(np.ceil(np.linalg.norm(q - origin) / (d.min() / per_cell))) + 1
        s = origin + (q - origin) * (np.arange(1, n) / n)[:, None]
        c = np.floor((s - lo) / d).astype(int)
        inside = np.all((c >= 0) & (c < shape), axis=1)
        c = c[inside]
        hit = solid[tuple(c.T)] & ~np.all(c == own, axis=1)
        out[i] = hit.any()
    return out


def test_segments_blocked_agrees_with_dense_sampling():
    """Random solid cells and random segments (many starting outside the grid): the walker's
    answer equals a sampling every 1/64 cell wherever the sampling sees a solid (it cannot
    see one that is not there), and they disagree only on segments that cut a solid cell's
    corner shorter than the sampling step (at most 2% here)."""
    rng = np.random.default_rng(7)
    shape = (9, 7, 5)
    solid = (rng.random(shape) < 0.12).astype(np.float32)
    lo, d = np.array([-0.3, 0.1, 0.0]), np.array([0.1, 0.15, 0.2])
    hi = lo + d * shape
    origin = np.array([-0.6, 0.5, 0.4])
    points = (lo + rng.random((400, 3)) * (hi - lo)).astype(np.float32)
    walker = np.frombuffer(core.segments_blocked(solid, tuple(lo), tuple(d), tuple(origin), points), np.uint8) > 0
    sampled = sampled_blocked(solid, lo, d, origin, points.astype(float))
    assert sampled.sum() > 100 and (~sampled).sum() > 50  # both answers occur
    assert np.all(walker[sampled])
    assert (walker != sampled).mean() < 0.02


def test_segments_blocked_checks_its_inputs():
    solid = np.zeros((2, 2, 2), np.float32)
    with pytest.raises(ValueError, match="points"):
        core.segments_blocked(solid, (0, 0, 0), (1, 1, 1), (0, 0, 0), np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match="spacing"):
        core.segments_blocked(solid, (0, 0, 0), (1, 0, 1), (0, 0, 0), np.zeros((3, 3), np.float32))
    assert core.segments_blocked(solid, (0, 0, 0), (1, 1, 1), (5, 5, 5), np.zeros((0, 3), np.float32)) == b""


# ------------------------------------------------------------------ interpolation
def optical_depths(sigma_t, lo, d, origins, directions, interpolation):
    rays = np.ascontiguousarray(np.hstack([origins, directions]), np.float32)
    out = core.optical_depths(np.ascontiguousarray(sigma_t, np.float32), tuple(lo), tuple(d), rays, interpolation)
    return np.frombuffer(out, np.float64), rays[:, :3].astype(float), rays[:, 3:].astype(float)


def one_ray(sigma_t, position, forward, spacing=(0.1, 0.1, 0.1), corner=(0.0, 0.0, 0.0), samples=1, **kw):
    """All layers of one pixel with the narrowest field of view (1e-4 rad): its samples are
    one ray up to 5e-5 rad."""
    settings = {"single_scattering": 0, **kw.pop("settings", {})}
    cam = {
        "position": position,
        "forward": forward,
        "up": (0.0, 0.0, 1.0) if abs(forward[2]) < 0.9 else (1, 0, 0),
        "fov_y": 1e-4,
        "width": 1,
        "height": 1,
    }
    handle = core.create(
        np.ascontiguousarray(sigma_t, np.float32),
        spacing=spacing,
        min_corner=corner,
        camera=cam,
        settings=settings,
        **kw,
    )
    core.render_pass(handle, samples)
    out = {}
    for i, name in enumerate(core.layers()):
        img = np.zeros((1, 1, 4), np.float32)
        core.read(handle, i, img)
        out[name] = img[0, 0]
    return out


def clamped_trilinear(values, lo, d):
    """Independent trilinear interpolation with edge clamping (scipy's, on the cell
    centres, the query clamped to the outer centres)."""
    from scipy.interpolate import RegularGridInterpolator

    centres = [lo[a] + (np.arange(values.shape[a]) + 0.5) * d[a] for a in range(3)]
    interp = RegularGridInterpolator(centres, values.astype(float), method="linear")

    def f(p):
        q = np.clip(np.atleast_2d(p), [c[0] for c in centres], [c[-1] for c in centres])
        return interp(q)

    return f


def optical_depth(f, o, d, t0, t1, lo, spacing, shape):
    """\\int f along o + t d over [t0, t1] by adaptive quadrature, broken at every plane where
    the interpolant's pieces meet (cell faces and centres), so each piece is smooth."""
    from scipy import integrate

    breaks = [t0, t1]
    for a in range(3):
        if d[a] == 0:
            continue
        planes = lo[a] + 0.5 * np.arange(2 * shape[a] + 1) * spacing[a]
        breaks += [t for t in (planes - o[a]) / d[a] if t0 < t < t1]
    breaks = np.unique(breaks)
    return sum(
        integrate.quad(lambda t: f(o + t * d)[0], a, b, epsabs=1e-13, epsrel=1e-12)[0]
        for a, b in itertools.pairwise(breaks)
    )


def box_span(o, d, lo, hi):
    with np.errstate(divide="ignore"):
        ta, tb = (lo - o) / d, (hi - o) / d
    return max(0.0, np.nanmax(np.minimum(ta, tb))), np.nanmin(np.maximum(ta, tb))


def test_trilinear_of_a_constant_grid_equals_nearest():
    """A constant medium is the same medium in either interpolation: transmittance and
    emission (thesis emission-absorption and the reference's camera segment) agree to
    round-off (1e-6; Simpson's rule on a constant adds a few ulps)."""
    st = np.full((6, 5, 4), 3.0, np.float32)
    em = np.zeros((6, 5, 4, 3), np.float32)
    em[...] = (2.0, 1.0, 0.5)
    for mode in (0, 1):
        out = {
            i: one_ray(
                st,
                (-0.3, 0.21, 0.17),
                (1.0, 0.2, 0.1),
                emission=em,
                samples=4,
                settings={"interpolation": i, "mode": mode, "max_depth": 1},
            )
            for i in (0, 1)
        }
        for layer in ("transmittance", "emission", "combined"):
            np.testing.assert_allclose(out[1][layer], out[0][layer], rtol=1e-6, atol=0, err_msg=(mode, layer))
        assert out[0]["emission"][0] > 0.1 and 0.05 < out[0]["transmittance"][0] < 0.9


def test_linear_ramp_optical_depth_is_exact():
    """sigma_t rising linearly along x from cell centre to cell centre (and constant beyond
    the outer centres, the clamp): along an oblique ray the trilinear optical depth is the
    exact integral of the ramp (Eq. M.2 is exact for it), to 1e-6 relative (float32 inputs)."""
    n, d, lo = (10, 4, 3), np.array([0.1, 0.2, 0.15]), np.zeros(3)
    a_per_m, b_per_m = 0.5, 4.0  # sigma_t at centre i: a + b i
    st = np.broadcast_to((a_per_m + b_per_m * np.arange(n[0]))[:, None, None], n).astype(np.float32)
    o, dirn = np.array([-0.4, 0.13, 0.05]), np.array([1.0, 0.35, 0.2])
    dirn /= np.linalg.norm(dirn)
    o, dirn = o.astype(np.float32).astype(float), dirn.astype(np.float32).astype(float)  # as the core gets them
    t0, t1 = box_span(o, dirn, lo, lo + d * n)
    # the ramp in x along the ray: u(t) = clip((x - lo) / d - 0.5, 0, n - 1), linear in t between kinks
    kinks = sorted(
        {t0, t1, *[t for t in ((lo[0] + (np.array([0, n[0] - 1]) + 0.5) * d[0] - o[0]) / dirn[0]) if t0 < t < t1]}
    )
    sig = lambda t: a_per_m + b_per_m * np.clip((o[0] + t * dirn[0] - lo[0]) / d[0] - 0.5, 0, n[0] - 1)
    tau = sum((b - a) * (sig(a) + sig(b)) / 2 for a, b in itertools.pairwise(kinks))  # trapezoids: exact
    out = {i: optical_depths(st, lo, d, o[None], dirn[None], i)[0][0] for i in (0, 1)}
    np.testing.assert_allclose(out[1], tau, rtol=1e-6)


def test_trilinear_transmittance_against_an_independent_interpolation():
    """A random medium (smooth in no way) and random rays, some starting inside the grid:
    the core's exact trilinear optical depth against scipy's trilinear interpolation
    integrated by adaptive quadrature, to 1e-6 relative."""
    rng = np.random.default_rng(11)
    shape, d, lo = (5, 6, 4), np.array([0.2, 0.15, 0.25]), np.array([0.3, -0.2, 0.1])
    hi = lo + d * shape
    st = rng.uniform(0.0, 6.0, shape).astype(np.float32)
    f = clamped_trilinear(st, lo, d)
    origins = lo + rng.uniform(-0.5, 1.5, (12, 3)) * (hi - lo)
    directions = lo + rng.uniform(0.1, 0.9, (12, 3)) * (hi - lo) - origins  # towards a point inside
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    taus, origins, directions = optical_depths(st, lo, d, origins, directions, 1)
    checked = 0
    for tau, o, dirn in zip(taus, origins, directions):
        t0, t1 = box_span(o, dirn, lo, hi)
        if t1 > t0:
            np.testing.assert_allclose(tau, optical_depth(f, o, dirn, t0, t1, lo, d, shape), rtol=1e-6)
            checked += 1
        else:
            assert tau == 0.0
    assert checked == 12


def test_trilinear_emission_is_unbiased():
    """Emission along a ray through a random medium with random emission: the mean of the
    trilinear estimate (one exponential-mapped sample per segment, Eq. M.3) over 16 seeds
    of 256 samples against \\int T j dt by quadrature of scipy's interpolation, at 4
    standard errors (estimated from the seeds); thesis and reference alike."""
    rng = np.random.default_rng(5)
    shape, d, lo = (6, 5, 5), np.array([0.1, 0.1, 0.1]), np.zeros(3)
    st = rng.uniform(0.0, 12.0, shape).astype(np.float32)
    em = rng.uniform(0.0, 5.0, (*shape, 3)).astype(np.float32)
    o, dirn = np.array([-0.3, 0.22, 0.27]), np.array([1.0, 0.15, -0.1])
    dirn /= np.linalg.norm(dirn)
    t0, t1 = box_span(o, dirn, lo, lo + d * shape)
    fs, fj = clamped_trilinear(st, lo, d), clamped_trilinear(em[..., 0], lo, d)
    from scipy import integrate

    # \int T j dt on a grid of 2e5 points (trapezoids; their error, ~1e-10 here, is far below the noise)
    ts = np.linspace(t0, t1, 200001)
    points = o + ts[:, None] * dirn
    T = np.exp(-integrate.cumulative_trapezoid(fs(points), ts, initial=0.0))
    truth = integrate.trapezoid(T * fj(points), ts)
    for mode in (0, 1):
        values = [
            one_ray(
                st,
                tuple(o),
                tuple(dirn),
                emission=em,
                samples=256,
                settings={"interpolation": 1, "mode": mode, "max_depth": 1, "seed": s},
            )["emission"][0]
            for s in range(1, 17)
        ]
        mean, se = np.mean(values), np.std(values, ddof=1) / 4
        assert se < 0.02 * truth
        assert abs(mean - truth) < 4 * se + 1e-6 * truth, (mode, mean, truth, se)


def test_trilinear_single_scattering_thesis_and_reference_agree():
    """Light from a point lamp scattered once in a random trilinear medium, by the thesis
    marcher (stratified samples along the camera ray, sigma_s interpolated there, shadow rays
    of exact optical depth) and by the reference estimator (free flight by the exact
    inversion of the cubic optical depth, Eq. R.3, and next-event estimation): two unbiased
    estimators of the same integral, compared at 4 standard errors over 16 seeds."""
    rng = np.random.default_rng(2)
    shape = (6, 6, 6)
    st = rng.uniform(0.5, 8.0, shape).astype(np.float32)
    ss = (0.8 * st).astype(np.float32)
    lamp = np.array([[0, 0.35, 0.3, 0.3, 0, 0, 0, 2.0, 2.0, 2.0, 0, 0]], np.float32)
    results = {}
    for mode, samples in ((0, 64), (1, 256)):
        values = [
            one_ray(
                st,
                (-0.3, 0.25, 0.31),
                (1.0, 0.1, 0.05),
                sigma_s=ss,
                lamps=lamp,
                samples=samples,
                settings={
                    "interpolation": 1,
                    "mode": mode,
                    "max_depth": 2,
                    "single_scattering": 1,
                    "step_m": 0.01,
                    "seed": s,
                },
            )["single"][0]
            for s in range(1, 17)
        ]
        results[mode] = np.mean(values), np.std(values, ddof=1) / 4
    (a, ea), (b, eb) = results[0], results[1]
    assert a > 1e-3 and max(ea, eb) < 0.05 * a
    assert abs(a - b) < 4 * np.hypot(ea, eb), results
