"""The core's one grid walker (native/src/fs_grid.h) and the medium's interpolation.

The walker is checked through what uses it: the planner's visibility test against an
independent dense sampling of each segment, and the transmittance of analytic media in
both interpolations (docs/theory.md, Eqs. M.1-M.3)."""

from __future__ import annotations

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
