"""Scenarios run on the bpy wheel in a child process (python tests/blender_driver.py NAME
ARGS...), so a Blender problem cannot take pytest down with it. Each prints one JSON line
starting with RESULT and leaves with os._exit (the bpy module's teardown is slow and
noisy)."""

from __future__ import annotations

import faulthandler
import os
import sys

faulthandler.dump_traceback_later(240, exit=True)
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import bpy
import numpy as np

import firesmoke_addon


def clear_scene():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)


def imported_scene(smv, time_s, size):
    """A fresh scene with one frame of the case imported, square renders of `size`
    pixels with FIRESMOKE."""
    firesmoke_addon.register()
    clear_scene()
    bpy.ops.firesmoke.import_fds(filepath=smv, time_start=float(time_s), time_end=float(time_s))
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = int(size)
    scene.render.resolution_percentage = 100
    scene.render.engine = "FIRESMOKE"
    return scene


def register_twice():
    for _ in range(2):
        firesmoke_addon.register()
        firesmoke_addon.unregister()
    firesmoke_addon.register()
    bpy.context.scene.render.engine = "FIRESMOKE"  # a TypeError if the engine is not registered
    return {"engine": bpy.context.scene.render.engine == "FIRESMOKE",
            "operator": hasattr(bpy.ops.firesmoke, "import_fds"),
            "settings": hasattr(bpy.context.scene, "firesmoke")}


def import_case(smv, t_start, t_end):
    firesmoke_addon.register()
    clear_scene()
    result = bpy.ops.firesmoke.import_fds(filepath=smv, time_start=float(t_start), time_end=float(t_end))
    volumes = [o for o in bpy.data.objects if o.type == "VOLUME"]
    volume = volumes[0].data
    volume.grids.load()
    scene = bpy.context.scene
    grids = sorted(g.name for g in volume.grids)
    fire = [o for o in bpy.data.objects if o.get("firesmoke_role") == "fire_lights"]
    shown_per_frame = []
    for frame in range(1, scene.frame_end + 1):
        scene.frame_set(frame)
        shown_per_frame.append(sum(not o.hide_render and not o.hide_viewport for o in fire))
    attributes = sorted(fire[0].data.attributes.keys()) if fire else []
    return {"result": sorted(result), "objects": sorted(o.type for o in bpy.data.objects),
            "obstructions": any(o.name.endswith(" obstructions") for o in bpy.data.objects),
            "fire_light_objects": len(fire), "fire_shown_per_frame": shown_per_frame, "attributes": attributes,
            "grids": grids, "frames": scene.frame_end,
            "file": bpy.path.abspath(volume.filepath)}


def render_case(smv, t_start, t_end, out, frame):
    firesmoke_addon.register()
    clear_scene()
    bpy.ops.firesmoke.import_fds(filepath=smv, time_start=float(t_start), time_end=float(t_end))
    scene = bpy.context.scene
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.render.resolution_percentage = 100
    scene.firesmoke.samples = 4
    scene.frame_set(int(frame))
    scene.render.filepath = out
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(out)
    pixels = np.array(image.pixels[:], np.float32).reshape(32, 32, 4)
    np.save(out + ".npy", pixels)
    return {"written": os.path.exists(out)}


def render_blend(path, out):
    firesmoke_addon.register()
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.firesmoke.samples = 2
    scene.render.filepath = out
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.ops.render.render(write_still=True)
    pixels = np.array(bpy.data.images.load(out).pixels[:], np.float32)
    return {"engine": scene.render.engine, "finite": bool(np.isfinite(pixels).all()), "max": float(pixels.max())}


