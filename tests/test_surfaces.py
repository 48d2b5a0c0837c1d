"""Opaque surfaces in the native core: analytic answers, occlusion, the reference against
the thesis where they must agree, bad triangle arrays, and the volume-only images kept
bit for bit.

Tolerances: a lit point on a surface is pushed off it by fs_bvh_offset, 1e-5 (1 + |p|) m,
before its shadow rays leave, so an inverse-square answer at distance h moves by
2 x 1e-5 (1 + |p|) / h relative (about 3e-5 here): deterministic estimators are checked
at 1e-4. Monte-Carlo estimates are compared at 4 standard errors computed in the test
from independent seeds (a false failure once in 16 000 runs).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

core = pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from conftest import ROOT, smv_path

LAYERS = {name: i for i, name in enumerate(core.layers())}
CUBE = (8, 8, 8)
SPACING = (0.125, 0.125, 0.125)  # a 1 m cube from the origin


def camera(position=(0.5, 0.5, 2.0), forward=(0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0), fov=1e-3, width=1, height=1):
    return {"position": position, "forward": forward, "up": up, "fov_y": fov, "width": width, "height": height}


def square(size=100.0, z=0.0, centre=(0.5, 0.5)):
    """Two triangles: a horizontal square of side `size` (m) at height z."""
    a = size / 2
    x0, x1, y0, y1 = centre[0] - a, centre[0] + a, centre[1] - a, centre[1] + a
    return np.array([[[x0, y0, z], [x1, y0, z], [x1, y1, z]], [[x0, y0, z], [x1, y1, z], [x0, y1, z]]], np.float32)


def wall_x(x, size=100.0):
    """Two triangles: the plane x = const, a square of side `size` about the cube's centre."""
    a = size / 2
    return np.array([[[x, 0.5 - a, 0.5 - a], [x, 0.5 + a, 0.5 - a], [x, 0.5 + a, 0.5 + a]],
                     [[x, 0.5 - a, 0.5 - a], [x, 0.5 + a, 0.5 + a], [x, 0.5 - a, 0.5 + a]]], np.float32)


def lamp_row(kind, position, direction, intensity):
    return [kind, *position, *direction, intensity, intensity, intensity, 0.0, 0.0]


def render(sigma_t=None, triangles=None, albedo=0.5, samples=4, cam=None, **kw):
    """All layers of a render of the 1 m cube (empty unless sigma_t is given)."""
    sigma_t = np.zeros(CUBE, np.float32) if sigma_t is None else sigma_t
    if triangles is not None and "triangle_albedo" not in kw:
        kw["triangle_albedo"] = np.broadcast_to(np.float32(albedo), (len(triangles), 3)).copy()
    c = cam or camera()
    handle = core.create(sigma_t, spacing=kw.pop("spacing", SPACING), camera=c, triangles=triangles, **kw)
    core.render_pass(handle, samples)
    out = {}
    for name, index in LAYERS.items():
        img = np.zeros((c["height"], c["width"], 4), np.float32)
        core.read(handle, index, img)
        out[name] = img
    return out


def mean_and_error(values):
    values = np.asarray(values, float)
    return values.mean(axis=0), values.std(axis=0, ddof=1) / math.sqrt(len(values))


# ------------------------------------------------------------------ analytic lighting
@pytest.mark.parametrize("mode", [0, 1])
def test_point_lamp_over_a_diffuse_square(mode):
    """L = rho / pi x I / h^2 at the point under the lamp (Eq. S.1), in both modes; nothing
    else lights the scene, so the reference is deterministic here too (every continuation
    escapes into a black world)."""
    rho, intensity, h = 0.6, 10.0, 1.5
    lamps = np.array([lamp_row(0, (0.5, 0.5, h), (0, 0, -1), intensity)], np.float32)
    out = render(triangles=square(), albedo=rho, lamps=lamps, settings={"mode": mode}, samples=8)
    want = rho / math.pi * intensity / h**2
    np.testing.assert_allclose(out["surface"][0, 0, :3], want, rtol=1e-4)
    np.testing.assert_allclose(out["combined"][0, 0, :3], want, rtol=1e-4)
    assert out["combined"][0, 0, 3] == 1.0 and out["transmittance"][0, 0, 0] == 0.0
    assert out["depth"][0, 0, 0] == pytest.approx(2.0, rel=1e-6)


