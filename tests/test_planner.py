"""The effect planner on crafted volumes where the right decision is known, and on a
real case against the image with every effect, for each preset."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from conftest import smv_path

from firesmoke_addon.fds.grid import GridSpec
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.planner import PRESETS, Planner, budget_rms, crop, visible_box
from firesmoke_addon.render.scene import Lamp, RenderScene

N = (16, 16, 16)
GRID = GridSpec((0.0, 0.0, 0.0), (1 / 16,) * 3, N)
CAMERA = Camera((0.5, -1.5, 0.5), (0.5, 0.5, 0.5), 40.0, 24, 24)
THESIS = {"mode": "thesis"}  # the decisions these tests check are the thesis mode's


def scene(sigma_t=2.0, albedo=0.3, fire=True, lamps=()):
    st = np.full(N, sigma_t, np.float32)
    emission = np.zeros(N + (3,), np.float32)
    lights = np.zeros((0, 7), np.float32)
    if fire:
        emission[7:9, 7:9, 2:5] = (4000.0, 1500.0, 300.0)
        lit = np.argwhere(emission.max(axis=-1) > 0)
        lights = np.zeros((len(lit), 7), np.float32)
        lights[:, :3] = (lit + 0.5) / 16
        lights[:, 3:6] = emission[tuple(lit.T)] / 16 ** 3
        lights[:, 6] = 0.5 / 16
    return RenderScene(GRID, st, (albedo * st).astype(np.float32), emission, None, None, lights, list(lamps))


def decided(plan, effect):
    return next(d for d in plan.decisions if d.effect == effect)


def render(sc, samples, **settings):
    m = Marcher(sc, CAMERA, **settings)
    m.render(samples, samples_per_pass=samples)
    return m.image()


def test_budget_presets_and_bad_values():
    assert budget_rms("final") == PRESETS["final"] and budget_rms(3) == 3.0 and budget_rms("1.5") == 1.5
    for bad in ("nonsense", -1, float("nan"), 300):
        with pytest.raises(ValueError):
            budget_rms(bad)


def test_no_hot_voxels_means_no_fire_no_emission_and_nothing_scattered():
    plan = Planner().plan(scene(fire=False), CAMERA, budget="final")
    assert decided(plan, "fire lights").decision == "none"
    assert decided(plan, "emission").decision == "off"
    assert decided(plan, "scattering").decision == "off"
    assert plan.settings["single_scattering"] is False and plan.settings["emission"] is False
    assert all(d.estimated_error == 0.0 for d in plan.decisions if d.effect != "samples")


def test_albedo_zero_turns_scattering_off_exactly():
    sc = scene(albedo=0.0)
    plan = Planner().plan(sc, CAMERA, budget="final")
    assert decided(plan, "scattering").decision == "off"
    # The emission-absorption image is the same with or without the scattering code.
    np.testing.assert_allclose(render(plan.scene, 4, **plan.settings)[..., :3], render(sc, 4)[..., :3], rtol=1e-5,
                               atol=1e-9)


def test_optically_thin_smoke_needs_no_multiple_scattering():
    plan = Planner().plan(scene(sigma_t=0.05), CAMERA, THESIS, budget="final")
    assert decided(plan, "multiple scattering").decision == "off"
    assert decided(plan, "multiple scattering").estimated_error < 0.5


def test_thick_bright_scattering_smoke_keeps_multiple_scattering():
    """Optical depth 40 across the box, albedo 0.95, fire inside: most light reaching the
    camera has scattered more than once."""
    plan = Planner().plan(scene(sigma_t=40.0, albedo=0.95), CAMERA, THESIS, budget="final")
    assert decided(plan, "multiple scattering").decision.startswith("on")
    assert plan.settings["mode"] == "reference"  # every order, unbiased
    assert decided(plan, "sub-volume").decision == "whole grid"
    assert all(d.effect not in ("step", "light selection") for d in plan.decisions)  # thesis-mode choices


def test_lamps_without_fire_keep_shadow_rays():
    lamp = Lamp("point", (50.0, 50.0, 50.0), (0.5, -0.5, 0.9))
    plan = Planner().plan(scene(fire=False, lamps=[lamp]), CAMERA, budget="final")
    assert decided(plan, "fire lights").decision == "none"
    assert decided(plan, "lamps").decision == "on"
    assert plan.settings.get("single_scattering", True) is not False
    assert decided(plan, "sub-volume").decision == "whole grid"  # a lamp may shine from outside


def test_smoke_in_a_corner_outside_the_view_is_cropped_away():
    """Smoke in the corner behind the camera's view is cut off; what the camera sees
    (emission and absorption here, deterministic) does not change."""
    sc = scene(sigma_t=0.0, albedo=0.0)
    sc.sigma_t[:3, :3, 12:] = 5.0  # the far top-left corner...
    narrow = Camera((0.5, -1.5, 0.3), (0.5, 0.5, 0.3), 10.0, 24, 24)  # ...is outside this narrow view
    box = visible_box(sc, narrow)
    assert box is not None and box[2].stop <= 12
    plan = Planner().plan(sc, narrow, THESIS, budget="final")
    assert decided(plan, "sub-volume").decision.startswith("cropped")
    full = Marcher(sc, narrow, single_scattering=False)
    full.render(2)
    cut = Marcher(crop(sc, box), narrow, single_scattering=False)
    cut.render(2)
    np.testing.assert_allclose(cut.image()[..., :3], full.image()[..., :3], rtol=1e-4, atol=1e-6)


def test_settings_with_a_seed_and_samples_are_taken_as_given():
    """The engine passes every setting, seed included: the planner's pilots set their own."""
    plan = Planner().plan(scene(), CAMERA, {"seed": 5, "threads": 1}, budget="preview", samples=7)
    assert plan.settings["seed"] == 5 and "samples" not in plan.settings and plan.samples >= 1


