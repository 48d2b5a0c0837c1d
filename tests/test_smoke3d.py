"""Smoke3D: run-length decoding and the decode to physical units, on real files."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.fds import smoke3d as s3d
from firesmoke_addon.fds.errors import FdsFormatError


def rle_reference(encoded: bytes, n: int) -> np.ndarray:
    """A second, sequential implementation of FDS's run-length decoding."""
    out, i = [], 0
    while i < len(encoded):
        if encoded[i] == 255:
            out.extend([encoded[i + 1]] * encoded[i + 2])
            i += 3
        else:
            out.append(encoded[i])
            i += 1
    assert len(out) == n
    return np.array(out, np.uint8)


@pytest.mark.parametrize("name,file", [("room_fire_small", "room_fire_small_1_1.s3d"),
                                       ("tiny_burner_fds5", "tiny_burner_fds5_01.s3d")])
def test_rle_matches_sequential_decoder(name, file):
    import os

    sm = s3d.Smoke3DFile(os.path.join(os.path.dirname(smv_path(name)), file))
    for n in range(0, sm.complete_frames, 5):
        encoded = sm.file.data[sm._starts[n]:sm._starts[n] + sm._lengths[n]].tobytes()
        want = rle_reference(encoded, sm.n_nodes)
        np.testing.assert_array_equal(sm.frame_bytes(n).transpose(2, 1, 0).ravel(), want)


def test_rle_rejects_dangling_mark():
    with pytest.raises(FdsFormatError, match="mark"):
        s3d.rle_decode(np.array([3, 255, 7], np.uint8), 10, "x.s3d", "frame 0")
    with pytest.raises(FdsFormatError, match="expand to 9 values, expected 10"):
        s3d.rle_decode(np.array([255, 7, 9], np.uint8), 10, "x.s3d", "frame 0")


def _fds_node_average(cells_with_ghost: np.ndarray) -> np.ndarray:
    """How FDS puts cell values on nodes for Smoke3D: the mean of the eight cells around
    each node (slice entry n is cell n, entry 0 the ghost)."""
    p = np.pad(cells_with_ghost.astype(np.float64), ((0, 1), (0, 1), (0, 1)), mode="edge")
    n0, n1, n2 = cells_with_ghost.shape
    return sum(p[a:a + n0, b:b + n1, c:c + n2] for a in (0, 1) for b in (0, 1) for c in (0, 1)) / 8


@pytest.fixture(scope="module")
def room():
    case = open_case(smv_path("room_fire_small"))
    mesh = case.meshes[0]
    touches_solid = np.zeros(tuple(n + 1 for n in mesh.ijk), bool)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                touches_solid[a:a + mesh.ijk[0], b:b + mesh.ijk[1], c:c + mesh.ijk[2]] |= mesh.solid
    interior = np.zeros_like(touches_solid)
    interior[2:-2, 2:-2, 2:-2] = True  # boundary nodes follow FDS's wall treatment, not the average
    return case, mesh, interior & ~touches_solid


@pytest.mark.parametrize("key", ["soot_density", "hrrpuv", "temperature"])
def test_decode_against_the_3d_slice_within_quantisation(room, key):
    """Smoke3D and the 3D slice of room_fire_small share the frame at t = 12.0018 s. On
    interior gas nodes the decoded bytes must equal the slice's node average within the
    stated rounding error of each byte (the bound in smoke3d.py, +1% for float32).

    Soot density and HRRPUV: every node. Temperature: at least 90% of nodes, because FDS
    writes the effective flame temperature (corrected in burning cells) into Smoke3D,
    not the gas temperature of the slice (measured here: 92%)."""
    case, mesh, interior = room
    sm, sl = case.source(key, 1, "smoke3d"), case.source(key, 1, "slice")
    assert sm.times_s[12] == sl.times_s[2]
    b = sm._reader.frame_bytes(12)
    reference = _fds_node_average(np.array(sl._reader.frame(2)))
    if key == "soot_density":
        decoded = s3d.decode_soot_kg_m3(b, 8700.0, mesh.min_cell_size_m)
        bound = s3d.soot_quantisation_kg_m3(b, 8700.0, mesh.min_cell_size_m)
    elif key == "hrrpuv":
        decoded, reference = s3d.decode_hrrpuv_kw_m3(b), np.clip(reference, 0, 1200)
        bound = np.where(b > 0, 0.5, 1.0) * 1200 / 254
    else:
        decoded, reference = s3d.decode_temperature_c(b), np.clip(reference, 20, 2000)
        bound = np.where(b > 0, 0.5, 1.0) * 1980 / 254
    nodes = interior & (b > 0) & (b < 254)
    assert nodes.sum() > 1000
    within = np.abs(decoded - reference)[nodes] <= 1.01 * bound[nodes]
    assert within.mean() >= (0.9 if key == "temperature" else 1.0)


def test_version_1_smoke3d_is_refused_clearly(copy_case):
    import os

    smv = copy_case("tiny_burner")
    path = os.path.join(os.path.dirname(smv), "tiny_burner_1_1.s3d")
    with open(path, "r+b") as fh:
        fh.seek(8)  # header record: marker, 1, version, ...
        fh.write((1).to_bytes(4, "little"))
    with pytest.raises(FdsFormatError, match="version 1"):
        s3d.Smoke3DFile(path)