@pytest.mark.parametrize("mode", [0, 1])
def test_sun_over_a_diffuse_square(mode):
    """A sun of irradiance E at 60 degrees from the zenith: L = rho / pi x E cos 60."""
    rho, irradiance = 0.5, 4.0
    d = (math.sin(math.radians(60)), 0.0, -math.cos(math.radians(60)))
    lamps = np.array([lamp_row(2, (0, 0, 0), d, irradiance)], np.float32)
    out = render(triangles=square(), albedo=rho, lamps=lamps, settings={"mode": mode})
    np.testing.assert_allclose(out["surface"][0, 0, :3], rho / math.pi * irradiance * 0.5, rtol=1e-5)


@pytest.mark.parametrize("zenith_deg", [0.0, 75.0])
def test_sun_over_a_diffuse_square_lit_by_the_photons(zenith_deg):
    """Cache mode, where the floor's light is the photons' (Eq. C.5): the half-range flux
    towards the floor in the cell in front of it is the sun's irradiance E cos(zenith),
    whatever the angle, and the light the floor sends back up is not counted. The
    first-moment (P1) reconstruction it replaced read 0.75 of it overhead and 1.46x at 75
    degrees. Within 2% (2^20 photons; their noise over the cells the surface reads is
    below 1%)."""
    rho, irradiance = 0.5, 4.0
    zenith = math.radians(zenith_deg)
    d = (math.sin(zenith), 0.0, -math.cos(zenith))
    lamps = np.array([lamp_row(2, (0, 0, 0), d, irradiance)], np.float32)
    haze = np.full(CUBE, 1e-4, np.float32)  # (the cache is built where something scatters)
    out = render(haze, sigma_s=haze, triangles=square(), albedo=rho, lamps=lamps,
                 settings={"mode": 2, "cache_photons": 1 << 20})
    np.testing.assert_allclose(out["surface"][0, 0, :3], rho / math.pi * irradiance * math.cos(zenith), rtol=0.02)


@pytest.mark.parametrize("mode", [0, 1])
def test_area_lamp_is_a_cosine_emitter(mode):
    """An area lamp above the point, tilted 60 degrees: I0 cos 60 / h^2 reaches it; turned
    away (facing up) it gives nothing, one-sided."""
    rho, i0, h = 0.5, 8.0, 2.0
    tilt = (math.sin(math.radians(60)), 0.0, -math.cos(math.radians(60)))
    lamps = np.array([lamp_row(3, (0.5, 0.5, h), tilt, i0)], np.float32)
    cam = camera(position=(0.5, 0.5, 1.0))
    out = render(triangles=square(), albedo=rho, lamps=lamps, cam=cam, settings={"mode": mode})
    np.testing.assert_allclose(out["surface"][0, 0, :3], rho / math.pi * i0 * 0.5 / h**2, rtol=1e-4)
    away = np.array([lamp_row(3, (0.5, 0.5, h), (0, 0, 1), i0)], np.float32)
    assert not render(triangles=square(), lamps=away, cam=cam, settings={"mode": mode})["surface"][..., :3].any()


@pytest.mark.parametrize("mode", [0, 1])
def test_world_lights_a_diffuse_floor(mode):
    """A floor under a uniform sky of radiance L_b reflects rho L_b. Thesis: one cosine
    direction whose transmittance is 1, so exact; reference: every continuation escapes."""
    background = (1.0, 0.5, 0.25)
    out = render(triangles=square(), albedo=0.4, settings={"mode": mode, "background": background}, samples=16)
    np.testing.assert_allclose(out["combined"][0, 0, :3], 0.4 * np.array(background), rtol=1e-6)


@pytest.mark.parametrize("mode", [0, 1])
def test_world_through_a_slot_between_two_walls(mode):
    """The floor point at the bottom of an infinitely long slot of width w and depth d sees
    the sky in the angle 2 atan(w / 2d) across the slot; black walls, so the reflected
    radiance is rho L_b sin(atan(w / 2d)) (the cosine-weighted share of that wedge)."""
    w, d, rho = 0.5, 0.5, 0.8
    walls = np.concatenate([wall_x(0.5 - w / 2), wall_x(0.5 + w / 2)])
    walls[..., 2] = np.clip(walls[..., 2], 0.0, d)  # walls from the floor up to height d
    triangles = np.concatenate([square(), walls])
    albedo = np.concatenate([np.full((2, 3), rho), np.zeros((4, 3))]).astype(np.float32)
    values = []
    for seed in range(16):
        out = render(triangles=triangles, triangle_albedo=albedo, samples=512,
                     cam=camera(position=(0.5, 0.5, 0.3)),
                     settings={"mode": mode, "background": (1.0, 1.0, 1.0), "seed": seed})
        values.append(out["surface"][0, 0, 0])
    mean, sem = mean_and_error(values)
    want = rho * math.sin(math.atan(w / (2 * d)))
    assert abs(mean - want) < 4 * sem and sem < 0.02 * want


