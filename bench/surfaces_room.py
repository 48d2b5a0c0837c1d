"""room_fire_small at t = 12 s with its obstructions as surfaces: the couch, the chairs,
the table and the partition lit by the fire, and the room itself.

Run: `.venv/bin/python bench/surfaces_room.py [--spp N] [--mode thesis|reference]`.
Writes out/room_fire_small_surfaces_<mode>.png (and _volume_only for the same render with
the obstructions as solid voxels, no surfaces) and prints both times.

The FDS domain's boundary is the room's floor, ceiling and walls (they are not
obstructions): fds/boundary.py finds them as the importer does (the x = 8 m wall's OPEN
vent left open), as zero-thickness boxes. Everything has albedo 0.5; `solid` is dropped
so the voxels do not double the obstructions.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from firesmoke_addon.fds import open_case
from firesmoke_addon.fds.boundary import boundary_walls
from firesmoke_addon.pipeline.importer import obstruction_boxes
from firesmoke_addon.render import images
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import box_surfaces, scene_from_frame

CASE = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
CAMERA = Camera((1.5, 3.9, 0.35), (1.5, 0.45, 0.6), 60.0, 200, 200)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--mode", default="thesis")
    parser.add_argument("--out", default=os.path.join(ROOT, "out"))
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    case = open_case(CASE)
    frame = case.read(12.0)
    boxes = obstruction_boxes(case)
    results = {}
    for name in ("volume_only", "surfaces"):
        scene = scene_from_frame(frame)
        if name == "surfaces":
            scene.solid = None
            walls = [w.bounds_m() for w in boundary_walls(case.index)]  # as the importer makes them
            scene.surfaces = box_surfaces(boxes + walls, albedo=(0.5, 0.5, 0.5))
        m = Marcher(scene, CAMERA, mode=args.mode)
        start = time.perf_counter()
        m.render(args.spp, samples_per_pass=4)
        seconds = time.perf_counter() - start
        rgba = m.image()
        results[name] = (seconds, rgba)
        if name == "surfaces":
            surface = m.image("surface")
        n_tri = 0 if scene.surfaces is None else len(scene.surfaces)
        print(f"{name:12s} {args.mode} {args.spp} spp 200x200, {n_tri} triangles: {seconds:.2f} s")
    exposure = images.auto_exposure(results["surfaces"][1])
    # The fire sets the auto exposure; the room is some 400 times darker. A second picture
    # exposed for the surfaces shows how they are lit.
    room_exposure = images.auto_exposure(surface, 99.0)
    pictures = [(name, rgba, exposure) for name, (_, rgba) in results.items()]
    pictures.append(("surfaces_room_exposure", results["surfaces"][1], room_exposure))
    for name, rgba, e in pictures:
        path = os.path.join(args.out, f"room_fire_small_{name}_{args.mode}.png")
        images.write_png(path, images.to_srgb8(rgba, e))
        print("wrote", path)


if __name__ == "__main__":
    main()
