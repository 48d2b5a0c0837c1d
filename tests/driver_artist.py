"""Scenarios of tests/test_artist_path.py, run in a child process on the bpy wheel with
the built extension installed as a user installs it (not the repository on sys.path):
python tests/driver_artist.py NAME ARGS... prints one RESULT line of JSON."""

from __future__ import annotations

import faulthandler
import importlib
import os
import sys

faulthandler.dump_traceback_later(900, exit=True)

import bpy
import numpy as np


def install(zip_path: str) -> str:
    result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    assert "FINISHED" in result, result
    enabled = [a.module for a in bpy.context.preferences.addons if a.module.endswith("firesmoke")]
    assert enabled == ["bl_ext.user_default.firesmoke"], enabled
    assert not any(p.endswith(os.path.join("firesmoke_addon", "__init__.py")) for p in
                   (getattr(m, "__file__", "") or "" for m in sys.modules.values())), "the repository was imported"
    return enabled[0]


def display(path: str) -> np.ndarray:
    """An 8-bit image Blender wrote, as display values 0..1, (h, w, 3), top row first."""
    image = bpy.data.images.load(path)
    w, h = image.size
    pixels = np.array(image.pixels[:], np.float32).reshape(h, w, image.channels)[::-1, :, :3]
    bpy.data.images.remove(image)
    return pixels


def f12(zip_path, smv, out_dir, percent):
    """Install, File > Import > FDS with the dialog's defaults, F12 at the scene's defaults
    (Blender's 1920x1080 at `percent`%, FIRESMOKE's settings untouched), then the frame range
    through Output Properties (every frame of the import, three of them)."""
    module = install(zip_path)
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    result = bpy.ops.firesmoke.import_fds(filepath=smv)
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_percentage = int(percent)
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = os.path.join(out_dir, "f12.png")
    exposure = scene.view_settings.exposure
    frame = scene.frame_current
    bpy.ops.render.render(write_still=True)
    still = display(scene.render.filepath)
    core = importlib.import_module(module + ".blender.final").last_render.get("core", {})
    cache = {k: core.get(k) for k in ("cache_photons", "cache_noise", "samples", "samples_mean")}
    # A frame range as Output Properties sets it: start, end, step; Render Animation.
    first, last = scene.frame_start, scene.frame_end
    scene.frame_step = max(1, (last - first) // 2)
    scene.render.filepath = os.path.join(out_dir, "anim_")
    bpy.ops.render.render(animation=True)
    frames = sorted(f for f in os.listdir(out_dir) if f.startswith("anim_"))
    sequence = [display(os.path.join(out_dir, f)) for f in frames]
    stats = [{"p99": float(np.percentile(p, 99)), "clipped": float((p.max(axis=-1) >= 254.5 / 255).mean()),
              "mean": float(p.mean())} for p in [still, *sequence]]
    return {"module": module, "result": sorted(result), "frame": frame, "range": [first, last],
            "exposure": exposure, "exposure_after": scene.view_settings.exposure, "frames": frames,
            "stats": stats, "engine": scene.render.engine, "shape": list(still.shape), "cache": cache,
            "roles": sorted({str(o.get("firesmoke_role")) for o in scene.objects})}


def room(zip_path, smv, out_dir, percent):
    """room_fire_small at its import: F12; then a cube between the camera and the fire."""
    install(zip_path)
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    bpy.ops.firesmoke.import_fds(filepath=smv)
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_percentage = int(percent)
    scene.render.image_settings.file_format = "PNG"
    out = {}
    camera = scene.camera
    for label in ("as_imported", "cube", "walls_hidden"):
        if label == "cube":  # a 50 cm cube 60 cm in front of the camera, on its axis
            eye = np.array(camera.matrix_world.translation)
            forward = -np.array(camera.matrix_world.to_3x3().col[2])
            bpy.ops.mesh.primitive_cube_add(size=0.5, location=tuple(eye + 0.6 * forward))
        if label == "walls_hidden":
            for o in scene.objects:
                if o.get("firesmoke_role") == "walls":
                    o.hide_render = True
            bpy.data.objects.remove(bpy.data.objects["Cube"])
        scene.render.filepath = os.path.join(out_dir, f"{label}.png")
        bpy.ops.render.render(write_still=True)
        out[label] = scene.render.filepath
    np.save(os.path.join(out_dir, "images.npy"), np.stack([display(p) for p in out.values()]))
    return {"images": list(out)}


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from scenario import main

    main(globals())
