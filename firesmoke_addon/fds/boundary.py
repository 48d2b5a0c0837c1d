"""The walls of an FDS case: the solid parts of the computational domain's boundary.

FDS treats every exterior face of a mesh as a solid INERT wall unless a VENT with an OPEN
surface (or a MIRROR, or another mesh) is there (FDS User's Guide, "Boundary conditions at
the mesh boundary"). So a closed room is its domain: its floor, ceiling and walls appear in
no OBST line, and a renderer that draws only the obstructions shows the fire in a void.
This module finds, for each mesh face, the cells of that face that are neither inside
another mesh nor under an OPEN vent, and merges them into as few axis-aligned rectangles
as a row-then-column run-length merge gives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .smv import MeshIndex, SmvIndex


@dataclass
class Wall:
    """An axis-aligned rectangle on the plane `axis` = `coordinate_m`, spanning [u0, u1] x
    [v0, v1] on the two other axes in increasing order (metres), facing `normal_sign` (+1:
    the domain is on the +axis side)."""

    axis: int
    coordinate_m: float
    u_m: tuple[float, float]
    v_m: tuple[float, float]
    normal_sign: int

    def bounds_m(self) -> tuple[float, float, float, float, float, float]:
        """(xmin, xmax, ymin, ymax, zmin, zmax) with zero extent along the wall's axis."""
        lo, hi = [0.0] * 3, [0.0] * 3
        u_axis, v_axis = [a for a in range(3) if a != self.axis]
        lo[self.axis] = hi[self.axis] = self.coordinate_m
        lo[u_axis], hi[u_axis] = self.u_m
        lo[v_axis], hi[v_axis] = self.v_m
        return (lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])


def _nodes(mesh: MeshIndex, axis: int) -> np.ndarray:
    nodes = (mesh.x_nodes_m, mesh.y_nodes_m, mesh.z_nodes_m)[axis]
    if nodes is None:
        lo, hi = mesh.pdim_m[2 * axis], mesh.pdim_m[2 * axis + 1]
        nodes = np.linspace(lo, hi, mesh.ijk[axis] + 1)
    return np.asarray(nodes, np.float64)  # world coordinates, as the case reads them


def _extent(mesh: MeshIndex) -> list[tuple[float, float]]:
    return [(float(_nodes(mesh, a)[0]), float(_nodes(mesh, a)[-1])) for a in range(3)]


def boundary_walls(index: SmvIndex) -> list[Wall]:
    """The solid parts of every mesh's six faces (see the module's comment)."""
    extents = [_extent(m) for m in index.meshes]
    open_surfaces = {n for n, s in enumerate(index.surfaces) if s.is_open}
    walls: list[Wall] = []
    for number, mesh in enumerate(index.meshes):
        ext = extents[number]
        span = max(hi - lo for lo, hi in ext)
        tol = 1e-6 * span
        for axis in range(3):
            u_axis, v_axis = [a for a in range(3) if a != axis]
            u_nodes, v_nodes = _nodes(mesh, u_axis), _nodes(mesh, v_axis)
            u_mid = 0.5 * (u_nodes[1:] + u_nodes[:-1])
            v_mid = 0.5 * (v_nodes[1:] + v_nodes[:-1])
            for side in (0, 1):
                plane = ext[axis][side]
                solid = np.ones((len(u_mid), len(v_mid)), bool)
                # Another mesh on the far side of this face: the flow goes on there.
                for other_number, other in enumerate(extents):
                    if other_number == number:
                        continue
                    touching = other[axis][1 - side]
                    if abs(touching - plane) <= tol:
                        _clear(solid, u_mid, v_mid, other[u_axis], other[v_axis], tol)
                # OPEN vents on this face (the VENT line's SURF index, as Smokeview reads it).
                for vent in mesh.vents:
                    b = vent.bounds_m
                    on_plane = abs(b[2 * axis] - plane) <= tol and abs(b[2 * axis + 1] - plane) <= tol
                    if on_plane and vent.surface in open_surfaces:
                        _clear(solid, u_mid, v_mid, (b[2 * u_axis], b[2 * u_axis + 1]),
                               (b[2 * v_axis], b[2 * v_axis + 1]), tol)
                walls += _rectangles(solid, u_nodes, v_nodes, axis, plane, +1 if side == 0 else -1)
    return walls


def _clear(solid: np.ndarray, u_mid, v_mid, u_range, v_range, tol: float) -> None:
    """Mark the face cells whose centres lie in u_range x v_range as not solid."""
    inside_u = (u_mid > u_range[0] - tol) & (u_mid < u_range[1] + tol)
    inside_v = (v_mid > v_range[0] - tol) & (v_mid < v_range[1] + tol)
    solid[np.ix_(inside_u, inside_v)] = False


def _rectangles(solid: np.ndarray, u_nodes, v_nodes, axis: int, plane: float, normal_sign: int) -> list[Wall]:
    """Runs of solid cells along v in each row, then equal runs in consecutive rows merged."""
    runs: dict[tuple[int, int], int] = {}  # (v start, v end) -> first row of the open rectangle
    out: list[Wall] = []

    def close(run, first_row, end_row):
        out.append(Wall(axis, float(plane), (float(u_nodes[first_row]), float(u_nodes[end_row])),
                        (float(v_nodes[run[0]]), float(v_nodes[run[1]])), normal_sign))

    for row in range(solid.shape[0] + 1):
        here = set()
        if row < solid.shape[0]:
            cells = np.concatenate([[False], solid[row], [False]])
            edges = np.flatnonzero(cells[1:] != cells[:-1])
            here = {(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])}
        for run in [r for r in runs if r not in here]:
            close(run, runs.pop(run), row)
        for run in here:
            runs.setdefault(run, row)
    return out
