"""The marcher's Python face: settings by name, progress and cancel between passes."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from conftest import smv_path

from firesmoke_addon import core
from firesmoke_addon.fds import open_case
from firesmoke_addon.render.marcher import SETTINGS, Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame


@pytest.fixture(scope="module")
def scene():
    return scene_from_frame(open_case(smv_path("tiny_burner")).read(3.0))


CAMERA = Camera((0.5, 1.6, 0.6), (0.5, 0.5, 0.5), 50.0, 12, 10)


def test_progress_and_cancel_keep_what_was_rendered(scene):
    calls = []
    m = Marcher(scene, CAMERA)
    done = m.render(10, samples_per_pass=2, progress=lambda d, t: calls.append((d, t)),
                    cancel=lambda: len(calls) >= 2)
    assert done == 4 and calls == [(2, 10), (4, 10)]
    partial = m.image()
    full = Marcher(scene, CAMERA)
    full.render(4, samples_per_pass=4)
    np.testing.assert_array_equal(partial, full.image())  # the same 4 samples, however split


@pytest.mark.parametrize("mode", ["thesis", "reference"])
def test_adaptive_samples_continue_each_pixels_sequence(scene, mode):
    """Pixels given k more samples read exactly what a uniform render of that many does
    (the same sample indices), the others keep what they had; a zero-sample pixel reads 0."""
    uniform = {}
    for spp in (2, 7):
        m = Marcher(scene, CAMERA, mode=mode)
        m.render(spp, samples_per_pass=spp)
        uniform[spp] = m.image()
    extra = np.zeros((CAMERA.height, CAMERA.width), np.int32)
    extra[::2, 1::3] = 5
    m = Marcher(scene, CAMERA, mode=mode)
    m.render(2)
    assert m.render_pixels(extra, samples_per_pass=2) == 2  # the fewest any pixel has
    more = extra > 0
    np.testing.assert_array_equal(m.image()[more], uniform[7][more])
    np.testing.assert_array_equal(m.image()[~more], uniform[2][~more])
    assert not np.array_equal(uniform[7][more], uniform[2][more])  # the comparison can tell them apart
    fresh = Marcher(scene, CAMERA, mode=mode)
    assert not fresh.pixel_seconds().any()
    fresh.render_pixels(extra)
    assert np.all(fresh.image()[~more] == 0) and np.all(fresh.image()[more][:, 3] > 0)
    # the cost map: time only where samples were taken, and it only grows
    seconds = fresh.pixel_seconds()
    assert np.all(seconds[~more] == 0) and np.all(seconds[more] > 0)
    fresh.render(1)
    assert np.all(fresh.pixel_seconds() > 0) and np.all(fresh.pixel_seconds() >= seconds)


def test_adaptive_samples_reject_bad_maps(scene):
    m = Marcher(scene, CAMERA)
    ok = np.ones((CAMERA.height, CAMERA.width), np.int32)
    with pytest.raises(ValueError, match="shape"):
        m.render_pixels(ok.T)
    with pytest.raises(ValueError, match="non-negative integers"):
        m.render_pixels(-ok)
    with pytest.raises(ValueError, match="non-negative integers"):
        m.render_pixels(ok.astype(np.float32))
    core, handle = m._core, m._handle  # the native layer checks on its own, naming the pixel
    with pytest.raises(ValueError, match=r"samples_per_pixel\[0, 0\] = -1"):
        core.render_pixels(handle, -ok)
    with pytest.raises(TypeError, match="int32"):
        core.render_pixels(handle, ok.astype(np.float64))
    with pytest.raises(ValueError, match="size 10 on axis 1"):
        core.render_pixels(handle, np.ones((CAMERA.height, 10), np.int32))
    assert m.stats()["samples"] == 0


def test_every_setting_by_name(scene):
    enums = [spec for spec in core.settings().values() if spec.kind == "enum"]
    assert {spec.name for spec in enums} >= {"light_selection", "placement", "falloff", "combine", "mode"}
    for spec in enums:
        for value in spec.item_names:
            # thesis mode, where every enum changes something
            m = Marcher(scene, CAMERA, **{"mode": "thesis", spec.name: value, "ms_directions": 1})
            m.render(1)
            assert np.all(np.isfinite(m.image()))
    with pytest.raises(KeyError, match="unknown setting"):
        Marcher(scene, CAMERA, colour_temperature=3)
    with pytest.raises(ValueError, match="light_selection"):
        Marcher(scene, CAMERA, light_selection="nearest")
    assert all(spec.description for spec in core.settings().values())


@pytest.mark.parametrize("flame_albedo", [0.0, 0.5])
def test_volume_placement_matches_the_transfer_equation_for_a_thick_flame(flame_albedo):
    """A 2x2x2-voxel flame with extinction 40/m (optical depth 2.5 per voxel) in thin
    smoke: thesis-mode single scattering with the default volume placement against the
    reference estimator's single-scattering layer (max_depth 2), which integrates the
    emission through the voxels as the transfer equation has it. A point light at each
    voxel centre sees only the centre's transmittance and gives about half the light
    (Jensen's inequality), which this test also shows. 5% covers both renders' noise
    (about 1% each here) and the near-field cap left for neighbouring voxels. In nearest
    interpolation: the fire lights are voxels, and this flame's voxels are the medium's; in
    trilinear mode the medium around so thick and small a flame is smoothed while its lights
    stay voxels, and the thesis falls 16-21% short here (docs/theory.md, "Choosing the
    interpolation"; on room_fire_small the thesis is as close to the reference as in
    nearest mode)."""
    from firesmoke_addon.fds.grid import GridSpec
    from firesmoke_addon.optics.fire import point_lights
    from firesmoke_addon.render.scene import RenderScene

    n, d = (16, 16, 16), 1 / 16
    flame = (slice(7, 9),) * 3
    sigma_t = np.full(n, 2.0, np.float32)
    sigma_t[flame] = 40.0
    sigma_s = (0.5 * sigma_t).astype(np.float32)
    sigma_s[flame] = flame_albedo * 40.0
    emission = np.zeros(n + (3,), np.float32)
    emission[flame] = (1000.0, 400.0, 100.0)
    sc = RenderScene(GridSpec((0, 0, 0), (d,) * 3, n), sigma_t, sigma_s, emission, None, None,
                     point_lights(emission, (0, 0, 0), (d,) * 3))
    camera = Camera((0.5, -1.5, 0.5), (0.5, 0.5, 0.5), 40.0, 24, 24)

    def single(samples, mode="thesis", **settings):
        m = Marcher(sc, camera, mode=mode, interpolation="nearest", **settings)
        m.render(samples, samples_per_pass=256)
        return m.image("single")[..., :3].sum()

    reference = single(2048, mode="reference", max_depth=2)
    assert SETTINGS["placement"] == "volume"
    assert abs(single(256) / reference - 1) < 0.05
    assert single(64, placement="point") / reference < 0.7


def test_cancel_stops_a_pass_from_inside(scene):
    """A pass of 40 000 samples per pixel (about 30 s on one core): cancel() says no before
    the pass and yes when the binding asks it during the pass, so the pass stops after the
    pixels being rendered. Pixels keep all of the pass or none: the fewest is 0, most
    pixels have no time spent on them, the ones reached read a full pass's mean."""
    calls = []
    m = Marcher(scene, CAMERA, mode="reference")
    done = m.render(40000, samples_per_pass=40000, cancel=lambda: calls.append(1) or len(calls) > 1)
    assert done == 0 and len(calls) >= 2
    reached = m.pixel_seconds() > 0
    assert reached.mean() < 0.5
    assert np.all(m.image()[~reached] == 0)


def test_a_cancel_callback_that_raises_stops_the_pass_and_raises():
    core = pytest.importorskip("firesmoke_native._core")
    cam = {"position": (0.5, 0.5, -1.0), "forward": (0, 0, 1), "up": (0, 1, 0), "fov_y": 0.5, "width": 8, "height": 8}
    st = np.full((8, 8, 8), 1.0, np.float32)
    handle = core.create(st, sigma_s=st, camera=cam, settings={"mode": 1, "background": (1, 1, 1)})

    def cancel():
        raise KeyError("stop here")

    with pytest.raises(KeyError, match="stop here"):
        core.render_pass(handle, 1 << 20, cancel)
    with pytest.raises(TypeError, match="cancel must be a callable"):
        core.render_pass(handle, 1, 3)
    assert core.render_pass(handle, 2, None) >= 2  # the handle is usable again (not busy)


def test_settings_whose_cost_explodes_are_warned_before_the_render():
    """ms_directions^ms_depth shadow-ray walks per step: 64 directions at depth 16 (inside
    the UI's limits) ran for minutes; the defaults, single scattering and the reference
    estimator (which gathers every order by paths) say nothing."""
    from firesmoke_addon.render.marcher import COSTLY_WALKS_PER_STEP, cost_warning

    assert cost_warning({}) is None
    assert cost_warning({"ms_directions": 5, "ms_depth": 2, "mode": "thesis"}) is None  # the thesis's own
    assert cost_warning({"ms_directions": 64, "ms_depth": 16, "mode": "reference"}) is None
    assert cost_warning({"ms_directions": 64, "ms_depth": 16, "mode": "cache"}) is None  # the cache ignores them
    said = cost_warning({"ms_directions": 64, "ms_depth": 16, "mode": "thesis"})
    assert said and "ms_directions 64" in said and "minutes" in said
    assert cost_warning({"lights_per_step": COSTLY_WALKS_PER_STEP + 1, "mode": "thesis"})


COSTLIEST = {
    "multiple scattering": {"mode": "thesis", "ms_directions": 4096, "ms_depth": 16, "gradient_adaptive": True,
                            "adaptive_kw_m3": 1e-6, "adaptive_max": 4096, "step_m": 1e-6},
    "lights per step": {"mode": "thesis", "lights_per_step": 1 << 20, "light_selection": "monte_carlo",
                        "step_m": 1e-6},
    "every light": {"mode": "thesis", "light_selection": "all", "ms_directions": 4096, "ms_depth": 16,
                    "step_m": 1e-6},
    "voxel cache": {"mode": "thesis", "voxel_cache": True, "ms_directions": 4096, "ms_depth": 16,
                    "lights_per_step": 1 << 20},
    "reference": {"mode": "reference", "max_depth": 100000},
    "lighting cache": {"mode": "cache", "cache_photons": 1 << 30, "max_depth": 100000},
}


@pytest.mark.parametrize("costly", list(COSTLIEST), ids=list(COSTLIEST))
def test_cancel_stops_the_costliest_legal_render_at_once(scene, costly):
    """Issue 14's cancel test: each setting at the top of its legal range makes one camera
    sample last hours (ms_directions^ms_depth shadow-ray walks, 2^20 lights per step); the
    render is cancelled 0.2 s in and must return within 0.1 s of cancel's first yes (the
    binding asks every 0.05 s; the core then checks inside every costly loop), keeping
    only pixels whose samples all finished."""
    import time

    m = Marcher(scene, CAMERA, **COSTLIEST[costly])
    said_yes = []

    def cancel():
        if time.perf_counter() - started > 0.2:
            said_yes.append(said_yes[0] if said_yes else time.perf_counter())
        return bool(said_yes)

    started = time.perf_counter()
    done = m.render(100000, samples_per_pass=100000, cancel=cancel)
    returned = time.perf_counter()
    assert done == 0 and said_yes
    assert returned - said_yes[0] < 0.1, f"{costly}: returned {returned - said_yes[0]:.3f} s after cancel"
    reached = m.pixel_seconds() > 0
    assert np.all(m.image()[~reached] == 0) and np.isfinite(m.image()).all()
