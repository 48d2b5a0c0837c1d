"""Scenarios of tests/test_blender_engine.py on the bpy wheel, each in a child process
(python tests/driver_engine.py NAME ARGS...), printing one JSON line starting with RESULT
and leaving with os._exit, as tests/blender_driver.py does."""

from __future__ import annotations

import faulthandler
import os
import sys
import threading
from types import SimpleNamespace

faulthandler.dump_traceback_later(240, exit=True)
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bpy
import numpy as np
from blender_driver import imported_scene

import firesmoke_addon

# Blender's own panels an artist needs with FIRESMOKE (the bug report's list and more).
MUST_SHOW = ("RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_output", "RENDER_PT_stamp",
             "RENDER_PT_color_management", "RENDER_PT_post_processing", "DATA_PT_lens", "DATA_PT_camera",
             "DATA_PT_camera_dof", "DATA_PT_context_light", "DATA_PT_spot", "DATA_PT_volume_file",
             "OBJECT_PT_visibility", "OBJECT_PT_custom_props", "VIEWLAYER_PT_layer", "WORLD_PT_context_world")
MUST_NOT_SHOW = ("CYCLES_RENDER_PT_sampling", "RENDER_PT_eevee_next_sampling", "RENDER_PT_stereoscopy",
                 "DATA_PT_light", "CYCLES_LIGHT_PT_light", "DATA_PT_EEVEE_light")


class PanelStandIn:
    """`self` for a panel class's draw without Blender's Panel instance: the class's
    attributes and methods (bound to the stand-in) and a recording layout."""

    def __init__(self, cls, record):
        self._cls, self.layout = cls, RecordingLayout(record)

    def __getattr__(self, name):
        import inspect

        raw = inspect.getattr_static(self._cls, name)
        if isinstance(raw, (staticmethod, classmethod)) or not callable(raw):
            return getattr(self._cls, name)
        return raw.__get__(self)


class RecordingLayout:
    """A stand-in for bpy.types.UILayout (panels need a window for a real one): records
    every prop() and operator() a panel's draw makes."""

    def __init__(self, record):
        self.record = record
        self.use_property_split = self.use_property_decorate = self.active = self.enabled = True

    def prop(self, data, name, **kwargs):
        self.record.append(("prop", type(data).__name__, name))

    def operator(self, idname, **kwargs):
        self.record.append(("operator", idname))

    def label(self, **kwargs):
        self.record.append(("label", kwargs.get("text", "")))

    def _child(self, *args, **kwargs):
        return RecordingLayout(self.record)

    row = column = box = split = _child

    def __getattr__(self, name):  # template_*, separator, menu, panel, ...: a child that records
        return self._child


def _context(scene):
    camera = scene.camera
    light = next((o for o in bpy.data.objects if o.type == "LIGHT"), None)
    volume = next(o for o in bpy.data.objects if o.type == "VOLUME")
    context = SimpleNamespace(engine=scene.render.engine, scene=scene, view_layer=bpy.context.view_layer,
                              camera=camera.data, light=light.data if light else None, object=volume,
                              volume=volume.data, world=scene.world, mesh=None,
                              space_data=SimpleNamespace(pin_id=None), active_object=volume, render=scene.render)
    context.path_resolve = lambda path: getattr(context, path)  # what custom-property panels poll with
    return context


