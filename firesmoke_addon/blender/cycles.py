"""Cycles cross-check: the same objects, camera and lamps rendered by Cycles from the grids
the FIRESMOKE engine renders (crosscheck.py has the physics and the emission scale K).

    with cycles_scene(scene) as setup:      # Cycles set up, the FDS volume swapped out
        bpy.ops.render.render(write_still=True)
    image = exr_pixels * setup.emission_scale

`cycles_scene` changes the scene only inside the `with`: on exit (also on error) the
engine, the lamps, the world and the objects' visibility are as they were, and the
Cycles volume object is removed, unless `keep=True` (then it stays, shown only in
Cycles renders, and the view exposure is raised by log2 K so Cycles' image looks right).
"""

import contextlib
import math
import os
import tempfile
import time
from dataclasses import dataclass

import bpy
import numpy as np

from ..crosscheck import EMISSION_CHANNELS, cycles_grids, write_cycles_vdb
from ..fds.grid import GridSpec
from . import sync

ROLE = "firesmoke_role"  # custom property marking objects the cross-check made


@dataclass
class CyclesSetup:
    object: object
    emission_scale: float
    vdb_path: str


def _material(name: str, g: float) -> bpy.types.Material:
    """Absorption + scattering (HG, g) + emission from the cross-check's grids."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")

    def attribute(grid: str):
        node = nodes.new("ShaderNodeAttribute")
        node.attribute_type = "GEOMETRY"
        node.attribute_name = grid
        return node.outputs["Fac"]

    absorb = nodes.new("ShaderNodeVolumeAbsorption")
    # Cycles absorbs density x (1 - Color): black absorbs fully, white not at all.
    absorb.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    links.new(attribute("sigma_a"), absorb.inputs["Density"])
    scatter = nodes.new("ShaderNodeVolumeScatter")
    scatter.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)  # scatters density x Color
    scatter.inputs["Anisotropy"].default_value = g
    links.new(attribute("sigma_s"), scatter.inputs["Density"])
    colour = nodes.new("ShaderNodeCombineColor")
    for socket, grid in zip(("Red", "Green", "Blue"), EMISSION_CHANNELS):
        links.new(attribute(grid), colour.inputs[socket])
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0  # a volume Emission of colour c adds c per metre
    links.new(colour.outputs["Color"], emit.inputs["Color"])
    add1 = nodes.new("ShaderNodeAddShader")
    add2 = nodes.new("ShaderNodeAddShader")
    links.new(absorb.outputs[0], add1.inputs[0])
    links.new(scatter.outputs[0], add1.inputs[1])
    links.new(add1.outputs[0], add2.inputs[0])
    links.new(emit.outputs[0], add2.inputs[1])
    links.new(add2.outputs[0], out.inputs["Volume"])
    mat.cycles.volume_sampling = "MULTIPLE_IMPORTANCE"
    mat.cycles.volume_interpolation = "LINEAR"
    return mat


def _black_material() -> bpy.types.Material:
    """A surface that reflects and emits nothing: FIRESMOKE's obstructions only block."""
    mat = bpy.data.materials.new("firesmoke black obstruction")
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    mat.node_tree.links.new(diffuse.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    return mat


def _settings(scene, samples: int, max_bounces: int) -> None:
    """Cycles settings for an unbiased, converging volume render comparable pixel for pixel."""
    c = scene.cycles
    c.device = "CPU"
    c.samples = samples
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.sample_clamp_direct = 0.0   # clamping is a bias
    c.sample_clamp_indirect = 0.0
    c.volume_bounces = max_bounces
    c.max_bounces = max_bounces
    c.transparent_max_bounces = max_bounces
    c.pixel_filter_type = "BOX"   # FIRESMOKE samples each pixel uniformly
    c.filter_width = 1.0
    c.seed = scene.firesmoke.seed
    if hasattr(c, "volume_biased"):  # Blender 5: null-scattering tracking, unbiased
        c.volume_biased = False
    else:                            # Blender 4: ray marching; fine steps keep its bias small
        c.volume_step_rate = 0.25
        c.volume_max_steps = 4096


@contextlib.contextmanager
def cycles_scene(scene, samples: int = 64, upsample: int = 4, keep: bool = False, folder: str | None = None):
    """Set `scene` up for Cycles from the FIRESMOKE scene of the current frame (module
    docstring); yields a CyclesSetup."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    props = scene.firesmoke
    render_scene, matrix, source = sync.render_scene(depsgraph, props, with_object=True)
    # The importer's obstruction boxes as black surfaces where the scene has them: sharp
    # edges where the flame meets the couch, as FIRESMOKE's solid voxels have.
    obstructions = [o for o in scene.objects if o.get(ROLE) == "obstructions" and not o.hide_render]
    grids = cycles_grids(render_scene, upsample, solids_as_volume=not obstructions)
    if bpy.app.version < (5, 0, 0):
        # Blender 4 samples a VDB voxel half a voxel above its OpenVDB position (fixed in
        # Blender 5, PR 138449): shift this file so Cycles sees the voxels where they are.
        g = grids.grid
        grids.grid = GridSpec(tuple(c - 0.5 * d for c, d in zip(g.min_corner_m, g.spacing_m)), g.spacing_m, g.shape)
    k = grids.emission_scale
    folder = folder or os.path.join(os.path.dirname(bpy.data.filepath) if bpy.data.filepath
                                    else tempfile.gettempdir(), "firesmoke_cache", "cycles")
    os.makedirs(folder, exist_ok=True)
    path = write_cycles_vdb(os.path.join(folder, f"{bpy.path.clean_name(source.name)}_{scene.frame_current:04d}"
                                                  ".vdb"), grids)
    volume = bpy.data.volumes.new(f"{source.name} (Cycles)")
    volume.filepath = path
    volume.render.clipping = 0.0        # Cycles drops values below this: a bias
    volume.render.precision = "FULL"
    volume.materials.append(_material(f"{source.name} (Cycles)", props.g))
    obj = bpy.data.objects.new(f"{source.name} (Cycles)", volume)
    obj[ROLE] = "cycles"
    obj.matrix_world = matrix
    scene.collection.objects.link(obj)

    saved_engine = scene.render.engine
    hidden = [o for o in scene.objects if o is not obj and o.type in ("VOLUME", "MESH") and not o.hide_render
              and o not in obstructions]
    black = _black_material() if obstructions else None
    saved_materials = [(o.data, list(o.data.materials)) for o in obstructions]
    lamps = [(o.data, o.data.energy) for o in scene.objects if o.type == "LIGHT"]
    world = scene.world or bpy.data.worlds.new("firesmoke world")
    scene.world = world
    world.use_nodes = True
    background = next((n for n in world.node_tree.nodes if n.type == "BACKGROUND"), None)
    if background is None:
        background = world.node_tree.nodes.new("ShaderNodeBackground")
        output = next((n for n in world.node_tree.nodes if n.type == "OUTPUT_WORLD"), None) or \
            world.node_tree.nodes.new("ShaderNodeOutputWorld")
        world.node_tree.links.new(background.outputs[0], output.inputs["Surface"])
    saved_world = (tuple(background.inputs["Color"].default_value), background.inputs["Strength"].default_value)
    try:
        scene.render.engine = "CYCLES"
        _settings(scene, samples, props.max_depth)
        # The FDS volume renders from the cross-check's grids instead; the obstructions are
        # the importer's mesh in black, or (without it) opaque voxels in those grids.
        for o in hidden:
            o.hide_render = True
        for mesh, _ in saved_materials:
            mesh.materials.clear()
            mesh.materials.append(black)
        for light, energy in lamps:
            light.energy = energy / k
        background.inputs["Color"].default_value = (*(c / k for c in props.background), 1.0)
        background.inputs["Strength"].default_value = 1.0
        if keep:
            scene.view_settings.exposure += math.log2(k)
        yield CyclesSetup(obj, k, path)
    finally:
        if not keep:
            scene.render.engine = saved_engine
            for o in hidden:
                o.hide_render = False
            for mesh, materials in saved_materials:
                mesh.materials.clear()
                for m in materials:
                    mesh.materials.append(m)
            if black is not None:
                bpy.data.materials.remove(black)
            for light, energy in lamps:
                light.energy = energy
            background.inputs["Color"].default_value = saved_world[0]
            background.inputs["Strength"].default_value = saved_world[1]
            material = volume.materials[0]
            bpy.data.objects.remove(obj)
            bpy.data.volumes.remove(volume)
            bpy.data.materials.remove(material)


def render_exr(scene, path: str) -> np.ndarray:
    """Render the scene's current frame to a float EXR and read it back as (h, w, 4),
    top row first (Render Result pixels cannot be read from Python)."""
    scale = scene.render.resolution_percentage / 100.0
    width, height = int(scene.render.resolution_x * scale), int(scene.render.resolution_y * scale)
    saved = (scene.render.filepath, scene.render.image_settings.file_format, scene.render.image_settings.color_depth)
    scene.render.filepath = path
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    try:
        bpy.ops.render.render(write_still=True)
    finally:
        scene.render.filepath, scene.render.image_settings.file_format, scene.render.image_settings.color_depth = saved
    image = bpy.data.images.load(path, check_existing=False)
    pixels = np.array(image.pixels[:], np.float32).reshape(height, width, 4)[::-1]
    bpy.data.images.remove(image)
    return np.ascontiguousarray(pixels)


def compare_engines(scene, folder: str, cycles_samples: int = 64, name: str = "frame") -> dict:
    """Render the current frame with FIRESMOKE (its settings as they are) and with Cycles
    from the same grids; write both images and the difference as PNG (one exposure) and
    the linear images as EXR; return times, RMS (0-255 sRGB) and relative L2."""
    from .. import images
    from ..crosscheck import compare

    os.makedirs(folder, exist_ok=True)
    saved_engine = scene.render.engine
    scene.render.engine = "FIRESMOKE"
    t = time.perf_counter()
    firesmoke = render_exr(scene, os.path.join(folder, f"{name}_firesmoke.exr"))
    firesmoke_s = time.perf_counter() - t
    t = time.perf_counter()
    with cycles_scene(scene, samples=cycles_samples) as setup:
        cycles = render_exr(scene, os.path.join(folder, f"{name}_cycles_scaled.exr"))
    cycles_s = time.perf_counter() - t
    scene.render.engine = saved_engine
    cycles[..., :3] *= np.float32(setup.emission_scale)
    os.remove(os.path.join(folder, f"{name}_cycles_scaled.exr"))
    result = compare(cycles, firesmoke)
    paths = {}
    for label, pixels in (("firesmoke", firesmoke), ("cycles", cycles)):
        paths[label] = images.write_png(os.path.join(folder, f"{name}_{label}.png"),
                                        images.to_srgb8(pixels, result.exposure))
    paths["difference"] = images.write_png(os.path.join(folder, f"{name}_difference.png"), result.difference_srgb)
    return {"firesmoke_s": firesmoke_s, "cycles_s": cycles_s, "cycles_samples": cycles_samples,
            "emission_scale": setup.emission_scale, "rms_255": result.rms_255, "rel_l2": result.rel_l2,
            "exposure": result.exposure, "images": paths}


class FIRESMOKE_OT_cycles_compare(bpy.types.Operator):
    """Render the current frame with FIRESMOKE and with Cycles from the same grids, and write
    both images and their difference next to the .blend (firesmoke_compare/)"""

    bl_idname = "firesmoke.cycles_compare"
    bl_label = "Compare with Cycles"

    samples: bpy.props.IntProperty(name="Cycles Samples", default=64, min=1,
                                   description="Cycles samples per pixel (the difference includes its noise)")

    def execute(self, context):
        base = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else tempfile.gettempdir()
        try:
            info = compare_engines(context.scene, os.path.join(base, "firesmoke_compare"), self.samples,
                                   f"frame_{context.scene.frame_current:04d}")
        except (sync.SyncError, ValueError, OSError, RuntimeError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"FIRESMOKE {info['firesmoke_s']:.1f} s, Cycles {info['cycles_s']:.1f} s: RMS "
                              f"{info['rms_255']:.2f}/255, relative L2 {100 * info['rel_l2']:.1f}%; images in "
                              f"{os.path.dirname(info['images']['difference'])}")
        return {"FINISHED"}


class FIRESMOKE_OT_cycles_setup(bpy.types.Operator):
    """Build a Cycles material for the FDS volume from the same grids the FIRESMOKE engine
    renders, and switch the scene to Cycles (the image is scaled by the view exposure)"""

    bl_idname = "firesmoke.cycles_setup"
    bl_label = "Cycles Cross-Check Setup"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012 - Blender reads a set

    samples: bpy.props.IntProperty(name="Samples", default=256, min=1,
                                   description="Cycles samples per pixel")

    def execute(self, context):
        try:
            with cycles_scene(context.scene, self.samples, keep=True) as setup:
                pass
        except (sync.SyncError, ValueError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Cycles set up from {setup.vdb_path}; emission scaled by 1/{setup.emission_scale:.4g} "
                              f"and the view exposure raised by {math.log2(setup.emission_scale):.2f} stops")
        return {"FINISHED"}


CLASSES = (FIRESMOKE_OT_cycles_setup, FIRESMOKE_OT_cycles_compare)
