"""The pictures of docs/blender.md, made the way an artist makes them: `make pictures`
(or `.venv/bin/python docs/make_pictures.py [--percent N]`).

For each shipped case it imports the case with File > Import > FDS's defaults into an empty
scene of the bpy wheel and renders the import's own frame and camera with F12's defaults
(Blender's 1920x1080 at --percent, the scene's view transform and the exposure the import
set) in FIRESMOKE, Cycles and EEVEE; for room_fire_small also FIRESMOKE's render passes.
Writes docs/images/blender_*.png and prints each render's time.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

import bpy
import numpy as np

import firesmoke_addon
from firesmoke_addon.render.images import read_multilayer_exr, to_srgb8, write_png

CASES = {"room_fire_small": "tests/data/fds/room_fire_small/room_fire_small.smv",
         "tiny_burner": "tests/data/fds/tiny_burner/tiny_burner.smv"}
ENGINES = {"firesmoke": "FIRESMOKE", "cycles": "CYCLES",
           "eevee": "BLENDER_EEVEE_NEXT" if bpy.app.version < (5, 0, 0) else "BLENDER_EEVEE"}
CYCLES_SAMPLES = 128


def display(path: str) -> np.ndarray:
    image = bpy.data.images.load(path)
    w, h = image.size
    pixels = np.array(image.pixels[:], np.float32).reshape(h, w, image.channels)[::-1, :, :3]
    bpy.data.images.remove(image)
    return pixels


def imported(smv: str, percent: int):
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    result = bpy.ops.firesmoke.import_fds(filepath=os.path.join(ROOT, smv))
    assert "FINISHED" in result, result
    scene = bpy.context.scene
    scene.render.resolution_percentage = percent
    scene.render.image_settings.file_format = "PNG"
    scene.cycles.samples = CYCLES_SAMPLES
    scene.cycles.device = "CPU"
    return scene


def render(scene, engine: str, path: str) -> float:
    scene.render.engine = engine
    scene.render.filepath = path
    started = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - started


def pass_strip(scene, folder: str, out: str) -> list[str]:
    """FIRESMOKE's passes of the scene's frame side by side (each exposed for itself: the
    light passes at the scene's exposure, transmittance 0..1, depth near to far)."""
    from firesmoke_addon.blender.final import enable_all_passes

    enable_all_passes(bpy.context.view_layer)
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):
        settings.media_type = "MULTI_LAYER_IMAGE"
    settings.file_format, settings.color_depth = "OPEN_EXR_MULTILAYER", "32"
    scene.render.engine = "FIRESMOKE"
    scene.render.filepath = os.path.join(folder, "passes.exr")
    bpy.ops.render.render(write_still=True)
    layers = read_multilayer_exr(scene.render.filepath)
    settings.file_format = "PNG"
    if hasattr(settings, "media_type"):
        settings.media_type = "IMAGE"
    exposure = 2.0 ** scene.view_settings.exposure
    tiles, names = [], []
    for name in ("Combined", "Fire Emission", "Single Scattering", "Surface", "Transmittance", "Depth"):
        if name not in layers:
            continue
        values = layers[name]
        if name == "Depth":
            z = values[..., 0]
            near, far = np.percentile(z[z < 1e9], [1, 99]) if (z < 1e9).any() else (0.0, 1.0)
            grey = np.clip(1.0 - (z - near) / max(far - near, 1e-9), 0.0, 1.0)
            tile = np.repeat(grey[..., None], 3, axis=-1) * 255.0
        elif name == "Transmittance":
            tile = np.clip(values[..., :3], 0.0, 1.0) * 255.0
        else:
            tile = to_srgb8(values[..., :3], 8 * exposure)  # under Standard's white, not AgX's
        tiles.append(tile)
        names.append(name)
    write_png(out, np.concatenate(tiles, axis=1))
    return names


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--percent", type=int, default=20, help="of Blender's 1920x1080 (20: 384x216)")
    parser.add_argument("--out", default=os.path.join(HERE, "images"))
    args = parser.parse_args()
    firesmoke_addon.register()
    os.makedirs(args.out, exist_ok=True)
    folder = tempfile.mkdtemp(prefix="firesmoke_pictures_")
    for case, smv in CASES.items():
        scene = imported(smv, args.percent)
        row = []
        for label, engine in ENGINES.items():
            path = os.path.join(folder, f"{case}_{label}.png")
            seconds = render(scene, engine, path)
            row.append(display(path))
            write_png(os.path.join(args.out, f"blender_{case}_{label}.png"), row[-1] * 255.0)
            print(f"{case}: {label} {seconds:.1f} s (frame {scene.frame_current}, exposure "
                  f"{scene.view_settings.exposure:+.2f} EV)", flush=True)
        write_png(os.path.join(args.out, f"blender_{case}.png"), np.concatenate(row, axis=1) * 255.0)
        if case == "room_fire_small":
            names = pass_strip(scene, folder, os.path.join(args.out, "blender_room_fire_small_passes.png"))
            print(f"{case}: passes {', '.join(names)}", flush=True)
    print(f"wrote {args.out}/blender_*.png")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)
