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

    @classmethod
    def from_world_from_index(cls, world_from_index: np.ndarray, shape) -> GridSpec:
        """The grid of `shape` cells whose world_from_index() is this matrix (an OpenVDB
        grid's transform); ValueError when it rotates or shears, as the core's voxels are
        axis-aligned."""
        m = np.asarray(world_from_index)
        if np.abs(m[:3, :3] - np.diag(np.diag(m[:3, :3]))).max() > 1e-9 * np.abs(m[:3, :3]).max():
            raise ValueError("the grid transform is not axis-aligned; firesmoke needs axis-aligned voxels")
        spacing = tuple(float(v) for v in np.diag(m)[:3])
        corner = tuple(float(m[a, 3] - 0.5 * spacing[a]) for a in range(3))
        return cls(corner, spacing, tuple(int(n) for n in shape))


def overlap_matrix(target_nodes: np.ndarray, source_nodes: np.ndarray) -> np.ndarray:
    """W[a, b] = |target cell a intersect source cell b| / |target cell a|.

    Row sums are the fraction of each target cell that the source covers. Entries within
    1e-9 of 0 or 1 are snapped so aligned grids give an exact identity; far from the origin
    (a mesh 1000 km away) the snap widens to the coordinates' own float rounding, 64 ulps of
    the largest coordinate over the smallest cell.
    """
    t_lo, t_hi = target_nodes[:-1, None], target_nodes[1:, None]
    s_lo, s_hi = source_nodes[None, :-1], source_nodes[None, 1:]
    overlap = np.clip(np.minimum(t_hi, s_hi) - np.maximum(t_lo, s_lo), 0.0, None)
    w = overlap / (t_hi - t_lo)
    largest = max(float(np.abs(target_nodes).max()), float(np.abs(source_nodes).max()))
    smallest = min(float(np.diff(target_nodes).min()), float(np.diff(source_nodes).min()))
    tolerance = max(1e-9, 64 * float(np.spacing(largest)) / smallest)
    w[np.abs(w) < tolerance] = 0.0
    w[np.abs(w - 1.0) < tolerance] = 1.0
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
        shape = (len(cx), len(cy), len(cz))
        self.full = all(np.all(c == 1.0) for c in self.coverage)
        if self.full:
            # Covered whole (the usual case): a broadcast view, no memory per cell.
            self.inside = np.broadcast_to(np.ones((1, 1, 1), bool), shape)
        else:
            # Target cells (within target_slices) whose centre the source covers: at least half of them.
            self.inside = cx[:, None, None] * cy[None, :, None] * cz[None, None, :] >= 0.5
        self.identity = [w.shape[0] == w.shape[1] and np.array_equal(w, np.eye(w.shape[0])) for w in self.weights]

    @property
    def target_slices(self) -> tuple[slice, slice, slice]:
        return tuple(slice(lo, hi) for lo, hi in self.ranges)

    def apply(self, cells: np.ndarray, normalise: bool = True) -> np.ndarray:
        """Remap a source cell array [i, j, k] onto the target cells in target_slices. Where the
        grids line up on every axis this is `cells` itself (as float32, not copied)."""
        out = np.asarray(cells)
        if all(self.identity):
            return np.asarray(out, dtype=np.float32)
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


@dataclass(frozen=True)
class Block:
    """A box of cells on a lattice (a regular grid, often virtual: meshes far apart make it
    too large to allocate) that holds some meshes: `offset` is its first cell's index on the
    lattice, `grid` its own regular grid (the lattice's spacing, its corner on a lattice
    node), `meshes` the 0-based indices of the meshes (node sets) inside it."""

    offset: tuple[int, int, int]
    grid: GridSpec
    meshes: tuple[int, ...]

    @property
    def cells(self) -> int:
        return int(np.prod(self.grid.shape, dtype=np.int64))


