"""What Blender's data mean to the core, without bpy (render/from_blender.py, render/vdb.py
read_scene_fields): against what blender/sync.py computed with Blender's own mathutils before
this logic left it (tests/data/sync_baseline, recorded on room_fire_small at t = 12 s with a
moved and turned case, four lamps and the imported meshes: see its "how"), and against
analytic answers.

Tolerances: sync.py did the camera's and the lamps' matrix products and normalisations in
mathutils, which works in single precision; the library works in double. Unit vectors and
positions therefore agree to float32 rounding (6e-8 relative; 1e-6 absolute over a few
metres), the rest (field of view, lamp powers, fields, triangles) bit for bit.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from conftest import ROOT, smv_path

pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from firesmoke_addon.fds import open_case
from firesmoke_addon.fds.case import AMBIENT_TEMPERATURE_K, FIELDS
from firesmoke_addon.fds.grid import GridSpec
from firesmoke_addon.pipeline import importer
from firesmoke_addon.render import from_blender, vdb

BASELINE = os.path.join(ROOT, "tests", "data", "sync_baseline", "room_fire_small_t12")
MATHUTILS_M = 1e-6  # float32 rounding of mathutils, over coordinates of a few metres


@pytest.fixture(scope="module")
def before():
    with open(BASELINE + ".json") as fh:
        return json.load(fh)


def _openvdb():
    try:
        vdb.import_openvdb()
    except ImportError as exc:  # pragma: no cover - the README's set-up installs it
        pytest.skip(f"no OpenVDB module: {exc}")


def test_scene_fields_are_those_sync_read(tmp_path, before):
    """The importer's file for t = 12 s read as the FIRESMOKE engine reads the volume: the
    same grid and, field by field, the same float32 values (sums and maxima) as sync.py's."""
    _openvdb()
    case = open_case(smv_path("room_fire_small"))
    sequence = importer.export_sequence(case, str(tmp_path), 24.0, 12.0, 12.0)
    (path,) = [f for f in sequence.files if os.path.basename(f) == before["vdb"]]
    fields, grid = vdb.read_scene_fields(path, before["density_to_extinction"])
    assert grid.shape == tuple(before["grid"]["shape"])
    assert grid.min_corner_m == tuple(before["grid"]["min_corner_m"])
    assert grid.spacing_m == tuple(before["grid"]["spacing_m"])
    assert set(fields) == set(before["fields"])
    for name, stats in before["fields"].items():
        values = fields[name]
        assert (str(values.dtype), list(values.shape)) == (stats["dtype"], stats["shape"])
        assert float(values.astype(np.float64).sum()) == stats["sum"], name
        assert float(values.max()) == stats["max"], name
    # The file's own transform, the matrix sync.py turned into that grid.
    np.testing.assert_array_equal(grid.world_from_index(), np.array(before["grid"]["world_from_index"]))


