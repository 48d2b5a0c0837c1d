"""The case exposure (firesmoke_addon/render/exposure.py): the axis views against the analytic
emission-absorption slab, the EV rule, and one exposure for a whole case."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.fds.grid import GridSpec
from firesmoke_addon.render import exposure
from firesmoke_addon.render.scene import RenderScene


def slab_scene(j_rgb, sigma_per_m, n=10, spacing_m=0.1) -> RenderScene:
    grid = GridSpec((0.0, 0.0, 0.0), (spacing_m,) * 3, (n, n, n))
    sigma = np.full(grid.shape, sigma_per_m, np.float32)
    emission = np.zeros(grid.shape + (3,), np.float32)
    emission[...] = j_rgb
    return RenderScene(grid, sigma, np.zeros_like(sigma), emission)


@pytest.mark.parametrize("sigma", [0.0, 0.5, 4.0, 40.0])
def test_axis_views_are_the_emission_absorption_integral(sigma):
    """Through a uniform cube of side D: L = j (1 - exp(-sigma D)) / sigma (j D if clear),
    in every one of the six views, the brightest channel."""
    scene = slab_scene((300.0, 100.0, 10.0), sigma)
    side = 1.0
    expected = 300.0 * (-math.expm1(-sigma * side) / sigma if sigma > 0 else side)
    maps = exposure.axis_radiance_maps(scene)
    assert len(maps) == 6
    for m in maps:
        np.testing.assert_allclose(m, expected, rtol=1e-5)


def test_axis_views_see_the_near_side_of_thick_smoke():
    """A hot voxel behind thick smoke is dimmed in the view from that side and not in the
    view from its own side."""
    scene = slab_scene((0.0, 0.0, 0.0), 0.0)
    scene.emission[9, 5, 5] = (1000.0, 500.0, 50.0)
    scene.sigma_t[:8] = 20.0  # 0.8 m of smoke at 20/m on the -x side: tau 16
    maps = exposure.axis_radiance_maps(scene)
    from_minus_x, from_plus_x = maps[0][5, 5], maps[1][5, 5]  # cumulated from i = 0, and from i = n - 1
    assert from_plus_x == pytest.approx(1000.0 * 0.1, rel=1e-6)
    assert from_minus_x == pytest.approx(100.0 * math.exp(-16.0), rel=1e-4)


def test_exposure_rule():
    assert exposure.exposure_ev(1000.0) == pytest.approx(math.log2(exposure.KEY / 1000.0))
    # No fire: a white diffuse surface under a lamp of irradiance E has radiance E / pi.
    assert exposure.exposure_ev(0.0, lamp_irradiance_w_m2=math.pi) == pytest.approx(math.log2(exposure.KEY))
    assert exposure.exposure_ev(0.0) == 0.0
    assert exposure.exposure_ev(float("nan")) == 0.0
    assert exposure.exposure_ev(1e300) == exposure.MIN_EV


@pytest.mark.parametrize("name", ["room_fire_small", "tiny_burner", "tiny_burner_fds5"])
def test_one_exposure_for_the_whole_case(name):
    """The case's reference radiance is of the order of its flame's (1e3-1e5 W/(m2 sr)),
    and it is one number for the run: the exposure from the first half of the frames and
    from all of them differ by less than a stop (the flame is steady after its start)."""
    case = open_case(smv_path(name))
    times = case.times("hrrpuv")
    level = exposure.case_reference_radiance(case, times)
    assert 1e3 < level < 1e6
    later = exposure.case_reference_radiance(case, times[len(times) // 2:])
    assert abs(exposure.exposure_ev(level) - exposure.exposure_ev(later)) < 1.0
