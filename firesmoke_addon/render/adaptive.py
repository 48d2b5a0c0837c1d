"""Adaptive camera sampling: where the extra samples of a render go.

A pixel's mean over n samples has variance sigma^2 / n, so an image of given samples in all
has the least squared error (the relative L2 of the accuracy report, squared) when each
pixel's count is proportional to its sigma: minimise sum(sigma^2 / n) subject to sum(n) = N
(Lagrange: n proportional to sigma). The pilot's samples estimate sigma; the rest go where it
is large. In the lighting cache's images sigma is nearly all the pixel's area: a pixel that
an edge of the flame or of a solid crosses, where a sample sees one side or the other
(docs/cache.md: on the demo's view a hundred of the 40,000 pixels hold 85-90% of the squared
error of a uniform 4-64 spp render).

Pure numpy, no Blender: Marcher.render_adaptive renders, this decides.
"""

from __future__ import annotations

import numpy as np

# The pilot's share of the samples, and the fewest it takes (a variance needs two).
PILOT_SHARE = 4
PILOT_MIN = 2


def pilot_samples(samples: int) -> int:
    """The samples per pixel of the uniform pilot pass out of `samples` per pixel: a quarter,
    at least two; all of them below 4 (too few to place any elsewhere)."""
    if samples < 2 * PILOT_MIN:
        return samples
    return max(PILOT_MIN, samples // PILOT_SHARE)


def spread(sigma: np.ndarray) -> np.ndarray:
    """sigma, each pixel the largest of its 3x3 neighbourhood: an edge that the pilot's few
    samples happened not to straddle in one pixel is seen in its neighbour's."""
    padded = np.pad(sigma, 1, mode="edge")
    h, w = sigma.shape
    return np.max([padded[i:i + h, j:j + w] for i in range(3) for j in range(3)], axis=0)


def allocate(sigma: np.ndarray, spent: np.ndarray, budget: int) -> np.ndarray:
    """Extra samples per pixel, summing to `budget`, so that each pixel's total is
    max(spent, c x sigma) with one c for the image (the least squared error, see above).
    sigma: per-sample standard deviation per pixel (>= 0); spent: samples it has. Integers
    by the largest remainders, so the result is deterministic. Where sigma is 0 everywhere the
    budget is spread evenly."""
    sigma = np.asarray(sigma, np.float64)
    spent = np.asarray(spent, np.float64)
    if sigma.shape != spent.shape:
        raise ValueError(f"sigma has shape {sigma.shape} and spent {spent.shape}")
    if budget <= 0:
        return np.zeros(sigma.shape, np.int32)
    if not np.isfinite(sigma).all() or (sigma < 0).any():
        raise ValueError("sigma must be finite and non-negative")
    if sigma.max(initial=0.0) <= 0.0:
        sigma = np.ones_like(sigma)

    def extra(c: float) -> np.ndarray:
        return np.maximum(c * sigma - spent, 0.0)

    # at high, sum(c sigma) = budget + sum(spent): the extras sum to at least the budget
    low, high = 0.0, (budget + spent.sum()) / sigma.sum()
    for _ in range(64):  # bisection on c: extra(c).sum() grows with c
        middle = 0.5 * (low + high)
        if extra(middle).sum() < budget:
            low = middle
        else:
            high = middle
    want = extra(high)
    whole = np.floor(want)
    # want sums to the budget (to the bisection's last bit), so the floors leave fewer than
    # one sample per pixel: the largest remainders take one more each (ties in raster order)
    left = max(0, int(round(budget - whole.sum())))
    order = np.argsort(-(want - whole).ravel(), kind="stable")[:left]
    whole.ravel()[order] += 1.0
    return whole.astype(np.int32)
