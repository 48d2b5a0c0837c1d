"""The domain's walls (fds/boundary.py) and the SURFACE/VENT records they come from, on the
real cases: the areas are those of the FDS inputs (tests/data/fds/*/CASE.fds)."""

from __future__ import annotations

import pytest
from conftest import smv_path

from firesmoke_addon.fds.boundary import boundary_walls
from firesmoke_addon.fds.smv import parse_smv


def wall_areas(name: str) -> dict[tuple[int, float], float]:
    areas: dict[tuple[int, float], float] = {}
    for w in boundary_walls(parse_smv(smv_path(name))):
        key = (w.axis, round(w.coordinate_m, 6))
        areas[key] = areas.get(key, 0.0) + (w.u_m[1] - w.u_m[0]) * (w.v_m[1] - w.v_m[0])
    return areas


def test_surfaces_and_vent_surfaces_are_read():
    index = parse_smv(smv_path("room_fire_small"))
    names = [s.name for s in index.surfaces]
    assert names[:5] == ["INERT", "CUSHION FIRE", "UPHOLSTERY", "WOOD", "OPEN"]
    assert index.surfaces[2].colour_rgb == pytest.approx((0.64706, 0.16471, 0.16471))  # COLOR='BROWN'
    door = [v for v in index.meshes[0].vents if v.bounds_m[0] == v.bounds_m[1] == 8.0 and v.bounds_m[5] < 2.0]
    assert [index.surfaces[v.surface].name for v in door] == ["OPEN"]


def test_a_closed_room_is_its_domain():
    """room_fire: 8 x 4 x 2.1 m, closed but for the 1 x 1.89 m OPEN door in the x = 8 wall."""
    areas = wall_areas("room_fire_small")
    assert areas == pytest.approx({(0, 0.0): 4 * 2.1, (0, 8.0): 4 * 2.1 - 1.0 * 1.89, (1, 0.0): 8 * 2.1,
                                   (1, 4.0): 8 * 2.1, (2, 0.0): 8 * 4, (2, 2.1): 8 * 4})


def test_open_sides_and_the_face_between_meshes_are_not_walls():
    """multimesh: every side OPEN but the floor, and two meshes meeting at x = 0.8 m; tiny
    burner: the same with one mesh (the burner's vent is a floor that burns, still a wall)."""
    assert wall_areas("multimesh") == pytest.approx({(2, 0.0): 1.6 * 0.8})
    assert wall_areas("tiny_burner") == pytest.approx({(2, 0.0): 1.0})


@pytest.mark.parametrize("name, time_s", [("room_fire_small", 12.0), ("tiny_burner", 3.0), ("multimesh", 3.0),
                                          ("tiny_burner_fds5", 3.0), ("room_fire", 6.0)])
def test_the_import_camera_sees_the_fire(name, time_s):
    """The importer's camera (importer.import_camera) shows the flame: rendered emission only
    from it, the brightest tenth of the image is in its middle half, and in a closed room it
    stands inside the room, under the hot layer, with no obstruction between it and the fire."""
    import numpy as np

    from firesmoke_addon.fds import open_case
    from firesmoke_addon.pipeline.importer import (
        IMPORT_CAMERA_FOV_DEG,
        _segment_blocked,
        import_camera,
        obstruction_boxes,
    )
    from firesmoke_addon.render.marcher import Camera, Marcher
    from firesmoke_addon.render.scene import scene_from_frame

    case = open_case(smv_path(name))
    position, target = import_camera(case, time_s)
    grid = case.global_grid()
    if name.startswith("room"):
        assert all(grid.min_corner_m[a] < position[a] < grid.max_corner_m[a] for a in range(3))
        assert position[2] < 0.25 * (grid.max_corner_m[2] - grid.min_corner_m[2])
        boxes = np.array(obstruction_boxes(case))
        eye, fire = np.array(position), np.array(target)
        assert not _segment_blocked(eye, eye + 0.8 * (fire - eye), boxes)
    scene = scene_from_frame(case.read(time_s))
    scene.sigma_t = np.zeros_like(scene.sigma_t)  # where the fire is, not what the smoke hides
    m = Marcher(scene, Camera(position, target, IMPORT_CAMERA_FOV_DEG * 0.75, 64, 48), single_scattering=False)
    m.render(1)
    lum = m.image()[..., :3].sum(axis=-1)
    rows, cols = np.nonzero(lum >= np.percentile(lum[lum > 0], 90))
    assert 0.2 * 64 < cols.mean() < 0.8 * 64 and 0.1 * 48 < rows.mean() < 0.9 * 48
