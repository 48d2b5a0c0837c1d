"""Scenarios run on the bpy wheel in a child process (python tests/blender_driver.py NAME
ARGS...), so a Blender problem cannot take pytest down with it. Each prints one JSON line
starting with RESULT and leaves with os._exit (the bpy module's teardown is slow and
noisy)."""

from __future__ import annotations

import faulthandler
import json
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
    return {"result": sorted(result), "objects": sorted(o.type for o in bpy.data.objects),
            "grids": sorted(g.name for g in volume.grids), "frames": bpy.context.scene.frame_end,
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


if __name__ == "__main__":
    import traceback

    name, args = sys.argv[1], sys.argv[2:]
    try:
        print("RESULT " + json.dumps(globals()[name](*args)), flush=True)
        code = 0
    except BaseException:  # noqa: BLE001 - report it, then leave by os._exit: bpy's teardown can hang
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