def panels(smv):
    """Poll Blender's panels and FIRESMOKE's own with the engine set; draw FIRESMOKE's
    settings panels into a recording layout; look at the settings' RNA; unregister."""
    from firesmoke_addon.blender import engine
    from firesmoke_addon.render.passes import passes

    scene = imported_scene(smv, 3.0, 16)
    bpy.ops.object.light_add(type="POINT")
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    context = _context(scene)
    polls = {}
    for name in MUST_SHOW + MUST_NOT_SHOW:
        cls = getattr(bpy.types, name, None)
        polls[name] = None if cls is None else bool(cls.poll(context))
    missing = [name for name in engine.BLENDER_PANELS if not hasattr(bpy.types, name)]
    without_compat = [name for name in engine.BLENDER_PANELS
                      if hasattr(bpy.types, name) and "FIRESMOKE" not in getattr(bpy.types, name).COMPAT_ENGINES]
    record = []
    for cls in (*engine.SETTINGS_PANELS, engine.FIRESMOKE_PT_passes, engine.FIRESMOKE_PT_cross_check):
        cls.draw(PanelStandIn(cls, record), context)
    light_record = []
    engine.FIRESMOKE_PT_light.draw(PanelStandIn(engine.FIRESMOKE_PT_light, light_record), context)
    own_polls = {cls.__name__: bool(cls.poll(context)) for cls in engine.CLASSES if hasattr(cls, "poll")}
    # Blender's own panels drawn with FIRESMOKE as the engine: what they show, or how they fail.
    blender_draws = {}
    for name in MUST_SHOW:
        drawn_props = []
        cls = getattr(bpy.types, name)
        try:
            cls.draw(PanelStandIn(cls, drawn_props), context)
            blender_draws[name] = sorted({r[2] for r in drawn_props if r[0] == "prop"})
        except Exception as exc:  # noqa: BLE001 - the test shows which panel failed and why
            blender_draws[name] = f"{type(exc).__name__}: {exc}"
    drawn = [name for kind, owner, *rest in record if kind == "prop" and owner == "FiresmokeSceneSettings"
             for name in rest]
    pass_toggles = [rest[-1] for kind, *rest in record if kind == "prop" and rest[0] in ("ViewLayer",
                                                                                         "FiresmokeViewLayerSettings")]
    rna = {}
    for prop in scene.firesmoke.bl_rna.properties:
        if prop.identifier in ("rna_type", "name"):  # every PropertyGroup has these
            continue
        info = {"label": prop.name, "description": prop.description, "type": prop.type, "subtype": prop.subtype}
        if prop.type in ("INT", "FLOAT"):
            info.update(hard=[prop.hard_min, prop.hard_max], soft=[prop.soft_min, prop.soft_max],
                        unit=getattr(prop, "unit", "NONE"))
        if prop.type == "ENUM":
            info["items"] = {item.identifier: item.description for item in prop.enum_items}
        rna[prop.identifier] = info
    scene.render.engine = "CYCLES"
    cycles_polls = {name: bool(getattr(bpy.types, name).poll(_context(scene))) for name in ("RENDER_PT_format",)}
    firesmoke_with_cycles = bool(engine.FIRESMOKE_PT_sampling.poll(_context(scene)))
    firesmoke_addon.unregister()
    left = [name for name in engine.BLENDER_PANELS
            if hasattr(bpy.types, name) and "FIRESMOKE" in getattr(bpy.types, name).COMPAT_ENGINES]
    return {"polls": polls, "blender_draws": blender_draws, "light_panel": [r[2] for r in light_record if r[0] == "prop"], "missing": missing, "without_compat": without_compat, "own_polls": own_polls,
            "drawn": drawn, "operators": [r[1] for r in record if r[0] == "operator"], "pass_toggles": pass_toggles,
            "pass_names": [p.name for p in passes()], "rna": rna, "cycles_polls": cycles_polls,
            "firesmoke_with_cycles": firesmoke_with_cycles, "left_after_unregister": left,
            "version_specific": sorted(engine.VERSION_SPECIFIC_PANELS), "version": list(bpy.app.version)}


def _read_multilayer(path):
    from firesmoke_addon.render.images import read_multilayer_exr

    return read_multilayer_exr(path)


def passes_render(smv, out_dir, background):
    """A FIRESMOKE render with every pass on, written as a multilayer EXR, with an opaque
    and with a transparent film; each pass saved as out_dir/{opaque,transparent}_NAME.npy."""
    scene = imported_scene(smv, 3.0, 24)
    from firesmoke_addon.blender.final import enable_all_passes

    enable_all_passes(bpy.context.view_layer)
    scene.firesmoke.samples = 3
    # FIRESMOKE's background is the world's: a plain Background node of that radiance.
    world = scene.world or bpy.data.worlds.new("test world")
    scene.world = world
    world.use_nodes = True
    node = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    node.inputs["Color"].default_value = (*(float(v) for v in background.split(",")), 1.0)
    node.inputs["Strength"].default_value = 1.0
    if hasattr(scene.render.image_settings, "media_type"):  # Blender 5: multilayer is a media type
        scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
    scene.render.image_settings.file_format = "OPEN_EXR_MULTILAYER"
    scene.render.image_settings.color_depth = "32"
    names = {}
    for film, transparent in (("opaque", False), ("transparent", True)):
        scene.render.film_transparent = transparent
        scene.render.filepath = os.path.join(out_dir, f"{film}.exr")
        bpy.ops.render.render(write_still=True)
        read = _read_multilayer(scene.render.filepath)
        names[film] = sorted(read)
        for name, pixels in read.items():
            np.save(os.path.join(out_dir, f"{film}_{name}.npy"), pixels)
    return {"names": names}