def test_scene_fields_fill_in_what_a_foreign_volume_lacks(tmp_path):
    """A volume with soot density only (as from another tool): extinction = density x the
    mass extinction given, the ambient temperature, no heat release; a rotated grid and a
    file with neither density nor extinction are refused, naming the file."""
    _openvdb()
    grid = GridSpec((1.0, -2.0, 0.5), (0.1, 0.2, 0.25), (4, 3, 2))
    density = np.random.default_rng(3).random(grid.shape, np.float32) * 1e-3
    path = vdb.write_grids(tmp_path / "soot.vdb", {"density": density}, grid.world_from_index(), {})
    fields, read_grid = vdb.read_scene_fields(path, 8700.0)
    # OpenVDB keeps the transform as its own doubles: equal to rounding.
    assert read_grid.shape == grid.shape
    np.testing.assert_allclose(read_grid.min_corner_m, grid.min_corner_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(read_grid.spacing_m, grid.spacing_m, rtol=1e-12)
    np.testing.assert_array_equal(fields["soot_kg_m3"], density)
    np.testing.assert_array_equal(fields["extinction_per_m"], density * np.float32(8700.0))
    np.testing.assert_array_equal(fields["temperature_k"], np.full(grid.shape, AMBIENT_TEMPERATURE_K, np.float32))
    np.testing.assert_array_equal(fields["hrrpuv_kw_m3"], 0.0)
    assert fields["temperature_k"].dtype == fields["hrrpuv_kw_m3"].dtype == np.float32

    turned = grid.world_from_index()
    turned[:3, :3] = turned[:3, :3] @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    path = vdb.write_grids(tmp_path / "turned.vdb", {"density": density}, turned, {})
    with pytest.raises(ValueError, match="turned.vdb: the grid transform is not axis-aligned"):
        vdb.read_scene_fields(path, 8700.0)
    path = vdb.write_grids(tmp_path / "hot.vdb", {"temperature": density + 300}, grid.world_from_index(), {})
    with pytest.raises(ValueError, match="hot.vdb: the volume has neither a density nor an extinction grid"):
        vdb.read_scene_fields(path, 8700.0)


def test_field_names_are_the_readers():
    """Every VDB grid the importer writes maps back to the field it came from (fds/case.py FIELDS)."""
    assert vdb.FIELD_OF_GRID == {grid: field for field, grid, _ in FIELDS.values()}
    assert set(vdb.FIELD_OF_GRID.values()) == {field for field, _, _ in FIELDS.values()}


def test_grid_from_its_transform_inverts_world_from_index():
    grid = GridSpec((-3.25, 0.0, 12.5), (0.05, 0.125, 0.4), (7, 1, 9))
    assert GridSpec.from_world_from_index(grid.world_from_index(), grid.shape) == grid


def test_cameras_are_those_sync_made(before):
    """Four sensor fits and image shapes of the imported camera in the moved case's frame."""
    for cam in before["cameras"]:
        fov_y = from_blender.vertical_fov(cam["angle"], cam["sensor_fit"], cam["width"], cam["height"])
        camera = from_blender.pinhole(np.array(cam["camera_to_local"]), fov_y, cam["width"], cam["height"])
        assert camera.fov_y_deg == cam["fov_y_deg"]
        assert (camera.width, camera.height) == (cam["width"], cam["height"])
        np.testing.assert_allclose(camera.position, cam["position"], rtol=0, atol=MATHUTILS_M)
        np.testing.assert_allclose(camera.look_at, cam["look_at"], rtol=0, atol=MATHUTILS_M)
        np.testing.assert_allclose(camera.up, cam["up"], rtol=0, atol=MATHUTILS_M)
    # Landscape AUTO and HORIZONTAL (tan-scaled), portrait AUTO (the angle as it is), VERTICAL
    # (Blender's angle then spans the sensor's height): three fields of view, every branch.
    assert len({round(c["fov_y_deg"], 6) for c in before["cameras"]}) == 3


def test_camera_conventions():
    """A Blender camera at (1, 2, 3) turned 90 degrees about x looks along +y with +z up;
    a lens angle across the wider side of a 2:1 image is tan-scaled to the vertical one."""
    m = np.eye(4)
    m[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    m[:3, 3] = (1.0, 2.0, 3.0)
    camera = from_blender.pinhole(m, math.radians(40.0), 64, 32)
    np.testing.assert_allclose(camera.position, (1.0, 2.0, 3.0))
    np.testing.assert_allclose(camera.look_at, (1.0, 3.0, 3.0))
    np.testing.assert_allclose(camera.up, (0.0, 0.0, 1.0))
    assert camera.fov_y_deg == pytest.approx(40.0)
    angle = math.radians(70.0)
    assert from_blender.vertical_fov(angle, "AUTO", 64, 32) == pytest.approx(2 * math.atan(math.tan(angle / 2) / 2))
    assert from_blender.vertical_fov(angle, "HORIZONTAL", 32, 64) == pytest.approx(
        2 * math.atan(2 * math.tan(angle / 2))
    )
    assert from_blender.vertical_fov(angle, "AUTO", 32, 64) == angle
    assert from_blender.vertical_fov(angle, "VERTICAL", 64, 32) == angle


def test_lamps_are_those_sync_made(before):
    """A point, spot, sun and area lamp in the moved case's frame."""
    assert sorted(lamp["type"] for lamp in before["lamps"]) == ["AREA", "POINT", "SPOT", "SUN"]
    for light in before["lamps"]:
        lamp = from_blender.lamp_of_light(
            light["type"],
            light["energy"],
            light["color"],
            np.array(light["light_to_local"]),
            light["spot_size"],
            light["spot_blend"],
        )
        old = light["lamp"]
        assert lamp.kind == old["kind"]
        assert list(lamp.rgb) == old["rgb"]
        assert (lamp.spot_angle_rad, lamp.spot_blend) == (old["spot_angle_rad"], old["spot_blend"])
        np.testing.assert_allclose(lamp.position, old["position"], rtol=0, atol=MATHUTILS_M)
        np.testing.assert_allclose(lamp.direction, old["direction"], rtol=0, atol=MATHUTILS_M)


def test_lamp_units():
    """Power P of a point lamp is 4 pi I; an area lamp's on-axis intensity is P / pi; a sun's
    strength is its irradiance; every lamp shines along its local -z; other types are None."""
    m = np.eye(4)
    m[:3, 3] = (0.5, 0.0, 2.0)
    point = from_blender.lamp_of_light("POINT", 100.0, (1.0, 0.5, 0.25), m)
    np.testing.assert_allclose(np.multiply(point.rgb, 4 * math.pi), (100.0, 50.0, 25.0))
    assert point.position == (0.5, 0.0, 2.0)
    area = from_blender.lamp_of_light("AREA", 100.0, (1.0, 1.0, 1.0), m)
    np.testing.assert_allclose(np.multiply(area.rgb, math.pi), 100.0)
    assert area.direction == (0.0, 0.0, -1.0)
    sun = from_blender.lamp_of_light("SUN", 3.0, (1.0, 1.0, 1.0), m)
    assert sun.kind == "sun" and sun.rgb == (3.0, 3.0, 3.0)
    spot = from_blender.lamp_of_light("SPOT", 10.0, (1.0, 1.0, 1.0), m, 0.8, 0.3)
    assert (spot.spot_angle_rad, spot.spot_blend) == (0.8, 0.3)
    assert from_blender.lamp_of_light("HEMI", 10.0, (1.0, 1.0, 1.0), m) is None


def test_surfaces_are_those_sync_made():
    """The obstruction and wall meshes of the import: the same triangles and albedo, bit for bit."""
    data = np.load(BASELINE + ".npz")
    meshes = []
    n = 0
    while f"co_{n}" in data:
        meshes.append(
            from_blender.Mesh(
                data[f"co_{n}"],
                data[f"corners_{n}"],
                data[f"material_index_{n}"],
                data[f"object_to_local_{n}"],
                list(data[f"slots_{n}"]),
            )
        )
        n += 1
    assert n == 2
    surfaces = from_blender.surfaces_of_meshes(meshes)
    np.testing.assert_array_equal(surfaces.triangles, data["triangles"])
    np.testing.assert_array_equal(surfaces.albedo, data["albedo"])


def test_surface_conventions():
    """A triangle moved by its object's matrix; a material index past the slots takes the
    last slot's albedo; no slot is the default grey; no triangle is no surfaces."""
    m = np.eye(4)
    m[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90 degrees about z
    m[:3, 3] = (10.0, 0.0, 0.0)
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], np.float32)
    two = np.array([[0, 1, 2], [0, 2, 1]])
    slots = [(0.1, 0.2, 0.3), (0.9, 0.8, 0.7)]
    surfaces = from_blender.surfaces_of_meshes(
        [
            from_blender.Mesh(vertices, two, np.array([0, 5]), m, slots),
            from_blender.Mesh(vertices, two[:1], np.array([0]), m, []),
        ]
    )
    np.testing.assert_allclose(surfaces.triangles[0], [[10.0, 0.0, 0.0], [10.0, 1.0, 0.0], [8.0, 0.0, 0.0]])
    np.testing.assert_allclose(surfaces.albedo, [slots[0], slots[1], from_blender.DEFAULT_ALBEDO])
    assert from_blender.surfaces_of_meshes([from_blender.Mesh(vertices, two[:0], np.array([]), m, [])]) is None
    assert from_blender.clamped_albedo((1.5, -0.2, 0.4, 1.0)) == (1.0, 0.0, 0.4)