def cycles_crosscheck(smv, time_s, out_dir, size, fs_spp, cycles_spp):
    """FIRESMOKE's reference estimator, then Cycles from the same grids with two seeds, then
    Cycles with the fire 10x stronger; images (times K) saved as .npy in out_dir."""
    from firesmoke_addon.blender.cycles import cycles_scene, render_exr

    firesmoke_addon.register()
    clear_scene()
    bpy.ops.firesmoke.import_fds(filepath=smv, time_start=float(time_s), time_end=float(time_s))
    scene = bpy.context.scene
    size = int(size)
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.frame_set(1)
    scene.render.engine = "FIRESMOKE"
    scene.firesmoke.mode = "reference"
    scene.firesmoke.samples = int(fs_spp)
    scene.firesmoke.samples_per_pass = 64
    np.save(os.path.join(out_dir, "firesmoke.npy"), render_exr(scene, os.path.join(out_dir, "fs.exr")))
    scales = {}
    for name, seed, intensity in (("cycles1", 1, 1.0), ("cycles2", 2, 1.0), ("cycles10", 1, 10.0)):
        scene.firesmoke.seed = seed
        scene.firesmoke.fire_intensity = intensity
        with cycles_scene(scene, samples=int(cycles_spp)) as setup:
            pixels = render_exr(scene, os.path.join(out_dir, name + ".exr"))
        pixels[..., :3] *= setup.emission_scale
        np.save(os.path.join(out_dir, name + ".npy"), pixels)
        scales[name] = setup.emission_scale
    return {"scales": scales, "engine_after": scene.render.engine,
            "objects_after": sorted(o.name for o in bpy.data.objects)}


def cancel_mid_render(smv, out_dir):
    """Esc after the third pass of eight: the engine's cancel check (engine.test_break,
    which Blender answers from the keyboard and a background process cannot press) is
    made to answer yes from the fourth check on, by wrapping it where the engine hands it
    to the marcher; then the same scene rendered with three samples."""
    from firesmoke_addon.blender import final
    from firesmoke_addon.blender.cycles import render_exr

    scene = imported_scene(smv, 3.0, 24)
    scene.firesmoke.samples_per_pass = 1
    # Thesis mode: its passes here are shorter than the core's 0.05 s cancel poll, so the
    # checks count passes (the cache mode's first pass, its build, is polled inside too).
    scene.firesmoke.mode = "thesis"
    scene.firesmoke.adaptive_samples = False  # uniform passes, so that the checks count them
    checks = []
    plain = final.Marcher

    class EscAfterThreePasses(plain):
        def render(self, samples, samples_per_pass=1, progress=None, cancel=None):
            def esc():
                checks.append(1)
                return len(checks) > 3 or bool(cancel and cancel())

            return super().render(samples, samples_per_pass, progress, esc)

    final.Marcher = EscAfterThreePasses
    scene.firesmoke.samples = 8
    cancelled = render_exr(scene, os.path.join(out_dir, "cancelled.exr"))
    done = final.last_render["samples_done"]
    final.Marcher = plain
    final._kept.clear()  # the kept renderer is the wrapped one: a plain one for the reference
    scene.firesmoke.samples = 3
    three = render_exr(scene, os.path.join(out_dir, "three.exr"))
    np.save(os.path.join(out_dir, "cancelled.npy"), cancelled)
    np.save(os.path.join(out_dir, "three.npy"), three)
    return {"samples_done": done, "checks": len(checks)}


def fire_lights_control(smv, out_dir):
    """An emission-only FIRESMOKE render with the fire-lights object as imported, with its
    intensity at 2, and hidden from renders: the images' sums."""
    from firesmoke_addon.blender.cycles import render_exr

    scene = imported_scene(smv, 3.0, 16)
    scene.firesmoke.single_scattering = False
    scene.firesmoke.samples = 2
    scene.world = None  # no world light on the floor: the image is the fire's alone, linear in it
    (fire,) = [o for o in bpy.data.objects if o.get("firesmoke_role") == "fire_lights"]
    sums = {}
    for label, intensity, hidden in (("as_imported", 1.0, False), ("doubled", 2.0, False), ("hidden", 1.0, True)):
        fire["intensity"] = intensity
        fire.hide_render = hidden
        sums[label] = float(render_exr(scene, os.path.join(out_dir, label + ".exr"))[..., :3].sum())
    return sums


def render_frame_range(path, out_dir):
    """What `blender -b FILE -E FIRESMOKE -s 1 -e 13 -j 6 -a` does, through the bpy module: open
    the file, set the engine and the range, render the animation to numbered files."""
    firesmoke_addon.register()
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.render.resolution_percentage = 100
    scene.firesmoke.samples = 2
    scene.frame_start, scene.frame_end, scene.frame_step = 1, 13, 6
    scene.render.filepath = os.path.join(out_dir, "frame_")
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.ops.render.render(animation=True)
    sums = {}
    for name in sorted(os.listdir(out_dir)):
        image = bpy.data.images.load(os.path.join(out_dir, name))
        sums[name] = float(np.array(image.pixels[:], np.float32).reshape(-1, 4)[:, :3].sum())
    return sums


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from scenario import main

    main(globals())
