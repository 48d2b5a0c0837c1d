"""Adaptive camera sampling: where the extra samples of a render go.

A pixel's mean over n samples has variance sigma^2 / n, so an image of given samples in all
has the least squared error (the relative L2 of the accuracy report, squared) when each
pixel's count is proportional to its sigma: minimise sum(sigma^2 / n) subject to sum(n) = N
(Lagrange: n proportional to sigma). The pilot's samples estimate sigma; the rest go where it
is large. In the lighting cache's images sigma is nearly all the pixel's area: a pixel that
an edge of the flame or of a solid crosses, where a sample sees one side or the other
(docs/cache.md: on the demo's view a hundred of the 40,000 pixels hold 84-92% of the squared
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
    rows = np.maximum(np.maximum(padded[:-2], padded[1:-1]), padded[2:])  # the 3x3 maximum is separable
    return np.maximum(np.maximum(rows[:, :-2], rows[:, 1:-1]), rows[:, 2:])


def allocate(sigma: np.ndarray, spent: np.ndarray, budget: int) -> np.ndarray:
    """Extra samples per pixel, summing to `budget`, so that each pixel's total is
    max(spent, c x sigma) with one c for the image (the least squared error, see above).
    sigma: per-sample standard deviation per pixel (>= 0); spent: samples it has. Integers
    by the largest remainders (deterministic: the same answer for the same input). Where sigma
    is 0 everywhere the budget is spread evenly."""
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

    # The extras' sum f(c) = sum over the pixels with c > spent / sigma of (c sigma - spent):
    # piecewise linear and growing in c, each pixel joining at its threshold spent / sigma.
    # In the order of the thresholds, f at the k-th is c_k S_k - P_k (S, P: the running sums
    # of sigma and spent of the pixels below it); c is where f reaches the budget.
    flat_sigma, flat_spent = sigma.ravel(), spent.ravel()
    noisy = flat_sigma > 0
    threshold = flat_spent[noisy] / flat_sigma[noisy]
    order = np.argsort(threshold)
    threshold = threshold[order]
    sum_sigma = np.cumsum(flat_sigma[noisy][order])
    sum_spent = np.cumsum(flat_spent[noisy][order])
    at_threshold = np.concatenate([threshold[1:] * sum_sigma[:-1] - sum_spent[:-1], [np.inf]])
    k = int(np.searchsorted(at_threshold, budget))  # pixels 0..k take extras at c
    c = (budget + sum_spent[k]) / sum_sigma[k]
    want = np.maximum(c * sigma - spent, 0.0)
    whole = np.floor(want)
    # want sums to the budget (to rounding), so the floors leave fewer than one sample per
    # pixel: the largest remainders take one more each
    left = min(max(0, round(budget - whole.sum())), whole.size)
    if left:
        largest = np.argpartition(-(want - whole).ravel(), left - 1)[:left]
        whole.ravel()[largest] += 1.0
    return whole.astype(np.int32)
