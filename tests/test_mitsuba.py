"""The reference estimator against Mitsuba 3 with an integrator of its own (see
tests/mitsuba_reference.py): a second, independent solution of the same transfer
equation on real FDS data. Skipped where Mitsuba or LLVM 19 is missing (.ci/run
installs both).

Tolerances: each side's noise is measured from two independent halves (half their
relative L2 difference is the noise of their mean); the two images may differ by
their combined noise, and a 3x margin keeps a correct pair from failing by chance
while a 5% bias fails (the 1 cm near clip that Mitsuba puts on camera rays by default
made its image of the sample case 17% brighter, and these tests caught it).
"""

from __future__ import annotations

import mitsuba_reference
import numpy as np
import pytest
from conftest import smv_path

reason = mitsuba_reference.available()
pytestmark = pytest.mark.skipif(reason is not None, reason=reason or "")
pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from firesmoke_addon.demo import DEFAULT_CAMERA, IN_SMOKE_CAMERA
from firesmoke_addon.fds import open_case
from firesmoke_addon.pipeline.importer import framing_camera
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera
from firesmoke_addon.render.scene import scene_from_frame


def both(scene, camera, ours_spp, mitsuba_spp, max_depth=64, interpolation="nearest"):
    """Each renderer's mean of two halves and its noise (rel L2)."""
    c = mitsuba_reference.compare(scene, camera, ours_spp, mitsuba_spp, max_depth, interpolation=interpolation)
    return c["ours"], c["ours_noise"], c["mitsuba"], c["mitsuba_noise"]


def test_full_transport_on_the_tiny_case():
    """Emission, single and multiple scattering: tiny_burner at t = 4 s, flame in view."""
    case = open_case(smv_path("tiny_burner"))
    scene = scene_from_frame(case.read(4.0))
    position, target = framing_camera(case, 4.0)
    camera = Camera(tuple(position), tuple(target), fov_y_deg=40.0, width=32, height=32)
    ours, ours_noise, mitsuba, mitsuba_noise = both(scene, camera, 1024, 8192)
    combined = np.hypot(ours_noise, mitsuba_noise)
    assert combined < 0.03
    assert images.relative_l2(ours, mitsuba) < 3 * combined
    red = ours[..., 0].sum() / mitsuba[..., 0].sum()
    assert abs(red - 1) < 0.02


def test_full_transport_on_the_tiny_case_trilinear():
    """The same in trilinear mode: the reference estimator (exact optical depth of the
    interpolated medium, free flight by its exact inversion, one-sample emission per
    segment) against Mitsuba's own trilinear grid filter (gridvolume) under its delta and
    ratio tracking."""
    case = open_case(smv_path("tiny_burner"))
    scene = scene_from_frame(case.read(4.0))
    position, target = framing_camera(case, 4.0)
    camera = Camera(tuple(position), tuple(target), fov_y_deg=40.0, width=32, height=32)
    ours, ours_noise, mitsuba, mitsuba_noise = both(scene, camera, 1024, 8192, interpolation="trilinear")
    combined = np.hypot(ours_noise, mitsuba_noise)
    assert combined < 0.03
    assert images.relative_l2(ours, mitsuba) < 3 * combined
    red = ours[..., 0].sum() / mitsuba[..., 0].sum()
    assert abs(red - 1) < 0.02


def test_emission_through_thick_smoke_and_obstructions_on_the_sample_case():
    """room_fire_small at t = 12 s from inside the hot layer (extinction 15/m at the lens,
    the flame behind thick smoke, walls and the couch in view): the emission term alone
    (max_depth 1), which the native core integrates exactly and Mitsuba by ratio tracking."""
    scene = scene_from_frame(open_case(smv_path("room_fire_small")).read(12.0))
    camera = Camera(width=40, height=40, **IN_SMOKE_CAMERA)
    ours, ours_noise, mitsuba, mitsuba_noise = both(scene, camera, 1024, 16384, max_depth=1)
    combined = np.hypot(ours_noise, mitsuba_noise)
    assert ours_noise < 0.02  # the emission integral is exact; only the pixel position is random
    assert mitsuba_noise < 0.1
    assert images.relative_l2(ours, mitsuba) < 3 * combined
    red = ours[..., 0].sum() / mitsuba[..., 0].sum()
    assert abs(red - 1) < 3 * combined


def test_full_transport_on_the_sample_case():
    """room_fire_small at t = 12 s from the demo's camera (under the hot layer, the flame
    in view): every scattering order."""
    scene = scene_from_frame(open_case(smv_path("room_fire_small")).read(12.0))
    camera = Camera(width=32, height=32, **DEFAULT_CAMERA)
    ours, ours_noise, mitsuba, mitsuba_noise = both(scene, camera, 512, 8192)
    combined = np.hypot(ours_noise, mitsuba_noise)
    assert combined < 0.05
    assert images.relative_l2(ours, mitsuba) < 3 * combined
    red = ours[..., 0].sum() / mitsuba[..., 0].sum()
    assert abs(red - 1) < 3 * combined