def camera_refusals(smv):
    """A final render and the viewport preview through the camera, for an orthographic
    camera, a lens shift and depth of field: the engine's error and the preview's."""
    from firesmoke_addon.blender import final, viewport

    scene = imported_scene(smv, 3.0, 16)
    scene.firesmoke.samples = 1
    cam = scene.camera.data
    out = {}
    for case in ("ortho", "shift", "dof", "fine"):
        cam.type = "ORTHO" if case == "ortho" else "PERSP"
        cam.shift_x = 0.1 if case == "shift" else 0.0
        cam.dof.use_dof = case == "dof"
        raised = None
        try:
            bpy.ops.render.render()
        except RuntimeError as exc:
            raised = str(exc)
        error = final.last_render.get("error")
        preview = viewport.Preview()
        preview.update(bpy.context.evaluated_depsgraph_get())
        region = SimpleNamespace(width=64, height=48)
        data = SimpleNamespace(view_perspective="CAMERA", view_matrix=scene.camera.matrix_world.inverted(),
                               window_matrix=scene.camera.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(),
                                                                             x=64, y=48))
        preview.request(region, data)
        out[case] = {"final": error, "raised": raised, "preview": preview.error, "job": preview.job is not None}
        preview.stop()
    return out


def missing_volume_file(smv, out_dir):
    """A final render whose volume's .vdb file has gone (moved cache folder): what the
    engine reports, whether Blender's operator raised it, and that Blender goes on (a
    second render after the file is back)."""
    from firesmoke_addon.blender import final

    scene = imported_scene(smv, 3.0, 16)
    scene.firesmoke.samples = 1
    volume = next(o for o in bpy.data.objects if o.type == "VOLUME").data
    saved = volume.filepath
    volume.filepath = os.path.join(out_dir, "gone", "tiny_burner_0001.vdb")
    raised = None
    try:
        bpy.ops.render.render()
    except RuntimeError as exc:
        raised = str(exc)
    error = final.last_render.get("error")
    volume.filepath = saved
    bpy.ops.render.render()
    return {"error": error, "raised": raised, "after": final.last_render.get("error"),
            "samples_after": final.last_render.get("samples_done")}