def test_world_lights_the_smoke_as_the_reference_does():
    """Thesis single scattering of a uniform sky (one phase-sampled direction per sample)
    against the reference's first order (max_depth 2: one collision, then the sky), on a
    scattering cube with g = 0.5: independent estimators of the same integral."""
    st = np.full(CUBE, 1.5, np.float32)
    ss = np.full(CUBE, 1.0, np.float32)
    cam = camera(position=(0.4, 0.6, -1.0), forward=(0.0, 0.0, 1.0))
    results = {}
    for mode, samples in ((0, 64), (1, 512)):
        values = [render(st, sigma_s=ss, cam=cam, samples=samples,
                         settings={"mode": mode, "g": 0.5, "max_depth": 2, "background": (1.0, 1.0, 1.0),
                                   "seed": seed})["single"][0, 0, 0] for seed in range(16)]
        results[mode] = mean_and_error(values)
    (a, ea), (b, eb) = results[0], results[1]
    assert a > 0.05 and abs(a - b) < 4 * math.hypot(ea, eb)


def test_triangles_that_nothing_hits_change_nothing():
    """A sheet behind the camera, which no ray reaches: the image is bit for bit the one
    without it (shadow rays test it, camera rays miss it; no random number is drawn)."""
    st = np.full(CUBE, 1.5, np.float32)
    lights = np.array([[0.5, 0.5, 0.5, 3.0, 2.0, 1.0, 0.06]], np.float32)
    kw = {"sigma_s": st * 0.5, "lights": lights, "cam": camera(fov=0.5, width=4, height=4,
                                                                 position=(0.5, 0.5, -1.0), forward=(0, 0, 1))}
    plain = render(st, **kw)["combined"]
    far = render(st, triangles=square(z=-50.0, size=1.0), **kw)["combined"]  # behind the camera, never hit
    np.testing.assert_array_equal(plain, far)


# ------------------------------------------------------------------ occlusion
def test_a_surface_in_front_of_the_flame_hides_it():
    """tiny_burner's flame seen through a black sheet between it and the camera: no
    emission, no smoke light, alpha 1; with the sheet 1 m further (behind the case) the
    flame is back."""
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.render.marcher import Camera, Marcher
    from firesmoke_addon.render.scene import Surfaces, scene_from_frame

    scene = scene_from_frame(open_case(smv_path("tiny_burner")).read(3.0))
    cam = Camera((0.5, 1.6, 0.6), (0.5, 0.5, 0.5), 50.0, 12, 10)
    sheet = lambda y: Surfaces(np.array([[[-5, y, -5], [5, y, -5], [5, y, 5]], [[-5, y, -5], [5, y, 5], [-5, y, 5]]],
                                        np.float32), np.zeros((2, 3), np.float32))
    for mode in ("thesis", "reference"):
        scene.surfaces = sheet(1.4)
        m = Marcher(scene, cam, mode=mode)
        m.render(2)
        assert not m.image("combined")[..., :3].any() and not m.image("emission")[..., :3].any()
        np.testing.assert_array_equal(m.image("combined")[..., 3], 1.0)
        scene.surfaces = sheet(-0.5)
        m = Marcher(scene, cam, mode=mode)
        m.render(2)
        assert m.image("emission")[..., :3].max() > 1.0
    scene.surfaces = None


