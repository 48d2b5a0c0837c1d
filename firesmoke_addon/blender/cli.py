"""python -m firesmoke_addon.render CASE.smv --time T --out IMAGE [options]

Imports an FDS case into an empty scene with the bpy module, renders the frame nearest
time T with the FIRESMOKE engine (or, with `--engine cycles`, with Cycles from the same
grids: blender/cycles.py), writes PNG, EXR or .npy (by the extension of IMAGE), linear
radiance in W/(m2 sr) for EXR and .npy, and prints the time spent. `--set NAME=VALUE` sets any render setting by its property
name (as in Render Properties > FIRESMOKE); `--json STATS` writes the timings, the
settings used and the number of fire-light voxels.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time

import bpy
import numpy as np

from .. import register
from ..marcher import SETTINGS
from .cycles import compare_engines, cycles_scene, render_exr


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
    if isinstance(current, (int, float)):
        try:
            value = type(current)(text)
        except ValueError:
            raise SystemExit(f"--set {name}={text}: expected a {type(current).__name__}") from None
        # Blender clamps an out-of-range number silently; a headless run says so instead.
        rna = props.bl_rna.properties[name]
        if not rna.hard_min <= value <= rna.hard_max:
            raise SystemExit(f"--set {name}={text}: outside [{rna.hard_min:g}, {rna.hard_max:g}]")
        return value
    if isinstance(current, str):
        return text
    return tuple(float(v) for v in text.split(","))


def _write_exr(path: str, pixels: np.ndarray) -> None:
    """A float32 RGBA EXR through Blender's image writer (rows bottom to top)."""
    h, w = pixels.shape[:2]
    image = bpy.data.images.new("firesmoke_out", w, h, alpha=True, float_buffer=True)
    image.pixels.foreach_set(np.ascontiguousarray(pixels[::-1], np.float32).ravel())
    image.filepath_raw = path
    image.file_format = "OPEN_EXR"
    image.save()
    bpy.data.images.remove(image)


