"""Blender data -> plain data for the library, on the main thread only.

Renders happen in the frame of the first volume object: the camera, lamps and surfaces are
moved into the volume's local space (OpenVDB's metres) by the inverse of its world matrix,
so the grids stay axis-aligned. That is exact for rotations and translations; a scaled
volume object also scales distances, which the core does not (the fields are used as
they are in the file).

What FIRESMOKE sees is what Blender renders: every visible mesh (the imported obstructions
and walls, and anything the artist adds) is an opaque diffuse surface of its material's
base colour, and the volume's `solid` grid is not used (the obstruction mesh replaces it:
hiding or moving that mesh changes FIRESMOKE's image as it changes Cycles'); the world's
colour is the environment's radiance, and the lamps are the scene's lamps. What cannot be
rendered exactly is approximated and named in a warning.

This module only reads Blender's data; what Blender's values mean to the core (the
volume's grids as fields, camera conventions, lamp units, mesh triangles) is the
library's, tested without bpy: render/vdb.py read_scene_fields, render/from_blender.py.
"""

import bpy
import numpy as np
from mathutils import Matrix

from ..render import from_blender
from ..render.marcher import Camera
from ..render.scene import Lamp, RenderScene, Surfaces, scene_from_blocks, scene_from_fields
from ..render.vdb import read_scene_blocks, read_scene_fields


class SyncError(RuntimeError):
    pass


def volume_file(obj) -> str:
    """The .vdb file the volume object shows at the current frame."""
    volume = obj.data
    volume.grids.load()
    path = volume.grids.frame_filepath or volume.filepath
    return bpy.path.abspath(path)


def render_scene(depsgraph, props, with_object: bool = False):
    """The scene of the first volume object and that object's world matrix (and, with
    `with_object`, the object). Volumes the Cycles cross-check made are not FDS volumes."""
    # The render depsgraph holds only what renders.
    volumes = [o for o in depsgraph.objects if o.type == "VOLUME" and o.get("firesmoke_role") != "cycles"]
    if not volumes:
        raise SyncError("no visible Volume object to render (File > Import > FDS Simulation makes one)")
    obj = volumes[0]
    path = volume_file(obj)
    # The solids are the scene's meshes (surfaces()), not the volume's solid voxels.
    sparse = read_scene_blocks(path, props.density_to_extinction)  # fires far apart: the blocks alone
    if sparse is not None:
        lattice, blocks = sparse
        scene = scene_from_blocks(lattice, [(offset, fields, None) for offset, fields in blocks],
                                  **fire_model(depsgraph, props))
    else:
        fields, grid = read_scene_fields(path, props.density_to_extinction)
        scene = scene_from_fields(fields, grid, None, **fire_model(depsgraph, props))
    if with_object:
        return scene, obj.matrix_world.copy(), obj.original
    return scene, obj.matrix_world.copy()


def fire_model(depsgraph, props) -> dict:
    """The medium and fire model of the scene's settings, as scene.scene_from_fields'
    keywords (also what a headless sequence's workers build each frame with)."""
    return {"medium_model": props.medium_model, "albedo": props.albedo, "power": props.power,
            "colour": props.colour, "radiative_fraction": props.radiative_fraction,
            "fire_intensity": props.fire_intensity * fire_lights_multiplier(depsgraph)}


def fire_lights_multiplier(depsgraph) -> float:
    """The fire-lights objects the importer made: the `intensity` of the one visible at
    this frame, or 0 when the artist hid them all (smoke without fire); 1 in scenes
    without them (a volume from elsewhere)."""
    visible = [o for o in depsgraph.objects if o.get("firesmoke_role") == "fire_lights"]
    if visible:
        return float(max(0.0, visible[0].get("intensity", 1.0)))
    exists = any(o.get("firesmoke_role") == "fire_lights" for o in depsgraph.scene.objects)
    return 0.0 if exists else 1.0


def lit_scene(depsgraph, props, warnings: list | None = None) -> tuple[RenderScene, Matrix]:
    """The first volume's scene with the scene's lamps and surfaces, and the matrix taking
    world space to the volume's local frame (where the core renders). What is approximated
    or ignored is appended to `warnings` (one line each)."""
    warnings = [] if warnings is None else warnings
    scene, matrix = render_scene(depsgraph, props)
    to_local = matrix.inverted()
    scene.lamps = lamps(depsgraph, to_local, warnings)
    scene.surfaces = surfaces(depsgraph, to_local, warnings)
    return scene, to_local


def camera(depsgraph, to_local: Matrix, width: int, height: int) -> Camera:
    scene = depsgraph.scene
    cam = scene.camera
    if cam is None:
        raise SyncError("the scene has no camera")
    fov_y = from_blender.vertical_fov(cam.data.angle, cam.data.sensor_fit, width, height)
    return from_blender.pinhole(np.array(to_local @ cam.matrix_world), fov_y, width, height)


