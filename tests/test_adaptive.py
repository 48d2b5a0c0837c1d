"""Adaptive camera samples (render/adaptive.py, Marcher.render_adaptive): the allocation is
the least-squared-error one, each pixel's variance is what its samples say, and on a real
case the same samples in all give a smaller error than a uniform render, with the same mean."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from firesmoke_addon.render import adaptive

# ---------------------------------------------------------------- the allocation (no core)


def test_allocation_spends_the_budget_in_proportion_to_sigma():
    rng = np.random.default_rng(3)
    sigma = rng.gamma(0.5, 1.0, (30, 40))
    spent = np.full(sigma.shape, 2)
    budget = 10 * sigma.size
    extra = adaptive.allocate(sigma, spent, budget)
    assert extra.dtype == np.int32 and extra.min() >= 0
    assert extra.sum() == budget
    total = spent + extra
    # where a pixel got extra samples its total is c x sigma, to within the rounding of one sample
    got = extra > 1
    c = np.median(total[got] / sigma[got])
    assert np.all(np.abs(total[got] - c * sigma[got]) <= 1.0 + 1e-9)
    # and none left at the pilot's count would have wanted more than it has
    assert np.all(c * sigma[extra == 0] <= spent[extra == 0] + 1.0)


def test_allocation_reaches_the_least_squared_error():
    """sum(sigma^2 / n) at fixed sum(n) is least at n proportional to sigma: (sum sigma)^2 / N
    (Cauchy-Schwarz). The allocation comes within 1% of that bound, far below uniform's."""
    rng = np.random.default_rng(4)
    sigma = np.where(rng.random((50, 50)) < 0.02, 100.0, 1.0) * rng.uniform(0.5, 1.5, (50, 50))
    spent = np.ones(sigma.shape, np.int64)
    n_total = 16 * sigma.size
    total = spent + adaptive.allocate(sigma, spent, n_total - sigma.size)
    error = (sigma**2 / total).sum()
    bound = sigma.sum() ** 2 / n_total
    uniform = (sigma**2 / 16).sum()
    assert bound <= error < 1.01 * bound
    assert error < 0.2 * uniform


def test_allocation_without_any_noise_spreads_the_budget_evenly():
    extra = adaptive.allocate(np.zeros((4, 5)), np.full((4, 5), 3), 40)
    np.testing.assert_array_equal(extra, np.full((4, 5), 2))


def test_allocation_refuses_nonsense():
    with pytest.raises(ValueError, match="shape"):
        adaptive.allocate(np.ones((3, 3)), np.ones((3, 4)), 5)
    with pytest.raises(ValueError, match="finite and non-negative"):
        adaptive.allocate(np.array([[1.0, np.nan]]), np.ones((1, 2)), 5)
    with pytest.raises(ValueError, match="finite and non-negative"):
        adaptive.allocate(np.array([[1.0, -1.0]]), np.ones((1, 2)), 5)
    assert not adaptive.allocate(np.ones((2, 2)), np.ones((2, 2)), 0).any()


def test_spread_takes_the_largest_of_each_neighbourhood():
    sigma = np.zeros((5, 6))
    sigma[2, 3] = 7.0
    spread = adaptive.spread(sigma)
    assert np.all(spread[1:4, 2:5] == 7.0) and spread.sum() == 9 * 7.0


def test_the_pilot_takes_a_quarter_and_at_least_two():
    assert [adaptive.pilot_samples(s) for s in (1, 2, 3, 4, 7, 8, 16, 64)] == [1, 2, 3, 2, 2, 2, 4, 16]


# ---------------------------------------------------------------- with the core

pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from conftest import smv_path

from firesmoke_addon.demo import DEFAULT_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.optics.colour import LUMINANCE_WEIGHTS
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame


@pytest.fixture(scope="module")
def tiny():
    return scene_from_frame(open_case(smv_path("tiny_burner")).read(3.0))


@pytest.fixture(scope="module")
def room():
    return scene_from_frame(open_case(smv_path("room_fire_small")).read(12.0))


TINY_CAMERA = Camera((0.5, 1.6, 0.6), (0.5, 0.5, 0.5), 50.0, 12, 10)


@pytest.mark.parametrize("mode", ["reference", "cache"])
def test_pixel_variance_is_the_variance_of_the_pixels_samples(tiny, mode):
    """Recovered one by one from the running means of 1-sample passes (sample k is
    k m_k - (k-1) m_(k-1)): their luminance's unbiased variance, per pixel. Tolerance: the
    float32 means, whose rounding the recovery multiplies by k (1e-4 of the mean square)."""
    m = Marcher(tiny, TINY_CAMERA, mode=mode)
    assert not m.pixel_variance().any()  # no samples, no variance
    previous, values = np.zeros((TINY_CAMERA.height, TINY_CAMERA.width)), []
    for k in range(1, 9):
        m.render(1)
        mean = m.image()[..., :3].astype(np.float64) @ LUMINANCE_WEIGHTS
        values.append(k * mean - (k - 1) * previous)
        previous = mean
    expected = np.var(np.array(values), axis=0, ddof=1)
    got = m.pixel_variance()
    assert expected.max() > 0  # the pixels' samples differ, so the comparison can fail
    scale = np.mean(np.array(values) ** 2, axis=0)
    np.testing.assert_allclose(got, expected, rtol=1e-3, atol=1e-4 * scale.max())


def test_adaptive_samples_report_progress_and_stop_when_cancelled(tiny):
    calls = []
    m = Marcher(tiny, TINY_CAMERA, mode="reference")
    assert m.render_adaptive(16, 2, progress=lambda d, t: calls.append((d, t))) == 16  # on average
    assert m.stats()["samples_mean"] == 16 and m.stats()["samples"] == 4  # the fewest: the pilot's
    assert calls[:2] == [(2, 16), (4, 16)] and calls[-1] == (16, 16)
    assert all(a[0] <= b[0] for a, b in itertools.pairwise(calls))  # never backwards
    stopped = Marcher(tiny, TINY_CAMERA, mode="reference")
    assert stopped.render_adaptive(16, 1, cancel=lambda: True) == 0
    assert stopped.stats()["samples"] == 0


def test_adaptive_samples_beat_uniform_ones_at_the_edges_of_the_flame(room):
    """The lighting cache on the demo's view (64x64): its pixels' noise is their area, most
    of it where the flame's lower edge meets the burner. At 8 samples per pixel on average
    the adaptive image is at most 0.7 of the uniform one's error against 256 uniform samples
    (measured 0.44 at 200x200, docs/cache.md), and its mean is the same within 0.5%."""
    camera = Camera(width=64, height=64, **DEFAULT_CAMERA)
    settings = {"mode": "cache", "cache_photons": 1 << 14, "cache_noise": 0.0}
    truth = Marcher(room, camera, **settings)
    truth.render(256, samples_per_pass=256)
    errors, means = {}, {}
    for name in ("uniform", "adaptive"):
        m = Marcher(room, camera, **settings)
        (m.render if name == "uniform" else m.render_adaptive)(8, samples_per_pass=8)
        errors[name] = images.relative_l2(m.image()[..., :3], truth.image()[..., :3])
        means[name] = m.image()[..., :3].mean()
    assert errors["adaptive"] < 0.7 * errors["uniform"], errors
    assert means["adaptive"] == pytest.approx(truth.image()[..., :3].mean(), rel=5e-3)