def viewport_thread(smv):
    """The viewport preview's job on a worker thread (drawing needs a GPU, which a
    background process has not; the job does not): request() returns while the job's
    first pass is held back, the job's passes run on another thread, it stops at the
    scene's samples, a moved view or a changed setting replaces it (the old one
    cancelled; a moved view takes over its renderer and lighting cache), an orthographic view is refused with a message. Also: looking through
    the scene camera, it renders the final render's camera."""
    from mathutils import Matrix

    from firesmoke_addon.blender import sync, viewport

    scene = imported_scene(smv, 3.0, 16)
    scene.firesmoke.samples = 3
    depsgraph = bpy.context.evaluated_depsgraph_get()
    cam = scene.camera
    view = cam.matrix_world.inverted()
    window = cam.calc_matrix_camera(depsgraph, x=64, y=48)
    _, matrix = sync.render_scene(depsgraph, scene.firesmoke)
    final = sync.camera(depsgraph, matrix.inverted(), 64, 48)
    preview_cam = viewport.camera_from_view(view, window, matrix.inverted(), 64, 48)

    gate, threads = threading.Event(), []
    plain = viewport.Marcher

    class HeldBack(plain):
        def render(self, samples, *args, **kwargs):
            threads.append(threading.get_ident())
            gate.wait(30)
            return super().render(samples, *args, **kwargs)

    viewport.Marcher = HeldBack
    preview = viewport.Preview()
    preview.update(depsgraph)
    region = SimpleNamespace(width=640, height=480)
    data = SimpleNamespace(view_perspective="PERSP", view_matrix=view, window_matrix=window)
    preview.request(region, data)
    returned_while_held = preview.job.is_alive() and preview.latest()[0] is None
    gate.set()
    first = preview.job
    first.join(60)
    image, samples = preview.latest()
    same_job_again = (preview.request(region, data), preview.job is first)[1]
    moved = SimpleNamespace(view_perspective="PERSP", view_matrix=view @ Matrix.Translation((0.1, 0, 0)),
                            window_matrix=window)
    preview.request(region, moved)
    second = preview.job
    second.join(60)
    scene.firesmoke.samples = 5
    preview.update(bpy.context.evaluated_depsgraph_get())
    preview.request(region, moved)
    third = preview.job
    third.join(60)
    ortho = SimpleNamespace(view_perspective="ORTHO", view_matrix=view, window_matrix=Matrix.Identity(4))
    preview.request(region, ortho)
    viewport.Marcher = plain
    return {"final": [list(final.position), list(final.look_at), final.fov_y_deg],
            "preview": [list(preview_cam.position), list(preview_cam.look_at), preview_cam.fov_y_deg],
            "returned_while_held": returned_while_held, "main_thread": threading.get_ident(),
            "job_threads": sorted(set(threads)), "image_shape": list(image.shape),
            "image_max": float(image[..., :3].max()), "samples": samples, "same_job_again": same_job_again,
            "first_cancelled": first.cancelled.is_set(), "second_samples": second.latest()[1],
            "third_samples": third.latest()[1], "second_cancelled": second.cancelled.is_set(),
            "moved_view_kept_the_renderer": second.marcher is first.marcher,
            "changed_setting_made_a_new_one": third.marcher is not second.marcher,
            "ortho_job": preview.job is not None, "ortho_error": preview.error}


def camera_moves_over_one_frame(smv, out_dir):
    """Two final renders of one FDS frame in cache mode, the camera moved between them: the
    second takes over the first's renderer (its lighting cache), and its image equals a
    render from a renderer made anew for that camera."""
    from mathutils import Matrix

    from firesmoke_addon.blender import final as render
    from firesmoke_addon.blender.cycles import render_exr

    scene = imported_scene(smv, 3.0, 16)
    scene.firesmoke.samples = 2
    scene.firesmoke.error_budget = "off"
    render_exr(scene, os.path.join(out_dir, "first.exr"))
    first = next(iter(render._kept.values()))
    scene.camera.matrix_world = Matrix.Translation((0.05, 0.0, 0.0)) @ scene.camera.matrix_world
    moved = render_exr(scene, os.path.join(out_dir, "moved.exr"))
    kept = next(iter(render._kept.values())) is first
    render._kept.clear()
    fresh = render_exr(scene, os.path.join(out_dir, "fresh.exr"))
    return {"kept": kept, "mode": scene.firesmoke.mode, "same_image": bool(np.array_equal(moved, fresh)),
            "image_max": float(moved[..., :3].max())}


def denoise(smv, out_dir):
    """Final renders of tiny_burner at 2 spp with Denoise off, on, and off again, and one
    at 256 spp as the reference; the compositor's nodes after each switch."""
    from firesmoke_addon.blender.cycles import render_exr
    from firesmoke_addon.blender.final import DENOISE_NODE, _compositor_tree

    scene = imported_scene(smv, 4.0, 48)
    scene.firesmoke.single_scattering = True
    # The thesis estimator: at 2 spp its scattered light is noisy, which is what the
    # denoiser is for (the default cache's is not: its 2 spp differ from 256 by the edges).
    scene.firesmoke.mode = "thesis"
    images, nodes = {}, {}
    for label, samples, on in (("noisy", 2, False), ("denoised", 2, True), ("off_again", 2, False),
                               ("reference", 256, False)):
        scene.firesmoke.denoise = on
        scene.firesmoke.samples = samples
        scene.firesmoke.samples_per_pass = 32
        tree = _compositor_tree(scene, create=False)
        nodes[label] = sorted(n.name for n in tree.nodes) if tree else []
        images[label] = render_exr(scene, os.path.join(out_dir, label + ".exr"))
        np.save(os.path.join(out_dir, label + ".npy"), images[label])
    return {"nodes": nodes, "denoise_node": DENOISE_NODE}


