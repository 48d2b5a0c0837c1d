"""firesmoke's readers against fdsreader, an independent reader, on every FDS 6 case.

Where both read the same bytes the values must be identical (float32 equality): both
take the same numbers from the same file, so any difference is a reading bug.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import FDS6_CASES, fdsreader_simulation, smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.fds import smoke3d as s3d
from firesmoke_addon.fds.case import quantity_key


@pytest.fixture(scope="module", params=FDS6_CASES)
def pair(request):
    name = request.param
    return name, open_case(smv_path(name)), fdsreader_simulation(name)


def _mesh_number(case, fds_mesh):
    return next(m.number for m in case.meshes if m.id == fds_mesh.id)


def test_meshes_and_obstruction_masks(pair):
    _, case, sim = pair
    assert len(case.meshes) == len(sim.meshes)
    for fm in sim.meshes:
        mesh = case.meshes[_mesh_number(case, fm) - 1]
        for a, axis in enumerate("xyz"):
            np.testing.assert_allclose(mesh.nodes_m[a], fm.coordinates[axis], rtol=0, atol=1e-6)
        gas = fm.get_obstruction_mask([0.0], cell_centered=True)[0]
        np.testing.assert_array_equal(mesh.solid, ~gas)


def test_3d_slices_equal_every_frame(pair):
    _, case, sim = pair
    compared = 0
    for sl in sim.slices:
        if sl.type != "3D" or not sl.cell_centered:
            continue
        key = quantity_key(sl.quantity.name)
        for mesh_id, sub in sl._subslices.items():
            fm = next(m for m in sim.meshes if m.id == mesh_id)
            src = case.source(key, _mesh_number(case, fm), "slice")
            np.testing.assert_allclose(src.times_s, sl.times, rtol=0, atol=1e-6)
            reader = src._reader
            for n in range(len(sl.times)):
                np.testing.assert_array_equal(reader.cells(n), sub.data[n])
                compared += 1
    assert compared > 0


def test_plot3d_equal_every_dump(pair):
    _, case, sim = pair
    from firesmoke_addon.fds.plot3d import Plot3DFile

    compared = 0
    for p3 in sim.data_3d:
        key = quantity_key(p3.quantity.name)
        for fm in sim.meshes:
            sub = p3[fm]
            src = case.source(key, _mesh_number(case, fm), "plot3d")
            np.testing.assert_allclose(src.times_s, p3.times, rtol=0, atol=1e-6)
            for n, (path, q) in enumerate(src._extra["files"]):
                nodes = Plot3DFile(path, 5).quantity(q)
                np.testing.assert_array_equal(nodes, sub.data[n])
                compared += 1
    assert compared > 0


def test_smoke3d_bytes_and_physical_values(pair):
    """Bytes equal fdsreader's; decoded values equal its to_physical() (an independent
    implementation of the same FDS encoding) to float32 rounding. At byte 254 the two
    differ by design: fdsreader returns the clipping limit, firesmoke too for HRRPUV and
    temperature, and for opaque soot the value at byte 253.75 (both only bound it)."""
    _, case, sim = pair
    compared = 0
    for sm in sim.smoke_3d:
        key = quantity_key(sm.quantity.name)
        for fm in sim.meshes:
            sub = sm[fm]
            src = case.source(key, _mesh_number(case, fm), "smoke3d")
            np.testing.assert_allclose(src.times_s, sm.times, rtol=0, atol=1e-6)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                physical = sub.to_physical()
            for n in range(0, len(sm.times), max(1, len(sm.times) // 6)):
                b = src._reader.frame_bytes(n)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # fdsreader warns that raw bytes are display codes
                    raw = sub.data[n]
                np.testing.assert_array_equal(b, raw)
                if key == "soot_density":
                    mine = s3d.decode_soot_kg_m3(b, src._extra["mass_extinction_m2_kg"], src.mesh.min_cell_size_m)
                elif key == "hrrpuv":
                    mine = s3d.decode_hrrpuv_kw_m3(b)
                else:
                    mine = s3d.decode_temperature_c(b)
                ok = b < 254 if key == "soot_density" else np.ones(b.shape, bool)
                np.testing.assert_allclose(mine[ok], physical[n][ok], rtol=1e-5, atol=1e-9)
                compared += 1
    assert compared > 0
