"""python -m firesmoke_addon.render CASE.smv --time T --out IMAGE [options]

Imports an FDS case into an empty scene with the bpy module, renders the frame nearest
time T with the FIRESMOKE engine, writes PNG, EXR or .npy (by the extension of IMAGE)
and prints the time spent. `--set NAME=VALUE` sets any render setting by its property
name (as in Render Properties > FIRESMOKE); `--json STATS` writes the timings, the
settings used and the number of fire-light voxels.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import bpy
import numpy as np

from .. import register
from ..marcher import SETTINGS


def _value(name: str, text: str):
    """A --set value in the type of the setting it names."""
    props = bpy.context.scene.firesmoke
    if not hasattr(props, name):
        raise SystemExit(f"--set {name}: no such setting; known: {', '.join(sorted(props.__annotations__))}")
    current = getattr(props, name)
    if isinstance(current, bool):
        if text.lower() not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
            raise SystemExit(f"--set {name}={text}: expected true or false")
        return text.lower() in ("1", "true", "yes", "on")
    if isinstance(current, int):
        return int(text)
    if isinstance(current, float):
        return float(text)
    if isinstance(current, str):
        return text
    return tuple(float(v) for v in text.split(","))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firesmoke_addon.render", description=__doc__.split("\n")[0])
    parser.add_argument("smv")
    parser.add_argument("--time", type=float, required=True, help="FDS time to render (s)")
    parser.add_argument("--out", required=True, help="image file: .png, .exr or .npy")
    parser.add_argument("--engine", default="firesmoke", choices=("firesmoke",))
    parser.add_argument("--width", type=int, default=200)
    parser.add_argument("--height", type=int, default=200)
    parser.add_argument("--spp", type=int, default=15)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--json", metavar="STATS")
    args = parser.parse_args(argv)

    started = time.perf_counter()
    register()
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    result = bpy.ops.firesmoke.import_fds(filepath=os.path.abspath(args.smv), time_start=args.time,
                                          time_end=args.time)
    if "FINISHED" not in result:
        return 2
    imported = time.perf_counter()
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x, scene.render.resolution_y = args.width, args.height
    scene.render.resolution_percentage = 100
    scene.firesmoke.samples = args.spp
    for item in args.set:
        name, _, text = item.partition("=")
        setattr(scene.firesmoke, name, _value(name, text))
    scene.frame_set(1)
    with tempfile.NamedTemporaryFile(suffix=".exr", delete=False) as handle:
        exr = handle.name
    scene.render.filepath = exr
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.ops.render.render(write_still=True)
    rendered = time.perf_counter()
    pixels = np.array(bpy.data.images.load(exr).pixels[:], np.float32).reshape(args.height, args.width, 4)[::-1]
    out = os.path.abspath(args.out)
    if out.endswith(".exr"):
        os.replace(exr, out)
    else:
        os.remove(exr)
        if out.endswith(".npy"):
            np.save(out, pixels)
        else:
            from ..images import auto_exposure, to_srgb8, write_png

            write_png(out, to_srgb8(pixels, auto_exposure(pixels)))
    from .render import last_render

    lights = last_render.get("fire_light_voxels", 0)
    stats = {"smv": os.path.abspath(args.smv), "time_s": args.time, "image": out, "engine": args.engine,
             "width": args.width, "height": args.height, "spp": args.spp, "import_s": imported - started,
             "render_s": rendered - imported, "fire_light_voxels": lights,
             "settings": {name: (list(v) if isinstance(v, tuple) else v)
                          for name, v in scene.firesmoke.marcher_settings().items() if name in SETTINGS}}
    print(f"imported in {stats['import_s']:.2f} s, rendered {args.width}x{args.height} at {args.spp} spp in "
          f"{stats['render_s']:.2f} s, {lights} fire-light voxels: {out}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(stats, fh, indent=1)
    return 0
