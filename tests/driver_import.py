"""Import and Cycles/EEVEE scenarios on the bpy wheel, run in a child process (python
tests/driver_import.py NAME ARGS...) as tests/blender_driver.py does; each prints one JSON
line starting with RESULT."""

from __future__ import annotations

import hashlib
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import blender_driver
import bpy
import numpy as np

import firesmoke_addon
from firesmoke_addon.blender.cycles import render_exr

clear_scene = blender_driver.clear_scene
EEVEE = "BLENDER_EEVEE_NEXT" if bpy.app.version < (5, 0, 0) else "BLENDER_EEVEE"


_registered = []


def fresh(blend_dir: str | None = None):
    """Registered add-on, a new empty file (unsaved), saved into blend_dir when given (so
    the cache and comparison folders go next to it)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    if not _registered:
        firesmoke_addon.register()
        _registered.append(True)
    clear_scene()
    if blend_dir:
        bpy.ops.wm.save_as_mainfile(filepath=os.path.join(blend_dir, "scene.blend"))
    return bpy.context.scene


def import_case(smv, **options):
    """The operator's result, or ["ERROR", its message] (bpy.ops raises on an error report)."""
    try:
        return sorted(bpy.ops.firesmoke.import_fds(filepath=smv, **options))
    except RuntimeError as exc:
        return ["ERROR", str(exc)]


def role(name):
    return [o for o in bpy.data.objects if o.get("firesmoke_role") == name]


# Scene-linear value Blender's default view transform (AgX) shows as white (measured: 16
# maps to 1.000, 8 to 0.961): the case exposure is made for it.
AGX_WHITE = 16.0


def png_stats(pixels: np.ndarray, path: str, exposure_ev: float = 0.0) -> dict:
    """What a person looks at in an image shown at the scene's exposure: its mean and peak
    display value in plain sRGB (written as PNG to look at), and the share of pixels at or
    over the white of Blender's default view transform, AgX (clipped)."""
    from firesmoke_addon.render import images

    scale = 2.0 ** exposure_ev
    srgb = images.to_srgb8(pixels[..., :3], scale) / 255.0
    images.write_png(path, srgb * 255.0)
    return {"mean": float(srgb.mean()), "max": float(srgb.max()),
            "clipped": float((pixels[..., :3].max(axis=-1) * scale >= AGX_WHITE).mean()), "png": path}