def _triple(text: str, option: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise SystemExit(f"{option} {text}: expected three numbers X,Y,Z")
    return values


def _place_camera(camera, position: str, look_at: str | None, fov_deg: float) -> None:
    """The scene camera at `position` looking at `look_at`, +z up, `fov_deg` vertical."""
    from mathutils import Vector

    if look_at is None:
        raise SystemExit("--camera needs --look-at")
    if not 0.1 <= fov_deg <= 170.0:
        raise SystemExit(f"--fov {fov_deg}: expected 0.1..170 degrees")
    eye, target = Vector(_triple(position, "--camera")), Vector(_triple(look_at, "--look-at"))
    if (target - eye).length < 1e-9:
        raise SystemExit("--camera and --look-at are the same point")
    camera.location = eye
    camera.rotation_euler = (target - eye).to_track_quat("-Z", "Y").to_euler()
    camera.data.sensor_fit = "VERTICAL"
    camera.data.angle = math.radians(fov_deg)  # across the fitted side, here the vertical one


def _compare(args, scene, started: float, imported: float) -> int:
    out = os.path.abspath(args.out)
    stem = os.path.splitext(os.path.basename(out))[0]
    info = compare_engines(scene, os.path.dirname(out), args.compare_cycles, stem)
    if out.endswith(".png"):  # the FIRESMOKE image goes where --out says; the others beside it
        os.replace(info["images"]["firesmoke"], out)
        info["images"]["firesmoke"] = out
    info.update({"smv": os.path.abspath(args.smv), "time_s": args.time, "width": args.width, "height": args.height,
                 "spp": args.spp, "import_s": imported - started})
    print(f"imported in {info['import_s']:.2f} s; {args.width}x{args.height}: FIRESMOKE {args.spp} spp "
          f"{info['firesmoke_s']:.2f} s, Cycles {args.compare_cycles} spp {info['cycles_s']:.2f} s")
    print(f"FIRESMOKE against Cycles: RMS {info['rms_255']:.2f} / 255 (sRGB), relative L2 "
          f"{100 * info['rel_l2']:.1f}% (includes Cycles' own noise at {args.compare_cycles} spp)")
    print("wrote " + ", ".join(info["images"].values()))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(info, fh, indent=1)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firesmoke_addon.render", description=__doc__.split("\n")[0])
    parser.add_argument("smv")
    parser.add_argument("--time", type=float, required=True, help="FDS time to render (s)")
    parser.add_argument("--out", required=True, help="image file: .png, .exr or .npy")
    parser.add_argument("--engine", default="firesmoke", choices=("firesmoke", "cycles"))
    parser.add_argument("--width", type=int, default=200)
    parser.add_argument("--height", type=int, default=200)
    parser.add_argument("--spp", type=int, default=15)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--camera", metavar="X,Y,Z", help="camera position (m, FDS coordinates); default: the "
                                                          "importer's camera framing the fire")
    parser.add_argument("--look-at", metavar="X,Y,Z", help="point the camera looks at (with --camera)")
    parser.add_argument("--budget", metavar="PRESET|RMS", help="let the effect planner choose the effects and "
                                                                   "samples within this error: preview, final, "
                                                                   "reference or an RMS in 0-255 (overrides --spp)")
    parser.add_argument("--max-seconds", type=float, metavar="S", help="with --budget: the render's time budget; "
                                                                         "the planner takes the samples that fit")
    parser.add_argument("--fov", type=float, default=60.0, help="vertical field of view with --camera (degrees)")
    parser.add_argument("--json", metavar="STATS")
    parser.add_argument("--compare-cycles", type=int, metavar="SPP", default=0,
                        help="also render with Cycles at SPP samples from the same grids and write "
                             "IMAGE_cycles.png and IMAGE_difference.png; prints the RMS difference")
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
    if args.camera:
        _place_camera(scene.camera, args.camera, args.look_at, args.fov)
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x, scene.render.resolution_y = args.width, args.height
    scene.render.resolution_percentage = 100
    scene.firesmoke.samples = args.spp
    if args.budget is not None:
        from ..planner import PRESETS, budget_rms

        try:
            rms = budget_rms(args.budget)
        except ValueError as exc:
            raise SystemExit(f"--budget: {exc}") from None
        if args.budget in PRESETS:
            scene.firesmoke.error_budget = args.budget
        else:
            scene.firesmoke.error_budget, scene.firesmoke.error_budget_rms = "custom", rms
    if args.max_seconds is not None:
        if args.budget is None or not args.max_seconds > 0:
            raise SystemExit("--max-seconds needs --budget and a number of seconds > 0")
        scene.firesmoke.time_budget_s = args.max_seconds
    for item in args.set:
        name, _, text = item.partition("=")
        setattr(scene.firesmoke, name, _value(name, text))
    scene.frame_set(1)
    if args.compare_cycles > 0:
        return _compare(args, scene, started, imported)
    with tempfile.NamedTemporaryFile(suffix=".exr", delete=False) as handle:
        exr = handle.name
    scale = 1.0
    if args.engine == "cycles":
        with cycles_scene(scene, samples=args.spp) as setup:
            pixels = render_exr(scene, exr)
        scale = setup.emission_scale
    else:
        pixels = render_exr(scene, exr)
    rendered = time.perf_counter()
    pixels[..., :3] *= np.float32(scale)  # Cycles rendered the sources divided by K
    out = os.path.abspath(args.out)
    if out.endswith(".exr") and scale == 1.0:
        os.replace(exr, out)
    else:
        os.remove(exr)
        if out.endswith(".exr"):
            _write_exr(out, pixels)
        elif out.endswith(".npy"):
            np.save(out, pixels)
        else:
            from ..images import auto_exposure, to_srgb8, write_png

            write_png(out, to_srgb8(pixels, auto_exposure(pixels)))
    from .render import last_render

    lights = last_render.get("fire_light_voxels", 0)
    stats = {"smv": os.path.abspath(args.smv), "time_s": args.time, "image": out, "engine": args.engine,
             "width": args.width, "height": args.height, "spp": args.spp, "import_s": imported - started,
             "render_s": rendered - imported, "fire_light_voxels": lights, "emission_scale": scale,
             "plan": last_render.get("plan", []), "samples_rendered": last_render.get("samples", args.spp),
             "settings": {name: (list(v) if isinstance(v, tuple) else v)
                          for name, v in scene.firesmoke.marcher_settings().items() if name in SETTINGS}}
    print(f"imported in {stats['import_s']:.2f} s, rendered {args.width}x{args.height} at {args.spp} spp in "
          f"{stats['render_s']:.2f} s, {lights} fire-light voxels: {out}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(stats, fh, indent=1)
    return 0
