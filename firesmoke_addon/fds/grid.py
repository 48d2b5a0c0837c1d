"""Regular grids and the conservative remap that puts FDS meshes onto them.

OpenVDB voxels are regular, FDS meshes need not be: a stretched mesh (`TRNX/TRNY/TRNZ`)
has cells of varying size, and a multi-mesh case has meshes of different cell sizes
whose union need not be a box. Everything is therefore resampled onto a regular grid
(one spacing per axis, the finest spacing of any mesh on that axis) by a *conservative
cell-average remap*: a target cell's value is the length-weighted mean of the source
cells it overlaps, axis by axis. Along any axis-aligned line the integral of a quantity
(for soot, the optical depth per unit mass extinction) is kept exactly, up to float
rounding; where the grids line up the remap is the identity and values are copied bit
for bit.

Index order everywhere: arrays are [i, j, k] = [x, y, z], values at cell centres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    """A regular cell-centred grid: `shape` cells of `spacing_m` from `min_corner_m`."""

    min_corner_m: tuple[float, float, float]
    spacing_m: tuple[float, float, float]
    shape: tuple[int, int, int]

    @property
    def max_corner_m(self) -> tuple[float, float, float]:
        return tuple(lo + d * n for lo, d, n in zip(self.min_corner_m, self.spacing_m, self.shape))

    def nodes_m(self, axis: int) -> np.ndarray:
        return self.min_corner_m[axis] + self.spacing_m[axis] * np.arange(self.shape[axis] + 1)

    def world_from_index(self) -> np.ndarray:
        """4x4 matrix (column vectors) taking voxel index (i, j, k), voxel centres at integers, to metres."""
        m = np.eye(4)
        for a in range(3):
            m[a, a] = self.spacing_m[a]
            m[a, 3] = self.min_corner_m[a] + 0.5 * self.spacing_m[a]
        return m


def overlap_matrix(target_nodes: np.ndarray, source_nodes: np.ndarray) -> np.ndarray:
    """W[a, b] = |target cell a intersect source cell b| / |target cell a|.

    Row sums are the fraction of each target cell that the source covers. Entries within
    1e-9 of 0 or 1 are snapped so aligned grids give an exact identity.
    """
    t_lo, t_hi = target_nodes[:-1, None], target_nodes[1:, None]
    s_lo, s_hi = source_nodes[None, :-1], source_nodes[None, 1:]
    overlap = np.clip(np.minimum(t_hi, s_hi) - np.maximum(t_lo, s_lo), 0.0, None)
    w = overlap / (t_hi - t_lo)
    w[np.abs(w) < 1e-9] = 0.0
    w[np.abs(w - 1.0) < 1e-9] = 1.0
    return w


class AxisRemap:
    """The separable remap of one source mesh onto a target grid, with its coverage."""

    def __init__(self, target: GridSpec, source_nodes_m: tuple[np.ndarray, np.ndarray, np.ndarray]):
        self.weights = []
        self.ranges = []  # target index range that the source touches, per axis
        for a in range(3):
            w = overlap_matrix(target.nodes_m(a), source_nodes_m[a])
            covered = np.nonzero(w.sum(axis=1) > 0)[0]
            lo, hi = (int(covered[0]), int(covered[-1]) + 1) if covered.size else (0, 0)
            self.ranges.append((lo, hi))
            self.weights.append(w[lo:hi])
        self.coverage = [w.sum(axis=1) for w in self.weights]
        cx, cy, cz = self.coverage
        # Target cells (within target_slices) whose centre the source covers: at least half of them.
        self.inside = cx[:, None, None] * cy[None, :, None] * cz[None, None, :] >= 0.5
        self.identity = [w.shape[0] == w.shape[1] and np.array_equal(w, np.eye(w.shape[0])) for w in self.weights]

    @property
    def target_slices(self) -> tuple[slice, slice, slice]:
        return tuple(slice(lo, hi) for lo, hi in self.ranges)

    def apply(self, cells: np.ndarray, normalise: bool = True) -> np.ndarray:
        """Remap a source cell array [i, j, k] onto the target cells in target_slices."""
        out = np.asarray(cells)
        for a in range(3):
            if self.identity[a]:
                continue
            w = self.weights[a]
            if normalise:
                cover = self.coverage[a]
                w = np.divide(w, cover[:, None], out=np.zeros_like(w), where=cover[:, None] > 0)
            # Contract axis a of `out` with w (target x source), keeping axis order.
            out = np.moveaxis(np.tensordot(w, out, axes=([1], [a])), 0, a)
        return np.ascontiguousarray(out, dtype=np.float32)


def regular_grid_over(node_sets: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> GridSpec:
    """The regular grid over the union of the meshes, at the finest spacing of any mesh per axis."""
    lo = [min(nodes[a][0] for nodes in node_sets) for a in range(3)]
    hi = [max(nodes[a][-1] for nodes in node_sets) for a in range(3)]
    finest = [min(float(np.min(np.diff(nodes[a]))) for nodes in node_sets) for a in range(3)]
    shape = [max(1, round((hi[a] - lo[a]) / finest[a])) for a in range(3)]
    spacing = [(hi[a] - lo[a]) / shape[a] for a in range(3)]
    return GridSpec(tuple(lo), tuple(spacing), tuple(shape))


def nodes_to_cells(nodes: np.ndarray, node_weight: np.ndarray | None = None) -> np.ndarray:
    """Cell values as the (weighted) mean of their eight corner nodes; trilinear
    interpolation at the cell centre. Cells whose corners all have weight 0 get 0."""
    nodes = np.asarray(nodes, dtype=np.float64)
    if node_weight is None:
        total = sum(nodes[a:a + nodes.shape[0] - 1, b:b + nodes.shape[1] - 1, c:c + nodes.shape[2] - 1]
                    for a in (0, 1) for b in (0, 1) for c in (0, 1))
        return (total / 8.0).astype(np.float32)
    w = node_weight.astype(np.float64)
    wv = nodes * w
    corners = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    ni, nj, nk = (s - 1 for s in nodes.shape)
    num = sum(wv[a:a + ni, b:b + nj, c:c + nk] for a, b, c in corners)
    den = sum(w[a:a + ni, b:b + nj, c:c + nk] for a, b, c in corners)
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0).astype(np.float32)
