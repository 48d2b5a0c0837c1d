"""The marcher's Python face: settings by name, progress and cancel between passes."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from conftest import smv_path

from firesmoke_addon.fds import open_case
from firesmoke_addon.marcher import SETTINGS, Camera, Marcher
from firesmoke_addon.scene import scene_from_frame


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


def test_every_setting_by_name(scene):
    for name in ("light_selection", "placement", "falloff", "combine", "mode"):
        for value in __import__("firesmoke_addon.marcher", fromlist=["CHOICES"]).CHOICES[name]:
            m = Marcher(scene, CAMERA, **{name: value, "ms_directions": 1})
            m.render(1)
            assert np.all(np.isfinite(m.image()))
    with pytest.raises(KeyError, match="unknown setting"):
        Marcher(scene, CAMERA, colour_temperature=3)
    with pytest.raises(ValueError, match="light_selection"):
        Marcher(scene, CAMERA, light_selection="nearest")
    assert set(SETTINGS) == set(__import__("firesmoke_addon.marcher", fromlist=["DESCRIPTIONS"]).DESCRIPTIONS)