@pytest.mark.parametrize("samples", [1, 3, 200])
def test_a_budget_of_zero_renders_the_samples_asked_for(samples):
    """Budget 0 drops nothing and chooses nothing: the samples are the artist's (they were
    64 whatever was asked, because the engine never passed them)."""
    plan = Planner().plan(scene(), CAMERA, {"ms_directions": 2}, budget=0, samples=samples)
    assert plan.samples == samples and plan.settings["ms_directions"] == 2
    assert [d.effect for d in plan.decisions] == ["all"]
    with pytest.raises(ValueError, match="samples"):
        Planner().plan(scene(), CAMERA, budget=0)
    with pytest.raises(ValueError, match="samples"):
        Planner().plan(scene(), CAMERA, budget=0, samples=0)


def test_animation_frames_reuse_the_calibration():
    planner = Planner(refresh=3)
    sc = scene()
    first = planner.plan(sc, CAMERA, budget="preview")
    second = planner.plan(sc, CAMERA, budget="preview")
    assert "earlier frame" not in decided(first, "samples").reason
    assert "earlier frame" in decided(second, "samples").reason and second.samples == first.samples
    moved = planner.plan(sc, Camera((0.4, -1.5, 0.5), (0.5, 0.5, 0.5), 40.0, 24, 24), budget="preview")
    assert "earlier frame" not in decided(moved, "samples").reason


@pytest.fixture(scope="module")
def tiny_case():
    """tiny_burner at t = 3 s, 32x32, and its image with every effect (the reference
    estimator, every scattering order, 2048 spp: its own noise is RMS 0.1, well under
    the budgets)."""
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.render.scene import scene_from_frame

    sc = scene_from_frame(open_case(smv_path("tiny_burner")).read(3.0))
    cam = Camera((0.5, -1.2, 0.6), (0.5, 0.5, 0.5), 50.0, 32, 32)
    everything = Marcher(sc, cam, mode="reference")
    everything.render(2048, samples_per_pass=512)
    return sc, cam, everything.image()