def extension_enabled(zip_path, smv, out):
    """Install the built extension zip the way a user does and enable it, then run the
    headless command's main() in that same Blender."""
    result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                      enable_on_install=True)
    enabled = [a.module for a in bpy.context.preferences.addons if a.module.endswith("firesmoke")]
    registered = hasattr(bpy.types.Scene, "firesmoke")
    import importlib

    # The headless command of the installed extension itself, then the repository's.
    args = [smv, "--time", "3", "--width", "16", "--height", "16", "--spp", "2", "--out"]
    codes = {}
    for label, package in (("extension", enabled[0]), ("repository", "firesmoke_addon")):
        main = importlib.import_module(package + ".blender.cli").main
        codes[label] = main([*args, f"{out}_{label}.png"])
        codes[label + "_written"] = os.path.exists(f"{out}_{label}.png")
    still_enabled = [a.module for a in bpy.context.preferences.addons if a.module.endswith("firesmoke")]
    return {"install": sorted(result), "enabled": enabled, "registered_before": registered, "codes": codes,
            "preferences_after": still_enabled}


def sync_baseline(smv):
    """blender/sync.py on the scene tests/data/sync_baseline was recorded from (its "how"):
    the grid, the camera at four sensor fits, the lamps and the surfaces it hands the core."""
    from mathutils import Euler, Matrix

    from firesmoke_addon.blender import sync

    scene = imported_scene(smv, 12.0, 16)
    case = next(o for o in scene.objects if o.get("firesmoke_role") == "case")
    case.matrix_world = Matrix.Translation((0.7, -1.3, 0.25)) @ Euler((0.0, 0.0, 0.6)).to_matrix().to_4x4()
    for kind, location, rotation, energy, colour in [
            ("POINT", (2.0, 1.0, 2.2), (0.0, 0.0, 0.0), 150.0, (1.0, 0.9, 0.8)),
            ("SPOT", (0.5, 3.0, 2.0), (0.9, 0.2, -0.4), 300.0, (0.7, 0.8, 1.0)),
            ("SUN", (0.0, 0.0, 5.0), (0.3, -0.5, 1.1), 3.0, (1.0, 1.0, 0.95)),
            ("AREA", (1.5, 2.0, 2.3), (0.2, 0.1, 0.0), 80.0, (0.9, 1.0, 1.0))]:
        data = bpy.data.lights.new(kind.lower(), kind)
        data.energy, data.color = energy, colour
        if kind == "SPOT":
            data.spot_size, data.spot_blend = 0.8, 0.3
        if kind == "AREA":
            data.shape, data.size, data.size_y = "RECTANGLE", 0.4, 0.7
        obj = bpy.data.objects.new(kind.lower(), data)
        obj.location, obj.rotation_euler = location, rotation
        scene.collection.objects.link(obj)
    scene.firesmoke.density_to_extinction = 8700.0
    warnings = []
    lit, to_local = sync.lit_scene(bpy.context.evaluated_depsgraph_get(), scene.firesmoke, warnings)
    cameras = []
    for width, height, fit in [(64, 48, "AUTO"), (48, 64, "AUTO"), (64, 48, "VERTICAL"), (64, 48, "HORIZONTAL")]:
        scene.camera.data.sensor_fit = fit
        c = sync.camera(bpy.context.evaluated_depsgraph_get(), to_local, width, height)
        cameras.append({"position": list(c.position), "look_at": list(c.look_at), "up": list(c.up),
                        "fov_y_deg": c.fov_y_deg})
    g = lit.grid
    return {"grid": {"min_corner_m": list(g.min_corner_m), "spacing_m": list(g.spacing_m), "shape": list(g.shape)},
            "cameras": cameras, "lamps": [{k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(lamp).items()}
                                          for lamp in lit.lamps],
            "triangles": lit.surfaces.triangles.tolist(), "albedo": lit.surfaces.albedo.tolist(),
            "warnings": warnings}


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from scenario import main

    main(globals())
