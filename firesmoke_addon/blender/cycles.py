"""Cycles cross-check: the same objects, camera and lamps rendered by Cycles from the grids
the FIRESMOKE engine renders (crosscheck.py has the physics and the emission scale K).

    with cycles_scene(scene) as setup:      # Cycles set up, the FDS volume swapped out
        bpy.ops.render.render(write_still=True)
    image = exr_pixels * setup.emission_scale

`cycles_scene` changes the scene only inside the `with`: on exit (also on error) the
engine, the lamps, the world, the objects' visibility and the surfaces' materials
are as they were, and the Cycles volume is removed. `build_crosscheck_scene` (the
*Cycles Cross-Check Setup* button) leaves the artist's scene alone altogether: it makes
(or remakes) a separate scene "NAME (Cycles cross-check)" that links the same camera and
holds its own copies of the lamps, the scene's surfaces and the world, scaled by 1/K, with the
view exposure raised by log2 K. Both are in Render Properties > FIRESMOKE Cycles
Cross-Check (FIRESMOKE_PT_crosscheck).
"""

import contextlib
import math
import os
import tempfile
import time
from dataclasses import dataclass

import bpy
import numpy as np

from ..fds.grid import GridSpec
from ..render.crosscheck import EMISSION_CHANNELS, cycles_grids, write_cycles_vdb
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


def base_colour(material) -> tuple[float, float, float]:
    """A material's base colour (linear RGB) as FIRESMOKE shades it (sync.material_albedo:
    its Principled or Diffuse BSDF's plain colour, else its viewport colour; Blender's 0.8
    grey for no material), so both engines see the same surface."""
    return sync.material_albedo(material, [])


def _diffuse_material(name: str, rgb) -> bpy.types.Material:
    """A Lambertian surface of one colour, as FIRESMOKE shades scene meshes (opaque,
    Lambertian, their material's base colour)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (*rgb, 1.0)
    diffuse.inputs["Roughness"].default_value = 0.0  # Lambert (Oren-Nayar at 0)
    mat.node_tree.links.new(diffuse.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    mat[ROLE] = "cycles"
    return mat


def _diffuse_twins(materials) -> list:
    """For each material slot's material, a diffuse material of its base colour."""
    return [_diffuse_material(f"{m.name if m else 'none'} (Cycles diffuse)", base_colour(m)) for m in materials]


def _settings(scene, samples: int, max_depth: int) -> None:
    """Cycles settings for an unbiased, converging volume render comparable pixel for pixel.
    max_depth: FIRESMOKE's, the path's segments; Cycles counts bounces after the first
    scattering or surface (0: direct light alone), two fewer."""
    c = scene.cycles
    c.device = "CPU"
    c.samples = samples
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.sample_clamp_direct = 0.0   # clamping is a bias
    c.sample_clamp_indirect = 0.0
    c.volume_bounces = c.max_bounces = max(0, max_depth - 2)
    c.transparent_max_bounces = max(max_depth, 64)  # volume boundaries are not light bounces
    c.pixel_filter_type = "BOX"   # FIRESMOKE samples each pixel uniformly
    c.filter_width = 1.0
    c.seed = scene.firesmoke.seed
    if hasattr(c, "volume_biased"):  # Blender 5: null-scattering tracking, unbiased
        c.volume_biased = False
    else:                            # Blender 4: ray marching; fine steps keep its bias small
        c.volume_step_rate = 0.25
        c.volume_max_steps = 4096


def _world_background(world):
    """The world's Background node (made, wired to the output, if it has none)."""
    world.use_nodes = True
    background = next((n for n in world.node_tree.nodes if n.type == "BACKGROUND"), None)
    if background is None:
        background = world.node_tree.nodes.new("ShaderNodeBackground")
        output = next((n for n in world.node_tree.nodes if n.type == "OUTPUT_WORLD"), None) or \
            world.node_tree.nodes.new("ShaderNodeOutputWorld")
        world.node_tree.links.new(background.outputs[0], output.inputs["Surface"])
    return background


