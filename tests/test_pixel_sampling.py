"""Pixel samples: the core's (0,2)-sequence with a per-pixel digital shift is at least as
good as the thesis's best-candidate samples (Section 4.1, 15 per pixel).

The positions are those of tests/native_reference.py, which the sample-for-sample test
ties to the C core. Measure: mean squared error of the 15-sample estimate of the pixel
integral, over 1500 random integrands of two kinds: an edge at a random angle and offset
(the hard case for anti-aliasing) and a smooth Gaussian bump. Best-candidate is Mitchell's
(1991): each new sample is the farthest (toroidally) of 10 x (samples so far + 1) random
candidates, as pbrt's BestCandidateSampler builds it.
"""

from __future__ import annotations

import numpy as np
from native_reference import hash32, sobol2, unit, van_der_corput

N = 15


def ours(pixel: int, seed: int = 1) -> np.ndarray:
    sx = hash32((seed * 0x68BC21EB) ^ hash32(pixel * 2 + 1))
    sy = hash32((seed * 0x02E5BE93) ^ hash32(pixel * 2 + 2))
    return np.array([[unit(van_der_corput(i) ^ sx), unit(sobol2(i) ^ sy)] for i in range(N)], float)


def best_candidate(rng: np.random.Generator) -> np.ndarray:
    pts = [rng.random(2)]
    while len(pts) < N:
        cand = rng.random((10 * (len(pts) + 1), 2))
        diff = np.abs(cand[:, None, :] - np.array(pts)[None, :, :])
        diff = np.minimum(diff, 1 - diff)
        pts.append(cand[np.argmax((diff**2).sum(-1).min(axis=1))])
    return np.array(pts)


def integrands(rng, count):
    fine = (np.arange(400) + 0.5) / 400
    gx, gy = np.meshgrid(fine, fine, indexing="ij")
    for n in range(count):
        if n % 2 == 0:
            angle, offset = rng.random() * np.pi, rng.random() - 0.5
            normal = np.array([np.cos(angle), np.sin(angle)])

            def f(p, normal=normal, offset=offset):
                return (((p[..., 0] - 0.5) * normal[0] + (p[..., 1] - 0.5) * normal[1]) > offset).astype(float)
        else:
            centre, width = rng.random(2), 0.1 + 0.3 * rng.random()

            def f(p, centre=centre, width=width):
                return np.exp(-(((p[..., 0] - centre[0]) ** 2 + (p[..., 1] - centre[1]) ** 2) / width**2))
        yield f, f(np.stack([gx, gy], -1)).mean()


def test_low_discrepancy_pixel_samples_beat_best_candidate():
    rng = np.random.default_rng(2)
    errors = {"ours": [], "best_candidate": [], "random": []}
    for n, (f, exact) in enumerate(integrands(rng, 1500)):
        for name, pts in (("ours", ours(n)), ("best_candidate", best_candidate(rng)), ("random", rng.random((N, 2)))):
            errors[name].append((f(pts).mean() - exact) ** 2)
    mse = {k: float(np.mean(v)) for k, v in errors.items()}
    assert mse["ours"] <= mse["best_candidate"] < mse["random"], mse