def engines_from_import(smv, time_s, out_dir, size, samples):
    """The case as imported, rendered by Cycles and EEVEE with no change to anything, and by
    Cycles again without the fire-light objects (they must add nothing); the material's
    wiring, and the fire lights' ray visibility."""
    scene = fresh(out_dir)
    info = {"result": import_case(smv, time_start=float(time_s), time_end=float(time_s))}
    size, samples = int(size), int(samples)
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"  # the PNGs below encode plain sRGB
    scene.cycles.samples = samples
    scene.cycles.device = "CPU"
    scene.cycles.seed = 3
    (volume,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    material = volume.data.materials[0]
    principled = next(n for n in material.node_tree.nodes if n.type == "PRINCIPLED_VOLUME")
    info["material"] = {"density_attribute": principled.inputs["Density Attribute"].default_value,
                        "density": principled.inputs["Density"].default_value,
                        "emission_linked": principled.inputs["Emission Color"].is_linked,
                        "emission_strength": principled.inputs["Emission Strength"].default_value,
                        "labels": [n.label for n in material.node_tree.nodes if n.label]}
    fire = role("fire_lights")
    info["fire_ray_visibility"] = [any(getattr(o, r) for r in ("visible_camera", "visible_diffuse", "visible_glossy",
                                                               "visible_transmission", "visible_volume_scatter",
                                                               "visible_shadow")) for o in fire]
    stem = os.path.basename(smv)[:-4]
    version = f"{bpy.app.version[0]}.{bpy.app.version[1]}"
    scene.render.engine = "CYCLES"
    with_fire = render_exr(scene, os.path.join(out_dir, "cycles.exr"))
    ev = scene.view_settings.exposure
    info["cycles"] = png_stats(with_fire, os.path.join(out_dir, f"{stem}_cycles_{version}.png"), ev)
    # Only the fire lights, nothing else in front of a black world: they must add nothing.
    volume.hide_render = True
    scene.world = bpy.data.worlds.new("black")
    scene.world.color = (0.0, 0.0, 0.0)
    scene.world.use_nodes = False
    only_fire = render_exr(scene, os.path.join(out_dir, "only_fire.exr"))
    hidden_fire = []
    for obj in fire:  # the same render with the fire-light objects out of it
        obj.hide_render = True
        hidden_fire.append(obj)
    no_fire = render_exr(scene, os.path.join(out_dir, "no_fire.exr"))
    for obj in hidden_fire:
        obj.hide_render = False
    info["fire_objects_add"] = float(np.abs(only_fire - no_fire)[..., :3].max())
    info["fire_objects"] = len(fire)
    volume.hide_render = False
    scene.world = bpy.data.worlds[0] if bpy.data.worlds[0].name != "black" else None
    try:
        scene.render.engine = EEVEE
        if hasattr(scene.eevee, "taa_render_samples"):
            scene.eevee.taa_render_samples = samples
        eevee = render_exr(scene, os.path.join(out_dir, "eevee.exr"))
        info["eevee"] = png_stats(eevee, os.path.join(out_dir, f"{stem}_eevee_{version}.png"), ev)
        # The same image without the fire-light objects: EEVEE must not see them either.
        for obj in fire:
            obj.hide_render = True
        eevee_no_fire = render_exr(scene, os.path.join(out_dir, "eevee_no_fire.exr"))
        for obj in fire:
            obj.hide_render = False
        info["eevee_fire_objects_add"] = float(np.abs(eevee - eevee_no_fire)[..., :3].max())
    except Exception as exc:  # noqa: BLE001 - headless EEVEE may lack a GPU context: say so
        info["eevee_error"] = f"{type(exc).__name__}: {exc}"
    return info


def snapshot(scene) -> dict:
    """What the artist would notice changed: every object's visibility and materials, lamp
    energies, the world and its colour, exposure, engine, volumes in the scene, scenes."""
    world = scene.world
    background = None
    if world is not None and world.use_nodes:
        node = next((n for n in world.node_tree.nodes if n.type == "BACKGROUND"), None)
        if node is not None:
            background = [list(node.inputs["Color"].default_value), node.inputs["Strength"].default_value]
    return {
        "objects": {o.name: [o.hide_render, o.hide_viewport, o.hide_get(), [m.name if m else None for m in
                                                                            getattr(o.data, "materials", [])]]
                    for o in scene.objects},
        "lamps": {o.name: o.data.energy for o in scene.objects if o.type == "LIGHT"},
        "world": None if world is None else [world.name, list(world.color), background],
        "exposure": scene.view_settings.exposure, "engine": scene.render.engine,
        "volumes_in_scene": sum(o.type == "VOLUME" for o in scene.objects),
        "scene": scene.name,
    }


def crosscheck_twice(smv, time_s, out_dir):
    """An artist's scene (their cube, a hidden cube, a 1000 W lamp, a coloured world,
    exposure +0.5) with a case imported: Compare with Cycles twice and the cross-check
    scene made twice; then the scene is snapshotted and rendered with FIRESMOKE again."""
    scene = fresh(out_dir)
    import_case(smv, time_start=float(time_s), time_end=float(time_s))
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.render.resolution_percentage = 100
    scene.firesmoke.samples = 2
    cube = bpy.data.objects.new("artist cube", bpy.data.meshes.new("artist cube"))
    scene.collection.objects.link(cube)
    hidden = bpy.data.objects.new("artist hidden cube", bpy.data.meshes.new("artist hidden cube"))
    scene.collection.objects.link(hidden)
    hidden.hide_render = True
    lamp = bpy.data.objects.new("artist lamp", bpy.data.lights.new("artist lamp", "POINT"))
    lamp.data.energy = 1000.0
    lamp.location = (0.5, 0.5, 1.2)
    scene.collection.objects.link(lamp)
    world = bpy.data.worlds.new("artist world")
    world.use_nodes = True
    background = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    background.inputs["Color"].default_value = (0.2, 0.3, 0.4, 1.0)
    background.inputs["Strength"].default_value = 0.7
    scene.world = world
    scene.view_settings.exposure = 0.5
    before = snapshot(scene)
    reports = []
    for _ in range(2):
        reports.append(sorted(bpy.ops.firesmoke.cycles_compare(samples=4)))
    after_compare = snapshot(scene)
    for _ in range(2):
        reports.append(sorted(bpy.ops.firesmoke.cycles_setup(samples=4, switch=False)))
    after_setup = snapshot(scene)
    checks = [s for s in bpy.data.scenes if s.get("firesmoke_crosscheck_of") == scene.name]
    check = checks[0]
    from firesmoke_addon.blender import sync
    from firesmoke_addon.blender.cycles import base_colour, last_comparison

    twins = sorted((o for o in check.objects if o.type == "MESH"), key=lambda o: o.name)
    surfaces = sorted((o for o in scene.objects if o.type in sync.SURFACE_TYPES and not o.hide_render
                       and o.get("firesmoke_role") not in sync.NOT_SURFACES), key=lambda o: o.name)
    twin_colours = [[list(base_colour(slot.material)) for slot in o.material_slots] for o in twins]
    source_colours = [[list(base_colour(m)) for m in o.data.materials] for o in surfaces]
    firesmoke = render_exr(scene, os.path.join(out_dir, "after.exr"))
    return {"reports": reports, "same_after_compare": before == after_compare,
            "same_after_setup": before == after_setup,
            "before": before, "after": after_setup, "crosscheck_scenes": len(checks),
            "volumes_in_data": len(bpy.data.volumes), "check_volumes": sum(o.type == "VOLUME" for o in check.objects),
            "check_lamps": {o.name: o.data.energy for o in check.objects if o.type == "LIGHT"},
            "check_exposure": check.view_settings.exposure, "emission_scale": last_comparison["emission_scale"],
            "twin_colours": twin_colours, "source_colours": source_colours,
            "twin_names": [o.name for o in twins], "surface_names": [o.name for o in surfaces],
            "warnings": last_comparison["warnings"], "firesmoke_after_max": float(firesmoke[..., :3].max())}


def black_crosscheck(smv, out_dir):
    """The cross-check of a frame that is black in both engines (fire hidden, no lamp, black
    world) warns."""
    scene = fresh(out_dir)
    import_case(smv, time_start=3.0, time_end=3.0)
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x = scene.render.resolution_y = 8
    scene.firesmoke.samples = 1
    for obj in role("fire_lights"):
        obj.hide_render = True
    scene.world = None  # no world light either (the factory world's grey lights the floor)
    from firesmoke_addon.blender.cycles import compare_engines

    return compare_engines(scene, os.path.join(out_dir, "cmp"), 2)["warnings"]


def files_of(folder):
    out = {}
    for name in sorted(os.listdir(folder)):
        path = os.path.join(folder, name)
        with open(path, "rb") as fh:
            out[name] = [os.stat(path).st_mtime_ns, hashlib.sha256(fh.read()).hexdigest()]
    return out


def two_imports(smv, out_dir):
    """Two imports of one case into a saved .blend: two cache folders, `//` paths, the
    first import's files unchanged; then the file saved, reopened, and rendered from its
    relative paths. An unsaved file's import becomes relative when it is saved."""
    fresh(out_dir)
    import_case(smv, time_start=2.0, time_end=2.5)
    (first,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    first_path = first.data.filepath
    first_folder = os.path.dirname(bpy.path.abspath(first_path))
    before = files_of(first_folder)
    import_case(smv, time_start=3.0, time_end=3.5)
    second = next(o for o in bpy.data.objects if o.type == "VOLUME" and o is not first)
    second_folder = os.path.dirname(bpy.path.abspath(second.data.filepath))
    after = files_of(first_folder)
    cases = role("case")
    bpy.ops.wm.save_mainfile()
    bpy.ops.wm.open_mainfile(filepath=bpy.data.filepath)
    volumes = [o for o in bpy.data.objects if o.type == "VOLUME"]
    for o in volumes:
        o.data.grids.load()
    reopened = {o.name: [o.data.filepath, len(o.data.grids)] for o in volumes}
    # An unsaved file: the cache goes to the chosen folder, absolute, and becomes // on save.
    fresh()
    import_case(smv, time_start=2.0, time_end=2.0, cache_location="folder",
                cache_directory=os.path.join(out_dir, "chosen"))
    (unsaved,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    unsaved_path = unsaved.data.filepath
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(out_dir, "later.blend"))
    return {"first_path": first_path, "first_folder": first_folder, "second_folder": second_folder,
            "first_unchanged": before == after, "first_files": len(before), "parents": len(cases),
            "reopened": reopened, "unsaved_path": unsaved_path, "saved_path": unsaved.data.filepath,
            "saved_resolves_to": os.path.normpath(bpy.path.abspath(unsaved.data.filepath))}


def import_options(smv, multimesh_smv):
    """The dialog's options: clamped times, stride, time scale, first frame, linear
    interpolation, quantities, and what to create."""
    out = {}
    fresh()
    out["clamped"] = import_case(smv, time_start=3.0, time_end=100.0)
    scene = bpy.context.scene
    out["clamped_frames"] = [scene.frame_start, scene.frame_end]
    fresh()
    import_case(smv, time_start=1.0, time_end=3.0, stride=4, time_scale=2.0, frame_start=10)
    scene = bpy.context.scene
    (volume,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    fire = role("fire_lights")
    shown = []
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        shown.append(sum(not o.hide_render for o in fire))
    out["strided"] = {"frames": [scene.frame_start, scene.frame_end], "volume_start": volume.data.frame_start,
                      "fire_objects": len(fire), "shown": shown,
                      "files": len(set(os.listdir(os.path.dirname(bpy.path.abspath(volume.data.filepath)))))}
    fresh()
    import_case(smv, time_start=2.0, time_end=2.25, interpolation="linear", quantities={"soot_density", "temperature"},
                import_fire_lights=False, import_obstructions=False, import_camera=False)
    (volume,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    volume.data.grids.load()
    out["linear"] = {"objects": sorted(o.type for o in bpy.data.objects),
                     "grids": sorted(g.name for g in volume.data.grids),
                     "frames": bpy.context.scene.frame_end, "camera": bpy.context.scene.camera is not None}
    fresh()
    out["mesh2"] = import_case(multimesh_smv, time_start=3.0, time_end=3.0, mesh=2)
    (volume,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    volume.data.grids.load()
    from firesmoke_addon.render.vdb import read_vdb

    grids, _ = read_vdb(bpy.path.abspath(volume.data.filepath))
    out["mesh2_shape"] = list(grids["density"][0].shape)
    out["mesh2_x0"] = float(grids["density"][1][0, 3])
    fresh()
    out["bad_mesh"] = import_case(multimesh_smv, time_start=3.0, time_end=3.0, mesh=5)
    # Re-timing after a frame-rate change: 24 -> 12 fps halves the frames.
    fresh()
    import_case(smv, time_start=2.0, time_end=3.0)
    scene = bpy.context.scene
    before = scene.frame_end
    scene.render.fps = 12
    bpy.context.view_layer.objects.active = role("case")[0]
    out["retime"] = sorted(bpy.ops.firesmoke.retime_import())
    fire = role("fire_lights")
    shown = []
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        shown.append(sum(not o.hide_render for o in fire))
    (volume,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    out["retimed"] = {"before": before, "after": scene.frame_end, "volume_frames": volume.data.frame_duration,
                      "shown": shown}
    # A re-time that cannot read its case (moved away) fails and keeps every file.
    folder = os.path.dirname(bpy.path.abspath(volume.data.filepath))
    kept = files_of(folder)
    role("case")[0]["firesmoke_smv"] = os.path.join(folder, "moved_away.smv")
    scene.render.fps = 24
    try:
        out["retime_failed"] = sorted(bpy.ops.firesmoke.retime_import())
    except RuntimeError as exc:
        out["retime_failed"] = ["ERROR", str(exc)]
    out["retime_failed_kept"] = files_of(folder) == kept and scene.frame_end == 13
    return out


def parent_moves(smv, out_dir):
    """FIRESMOKE renders of the case as imported and after its parent empty is moved and
    turned (the camera goes with it): the same image."""
    import math

    scene = fresh(out_dir)
    import_case(smv, time_start=3.0, time_end=3.0)
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.render.resolution_percentage = 100
    scene.firesmoke.samples = 2
    (parent,) = role("case")
    children = sorted(o.name for o in parent.children_recursive)
    a = render_exr(scene, os.path.join(out_dir, "a.exr"))
    parent.location = (5.0, -3.0, 2.0)
    parent.rotation_euler = (0.0, 0.0, math.radians(30.0))
    bpy.context.view_layer.update()
    (volume,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    b = render_exr(scene, os.path.join(out_dir, "b.exr"))
    return {"children": children, "volume_moved": list(volume.matrix_world.translation),
            "max_a": float(a[..., :3].max()), "max_diff": float(np.abs(a - b)[..., :3].max())}


def cold_case(smv, out_dir):
    """A case with no fire (the HRRPUV slice removed by the test): the default sun, and the
    smoke visible in Cycles and FIRESMOKE at defaults."""
    scene = fresh(out_dir)
    result = import_case(smv, time_start=3.0, time_end=3.0, source="slice")
    scene.render.resolution_x = scene.render.resolution_y = 24
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    lights = role("default_light")
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 16
    scene.cycles.device = "CPU"
    cycles = render_exr(scene, os.path.join(out_dir, "cold_cycles.exr"))
    scene.render.engine = "FIRESMOKE"
    scene.firesmoke.samples = 4
    firesmoke = render_exr(scene, os.path.join(out_dir, "cold_firesmoke.exr"))
    light_type = lights[0].data.type if lights else None
    for obj in lights:
        bpy.data.objects.remove(obj)
    unlit = render_exr(scene, os.path.join(out_dir, "cold_firesmoke_unlit.exr"))
    return {"result": result, "default_lights": len(lights), "fire_lights": len(role("fire_lights")),
            "type": light_type,
            "cycles": png_stats(cycles, os.path.join(out_dir, "cold_cycles.png"), scene.view_settings.exposure),
            "firesmoke": png_stats(firesmoke, os.path.join(out_dir, "cold_firesmoke.png"),
                                   scene.view_settings.exposure),
            "unlit_max": float(unlit[..., :3].max())}


class RecordingLayout:
    """Stands in for a panel's UILayout (there is no window here): records every call."""

    def __init__(self, calls):
        self.calls = calls
        self.use_property_split = False

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self.calls.append([name, [a for a in args if isinstance(a, str)], kwargs.get("text", "")])
            return RecordingLayout(self.calls)

        return call


def panels(smv, out_dir):
    """The cross-check panel polls on the FIRESMOKE engine only and offers both operators
    (and the last comparison); the FDS Import panel shows for an imported object and offers
    re-timing; the import dialog draws every option."""
    from types import SimpleNamespace

    from firesmoke_addon.blender import cycles, operators

    scene = fresh(out_dir)
    import_case(smv, time_start=3.0, time_end=3.0)
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x = scene.render.resolution_y = 8
    scene.firesmoke.samples = 1
    bpy.ops.firesmoke.cycles_compare(samples=1)
    panel = cycles.FIRESMOKE_PT_crosscheck
    calls = []
    panel.draw(SimpleNamespace(layout=RecordingLayout(calls)), bpy.context)
    (volume,) = [o for o in bpy.data.objects if o.type == "VOLUME"]
    bpy.context.view_layer.objects.active = volume
    import_calls = []
    operators.FIRESMOKE_PT_import.draw(SimpleNamespace(layout=RecordingLayout(import_calls)), bpy.context)
    dialog_calls = []
    dialog = SimpleNamespace(layout=RecordingLayout(dialog_calls), cache_location="folder")
    operators.FIRESMOKE_OT_import_fds.draw(dialog, bpy.context)
    return {"poll_firesmoke": panel.poll(SimpleNamespace(engine="FIRESMOKE")),
            "poll_cycles": panel.poll(SimpleNamespace(engine="CYCLES")),
            "crosscheck_operators": [c[1][0] for c in calls if c[0] == "operator"],
            "crosscheck_labels": [c[2] for c in calls if c[0] == "label"],
            "import_poll": operators.FIRESMOKE_PT_import.poll(bpy.context),
            "import_operators": [c[1][0] for c in import_calls if c[0] == "operator"],
            "dialog_props": [c[1][0] for c in dialog_calls if c[0] == "prop"]}


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from scenario import main

    main(globals())
