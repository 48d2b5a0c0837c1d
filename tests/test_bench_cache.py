"""bench/bench_cache.py's own arithmetic: the time a method takes to reach a target error
(log-log interpolation between runs, the fit e^2 = a^2 + c / t past them) and the finer
and padded grids of its scale measurements."""

from __future__ import annotations

import importlib.util
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_cache", os.path.join(ROOT, "bench", "bench_cache.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_cache"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def runs(pairs):
    return [{"seconds": t, "rel_l2": e} for t, e in pairs]


def test_pareto_front_keeps_only_runs_nothing_beats(bench):
    front = bench.pareto_front(runs([(1, 0.05), (2, 0.06), (3, 0.02), (0.5, 0.08), (4, 0.02)]), "rel_l2")
    assert [(r["seconds"], r["rel_l2"]) for r in front] == [(0.5, 0.08), (1, 0.05), (3, 0.02)]


def test_time_to_interpolates_a_power_law_exactly(bench):
    # e = 0.1 / sqrt(t): straight in log-log, so the interpolation is exact: t = (0.1 / 0.03)^2
    result = bench.time_to(runs([(1, 0.1), (100, 0.01)]), 0.03, "rel_l2")
    assert result["how"] == "measured"
    assert result["seconds"] == pytest.approx((0.1 / 0.03) ** 2, rel=1e-12)
    assert bench.time_to(runs([(1, 0.1), (100, 0.01)]), 0.2, "rel_l2") == {"how": "at most", "seconds": 1}


def test_fit_recovers_the_floor_and_extrapolates(bench):
    # e^2 = a^2 + c / t exactly: the fit gives a and c back, and the time to E is c / (E^2 - a^2)
    a, c = 0.005, 1e-3
    law = runs([(t, np.sqrt(a * a + c / t)) for t in (1.0, 4.0, 16.0)])
    assert bench.fit_floor(law, "rel_l2") == pytest.approx((a, c), rel=1e-9)
    result = bench.time_to(law, 0.008, "rel_l2")
    assert result["how"] == "extrapolated"
    assert result["seconds"] == pytest.approx(c / (0.008**2 - a * a), rel=1e-9)
    never = bench.time_to(law, 0.004, "rel_l2")
    assert never["how"] == "never" and never["floor"] == pytest.approx(a, rel=1e-9)


def test_fit_is_of_the_fronts_last_runs(bench):
    a, c = 0.01, 4e-3
    tail = [(t, np.sqrt(a * a + c / t)) for t in (10.0, 20.0, 40.0)]
    law = runs([(0.5, 0.2), (1.0, 0.1), *tail])  # the fast runs off the law do not move the fit
    assert bench.fit_floor(law, "rel_l2") == pytest.approx((a, c), rel=1e-9)
    assert bench.time_to(law, 0.012, "rel_l2")["seconds"] == pytest.approx(c / (0.012**2 - a * a), rel=1e-9)


def test_ratio_says_when_it_is_only_a_bound(bench):
    times = {
        "cache": {"0.01": {"how": "at most", "seconds": 0.2}},
        "mitsuba": {"0.01": {"how": "measured", "seconds": 20.0}},
        "cycles": {"0.01": {"how": "never", "floor": 0.02}},
    }
    r = bench.ratio(times, "mitsuba", 0.01)
    assert r["ratio"] == pytest.approx(100.0) and r["bound"] == "at least"
    assert bench.ratio(times, "cycles", 0.01)["ratio"] is None


def test_resampled_and_padded_grids_hold_the_same_fire(bench):
    coarse = bench.resampled_scene(64_000)
    fine = bench.resampled_scene(8 * 64_000)  # twice as fine along each axis: each cell is one of 2x2x2
    assert fine.sigma_t.shape == tuple(2 * n for n in coarse.sigma_t.shape)
    for name in ("sigma_t", "sigma_s", "emission"):
        np.testing.assert_array_equal(getattr(fine, name)[::2, ::2, ::2], getattr(coarse, name))
        np.testing.assert_array_equal(getattr(fine, name)[1::2, 1::2, 1::2], getattr(coarse, name))
    padded = bench.resampled_scene(64_000, pad=2)
    nx, ny, nz = coarse.sigma_t.shape
    inner = (slice(nx // 2, nx // 2 + nx), slice(ny // 2, ny // 2 + ny), slice(nz // 2, nz // 2 + nz))
    np.testing.assert_array_equal(padded.sigma_t[inner], coarse.sigma_t)
    np.testing.assert_array_equal(padded.emission[inner], coarse.emission)
    empty = np.ones(padded.sigma_t.shape, bool)
    empty[inner] = False
    assert not padded.sigma_t[empty].any() and not padded.emission[empty].any()
    assert padded.grid.min_corner_m[0] == pytest.approx(
        coarse.grid.min_corner_m[0] - (nx // 2) * coarse.grid.spacing_m[0]
    )


def test_heavy_tailed_noise_is_not_called_a_difference_of_model(bench):
    """Rare bright pixels on a dark image (the right mean, the typical pixel far below the
    reference) are named as heavy-tailed noise; noise spread over the pixels, or an image
    darker everywhere (a difference of model), keeps the sentence on what is neither noise."""
    rng = np.random.default_rng(1)
    reference = np.full((32, 32, 3), 1.0, np.float32)
    reference[:4] = 50.0  # a bright flame: the light's typical pixel is one of these
    fireflies = np.zeros_like(reference)
    fireflies.reshape(-1, 3)[rng.choice(32 * 32, 8, replace=False)] = reference.sum() / 3 / 8
    even = reference * rng.uniform(0.9, 1.1, reference.shape[:2])[..., None]
    dark = 0.6 * even
    tail, spread, darker = (bench.pixel_agreement(a, reference) for a in (fireflies, even, dark))
    assert tail["mean_ratio"] == pytest.approx(1.0) and tail["typical_pixel_ratio"] == 0.0
    assert spread["typical_pixel_ratio"] == pytest.approx(1.0, abs=0.05)
    assert darker["typical_pixel_ratio"] == pytest.approx(0.6 * spread["typical_pixel_ratio"])
    record = {"method": "Mitsuba 3, 1024 spp", "rel_l2": 2.26, "own_noise_rel_l2": 0.56, **tail}
    assert "heavy-tailed" in bench.unexplained_error(record, 0.017)
    assert "is neither" not in bench.unexplained_error(record, 0.017)
    for agreement in (spread, darker, {}):  # {}: a record from before these were kept
        record = {"method": "Cycles, 512 spp", "rel_l2": 0.05, "own_noise_rel_l2": 0.03, **agreement}
        assert "so about 3.87% is neither" in bench.unexplained_error(record, 0.01)
