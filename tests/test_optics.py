"""Fire colour, emission and light preparation against colour-science, scipy and brute force."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from firesmoke_addon.optics import colour as fc
from firesmoke_addon.optics import fire, medium

colour = pytest.importorskip("colour")
CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]


def exact_uv(temperature_k):
    """The Planckian locus in CIE 1960 UCS from colour-science (Planck's law, 1 nm CMFs)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.array([np.ravel(colour.temperature.CCT_to_uv_Planck1900(float(t), CMFS))[:2]
                         for t in np.atleast_1d(temperature_k)])


def test_cie_table_is_colour_science():
    wl = np.asarray(fc.WAVELENGTHS_NM)
    np.testing.assert_array_equal(np.asarray(fc.XYZ_BAR), CMFS[wl])


def test_locus_approximation_against_the_exact_locus():
    """The thesis states a deviation of 9e-5 in CIE 1960 UCS for Eqs. 3.7-3.10. Measured
    here against colour-science over 1000-25000 K (2000 temperatures and the seams):
    median 4.6e-5, largest 3.9e-4 at 2624 K in Kang et al.'s 2222-4000 K cubic, and nearly
    as much (3.7e-4) where Kang's fit takes over at 1667 K; so the claim holds for the
    median, not the maximum (docs/theory.md). The test pins what was measured."""
    t = np.unique(np.concatenate([np.geomspace(1000, 25000, 2000), [1667.0, 2222.0, 4000.0]]))
    u, v = fc.xy_to_uv(*fc.locus_xy(t))
    duv = np.hypot(*(np.stack([u, v], axis=1) - exact_uv(t)).T)
    assert 4e-5 < np.median(duv) < 5e-5
    assert 3.8e-4 < duv.max() < 4e-4 and 2600 < t[np.argmax(duv)] < 2650
    assert duv[t < 1667].max() < 1.4e-4  # Krystek's part
    assert 3.6e-4 < duv[t == 1667.0][0] < 3.8e-4  # Kang's fit at its low end
    assert duv[t >= 4000].max() < 8e-5


def test_the_seam_at_1667_k_is_the_largest_jump():
    """Where Krystek's fit hands over to Kang et al.'s the locus jumps by 4.3e-4 in CIE 1960
    UCS (1.0e-4 off the exact locus just below, 3.7e-4 just above), against 3e-6 at
    2222 K and 3e-5 at 4000 K: the pieces do not join (docs/theory.md)."""
    jumps = {}
    for edge in (1667.0, 2222.0, 4000.0):
        u, v = fc.xy_to_uv(*fc.locus_xy(np.array([edge - 1e-6, edge])))
        jumps[edge] = float(np.hypot(u[1] - u[0], v[1] - v[0]))
    assert 4.2e-4 < jumps[1667.0] < 4.4e-4
    assert jumps[2222.0] < 1e-5 and jumps[4000.0] < 5e-5