@pytest.mark.parametrize("preset", ["preview", "final"])
def test_planned_image_stays_within_the_budget_on_a_real_case(preset, tiny_case):
    """The planned render against the image with every effect. The budget is an estimate
    from a pilot render, so the check allows 1.5x it."""
    sc, cam, ref = tiny_case
    plan = Planner().plan(sc, cam, budget=preset)
    m = Marcher(plan.scene, cam, **plan.settings)
    m.render(plan.samples, samples_per_pass=plan.samples)
    err = images.rms_255(m.image(), ref, images.auto_exposure(ref))
    assert err <= 1.5 * PRESETS[preset], (err, [d.as_dict() for d in plan.decisions])


def test_a_time_budget_caps_the_samples_and_states_the_noise_left():
    """The reference budget asks for many samples of the thick, bright volume; a time
    budget of a tenth of the planner's own estimate caps them near a tenth, and the
    samples decision says so with a larger estimated noise."""
    sc = scene(sigma_t=40.0, albedo=0.95)
    free = Planner().plan(sc, CAMERA, budget="reference")
    assert free.samples > 20
    capped = Planner().plan(sc, CAMERA, budget="reference", max_seconds=free.estimated_seconds / 10)
    assert capped.samples < free.samples / 5
    assert capped.estimated_seconds <= free.estimated_seconds / 5
    samples = decided(capped, "samples")
    assert "time budget" in samples.reason
    # The noise grows as (free / capped samples)^falloff, and the fitted fall-off is at least 0.2.
    assert samples.estimated_error > decided(free, "samples").estimated_error * (free.samples / capped.samples) ** 0.19
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            Planner().plan(sc, CAMERA, budget="final", max_seconds=bad)


def test_the_step_is_one_voxel_and_absent_without_scattering():
    plan = Planner().plan(scene(sigma_t=0.05), CAMERA, {**THESIS, "step_m": 0.3}, budget="final")
    assert plan.settings.get("mode", "thesis") == "thesis"
    assert plan.settings["step_m"] == pytest.approx(1 / 16)
    assert decided(plan, "step").estimated_error == 0.0
    cold = Planner().plan(scene(fire=False), CAMERA, THESIS, budget="final")
    assert all(d.effect != "step" for d in cold.decisions)


def test_the_noise_model_inverts_and_never_goes_below_the_pilot():
    """samples_for and noise_at are inverses along the fitted fall-off; below the pilot's
    least samples the fit is not measured, so it asks for no fewer."""
    from firesmoke_addon.render.planner import NOISE_SAMPLES, NoiseModel

    heavy = NoiseModel(noise=8.0, falloff=0.25, setup_s=0.0, seconds_per_sample_pixel=1e-6)
    assert heavy.samples_for(heavy.noise_at(3000)) == pytest.approx(3000)
    # Halving the noise costs 2^(1/falloff) times the samples: 16 at 0.25, 4 at 0.5.
    assert heavy.samples_for(2.0) / heavy.samples_for(4.0) == pytest.approx(16.0)
    assert heavy.samples_for(100.0) == NOISE_SAMPLES[0]
    assert NoiseModel(0.0, 0.5, 0.0, 1e-6).samples_for(1.0) == 1.0