def lattice_box(lattice: GridSpec, nodes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The lattice cells [lo, hi) per axis that a mesh's node span touches."""
    lo, hi = np.zeros(3, np.int64), np.zeros(3, np.int64)
    for a in range(3):
        d, origin, n = lattice.spacing_m[a], lattice.min_corner_m[a], lattice.shape[a]
        lo[a] = min(max(int(np.floor((nodes[a][0] - origin) / d + 1e-6)), 0), n - 1)
        hi[a] = min(max(int(np.ceil((nodes[a][-1] - origin) / d - 1e-6)), lo[a] + 1), n)
    return lo, hi


def lattice_blocks(node_sets: list[tuple[np.ndarray, np.ndarray, np.ndarray]], lattice: GridSpec) -> list[Block]:
    """The meshes grouped into blocks on `lattice`: meshes whose boxes overlap or touch (share
    a face, an edge or a corner) share a block, a block's box is the bounding box of its
    meshes', and blocks whose boxes overlap or touch are merged until none do. Meshes far
    apart thus get blocks of their own and the empty space between them no cells; meshes
    side by side (the usual multi-mesh case) make one block, the whole lattice. Blocks are
    ordered by their first mesh. Sweep along x, repeated until nothing merges: fast for the
    thousands of meshes of a large study."""
    # Plain Python ints: thousands of 3-element comparisons are far faster than numpy's.
    clusters = [([int(v) for v in lo], [int(v) for v in hi], [n])
                for n, (lo, hi) in enumerate(lattice_box(lattice, nodes) for nodes in node_sets)]
    merged = True
    while merged:
        merged = False
        clusters.sort(key=lambda c: c[0][0])
        out: list = []
        active: list = []  # clusters of `out` whose x range may still reach the next ones
        for lo, hi, members in clusters:
            active = [c for c in active if c[1][0] >= lo[0]]
            for other in active:
                o_lo, o_hi = other[0], other[1]
                if all(o_lo[a] <= hi[a] and lo[a] <= o_hi[a] for a in range(3)):  # overlap or touch on every axis
                    for a in range(3):
                        o_lo[a], o_hi[a] = min(o_lo[a], lo[a]), max(o_hi[a], hi[a])
                    other[2].extend(members)
                    merged = True
                    break
            else:
                cluster = (lo, hi, list(members))
                out.append(cluster)
                active.append(cluster)
        clusters = out
    blocks = []
    for lo, hi, members in sorted(clusters, key=lambda c: min(c[2])):
        corner = tuple(lattice.min_corner_m[a] + lattice.spacing_m[a] * int(lo[a]) for a in range(3))
        shape = tuple(int(hi[a] - lo[a]) for a in range(3))
        grid = GridSpec(corner, lattice.spacing_m, shape)
        blocks.append(Block(tuple(int(v) for v in lo), grid, tuple(sorted(members))))
    return blocks


def regular_grid_over(node_sets: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> GridSpec:
    """The regular grid over the union of the meshes, at the finest spacing of any mesh per axis."""
    lo = [min(nodes[a][0] for nodes in node_sets) for a in range(3)]
    hi = [max(nodes[a][-1] for nodes in node_sets) for a in range(3)]
    finest = [min(float(np.min(np.diff(nodes[a]))) for nodes in node_sets) for a in range(3)]
    shape = [max(1, round((hi[a] - lo[a]) / finest[a])) for a in range(3)]
    spacing = [(hi[a] - lo[a]) / shape[a] for a in range(3)]
    return GridSpec(tuple(lo), tuple(spacing), tuple(shape))


# Nodes per slab of nodes_to_cells: its float64 work arrays stay near 8 x this many bytes
# whatever the mesh's size (one frame must not need much more memory than its output).
SLAB_NODES = 1 << 20


def nodes_to_cells(nodes: np.ndarray, node_weight: np.ndarray | None = None, decode=None) -> np.ndarray:
    """Cell values as the (weighted) mean of their eight corner nodes; trilinear
    interpolation at the cell centre. Cells whose corners all have weight 0 get 0.

    `decode`, if given, turns the stored node values (Smoke3D bytes) into physical ones; it
    is applied slab by slab along i, as the whole mesh is, so that only the float32 result
    is as large as the mesh."""
    ni, nj, nk = (s - 1 for s in nodes.shape)
    out = np.empty((ni, nj, nk), np.float32)
    step = max(1, SLAB_NODES // max(1, (nj + 1) * (nk + 1)))
    corners = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    for i0 in range(0, ni, step):
        i1 = min(ni, i0 + step)
        part = nodes[i0:i1 + 1]
        part = np.asarray(decode(part) if decode is not None else part, dtype=np.float64)
        n = i1 - i0
        if node_weight is None:
            total = sum(part[a:a + n, b:b + nj, c:c + nk] for a, b, c in corners)
            out[i0:i1] = total / 8.0
            continue
        w = node_weight[i0:i1 + 1].astype(np.float64)
        wv = part * w
        num = sum(wv[a:a + n, b:b + nj, c:c + nk] for a, b, c in corners)
        den = sum(w[a:a + n, b:b + nj, c:c + nk] for a, b, c in corners)
        out[i0:i1] = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    return out
