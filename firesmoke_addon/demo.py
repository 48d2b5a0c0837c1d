"""The main job: import the sample case, render it, and say how long it took and how far
the image is from the converged reference.

    python -m firesmoke_addon.demo [--out out] [--time 12] [--size 200] [--reference-spp 256]

Writes out/<chid>_NNNN.vdb (via the importer), out/<chid>_t12_firesmoke.png (the default
settings), out/<chid>_t12_reference.png (the unbiased reference estimator) and a
difference image, and prints times and errors. The Blender render engine uses the same
library; this command needs no Blender.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from .fds import open_case
from .render import images
from .render.marcher import Camera, Marcher, render_halves
from .render.scene import scene_from_frame
from .render.vdb import write_frame

SAMPLE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests", "data", "fds",
                      "room_fire_small", "room_fire_small.smv")
# Across the room from the burning couch, 3.5 m away, at 0.35 m: under the hot layer,
# which at t = 12 s comes down to about 0.45 m, so the camera sees the flame.
DEFAULT_CAMERA = {"position": (1.5, 3.9, 0.35), "look_at": (1.5, 0.45, 0.6), "fov_y_deg": 60.0}
# The same place at 1 m, inside the hot layer (extinction 15/m at the lens): the flame is
# seen through thick smoke, the hardest view for every estimator (bench_speed's camera).
IN_SMOKE_CAMERA = {"position": (1.5, 3.9, 1.0), "look_at": (1.5, 0.45, 0.8), "fov_y_deg": 60.0}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firesmoke_addon.demo", description=__doc__.split("\n")[0])
    parser.add_argument("smv", nargs="?", default=SAMPLE)
    parser.add_argument("--out", default="out")
    parser.add_argument("--time", type=float, default=12.0, help="simulation time (s)")
    parser.add_argument("--size", type=int, default=200, help="image width and height (pixels)")
    parser.add_argument("--spp", type=int, default=15, help="samples per pixel of the default render")
    parser.add_argument("--reference-spp", type=int, default=256)
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)

    started = time.perf_counter()
    case = open_case(args.smv)
    frame = case.read(args.time)
    import_s = time.perf_counter() - started
    scene = scene_from_frame(frame)
    vdb_path = write_frame(os.path.join(args.out, f"{case.chid}_t{args.time:g}.vdb"), frame, case.chid,
                           case.fds_version, scene.emission)
    camera = Camera(width=args.size, height=args.size, **DEFAULT_CAMERA)

    t = time.perf_counter()
    default = Marcher(scene, camera)
    default.render_adaptive(args.spp, samples_per_pass=args.spp)  # as Blender's F12 at its defaults
    default_s = time.perf_counter() - t
    t = time.perf_counter()
    # Two independent halves: their difference measures the reference's noise.
    halves = render_halves(scene, camera, args.reference_spp, seeds=(12345, 54321), samples_per_pass=32,
                           mode="reference")
    reference_s = time.perf_counter() - t

    img, ref = default.image(), 0.5 * (halves[0] + halves[1])
    reference_noise = 0.5 * images.relative_l2(halves[0], halves[1])
    exposure = images.auto_exposure(ref)
    tag = f"{case.chid}_t{args.time:g}"
    paths = {
        "firesmoke": images.write_png(os.path.join(args.out, f"{tag}_firesmoke.png"), images.to_srgb8(img, exposure)),
        "reference": images.write_png(os.path.join(args.out, f"{tag}_reference.png"), images.to_srgb8(ref, exposure)),
        "difference": images.write_png(os.path.join(args.out, f"{tag}_difference.png"),
                                       np.abs(images.to_srgb8(img, exposure) - images.to_srgb8(ref, exposure)) * 4),
    }
    stats = {
        "case": case.chid, "time_s": args.time, "image": [args.size, args.size], "lit_voxels": len(scene.lights),
        "import_s": import_s, "render_s": default_s, "spp": args.spp, "reference_s": reference_s,
        "reference_spp": args.reference_spp, "rms_255": images.rms_255(img, ref, exposure),
        "rel_l2": images.relative_l2(img, ref), "reference_noise_rel_l2": reference_noise, "exposure": exposure, "vdb": vdb_path, "images": paths,
    }
    with open(os.path.join(args.out, f"{tag}_stats.json"), "w") as fh:
        json.dump(stats, fh, indent=1)
    print(f"{case.chid} at t = {args.time:g} s: {len(scene.lights)} emitting voxels, imported in {import_s:.3f} s")
    built = default.stats()
    print(f"firesmoke default (lighting cache, {built['cache_photons']} photons built in "
          f"{built['cache_build_seconds']:.2f} s, its own noise {100 * built['cache_noise']:.1f}%, "
          f"{args.spp} spp adaptive, {args.size}x{args.size}): {default_s:.2f} s in all")
    print(f"reference estimator ({args.reference_spp} spp): {reference_s:.2f} s, its own noise about "
          f"{100 * reference_noise:.0f}% relative L2")
    print(f"error of the default against the reference: RMS {stats['rms_255']:.2f} / 255 (sRGB), "
          f"relative L2 {100 * stats['rel_l2']:.1f}% (the reference's own noise included; against a converged "
          "reference: docs/cache.md, make bench-cache)")
    print("wrote " + ", ".join(paths.values()))
    return 0


if __name__ == "__main__":
    code = main()
    import sys

    sys.stdout.flush()
    os._exit(code)  # skip teardown: Blender's openvdb binding reports spurious nanobind leaks