def test_smoke_behind_an_opaque_wall_is_cropped_away_and_a_door_lets_it_back():
    """A wall across the box at y = 8/16 hides the smoke behind it: the box stops at the
    wall and the image (emission and absorption: deterministic) does not change. A
    one-voxel door in the wall makes the smoke behind it visible again."""
    sc = scene(sigma_t=0.5, albedo=0.0, fire=False)
    sc.emission[4:12, 3:6, 4:12] = (50.0, 20.0, 5.0)
    solid = np.zeros(N, np.float32)
    solid[:, 8, :] = 1.0
    sc.solid = solid
    box = visible_box(sc, CAMERA)
    assert box is not None and box[1].stop <= 10  # the wall (index 8) and a voxel of margin
    full = Marcher(sc, CAMERA, single_scattering=False)
    full.render(2)
    cut = Marcher(crop(sc, box), CAMERA, single_scattering=False)
    cut.render(2)
    np.testing.assert_allclose(cut.image()[..., :3], full.image()[..., :3], rtol=1e-4, atol=1e-6)
    door = solid.copy()
    door[8, 8, 8] = 0.0
    sc.solid = door
    assert visible_box(sc, CAMERA) is None or visible_box(sc, CAMERA)[1].stop > 12


@pytest.mark.parametrize("preset", ["preview", "final"])
def test_the_lighting_cache_is_planned_with_its_measured_error(preset, tiny_case):
    """With mode "cache" the planner keeps every order in the cache, states the error the
    pilot measures against the reference estimator, keeps the whole grid, and the planned
    render stays within the budget against the image with every effect (1.5x, as above)."""
    sc, cam, ref = tiny_case
    plan = Planner().plan(sc, cam, {"mode": "cache"}, budget=preset)
    scattering = decided(plan, "scattering")
    assert scattering.decision == "lighting cache, every order" and scattering.estimated_error > 0
    assert plan.settings["mode"] == "cache" and decided(plan, "sub-volume").decision == "whole grid"
    m = Marcher(plan.scene, cam, **plan.settings)
    m.render(plan.samples, samples_per_pass=plan.samples)
    err = images.rms_255(m.image(), ref, images.auto_exposure(ref))
    assert err <= 1.5 * PRESETS[preset], (err, [d.as_dict() for d in plan.decisions])


@pytest.mark.parametrize("photons", [8, 64])
def test_a_cache_of_too_few_photons_takes_more_or_is_corrected_to_the_reference(photons, tiny_case):
    """A cache of 64 photons is far from the light, mostly by its photons' frozen noise:
    the planner takes more (at most 16x; measured 4x), the pilot puts those within the
    budget, and the plan keeps the cache with them, no more (cache_noise 0; measured RMS 0.55
    from the image with every effect, 16 spp). A cache of 8 photons is too far even at 16x: the planner switches
    to the cache corrected by the reference estimator (unbiased). Either planned render
    meets the budget (1.5x, as above)."""
    from firesmoke_addon.render import planner

    sc, cam, ref = tiny_case
    plan = Planner().plan(sc, cam, {"mode": "cache", "cache_photons": photons}, budget="final")
    scattering = decided(plan, "scattering")
    if photons == 8:
        assert scattering.decision.startswith("lighting cache corrected"), scattering.as_dict()
        assert plan.settings["mode"] == "cache_unbiased" and plan.settings["cache_photons"] == photons
    else:
        assert scattering.decision == "lighting cache, every order", scattering.as_dict()
        assert plan.settings["mode"] == "cache" and photons < plan.settings["cache_photons"] <= planner.CACHE_GROWTH * photons
        assert plan.settings["cache_noise"] == 0.0
    m = Marcher(plan.scene, cam, **plan.settings)
    m.render(plan.samples, samples_per_pass=plan.samples)
    err = images.rms_255(m.image(), ref, images.auto_exposure(ref))
    assert err <= 1.5 * PRESETS["final"], (err, [d.as_dict() for d in plan.decisions])