class _RenderVisible:
    """The context's (viewport) depsgraph as a final render sees it: without the objects
    hidden from renders. The viewport depsgraph keeps them, so a fire-lights object the
    artist hid (smoke without fire) would still light the Cycles side."""

    def __init__(self, depsgraph):
        self.scene = depsgraph.scene
        self.objects = [o for o in depsgraph.objects if not o.hide_render]


def _crosscheck_volume(scene, samples_folder: str | None, upsample: int):
    """The cross-check's grids of the current frame written to a .vdb, and a Volume
    object (not linked anywhere yet) with the cross-check material: (object, K, path,
    the surface objects, the FDS volume object). The surfaces are what FIRESMOKE renders as
    surfaces (sync.surfaces: every visible mesh but the fire lights'), drawn by Cycles as
    diffuse surfaces of the same colours; the volume has no solid voxels, as in FIRESMOKE."""
    depsgraph = _RenderVisible(bpy.context.evaluated_depsgraph_get())
    props = scene.firesmoke
    render_scene, matrix, source = sync.render_scene(depsgraph, props, with_object=True)
    surfaces = [o for o in scene.objects if o.type in sync.SURFACE_TYPES and not o.hide_render
                and o.get(ROLE) not in sync.NOT_SURFACES]
    if getattr(props, "interpolation", "nearest") == "trilinear":
        upsample = 1  # FIRESMOKE interpolates the cell centres as Cycles does: give Cycles the cells themselves
    grids = cycles_grids(render_scene, upsample)  # no solid voxels: sync gives the scene's meshes instead
    if bpy.app.version < (5, 0, 0):
        # Blender 4 samples a VDB voxel half a voxel above its OpenVDB position (fixed in
        # Blender 5, PR 138449): shift this file so Cycles sees the voxels where they are.
        g = grids.grid
        grids.grid = GridSpec(tuple(c - 0.5 * d for c, d in zip(g.min_corner_m, g.spacing_m)), g.spacing_m, g.shape)
    folder = samples_folder or os.path.join(os.path.dirname(bpy.data.filepath) if bpy.data.filepath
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
    return obj, grids.emission_scale, path, surfaces, source


def _remove_volume_object(obj) -> None:
    volume = obj.data
    materials = [m for m in volume.materials if m is not None]
    bpy.data.objects.remove(obj)
    bpy.data.volumes.remove(volume)
    for m in materials:
        bpy.data.materials.remove(m)


def scene_differences(scene) -> list[str]:
    """What Cycles and FIRESMOKE would not see alike in `scene`: volumes FIRESMOKE leaves
    out (it renders the first), and what FIRESMOKE approximates (area lamps as points, a
    world that is more than a plain Background). Empty when both see the same scene."""
    notes = []
    volumes = [o for o in scene.objects if o.type == "VOLUME" and not o.hide_render and o.get(ROLE) != "cycles"]
    if len(volumes) > 1:
        notes.append(f"FIRESMOKE renders only the first volume ({volumes[0].name}); left out of Cycles too: "
                     + ", ".join(o.name for o in volumes[1:]))
    lamps = [o.name for o in scene.objects if o.type == "LIGHT" and not o.hide_render and o.data.type == "AREA"]
    if lamps:
        notes.append("area lamps FIRESMOKE renders as points with a cosine falloff, Cycles as areas: "
                     + ", ".join(lamps))
    world_notes: list[str] = []
    sync.world_background(scene, world_notes)
    return notes + world_notes


@contextlib.contextmanager
def cycles_scene(scene, samples: int = 64, upsample: int = 4, folder: str | None = None):
    """Set `scene` up for Cycles from the FIRESMOKE scene of the current frame (module
    docstring), and put everything back on exit; yields a CyclesSetup."""
    props = scene.firesmoke
    obj, k, path, surfaces, _ = _crosscheck_volume(scene, folder, upsample)
    scene.collection.objects.link(obj)
    saved_engine = scene.render.engine
    hidden = [o for o in scene.objects if o is not obj and o.type == "VOLUME" and not o.hide_render]
    saved_materials = [(o.data, list(o.data.materials)) for o in surfaces if o.type == "MESH"]
    twins = [(mesh, _diffuse_twins(materials)) for mesh, materials in saved_materials]
    lamps = [(o.data, o.data.energy) for o in scene.objects if o.type == "LIGHT"]
    environment = sync.world_background(scene)  # the artist's world, before it is swapped out
    saved_world = scene.world
    world = bpy.data.worlds.new("firesmoke cross-check world")
    scene.world = world
    background = _world_background(world)
    try:
        scene.render.engine = "CYCLES"
        _settings(scene, samples, props.max_depth)
        # The FDS volume renders from the cross-check's grids instead; every surface FIRESMOKE
        # renders is a diffuse surface of its own colour, as FIRESMOKE shades it.
        for o in hidden:
            o.hide_render = True
        for mesh, diffuse in twins:
            mesh.materials.clear()
            for m in diffuse:
                mesh.materials.append(m)
        for light, energy in lamps:
            light.energy = energy / k
        background.inputs["Color"].default_value = (*(c / k for c in environment), 1.0)
        background.inputs["Strength"].default_value = 1.0
        yield CyclesSetup(obj, k, path)
    finally:
        scene.render.engine = saved_engine
        for o in hidden:
            o.hide_render = False
        for mesh, materials in saved_materials:
            mesh.materials.clear()
            for m in materials:
                mesh.materials.append(m)
        for _, diffuse in twins:
            for m in diffuse:
                bpy.data.materials.remove(m)
        for light, energy in lamps:
            light.energy = energy
        scene.world = saved_world
        bpy.data.worlds.remove(world)
        _remove_volume_object(obj)


CROSSCHECK_OF = "firesmoke_crosscheck_of"  # on a cross-check scene: the name of the scene it checks


def remove_crosscheck_scene(scene) -> None:
    """Remove the cross-check scene made from `scene` and everything it owns."""
    for other in list(bpy.data.scenes):
        if other is scene or other.get(CROSSCHECK_OF) != scene.name:
            continue
        for obj in list(other.collection.all_objects):
            if obj.get(ROLE) != "cycles":
                continue  # the shared camera
            data, kind = obj.data, obj.type
            if kind == "VOLUME":
                _remove_volume_object(obj)
                continue
            bpy.data.objects.remove(obj)
            if kind == "LIGHT" and data is not None and data.users == 0:
                bpy.data.lights.remove(data)  # the copy; obstruction twins share the artist's mesh
        for m in [m for m in bpy.data.materials if m.get(ROLE) == "cycles" and m.users == 0]:
            bpy.data.materials.remove(m)
        world = other.world
        bpy.data.scenes.remove(other)
        if world is not None and world.users == 0:
            bpy.data.worlds.remove(world)


def build_crosscheck_scene(scene, samples: int = 256, upsample: int = 4, folder: str | None = None):
    """A separate scene "NAME (Cycles cross-check)" that renders the current frame of
    `scene` with Cycles as the cross-check does, leaving `scene` untouched: the same
    camera (linked), copies of the lamps and the surfaces, its own world and the
    Cycles volume, sources scaled by 1/K and the exposure raised by log2 K. Made again
    (the old one removed) on every call. Returns (the new scene, K)."""
    remove_crosscheck_scene(scene)
    props = scene.firesmoke
    obj, k, _, surfaces, _ = _crosscheck_volume(scene, folder, upsample)
    check = bpy.data.scenes.new(f"{scene.name} (Cycles cross-check)")
    check[CROSSCHECK_OF] = scene.name
    check.collection.objects.link(obj)
    check.camera = scene.camera
    if scene.camera is not None:
        check.collection.objects.link(scene.camera)
    for lamp in [o for o in scene.objects if o.type == "LIGHT" and not o.hide_render]:
        twin = lamp.copy()
        twin.data = lamp.data.copy()
        twin.data.energy = lamp.data.energy / k
        twin.parent = None
        twin.matrix_world = lamp.matrix_world.copy()
        twin[ROLE] = "cycles"
        check.collection.objects.link(twin)
    for ob in surfaces:
        twin = ob.copy()  # the mesh is shared; the diffuse materials sit on the object's slots
        twin.parent = None
        twin.matrix_world = ob.matrix_world.copy()
        twin[ROLE] = "cycles"
        for slot, diffuse in zip(twin.material_slots, _diffuse_twins(list(ob.data.materials))):
            slot.link = "OBJECT"
            slot.material = diffuse
        check.collection.objects.link(twin)
    world = bpy.data.worlds.new(f"{scene.name} (Cycles cross-check)")
    background = _world_background(world)
    background.inputs["Color"].default_value = (*(c / k for c in sync.world_background(scene)), 1.0)
    background.inputs["Strength"].default_value = 1.0
    check.world = world
    check.frame_start, check.frame_end = scene.frame_start, scene.frame_end
    check.frame_current = scene.frame_current
    for name in ("resolution_x", "resolution_y", "resolution_percentage", "fps", "fps_base"):
        setattr(check.render, name, getattr(scene.render, name))
    check.render.engine = "CYCLES"
    check.firesmoke.seed = props.seed
    _settings(check, samples, props.max_depth)
    check.view_settings.view_transform = scene.view_settings.view_transform
    check.view_settings.look = scene.view_settings.look
    check.view_settings.exposure = scene.view_settings.exposure + math.log2(k)
    return check, k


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


BLACK_RADIANCE = 1e-9  # W/(m2 sr): an image whose every pixel is below this is black


def compare_engines(scene, folder: str, cycles_samples: int = 64, name: str = "frame") -> dict:
    """Render the current frame with FIRESMOKE (its settings as they are) and with Cycles
    from the same grids; write both images and the difference as PNG (one exposure) and
    the linear images as EXR; return times, RMS (0-255 sRGB), relative L2 and `warnings`
    (both images black; what the two engines do not see alike). The scene is left as it
    was (cycles_scene restores it)."""
    from ..render import images
    from ..render.crosscheck import compare

    os.makedirs(folder, exist_ok=True)
    warnings = scene_differences(scene)
    saved_engine = scene.render.engine
    try:
        scene.render.engine = "FIRESMOKE"
        t = time.perf_counter()
        firesmoke = render_exr(scene, os.path.join(folder, f"{name}_firesmoke.exr"))
        firesmoke_s = time.perf_counter() - t
        t = time.perf_counter()
        with cycles_scene(scene, samples=cycles_samples) as setup:
            cycles = render_exr(scene, os.path.join(folder, f"{name}_cycles_scaled.exr"))
        cycles_s = time.perf_counter() - t
    finally:
        scene.render.engine = saved_engine
    cycles[..., :3] *= np.float32(setup.emission_scale)
    os.remove(os.path.join(folder, f"{name}_cycles_scaled.exr"))
    black = [label for label, pixels in (("FIRESMOKE", firesmoke), ("Cycles", cycles))
             if not np.nanmax(pixels[..., :3], initial=0.0) > BLACK_RADIANCE]
    if len(black) == 2:
        warnings.append("both images are black: no light reaches the camera (no fire at this frame, no lamps, "
                        "black world?) or the camera does not see the volume")
    elif black:
        warnings.append(f"the {black[0]} image is black and the other is not: the engines do not see the same scene")
    result = compare(cycles, firesmoke, exposure=1.0 if len(black) == 2 else None)
    paths = {}
    for label, pixels in (("firesmoke", firesmoke), ("cycles", cycles)):
        paths[label] = images.write_png(os.path.join(folder, f"{name}_{label}.png"),
                                        images.to_srgb8(pixels, result.exposure))
    paths["difference"] = images.write_png(os.path.join(folder, f"{name}_difference.png"), result.difference_srgb)
    return {"firesmoke_s": firesmoke_s, "cycles_s": cycles_s, "cycles_samples": cycles_samples,
            "emission_scale": setup.emission_scale, "rms_255": result.rms_255, "rel_l2": result.rel_l2,
            "exposure": result.exposure, "images": paths, "warnings": warnings}


# The last comparison's numbers, shown in the panel.
last_comparison: dict = {}


def compare_folder() -> str:
    base = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else tempfile.gettempdir()
    return os.path.join(base, "firesmoke_compare")


class FIRESMOKE_OT_cycles_compare(bpy.types.Operator):
    """Render the current frame with FIRESMOKE and with Cycles from the same grids, and write
    both images and their difference next to the .blend (firesmoke_compare/). The scene is
    left exactly as it was"""

    bl_idname = "firesmoke.cycles_compare"
    bl_label = "Compare with Cycles"

    samples: bpy.props.IntProperty(name="Cycles Samples", default=64, min=1,
                                   description="Cycles samples per pixel (the difference includes its noise)")

    def execute(self, context):
        try:
            info = compare_engines(context.scene, compare_folder(), self.samples,
                                   f"frame_{context.scene.frame_current:04d}")
        except (sync.SyncError, ValueError, OSError, RuntimeError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        last_comparison.clear()
        last_comparison.update(info, frame=context.scene.frame_current)
        for warning in info["warnings"]:
            self.report({"WARNING"}, f"Cycles cross-check: {warning}")
        self.report({"INFO"}, f"FIRESMOKE {info['firesmoke_s']:.1f} s, Cycles {info['cycles_s']:.1f} s: RMS "
                              f"{info['rms_255']:.2f}/255, relative L2 {100 * info['rel_l2']:.1f}%; images in "
                              f"{os.path.dirname(info['images']['difference'])}")
        return {"FINISHED"}


class FIRESMOKE_OT_cycles_setup(bpy.types.Operator):
    """Make (or make again) a separate scene that renders this frame with Cycles from the same
    grids the FIRESMOKE engine renders; this scene is not changed"""

    bl_idname = "firesmoke.cycles_setup"
    bl_label = "Cycles Cross-Check Scene"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012 - Blender reads a set

    samples: bpy.props.IntProperty(name="Samples", default=256, min=1,
                                   description="Cycles samples per pixel")
    switch: bpy.props.BoolProperty(name="Switch to It", default=True,
                                   description="Show the cross-check scene in this window")

    def execute(self, context):
        scene = context.scene
        if scene.get(CROSSCHECK_OF):
            self.report({"ERROR"}, f"'{scene.name}' is a cross-check scene; run this from '{scene[CROSSCHECK_OF]}'")
            return {"CANCELLED"}
        try:
            check, k = build_crosscheck_scene(scene, self.samples)
        except (sync.SyncError, ValueError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if self.switch and context.window is not None:
            context.window.scene = check
        for warning in scene_differences(scene):
            self.report({"WARNING"}, f"Cycles cross-check: {warning}")
        self.report({"INFO"}, f"scene '{check.name}': Cycles from the FIRESMOKE grids of frame {scene.frame_current}, "
                              f"sources scaled by 1/{k:.4g} and its exposure raised by {math.log2(k):.2f} stops; "
                              f"'{scene.name}' is unchanged")
        return {"FINISHED"}


class FIRESMOKE_PT_crosscheck(bpy.types.Panel):
    """Render Properties > FIRESMOKE Cycles Cross-Check: the comparison and the Cycles scene."""

    bl_label = "FIRESMOKE Cycles Cross-Check"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012 - Blender reads a set

    @classmethod
    def poll(cls, context):
        return context.engine == "FIRESMOKE"

    def draw(self, context):
        layout = self.layout
        layout.operator(FIRESMOKE_OT_cycles_compare.bl_idname, icon="IMAGE_REFERENCE")
        layout.operator(FIRESMOKE_OT_cycles_setup.bl_idname, icon="SCENE_DATA")
        if last_comparison:
            col = layout.column(align=True)
            col.label(text=f"Frame {last_comparison['frame']}: RMS {last_comparison['rms_255']:.2f}/255, "
                           f"relative L2 {100 * last_comparison['rel_l2']:.1f}%")
            col.label(text=f"FIRESMOKE {last_comparison['firesmoke_s']:.1f} s, "
                           f"Cycles {last_comparison['cycles_s']:.1f} s")
            for warning in last_comparison["warnings"]:
                col.label(text=warning, icon="ERROR")


CLASSES = (FIRESMOKE_OT_cycles_setup, FIRESMOKE_OT_cycles_compare, FIRESMOKE_PT_crosscheck)