@pytest.mark.parametrize("mode", [0, 1])
def test_a_surface_between_a_lamp_and_the_smoke_shadows_it(mode):
    """A point lamp over a scattering cube lights it (single and multiple scattering); a
    sheet between them leaves it dark, as the lamp is the only light."""
    st = np.full(CUBE, 2.0, np.float32)
    lamps = np.array([lamp_row(0, (0.5, 0.5, 2.0), (0, 0, -1), 50.0)], np.float32)
    cam = camera(position=(0.5, -1.0, 0.5), forward=(0, 1, 0), up=(0, 0, 1), fov=0.8, width=3, height=3)
    kw = {"sigma_s": st * 0.9, "lamps": lamps, "cam": cam, "settings": {"mode": mode, "ms_directions": 2}}
    lit = render(st, **kw)
    assert lit["single"][..., 0].min() > 1e-3
    shadowed = render(st, triangles=square(size=4.0, z=1.5), **kw)
    assert not shadowed["single"][..., :3].any() and not shadowed["multiple"][..., :3].any()
    assert not shadowed["combined"][..., :3].any()


@pytest.mark.parametrize("mode", [0, 1])
def test_a_wall_between_the_fire_and_the_smoke_shadows_it(mode):
    """Emitting voxels (x < 0.25) light scattering smoke (x > 0.5) seen along x = 0.75;
    a wall at x = 0.375 blocks every fire-light shadow ray (thesis), and the reference's
    next-event estimation and paths: nothing scattered reaches the camera."""
    st = np.zeros(CUBE, np.float32)
    ss = np.zeros(CUBE, np.float32)
    emission = np.zeros(CUBE + (3,), np.float32)
    st[:2], emission[:2] = 1.0, 20.0
    st[4:], ss[4:] = 2.0, 1.8
    lights = np.array([[(i + 0.5) / 8, (j + 0.5) / 8, (k + 0.5) / 8, 20 / 512, 20 / 512, 20 / 512, 0.06]
                       for i in range(2) for j in range(8) for k in range(8)], np.float32)
    cam = camera(position=(0.75, 0.5, -1.0), forward=(0, 0, 1), fov=0.2, width=2, height=2)
    kw = {"sigma_s": ss, "emission": emission, "lights": lights, "cam": cam, "samples": 16,
          "settings": {"mode": mode, "ms_directions": 2}}
    lit = render(st, **kw)
    assert lit["single"][..., 0].min() > 1e-3
    shadowed = render(st, triangles=wall_x(0.375), albedo=0.0, **kw)
    assert not shadowed["single"][..., :3].any() and not shadowed["multiple"][..., :3].any()