def lamps(depsgraph, to_local: Matrix, warnings: list | None = None) -> list[Lamp]:
    """Blender's lamps as the core's (from_blender.lamp_of_light: Blender's units)."""
    warnings = [] if warnings is None else warnings
    out = []
    for obj in depsgraph.objects:
        if obj.type != "LIGHT":
            continue
        light = obj.data
        lamp = from_blender.lamp_of_light(light.type, light.energy, light.color, np.array(to_local @ obj.matrix_world),
                                          getattr(light, "spot_size", 0.0), getattr(light, "spot_blend", 0.0))
        if lamp is None:
            warnings.append(f"lamp '{obj.name}' of type {light.type} is not supported by FIRESMOKE and is ignored")
            continue
        out.append(lamp)
        if light.type == "AREA":
            size = max(light.size, light.size_y if light.shape in ("RECTANGLE", "ELLIPSE") else 0.0)
            warnings.append(f"area lamp '{obj.name}' ({size:g} m) is rendered as a point at its centre with a "
                            f"cosine falloff: exact a few sizes away, too bright and sharp-shadowed closer")
    return out


# Meshes the importer makes as helpers, not surfaces of the scene: the fire lights' octahedra
# (the fire's own light comes from the emission grid) and the Cycles cross-check's objects.
NOT_SURFACES = {"fire_lights", "cycles"}
SURFACE_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}


def material_albedo(material, warnings: list) -> tuple[float, float, float]:
    """A material's diffuse reflectance: the Base Color of its Principled BSDF (or the Color
    of a Diffuse BSDF) when that input is a plain colour; else its viewport colour, with a
    warning."""
    if material is None:
        return from_blender.DEFAULT_ALBEDO
    if getattr(material, "use_nodes", True) and material.node_tree is not None:
        for node in material.node_tree.nodes:
            if node.type in ("BSDF_PRINCIPLED", "BSDF_DIFFUSE"):
                socket = node.inputs["Base Color" if node.type == "BSDF_PRINCIPLED" else "Color"]
                if not socket.is_linked:
                    return from_blender.clamped_albedo(socket.default_value)
                break
        warnings.append(f"material '{material.name}': FIRESMOKE shades it as a diffuse surface of its viewport "
                        f"colour (a textured or non-diffuse colour is not read)")
    return from_blender.clamped_albedo(material.diffuse_color)


def surfaces(depsgraph, to_local: Matrix, warnings: list | None = None) -> Surfaces | None:
    """Every visible mesh (and curve, text... as Blender tessellates them) as triangles in
    the volume's frame, float32 (n, 3, 3), with each triangle's albedo, (n, 3)."""
    warnings = [] if warnings is None else warnings
    meshes = []
    for instance in depsgraph.object_instances:
        obj = instance.object
        if obj.type not in SURFACE_TYPES or obj.get("firesmoke_role") in NOT_SURFACES:
            continue
        mesh = obj.to_mesh()
        try:
            mesh.calc_loop_triangles()
            count = len(mesh.loop_triangles)
            if count == 0:
                continue
            co = np.empty(3 * len(mesh.vertices), np.float32)
            mesh.vertices.foreach_get("co", co)
            corners = np.empty(3 * count, np.int32)
            mesh.loop_triangles.foreach_get("vertices", corners)
            material_index = np.empty(count, np.int32)
            mesh.loop_triangles.foreach_get("material_index", material_index)
            slots = [material_albedo(slot.material, warnings) for slot in obj.material_slots]
            meshes.append(from_blender.Mesh(co.reshape(-1, 3), corners.reshape(-1, 3), material_index,
                                            np.array(to_local @ instance.matrix_world, np.float64), slots))
        finally:
            obj.to_mesh_clear()
    return from_blender.surfaces_of_meshes(meshes)


def world_background(scene, warnings: list | None = None) -> tuple[float, float, float]:
    """The world as a uniform environment radiance (W/(m2 sr)): a plain Background node's
    Color x Strength, or the world colour without nodes; black without a world. A world
    whose shader is more than that (an HDRI, a sky texture) is taken as its Background
    node's plain values or black, with a warning."""
    warnings = [] if warnings is None else warnings
    world = scene.world
    if world is None:
        return (0.0, 0.0, 0.0)
    if not getattr(world, "use_nodes", True) or world.node_tree is None:
        return tuple(float(c) for c in world.color[:3])
    output = next((n for n in world.node_tree.nodes if n.type == "OUTPUT_WORLD" and n.is_active_output), None)
    link = output.inputs["Surface"].links[0] if output is not None and output.inputs["Surface"].is_linked else None
    node = link.from_node if link is not None else None
    if node is None:
        return (0.0, 0.0, 0.0)
    if node.type == "BACKGROUND":
        colour, strength = node.inputs["Color"], node.inputs["Strength"]
        if not colour.is_linked and not strength.is_linked:
            return tuple(float(c) * float(strength.default_value) for c in colour.default_value[:3])
    warnings.append(f"world '{world.name}': FIRESMOKE renders a uniform world only; its shader is not a plain "
                    f"Background node, so its colour is taken as black")
    return (0.0, 0.0, 0.0)