def test_a_cache_too_biased_at_its_cells_but_not_when_cut_finer_is_refined(tiny_case, monkeypatch):
    """The decision alone, with the pilot's measure replaced: a cache whose error is above
    half the budget with the grid's cells and within it with the cells at the fire cut
    finer is planned refined (not corrected to the reference), at the cheapest cut that is
    within it; above it at every cut, the unbiased mode, as above. The measure itself is
    tested above and in test_cache.py."""
    from firesmoke_addon.render import planner

    sc, cam, _ = tiny_case
    measured = []
    within_from = None  # the least cut whose error is within the budget (None: none is)

    def cache_error(scene, pilot, settings, exposure, within=None, most=None):
        measured.append(settings["cache_refine"])
        within = within_from is not None and settings["cache_refine"] >= within_from
        # no frozen noise: no more photons
        return planner.CacheError(0.0, 0.0, 0.0, 0.0) if within else planner.CacheError(1e6, 0.0, 0.0, 0.0)

    monkeypatch.setattr(planner, "_cache_error", cache_error)
    assert planner.CACHE_REFINE_TRY == tuple(sorted(planner.CACHE_REFINE_TRY)), "the cheaper cut is tried first"
    for within_from in planner.CACHE_REFINE_TRY:
        measured.clear()
        plan = Planner().plan(sc, cam, {"mode": "cache"}, budget="final")
        tried = [1, *(r for r in planner.CACHE_REFINE_TRY if r <= within_from)]
        assert measured == tried, "every cut up to the first within the budget, no further"
        assert plan.settings["mode"] == "cache" and plan.settings["cache_refine"] == within_from
        assert decided(plan, "scattering").decision.endswith(f"cut {within_from}x{within_from}x{within_from}")
    within_from = None
    measured.clear()
    plan = Planner().plan(sc, cam, {"mode": "cache"}, budget="final")
    assert measured == [1, *planner.CACHE_REFINE_TRY]
    assert plan.settings["mode"] == "cache_unbiased" and plan.settings["cache_refine"] == 1



