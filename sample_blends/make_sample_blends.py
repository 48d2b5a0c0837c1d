"""Remake sample_blends/*.blend, one per shipped sample case, with the bpy module:

    .venv/bin/python sample_blends/make_sample_blends.py

Each file holds the case imported by File > Import > FDS Simulation (its VDB cache in
sample_blends/firesmoke_cache/, linked by relative paths), the FIRESMOKE engine chosen and
a 200x200 image, so `bpy.ops.render.render()` (or F12 in Blender) renders it at once.
Run it again for a new Blender version.
"""

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

import bpy

import firesmoke_addon

CASES = {  # case: (first and last FDS second imported)
    "tiny_burner": (2.0, 3.0),
    "room_fire_small": (12.0, 12.0),
}


def make(name: str, t_start: float, t_end: float) -> str:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.filepaths.save_version = 0  # no .blend1 backups
    path = os.path.join(HERE, f"{name}.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)  # saved first, so the cache lands beside it
    # Every import writes a new cache folder (CHID, CHID_2, ...): remove this sample's own
    # old one first, so the sample keeps firesmoke_cache/CHID.
    import shutil

    shutil.rmtree(os.path.join(HERE, "firesmoke_cache", name), ignore_errors=True)
    smv = os.path.join(ROOT, "tests", "data", "fds", name, f"{name}.smv")
    result = bpy.ops.firesmoke.import_fds(filepath=smv, time_start=t_start, time_end=t_end)
    if "FINISHED" not in result:
        raise SystemExit(f"importing {smv} failed")
    scene = bpy.context.scene
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x = scene.render.resolution_y = 200
    scene.render.resolution_percentage = 100
    for volume in bpy.data.volumes:
        volume.filepath = bpy.path.relpath(volume.filepath)
    bpy.ops.wm.save_as_mainfile(filepath=path, relative_remap=True)
    return path


if __name__ == "__main__":
    firesmoke_addon.register()  # once: the factory reset keeps Python-registered classes
    for case, (start, end) in CASES.items():
        print("wrote", make(case, start, end), flush=True)
    sys.stdout.flush()
    os._exit(0)  # the bpy module's teardown can hang in a headless process