def test_eq_3_10_as_printed_has_the_wrong_sign():
    """The thesis prints the 4000-25000 K polynomial for x with -2.1070379e6 / T^2; Kang et
    al. (colour-science's CCT_to_xy_Kang2002) and the exact locus say +. With the printed
    sign x is 0.1 off at 6500 K (0.04 to 0.26 over 4000-10000 K) and jumps by 0.26 at
    4000 K; with + (the code) it is within 1.5e-4 of the exact locus."""
    t = np.array([4000.0, 5000.0, 6500.0, 10000.0, 25000.0])
    printed = -3.0258469e9 / t**3 - 2.1070379e6 / t**2 + 0.2226347e3 / t + 0.240390
    kang = np.array([colour.temperature.CCT_to_xy_Kang2002(tt)[0] for tt in t[1:]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exact = np.array([colour.UCS_uv_to_xy(uv)[0] for uv in exact_uv(t)])
    x, _ = fc.kang_xy(t)
    np.testing.assert_allclose(x[1:], kang, atol=1e-9)
    np.testing.assert_allclose(x, exact, atol=1.5e-4)
    assert np.all(np.abs(printed[:-1] - exact[:-1]) > 0.04) and abs(printed[2] - exact[2]) > 0.09
    assert fc.kang_xy(np.array([3999.999]))[0][0] - printed[0] > 0.25


def test_planck_integration_against_the_exact_locus():
    t = np.geomspace(1000, 25000, 60)
    u, v = fc.xy_to_uv(*fc.planck_xy(t))
    duv = np.hypot(*(np.stack([u, v], axis=1) - exact_uv(t)).T)
    assert duv.max() < 1e-4  # 5 nm steps against colour-science's 1 nm


def test_kang_and_krystek_against_colour_science_formulas():
    # Away from the branch temperatures, where the thesis's intervals ([1667, 4000)) and
    # colour-science's ((.., 4000]) put the boundary value on different sides.
    t = np.array([1667.0, 2000.0, 3000.0, 3999.0, 4001.0, 6500.0, 20000.0])
    x, y = fc.kang_xy(t)
    want = np.array([colour.temperature.CCT_to_xy_Kang2002(tt) for tt in t])
    np.testing.assert_allclose(np.stack([x, y], 1), want, atol=1e-9)
    t = np.array([1000.0, 1300.0, 1666.0])
    u, v = fc.krystek_uv(t)
    want = np.array([np.ravel(colour.temperature.CCT_to_uv_Krystek1985(tt))[:2] for tt in t])
    np.testing.assert_allclose(np.stack([u, v], 1), want, atol=1e-12)


def test_thesis_eq_3_9_does_not_invert_eq_3_8():
    x, y = 0.5, 0.4
    u, v = fc.xy_to_uv(x, y)
    thesis_x = -6 * u * v / (4 * v * (4 * v - 2 - u * v))
    assert abs(thesis_x - x) > 0.1
    np.testing.assert_allclose(fc.uv_to_xy(u, v), (x, y), rtol=1e-12)


@pytest.mark.parametrize("edge", [1667.0, 2222.0, 4000.0])
def test_colour_branches_join(edge):
    """At the branch temperatures the two formulas differ by at most what they themselves
    differ from the exact locus there (the thesis's piecewise fit is not continuous)."""
    below, above = fc.locus_xy(np.array([edge - 1e-6, edge]))
    jump = np.hypot(below[1] - below[0], above[1] - above[0])
    exact = exact_uv([edge])[0]
    u, v = fc.xy_to_uv(below, above)
    err = np.hypot(u - exact[0], v - exact[1]).max()
    assert jump < 5e-4 and err < 4.5e-4


def test_colour_at_the_lit_threshold_and_unit_luminance():
    rgb = fc.locus_rgb(np.array([1000.0, 1500.0, 2500.0, 6500.0]))
    assert np.all(np.isfinite(rgb)) and np.all(rgb >= 0)
    np.testing.assert_allclose(rgb @ fire.LUMINANCE, 1.0, rtol=1e-12)  # clipped colours are rescaled
    assert rgb[0, 0] > rgb[0, 1] > rgb[0, 2]  # 1000 K is red
    # D65 lies 0.003 off the Planckian locus in uv, so 6504 K is only nearly white.
    np.testing.assert_allclose(fc.locus_rgb(6504.0), [1, 1, 1], atol=0.05)


def test_emission_power_rules():
    t = np.array([900.0, 1200.0, 1500.0, 700.0])
    q = np.array([500.0, 500.0, -3.0, 15.0])  # FDS writes small negative HRRPUV
    j = fire.emission_w_m3_sr(t, q, None, "hrrpuv")
    lum = j @ fire.LUMINANCE
    # HRRPUV power does not look at the temperature: 900 K burns as 1200 K does (in the floor's colour).
    np.testing.assert_allclose(lum[:2], 0.35 * 500e3 / (4 * np.pi), rtol=1e-6)
    assert lum[2] == 0  # negative HRRPUV emits nothing
    assert lum[3] == pytest.approx(0.35 * 15e3 * 0.5 / (4 * np.pi), rel=1e-6)  # halfway up the 10-20 kW/m3 ramp
    np.testing.assert_allclose(j[0] / lum[0], fire.fire_colour(np.array([fire.FLAME_COLOUR_FLOOR_K]))[0], rtol=1e-6)
    np.testing.assert_allclose(j[1] / lum[1], j[0] / lum[0], rtol=1e-6)  # 1200 K is under the floor too
    kappa = np.array([2.0, 2.0, 2.0, 2.0])
    j = fire.emission_w_m3_sr(t, q, kappa, "stefan_boltzmann")
    sb = 2.0 * 5.670374419e-8 * t**4 / np.pi
    lum = j @ fire.LUMINANCE
    assert lum[2] == pytest.approx(sb[2], rel=1e-6) and lum[1] == pytest.approx(sb[1], rel=1e-6)
    assert lum[0] == pytest.approx(0.5 * sb[0], rel=1e-6)  # halfway up the 800-1000 K fade
    assert lum[3] == 0  # warm smoke (its T^4 is infrared) stays dark


@pytest.mark.parametrize("power", ["hrrpuv", "stefan_boltzmann"])
def test_emission_is_continuous_in_the_data(power):
    """No voxel switches from dark to full emission: across each rule's threshold a 1%
    change of the data changes j by little (the thesis's hard 1000 K rule changes it from 0
    to everything)."""
    t = np.linspace(600.0, 1400.0, 4001)
    q = np.linspace(0.0, 60.0, 4001)
    kappa = np.full_like(t, 2.0)
    if power == "hrrpuv":
        j = fire.emission_w_m3_sr(np.full_like(q, 1200.0), q, None, power) @ fire.LUMINANCE
        scale = 0.35 * 60e3 / (4 * np.pi)
    else:
        j = fire.emission_w_m3_sr(t, np.zeros_like(t), kappa, power) @ fire.LUMINANCE
        scale = 2.0 * 5.670374419e-8 * 1400.0**4 / np.pi
    assert np.abs(np.diff(j)).max() < 2e-3 * scale  # steps of 1/4000 of the range: no jump
    assert j[0] == 0 and j[-1] == pytest.approx(scale, rel=1e-6)


def test_radiant_power_is_the_radiative_fraction_of_the_hrr():
    q = np.zeros((4, 4, 4))
    q[1:3, 1:3, 1:3] = 800.0  # kW/m3, eight voxels of 0.001 m3: 6.4 kW
    j = fire.emission_w_m3_sr(np.full(q.shape, 1300.0), q, None)
    assert fire.radiant_power_w(j, (0.1, 0.1, 0.1)) == pytest.approx(0.35 * 6.4e3, rel=1e-6)


def test_point_lights_carry_the_voxel_emission():
    em = np.zeros((3, 4, 5, 3), np.float32)
    em[1, 2, 3] = (10.0, 5.0, 1.0)
    lights = fire.point_lights(em, (1.0, 2.0, 3.0), (0.1, 0.2, 0.4))
    assert lights.shape == (1, 7)
    np.testing.assert_allclose(lights[0, :3], [1.15, 2.5, 4.4], rtol=1e-6)
    np.testing.assert_allclose(lights[0, 3:6], np.array([10.0, 5.0, 1.0]) * 0.1 * 0.2 * 0.4, rtol=1e-6)
    assert lights[0, 6] == pytest.approx(0.05)


def test_light_index_grids_against_brute_force():
    rng = np.random.default_rng(3)
    shape, lo, d = (6, 5, 4), (0.0, 0.0, 0.0), (0.1, 0.1, 0.1)
    lights = np.zeros((7, 7), np.float32)
    lights[:, :3] = rng.random((7, 3)) * 0.4
    lights[:, 3:6] = rng.random((7, 3)) * 10
    lights[:, 6] = 0.05
    closest = fire.light_index_grid(lights, shape, lo, d, "closest", chunk=3)
    strongest = fire.light_index_grid(lights, shape, lo, d, "strongest", chunk=3)
    for i, j, k in np.ndindex(shape):
        c = (np.array([i, j, k]) + 0.5) * 0.1
        d2 = ((lights[:, :3] - c) ** 2).sum(axis=1)
        assert closest[i, j, k] == np.argmin(d2)
        power = lights[:, 3:6] @ fire.LUMINANCE
        assert strongest[i, j, k] == np.argmax(power / np.maximum(d2, 0.05**2 / 3))
    assert np.all(fire.light_index_grid(lights[:0], shape, lo, d) == -1)


def test_hrrpuv_gradient_eq_3_13():
    h = np.zeros((5, 5, 5))
    h[3, 2, 2] = 600.0
    g = fire.hrrpuv_gradient(h)
    np.testing.assert_allclose(g[2, 2, 2], [100.0, 0.0, 0.0])  # (600 - 0) / 6 towards +x
    np.testing.assert_allclose(g[4, 2, 2], [-100.0, 0.0, 0.0])
    lin = np.fromfunction(lambda i, j, k: 10 * i + 20 * j + 30 * k, (5, 5, 5))
    np.testing.assert_allclose(fire.hrrpuv_gradient(lin)[2, 2, 2], np.array([20, 40, 60]) / 6)


def test_voxel_placement_is_stratified_with_half_jitter():
    p = fire.voxel_placement(10)
    assert p.shape == (1000, 3) and np.all(np.abs(p) <= 0.5)
    cells = np.floor((p + 0.5) * 10).astype(int)
    assert len({tuple(c) for c in cells}) == 1000  # one point per mini-voxel
    centres = (cells + 0.5) / 10 - 0.5
    assert np.abs(p - centres).max() <= 0.025 + 1e-7  # at most a quarter of a mini-voxel


def test_medium_models():
    ext = np.array([10.0, 10.0, 0.0], np.float32)
    absorption = np.array([3.0, 12.0, 0.0], np.float32)
    soot = np.array([1e-3, 1e-3, 0.0], np.float32)
    for model, want in (("soot", 0.25 * ext), ("thesis", [7.0, -2.0, 0.0]),  # the core clamps the negative
                        ("thesis_constant", [7.8, 7.8, 0.0])):
        st, ss = medium.coefficients(ext, absorption, soot, model)
        np.testing.assert_array_equal(st, ext)  # extinction is sigma_t in every model
        np.testing.assert_allclose(ss, want, rtol=1e-6)
    with pytest.raises(ValueError):
        medium.coefficients(ext, model="nonsense")