def test_a_cache_whose_error_is_its_photons_noise_takes_more_photons_first(tiny_case, monkeypatch):
    """The decision alone, with the pilot's measure replaced by a cache whose error is a
    bias of its cells plus the photons' frozen noise (falling as 1 / sqrt(photons)): the plan
    takes the fewest more photons (a power of 2, at most CACHE_GROWTH x) whose predicted error
    is within half the budget, after a pilot at those photons says so, before any cut; where
    no growth is predicted to be enough (the frozen noise too large, or the bias alone over
    half), none is measured and the cuts are tried at the photons asked for; where the pilot
    at the grown photons does not bear the prediction out, it predicts again from there (up
    to 16x in all), then the cuts, each with its own growth; with none within, the unbiased
    mode with the photons as asked."""
    from firesmoke_addon.render import planner

    sc, cam, _ = tiny_case
    asked = 1 << 16
    half = 0.5 * planner.PRESETS["final"]
    measured = []

    def patch(bias, frozen_at_asked, falls=True):
        def cache_error(scene, pilot, settings, exposure, within=None, most=None):
            photons = settings["cache_photons"]
            measured.append((photons // asked, settings["cache_refine"]))
            frozen = frozen_at_asked * math.sqrt(asked / photons) if falls else frozen_at_asked
            return planner.CacheError(bias ** 2 + frozen ** 2, 0.0, 0.0, frozen)
        monkeypatch.setattr(planner, "_cache_error", cache_error)

    def plan():
        measured.clear()
        return Planner().plan(sc, cam, {"mode": "cache", "cache_photons": asked}, budget="final")

    cuts = planner.CACHE_REFINE_TRY
    patch(0.5 * half, 1.5 * half)  # 4x the photons: 0.5^2 + 0.75^2 < 1
    p = plan()
    assert measured == [(1, 1), (4, 1)]
    assert p.settings["mode"] == "cache" and p.settings["cache_photons"] == 4 * asked
    assert p.settings["cache_noise"] == 0.0  # the render builds the photons measured, no more
    assert p.settings["cache_refine"] == 1 and "4x" in decided(p, "scattering").reason

    patch(0.5 * half, 50 * half)  # beyond the render's growth: nothing built
    p = plan()
    assert measured == [(1, 1), *((1, r) for r in cuts)]
    assert p.settings["mode"] == "cache_unbiased" and p.settings["cache_photons"] == asked

    patch(1.2 * half, 0.3 * half)  # a bias no photons lower
    p = plan()
    assert measured == [(1, 1), *((1, r) for r in cuts)]
    assert p.settings["mode"] == "cache_unbiased" and p.settings["cache_photons"] == asked

    patch(0.5 * half, 1.5 * half, falls=False)  # the grown cache is no better than predicted
    p = plan()
    assert measured == [(g, r) for r in (1, *cuts) for g in (1, 4, 16)]  # predicted again, up to 16x
    assert p.settings["mode"] == "cache_unbiased" and p.settings["cache_photons"] == asked


def test_a_pilot_that_cannot_decide_is_undecided_and_measures_more_photons(tiny_case, monkeypatch):
    """CacheError.undecided: no growth's bound is within, yet the estimate less its two
    standard errors at the most growth is. Then the pilot takes more samples, and if at its
    most it still cannot decide, the plan measures the cache at FROZEN_TRY_GROWTH x the
    photons rather than predicting from one draw of their frozen noise (on room_fire_small
    with its walls at 2^16 photons: squared 6.3 +- 0.7, frozen 2.1, so 16x was predicted at
    2.1 +- 0.7 for a budget of 2.25; at 2^18 the pilot measured 1.8, and 2^19 was within)."""
    from firesmoke_addon.render import planner

    E = planner.CacheError
    within = 1.5
    assert not E(1.0, 0.1, 0.0, 0.5).undecided(within)  # within as it is
    assert not E(100.0, 1.0, 0.0, 1.0).undecided(within)  # far above at any growth
    assert E(6.3, 0.71, 0.0, 2.11).undecided(within)  # the walls' pilot: 2.13 +- 1.43 at 16x
    assert not E(6.3, 0.71, 0.0, 2.11).undecided(within, most=1)  # no growth left to decide on
    biased = E(4.0, 0.1, 0.0, 1.0)  # a bias no growth lowers enough, measured closely: 3.06 +- 0.2 at 16x
    assert biased.growth_within(within) is None and not biased.undecided(within)
    assert E(3.0, 0.1, 0.0, 1.0).undecided(within)  # 2.06 +- 0.2 at 16x against 2.25: either way

    sc, cam, _ = tiny_case
    asked, half = 1 << 16, 0.5 * planner.PRESETS["final"]
    measured = []

    def cache_error(scene, pilot, settings, exposure, within=None, most=None):
        # at the photons asked for: undecided (the bound over half the budget at any growth,
        # the estimate under it); at 4x: within half the budget
        photons = settings["cache_photons"]
        measured.append(photons // asked)
        if photons == asked:
            return E(1.2 * half**2, 0.4 * half**2, 0.0, 1.0 * half)
        return E(0.5 * half**2, 0.0, 0.0, 0.5 * half)

    monkeypatch.setattr(planner, "_cache_error", cache_error)
    assert cache_error(None, None, {"cache_photons": asked}, 1.0).undecided(half)
    measured.clear()
    p = Planner().plan(sc, cam, {"mode": "cache", "cache_photons": asked}, budget="final")
    assert measured == [1, planner.FROZEN_TRY_GROWTH]
    assert p.settings["mode"] == "cache" and p.settings["cache_photons"] == planner.FROZEN_TRY_GROWTH * asked


def test_the_caches_frozen_noise_is_measured_by_the_cache_itself(demo_view):
    """frozen_noise (the planner's) from the cache's own noise measurement, ray by ray,
    against the difference of two caches from other photons read by 256 spp (over sqrt 2;
    the camera's own noise there is about 0.1) on the demo's view: within 30% (one draw
    over the 32 x 32 rays; measured 0.39-0.51 against 0.36-0.43 at 2^16 photons, and with
    the photons' random streams before their Sobol' points 0.56-0.66 against 0.65), and 4x
    the photons about halve it (0.20-0.24 at 2^18)."""
    from firesmoke_addon.render import planner

    sc, cam = demo_view
    probe = Marcher(sc, cam, mode="reference")
    probe.render(4, samples_per_pass=4)
    exposure = images.auto_exposure(probe.image())
    reported = {}
    for photons in (1 << 16, 1 << 18):
        caches = [Marcher(sc, cam, mode="cache", cache_noise=0.0, cache_photons=photons, seed=seed) for seed in (1, 2)]
        for m in caches:
            m.render(256, samples_per_pass=256)
        a, b = (m.image() for m in caches)
        two_caches = float(np.sqrt(np.mean((images.srgb8_slope(a, exposure) * (a - b)[..., :3]) ** 2) / 2))
        reported[photons] = planner.frozen_noise(caches[0].cache_probes(), exposure)
        assert abs(reported[photons] / two_caches - 1) < 0.3, (photons, reported[photons], two_caches)
    assert 0.35 < reported[1 << 18] / reported[1 << 16] < 0.7, reported


@pytest.fixture(scope="module")
def demo_view():
    """room_fire_small at 12 s from the demo's camera, at the size of the planner's pilot."""
    from firesmoke_addon.demo import DEFAULT_CAMERA
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.render.scene import scene_from_frame

    sc = scene_from_frame(open_case(smv_path("room_fire_small")).read(12.0))
    return sc, Camera(width=48, height=48, **DEFAULT_CAMERA)


def test_srgb8_slope_is_the_derivative_of_the_encoding():
    """Central differences of to_srgb8 on both sides of the linear toe and of the clip."""
    x = np.array([[[1e-4, 2e-3, 0.02], [0.2, 0.6, 0.95]], [[1.5, 5e-5, 0.3], [4e-3, 0.5, 0.9]]])
    exposure, h = 0.8, 1e-7
    numeric = (images.to_srgb8(x + h, exposure) - images.to_srgb8(x - h, exposure)) / (2 * h)
    assert np.allclose(images.srgb8_slope(x, exposure), numeric, rtol=1e-5), (images.srgb8_slope(x, exposure), numeric)
    assert images.srgb8_slope(x, exposure)[1, 0, 0] == 0.0  # clipped: a small change does not show


def test_the_caches_bias_is_bounded_without_the_pilots_noise(demo_view):
    """The cache's error as the planner measures it, on the demo's view: the bound from its
    pilot samples holds the bias that 16x the samples measure (the squared mean difference
    less the squared half difference, over its standard error), yet lies below the pilot's
    raw RMS difference, which counts the correction's noise as bias (the planner's measure
    before: RMS 2.2 at 4 spp against a bias of 0.5, so a budget of 2 got the unbiased mode
    at 71 spp instead of the cache)."""
    from firesmoke_addon.render import planner

    sc, cam = demo_view
    probe = Marcher(sc, cam, mode="reference")
    probe.render(4, samples_per_pass=4)
    exposure = images.auto_exposure(probe.image())
    settings = {"mode": "cache"}
    bound = planner._cache_error(sc, cam, settings, exposure).bound()

    samples = 16 * planner.CACHE_PILOT_SAMPLES
    pair = [Marcher(sc, cam, mode=mode, cache_noise=0.0, seed=5) for mode in ("cache", "cache_unbiased")]
    first = []
    for m in pair:
        m.render(samples // 2, samples_per_pass=samples // 2)
        first.append(m.image())
        m.render(samples // 2, samples_per_pass=samples // 2)
    both = [m.image() for m in pair]
    slope = images.srgb8_slope(both[0], exposure)
    difference = slope * (both[1] - both[0])[..., :3]
    halves = slope * (2.0 * (first[1] - first[0]) - (both[1] - both[0]))[..., :3] / 2.0  # (h1 - h2) / 2
    x = (difference ** 2 - halves ** 2).ravel()
    bias = np.sqrt(max(x.mean(), 0.0))
    bias_low = np.sqrt(max(x.mean() - 2 * x.std() / np.sqrt(x.size), 0.0))
    assert bias > 0.1, bias  # there is a bias to bound (measured 0.46)
    assert bound >= bias_low, (bound, bias, bias_low)

    raw = [Marcher(sc, cam, mode=mode, cache_noise=0.0) for mode in ("cache", "cache_unbiased")]
    for m in raw:
        m.render(planner.CACHE_PILOT_SAMPLES, samples_per_pass=planner.CACHE_PILOT_SAMPLES)
    raw_rms = images.rms_255(raw[1].image(), raw[0].image(), exposure)
    assert bound < raw_rms, (bound, raw_rms)  # measured 0.74 against 1.7
    assert bound < 2.5 * bias, (bound, bias)  # measured 0.74 against 0.43


def test_the_caches_noise_model_is_one_caches_and_predicts_its_noise(demo_view):
    """In cache mode the pilots render two passes over one cache at NOISE_SAMPLES_CACHE
    (the noise that more samples lower; two seeds would be two caches, whose photons'
    difference does not fall); the noise it predicts at 64 spp is that of a 64-spp image of
    the same cache against 16x the samples (the first 64 are shared: 0.97x the noise), within
    a factor of 2 either way."""
    from firesmoke_addon.render import planner

    sc, cam = demo_view
    model = planner._noise_model(sc, cam, {**planner.core.defaults(), "mode": "cache"})
    assert model.samples == planner.NOISE_SAMPLES_CACHE
    m = Marcher(sc, cam, mode="cache", cache_noise=0.0, seed=3)
    m.render(64, samples_per_pass=64)
    few = m.image()
    m.render(15 * 64, samples_per_pass=256)
    exposure = images.auto_exposure(m.image())
    measured = images.rms_255(few, m.image(), exposure) / 0.97
    assert 0.5 * measured <= model.noise_at(64) <= 2.0 * measured, (model.noise_at(64), measured)  # 0.84, 0.63


def test_a_final_budget_on_the_demos_view_keeps_the_cache(demo_view):
    """The artist's path: Error Budget 'Final' (RMS 2) in the default mode plans the lighting
    cache itself (its bias, RMS about 0.5 here, is within half the budget) with tens of samples,
    not the unbiased mode at hundreds."""
    sc, cam = demo_view
    plan = Planner().plan(sc, cam, budget="final")
    assert plan.settings["mode"] == "cache", [d.as_dict() for d in plan.decisions]
    assert plan.samples <= 128, [d.as_dict() for d in plan.decisions]


def test_the_caches_planned_samples_meet_their_noise_at_the_frames_size(demo_view):
    """The cache's noise is measured on the frame's own pixels (a random pilot's worth of
    them), not on a smaller image: on the demo's view at 48x48 the pilot would be 17x17,
    whose noise at 16 spp (RMS 2.0) is half the frame's (3.8), and the plan took 16 spp for
    an image RMS 3.7 from the reference under a budget of 2. The planned render's noise,
    against the same cache at 1024 spp, is within 1.5x what the plan predicts (measured 0.67
    against 1.18 at 70 spp), and with the bias it states within the budget."""
    sc, cam = demo_view
    plan = Planner().plan(sc, cam, budget="final")
    assert plan.settings["mode"] == "cache", [d.as_dict() for d in plan.decisions]
    predicted = decided(plan, "samples").estimated_error
    m = Marcher(plan.scene, cam, **plan.settings)
    m.render(plan.samples, samples_per_pass=plan.samples)
    planned = m.image()
    m.render(1024, samples_per_pass=256)
    noise = images.rms_255(planned, m.image(), images.auto_exposure(m.image()))
    assert noise <= 1.5 * predicted, (noise, predicted, plan.samples)
    assert noise + decided(plan, "scattering").estimated_error <= 1.5 * PRESETS["final"], [d.as_dict() for d in
                                                                                          plan.decisions]
