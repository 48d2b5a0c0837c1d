"""No flicker: along an FDS run, the fire's brightness in the image changes no faster than
the case's radiant power (chi_r times the heat release rate, from the HRRPUV field alone).

The thesis's rule lit only voxels above 1000 K, so a fire near that temperature switched on
and off between frames (tiny_burner_fds5 burns at 920-970 K after its start-up: 10 of 20
frames had no lit voxel, and the image went from bright to black with the HRR steady at
50 kW). optics/fire.py now takes the power from HRRPUV in every burning voxel."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.optics import fire
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import scene_from_frame

# Frames whose radiant power is below this share of the run's peak are the ignition, where
# the flame's first voxels change the view geometry more than its power (and nothing of the
# rule is tested there).
IGNITION_SHARE = 0.01


def brightness_and_power(name: str, camera: Camera, attenuate: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: the emission-only image's mean luminance, and chi_r x HRR (W)."""
    case = open_case(smv_path(name))
    brightness, power = [], []
    for t in case.times("hrrpuv"):
        frame = case.read(float(t))
        scene = scene_from_frame(frame)
        if not attenuate:
            scene.sigma_t = np.zeros_like(scene.sigma_t)
            scene.sigma_s = np.zeros_like(scene.sigma_s)
        m = Marcher(scene, camera, single_scattering=False, seed=3)
        m.render(4)
        brightness.append(float((m.image()[..., :3] @ fire.LUMINANCE).mean()))
        q = np.maximum(frame.fields["hrrpuv_kw_m3"], 0.0)
        power.append(fire.RADIATIVE_FRACTION * 1e3 * float(q.sum()) * float(np.prod(frame.grid.spacing_m)))
    return np.array(brightness), np.array(power)


@pytest.mark.parametrize("name, camera, attenuate, excess", [
    # The whole image, smoke and all: this case's smoke is thin.
    ("tiny_burner_fds5", Camera((0.5, 0.95, 0.75), (0.5, 0.5, 0.23), 60, 48, 48), True, 0.5),
    # room_fire's smoke hides the flame from any view at times (B falls 5x in 1 s while the
    # HRR rises): that is the smoke, not the fire's rule, so the emission is seen unattenuated.
    ("room_fire", Camera((1.5, 3.9, 0.35), (1.5, 0.45, 0.6), 60, 48, 48), False, 0.25),
])
def test_brightness_follows_radiant_power(name, camera, attenuate, excess):
    b, p = brightness_and_power(name, camera, attenuate)
    burning = p > 0
    assert burning.sum() >= 10
    assert np.all(b[burning] > 0), f"frames {np.nonzero(burning & (b <= 0))[0]} burn but render black"
    after_ignition = p >= IGNITION_SHARE * p.max()
    pairs = after_ignition[1:] & after_ignition[:-1]
    d_log_b = np.abs(np.diff(np.log(np.where(b > 0, b, 1e-30))))[pairs]
    d_log_p = np.abs(np.diff(np.log(np.where(p > 0, p, 1e-30))))[pairs]
    # |change of log brightness| <= |change of log power| + what the flame's motion changes
    # in the view between two frames (measured: 0.39 at tiny_burner_fds5's start-up
    # transient, 0.02 on room_fire; the 1000 K rule gave 70, black frames against bright).
    assert (d_log_b - d_log_p).max() <= excess