@pytest.mark.parametrize("tilt_deg", [0.0, 35.0])
def test_depth_is_the_distance_to_a_plane(tilt_deg):
    """Camera rays at several angles onto a plane through (0.5, 0.5, 0) with normal
    n = (sin t, 0, cos t): depth = n.(q - o) / n.d, where no sample hit it 1e10. The
    pixel spans 1e-4 rad, which moves the hit by t tan(incidence) 1e-4: rel 2e-4."""
    t = math.radians(tilt_deg)
    n = np.array([math.sin(t), 0.0, math.cos(t)])
    u, v = np.cross(n, [0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    q = np.array([0.5, 0.5, 0.0])
    corners = [q + 50 * (su * u + sv * v) for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    plane = np.array([corners[:3], [corners[0], corners[2], corners[3]]], np.float32)
    o = np.array([0.3, 0.4, 1.7])
    for d in ([0.0, 0.0, -1.0], [0.3, -0.2, -1.0], [-0.6, 0.4, -0.5]):
        d = np.array(d) / np.linalg.norm(d)
        out = render(triangles=plane, cam=camera(position=tuple(o), forward=tuple(d), fov=1e-4))
        assert out["depth"][0, 0, 0] == pytest.approx(n @ (q - o) / (n @ d), rel=2e-4)
        assert out["depth"][0, 0, 3] == 1.0
    up = render(triangles=plane, cam=camera(position=tuple(o), forward=(0.0, 0.0, 1.0)))
    assert up["depth"][0, 0, 0] == 1e10 and up["depth"][0, 0, 3] == 0.0


def test_bvh_finds_the_nearest_of_many_triangles():
    """300 random triangles: the depth along 150 random rays equals a brute-force
    Moller-Trumbore over all triangles in NumPy (an independent implementation)."""
    rng = np.random.default_rng(7)
    centres = rng.uniform(-2, 2, (300, 1, 3))
    triangles = (centres + rng.normal(0, 0.3, (300, 3, 3))).astype(np.float32)
    albedo = np.full((300, 3), 0.5, np.float32)
    tris = triangles.astype(float)
    hits = 0
    for _ in range(150):
        o = rng.uniform(-3, 3, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        e1, e2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        s = o - tris[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            bu = np.einsum("ij,ij->i", s, p) / det
            qv = np.cross(s, e1)
            bv = (qv @ d) / det
            tt = np.einsum("ij,ij->i", e2, qv) / det
        ok = (bu >= 0) & (bv >= 0) & (bu + bv <= 1) & (tt > 0)
        want = tt[ok].min() if ok.any() else 1e10
        hits += ok.any()
        handle = core.create(np.zeros((2, 2, 2), np.float32), camera=camera(position=tuple(o), forward=tuple(d),
                                                                            fov=1e-4),
                             triangles=triangles, triangle_albedo=albedo)
        core.render_pass(handle, 1)
        img = np.zeros((1, 1, 4), np.float32)
        core.read(handle, LAYERS["depth"], img)
        # the pixel spans 1e-4 rad, so the hit moves by up to t tan(incidence) 1e-4
        assert img[0, 0, 0] == pytest.approx(want, rel=2e-3)
    assert 30 < hits < 150  # both hits and misses were tested


def test_bvh_of_coincident_and_flat_triangles():
    """Cases the SAH cannot split: 500 copies of one triangle (centroids equal: median
    splits by index), and a one-triangle scene; the hit is found through any of them."""
    tri = np.array([[[0.0, 0.0, 0.3], [1.0, 0.0, 0.3], [0.0, 1.0, 0.3]]], np.float32)
    for triangles in (np.repeat(tri, 500, axis=0), tri):
        albedo = np.full((len(triangles), 3), 0.5, np.float32)
        handle = core.create(np.zeros((2, 2, 2), np.float32), camera=camera(position=(0.2, 0.2, 2.0)),
                             triangles=triangles, triangle_albedo=albedo)
        core.render_pass(handle, 1)
        img = np.zeros((1, 1, 4), np.float32)
        core.read(handle, LAYERS["depth"], img)
        assert img[0, 0, 0] == pytest.approx(1.7, rel=1e-4)


# ------------------------------------------------------------------ reference against thesis
def test_reference_direct_light_from_the_fire_on_a_floor_matches_the_thesis():
    """A floor under a block of emitting, absorbing voxels and beside a point lamp. With
    volume placement a fire light is a point uniform in its voxel, attenuated on its way,
    which is the reference's emission integral over the same voxel in other variables
    (dy = r^2 dr dw): the two estimate the same direct light. max_depth 2 keeps the
    reference to the first bounce (the floor cannot see itself anyway)."""
    st = np.zeros(CUBE, np.float32)
    emission = np.zeros(CUBE + (3,), np.float32)
    st[2:6, 2:6, 4:6] = 3.0
    emission[2:6, 2:6, 4:6] = (40.0, 20.0, 8.0)
    from firesmoke_addon.optics.fire import point_lights

    lights = point_lights(emission, (0.0, 0.0, 0.0), SPACING)
    lamps = np.array([lamp_row(0, (1.5, 0.5, 1.0), (0, 0, -1), 0.5)], np.float32)
    cam = camera(position=(0.15, 0.2, 0.4))
    results = {}
    for mode, samples in ((0, 64), (1, 256)):
        values = [render(st, emission=emission, lights=lights, lamps=lamps, triangles=square(z=0.0), albedo=0.7,
                         cam=cam, samples=samples,
                         settings={"mode": mode, "max_depth": 2, "placement": 3, "light_selection": 4,
                                   "seed": seed})["surface"][0, 0, :3] for seed in range(16)]
        results[mode] = mean_and_error(np.array(values))
    for channel in range(3):
        a, ea = results[0][0][channel], results[0][1][channel]
        b, eb = results[1][0][channel], results[1][1][channel]
        assert a > 0.05 and abs(a - b) < 4 * math.hypot(ea, eb)


@pytest.mark.parametrize("lift_m, x_m", [(0.0, 0.2), (0.1, 0.2), (0.0, 0.4), (0.6, 0.4)])
def test_a_floor_near_the_flame_matches_the_reference(lift_m, x_m):
    """Emitting voxels (x in [0.25, 0.75]) at the bottom of the grid, the floor lift_m
    below it (0: the grid stands on it; 0.1: less than a voxel below; 0.6: far below, where
    voxel_at's clamping would put the floor point in the flame's voxel), seen at x_m
    beside the flame or under it (through it). The thesis
    lights a surface point from a voxel within one voxel of it by the two directions of
    Eq. S.6, others as point lights; unbiased for the voxel emitter, so it must agree with
    the reference's direct light within noise, and its noise must not be the spikes of
    point sampling (the standard error stays within 5% of the mean)."""
    st = np.zeros(CUBE, np.float32)
    emission = np.zeros(CUBE + (3,), np.float32)
    st[2:6, 2:6, 0:2] = 2.0
    emission[2:6, 2:6, 0:2] = (30.0, 15.0, 5.0)
    from firesmoke_addon.optics.fire import point_lights

    corner = (0.0, 0.0, lift_m)
    lights = point_lights(emission, corner, SPACING)
    cam = camera(position=(x_m, 0.45, lift_m + 0.6))  # looks down at (x_m, 0.45, 0)
    results = {}
    for mode, samples in ((0, 64), (1, 256)):
        values = [render(st, emission=emission, lights=lights, triangles=square(z=0.0), albedo=0.7, cam=cam,
                         min_corner=corner,
                         samples=samples, settings={"mode": mode, "max_depth": 2, "placement": 3,
                                                    "light_selection": 4, "seed": seed})["surface"][0, 0, :3]
                  for seed in range(16)]
        results[mode] = mean_and_error(np.array(values))
    (a, ea), (b, eb) = results[0], results[1]
    assert a[0] > 0.1 and np.all(np.abs(a - b) < 4 * np.hypot(ea, eb))
    assert np.all(ea < 0.05 * a)


def test_smoke_lit_by_a_wall_matches_the_reference():
    """A spot between a scattering cube and a wall (x = 1.2) shines on the wall only (the
    smoke is behind it): the smoke is lit by the wall alone. Thesis multiple scattering
    (directions that end on the wall take its direct light, Eq. S.1) against the
    reference's second order (max_depth 3: smoke, wall, the lamp by next-event
    estimation); with a black wall nothing at all."""
    st = np.full(CUBE, 1.0, np.float32)
    ss = np.full(CUBE, 0.9, np.float32)
    spot = [1, 1.05, 0.5, 0.5, 1.0, 0.0, 0.0, 50.0, 50.0, 50.0, math.cos(math.radians(45)),
            math.cos(math.radians(40))]
    lamps = np.array([spot], np.float32)
    cam = camera(position=(0.7, -1.0, 0.5), forward=(0.0, 1.0, 0.0), up=(0.0, 0.0, 1.0))
    results = {}
    for mode, samples in ((0, 16), (1, 8192)):
        values = []
        for seed in range(16):
            out = render(st, sigma_s=ss, lamps=lamps, triangles=wall_x(1.2), albedo=0.8, cam=cam, samples=samples,
                         settings={"mode": mode, "ms_directions": 16, "ms_depth": 2, "max_depth": 3, "seed": seed})
            assert out["single"][0, 0, 0] == 0.0  # the spot never reaches the smoke
            values.append(out["multiple"][0, 0, 0])
        results[mode] = mean_and_error(values)
    (a, ea), (b, eb) = results[0], results[1]
    assert a > 1e-3 and abs(a - b) < 4 * math.hypot(ea, eb) and ea < 0.05 * a
    black = render(st, sigma_s=ss, lamps=lamps, triangles=wall_x(1.2), albedo=0.0, cam=cam,
                   settings={"ms_directions": 16, "ms_depth": 2})
    assert not black["multiple"][..., :3].any()


# ------------------------------------------------------------------ bad input
GOOD = np.zeros((2, 3, 3), np.float32)
GOOD[:, 1, 0] = 1.0
GOOD[:, 2, 1] = 1.0


@pytest.mark.parametrize("triangles, albedo, error, message", [
    (GOOD.astype(np.float64), np.zeros((2, 3), np.float32), TypeError, "triangles must have dtype float32"),
    (np.ascontiguousarray(GOOD[:, :2]), np.zeros((2, 3), np.float32), ValueError,
     "triangles has size 2 on axis 1, expected 3"),
    (GOOD.reshape(2, 9), np.zeros((2, 3), np.float32), ValueError, "triangles must have 3 dimensions"),
    (np.asfortranarray(np.zeros((3, 3, 3), np.float32)), np.zeros((3, 3), np.float32), TypeError,
     "triangles must be a C-contiguous float32 array"),
    (np.where(np.arange(18).reshape(2, 3, 3) == 4, np.nan, GOOD).astype(np.float32), np.zeros((2, 3), np.float32),
     ValueError, "triangles holds a non-finite value (NaN or Inf) at flat index 4"),
    (GOOD, np.zeros((3, 3), np.float32), ValueError, "triangle_albedo has size 3 on axis 0, expected 2"),
    (GOOD, np.full((2, 3), 1.5, np.float32), ValueError, "triangle_albedo[0, 0] = 1.5 is outside [0, 1]"),
    (GOOD, np.full((2, 3), -0.1, np.float32), ValueError, "triangle_albedo[0, 0] = -0.1 is outside [0, 1]"),
    (GOOD, None, ValueError, "triangles need triangle_albedo"),
    (None, np.zeros((2, 3), np.float32), ValueError, "triangle_albedo was given without triangles"),
])
def test_bad_triangle_arrays_are_rejected(triangles, albedo, error, message):
    with pytest.raises(error, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
                       .replace("]", r"\]")):
        core.create(np.zeros((2, 2, 2), np.float32), camera=camera(), triangles=triangles, triangle_albedo=albedo)


def test_surfaces_record_checks_its_shapes():
    from firesmoke_addon.render.scene import Surfaces, box_surfaces

    with pytest.raises(ValueError, match=r"shape \(n, 3, 3\)"):
        Surfaces(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"albedo must have shape \(2, 3\)"):
        Surfaces(np.zeros((2, 3, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="xmin <= xmax"):
        box_surfaces([(1, 0, 0, 1, 0, 1)])


def test_box_surfaces_close_the_box():
    """12 triangles per box, covering its 6 faces: the area is the box's surface area and
    every edge is shared by exactly two triangles (a closed surface)."""
    from firesmoke_addon.render.scene import box_surfaces

    s = box_surfaces([(0, 1, 0, 2, 0, 3), (5, 6, 5, 6, 5, 6)], albedo=[(0.1, 0.2, 0.3), (0.4, 0.5, 0.6)])
    assert s.triangles.shape == (24, 3, 3) and s.albedo.shape == (24, 3)
    t = s.triangles.astype(float)
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    assert area[:12].sum() == pytest.approx(2 * (2 + 6 + 3)) and area[12:].sum() == pytest.approx(6)
    edges = {}
    for tri in map(tuple, t[:12].reshape(12, 3, 3).tolist()):
        for a in range(3):
            key = tuple(sorted([tuple(tri[a]), tuple(tri[(a + 1) % 3])]))
            edges[key] = edges.get(key, 0) + 1
    assert set(edges.values()) == {2}
    np.testing.assert_array_equal(s.albedo[12], np.float32([0.4, 0.5, 0.6]))


# ------------------------------------------------------------------ the volume-only core, unchanged
def test_without_triangles_images_are_those_before_surfaces():
    """tests/make_native_baseline.py recorded every layer in each estimator with the core
    before surfaces existed (commit 6920d53); the same renders now must match to round-off.
    They matched bit for bit until the one grid walker (fs_walk.h): it walks in double
    precision where emission-absorption rays and shadow rays walked in float32, and the
    emission integral is the double one everywhere, which moves every image by float32
    round-off, measured at most 3e-7 relative L2; 1e-6 allows for other compilers.
    The reference estimator's roulette now spares weak paths where the light is bright
    (fs_reference.c, roulette_survives): those paths go on where they ended, so their pixels
    differ (measured 64 and 52 of 3840 values, 0.05% and 0.25% relative L2); every other
    value must still match, and a change of the medium or the walker would move them all."""
    import make_native_baseline

    baseline = np.load(os.path.join(ROOT, "tests", "data", "native_baseline", "tiny_burner.npz"))
    images = make_native_baseline.render_all()
    assert set(images) == set(baseline.files)
    for name in baseline.files:
        a, b = images[name].astype(float), baseline[name].astype(float)
        if make_native_baseline.CONFIGS[name]["mode"] != "reference":
            assert np.linalg.norm(a - b) <= 1e-6 * np.linalg.norm(b), name
            continue
        same = np.abs(a - b) <= 1e-6 * np.abs(b).max()
        assert same.mean() >= 0.95, (name, same.mean())
        assert np.linalg.norm(a - b) <= 0.01 * np.linalg.norm(b), name


def test_marcher_layers_come_from_the_core():
    from firesmoke_addon.render import marcher

    assert marcher.LAYERS == core.layers() == ("combined", "transmittance", "emission", "single", "multiple",
                                               "surface", "depth")
