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
"""

import math

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..fds.grid import GridSpec
from ..marcher import Camera
from ..scene import Lamp, RenderScene, Surfaces, scene_from_blocks, scene_from_fields
from ..vdb import read_vdb, read_vdb_blocks

FIELD_OF_GRID = {"density": "soot_kg_m3", "temperature": "temperature_k", "hrrpuv": "hrrpuv_kw_m3",
                 "absorption": "absorption_per_m", "extinction": "extinction_per_m"}


class SyncError(RuntimeError):
    pass


def volume_file(obj) -> str:
    """The .vdb file the volume object shows at the current frame."""
    volume = obj.data
    volume.grids.load()
    path = volume.grids.frame_filepath or volume.filepath
    return bpy.path.abspath(path)


def grid_spec(world_from_index: np.ndarray, shape) -> GridSpec:
    m = np.asarray(world_from_index)
    if np.abs(m[:3, :3] - np.diag(np.diag(m[:3, :3]))).max() > 1e-9 * np.abs(m[:3, :3]).max():
        raise SyncError("the volume's grid transform is not axis-aligned; firesmoke needs axis-aligned voxels")
    spacing = tuple(float(v) for v in np.diag(m)[:3])
    corner = tuple(float(m[a, 3] - 0.5 * spacing[a]) for a in range(3))
    return GridSpec(corner, spacing, tuple(int(n) for n in shape))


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
    sparse = read_vdb_blocks(path)  # fires far apart: the file's blocks, without the space between them
    if sparse is not None:
        blocks, lattice_transform = sparse
        lattice_shape = tuple(max(o[a] + next(iter(g.values())).shape[a] for o, g in blocks) for a in range(3))
        scene = scene_from_blocks(grid_spec(lattice_transform, lattice_shape),
                                  [(offset, volume_fields(path, grids, props), None) for offset, grids in blocks],
                                  **fire_model(depsgraph, props))
    else:
        grids, _ = read_vdb(path)
        fields = volume_fields(path, {name: values for name, (values, _) in grids.items()}, props)
        transform = (grids.get("extinction") or grids.get("density"))[1]
        scene = scene_from_fields(fields, grid_spec(transform, fields["extinction_per_m"].shape), None,
                                  **fire_model(depsgraph, props))
    if with_object:
        return scene, obj.matrix_world.copy(), obj.original
    return scene, obj.matrix_world.copy()


def volume_fields(path: str, grids: dict, props) -> dict:
    """The fields of a volume's grids ({grid name: array}): extinction from the density where
    the file has none, ambient temperature and no fire where it lacks them."""
    fields = {FIELD_OF_GRID[name]: values for name, values in grids.items() if name in FIELD_OF_GRID}
    if "density" not in grids and "extinction" not in grids:
        raise SyncError(f"{path}: the volume has neither a density nor an extinction grid")
    shape = next(iter(grids.values())).shape[:3]
    if "extinction_per_m" not in fields:
        fields["extinction_per_m"] = (fields["soot_kg_m3"] * np.float32(props.density_to_extinction)).astype(np.float32)
    fields.setdefault("temperature_k", np.full(shape, 293.15, np.float32))
    fields.setdefault("hrrpuv_kw_m3", np.zeros(shape, np.float32))
    return fields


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


def pinhole(m: Matrix, fov_y: float, width: int, height: int) -> Camera:
    """A camera whose frame (Blender's: looking along -z, +y up) is m, vertical fov_y (rad)."""
    position = m.translation
    forward = (m.to_3x3() @ Vector((0.0, 0.0, -1.0))).normalized()
    up = (m.to_3x3() @ Vector((0.0, 1.0, 0.0))).normalized()
    return Camera(tuple(position), tuple(position + forward), math.degrees(fov_y), width, height, tuple(up))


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
    data = cam.data
    aspect = width / height
    # Blender's angle is across the sensor's fitted side; the core wants the vertical one.
    if data.sensor_fit == "VERTICAL" or (data.sensor_fit == "AUTO" and height > width):
        fov_y = data.angle
    else:
        fov_y = 2.0 * math.atan(math.tan(data.angle / 2.0) / aspect)
    return pinhole(to_local @ cam.matrix_world, fov_y, width, height)


def lamps(depsgraph, to_local: Matrix, warnings: list | None = None) -> list[Lamp]:
    """Blender's lamps. Point/spot power P (W) is an intensity of P/(4 pi) W/sr (as Cycles);
    a sun's strength is its irradiance (W/m2); an area lamp of power P is a one-sided point
    emitter of intensity P/pi cos(theta) at its centre (BIASED within a few sizes of it)."""
    warnings = [] if warnings is None else warnings
    out = []
    for obj in depsgraph.objects:
        if obj.type != "LIGHT":
            continue
        light = obj.data
        m = to_local @ obj.matrix_world
        direction = tuple((m.to_3x3() @ Vector((0.0, 0.0, -1.0))).normalized())
        colour = tuple(light.color)
        if light.type == "SUN":
            out.append(Lamp("sun", tuple(c * light.energy for c in colour), direction=direction))
        elif light.type in ("POINT", "SPOT"):
            rgb = tuple(c * light.energy / (4.0 * math.pi) for c in colour)
            if light.type == "SPOT":
                out.append(Lamp("spot", rgb, tuple(m.translation), direction, light.spot_size, light.spot_blend))
            else:
                out.append(Lamp("point", rgb, tuple(m.translation)))
        elif light.type == "AREA":
            rgb = tuple(c * light.energy / math.pi for c in colour)
            out.append(Lamp("area", rgb, tuple(m.translation), direction))
            size = max(light.size, light.size_y if light.shape in ("RECTANGLE", "ELLIPSE") else 0.0)
            warnings.append(f"area lamp '{obj.name}' ({size:g} m) is rendered as a point at its centre with a "
                            f"cosine falloff: exact a few sizes away, too bright and sharp-shadowed closer")
        else:
            warnings.append(f"lamp '{obj.name}' of type {light.type} is not supported by FIRESMOKE and is ignored")
    return out


# Meshes the importer makes as helpers, not surfaces of the scene: the fire lights' octahedra
# (the fire's own light comes from the emission grid) and the Cycles cross-check's objects.
NOT_SURFACES = {"fire_lights", "cycles"}
SURFACE_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}
# A mesh with no material renders as a 0.8 grey diffuse surface in Cycles and EEVEE.
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)


def material_albedo(material, warnings: list) -> tuple[float, float, float]:
    """A material's diffuse reflectance: the Base Color of its Principled BSDF (or the Color
    of a Diffuse BSDF) when that input is a plain colour; else its viewport colour, with a
    warning."""
    if material is None:
        return DEFAULT_ALBEDO
    if getattr(material, "use_nodes", True) and material.node_tree is not None:
        for node in material.node_tree.nodes:
            if node.type in ("BSDF_PRINCIPLED", "BSDF_DIFFUSE"):
                socket = node.inputs["Base Color" if node.type == "BSDF_PRINCIPLED" else "Color"]
                if not socket.is_linked:
                    return tuple(float(min(max(c, 0.0), 1.0)) for c in socket.default_value[:3])
                break
        warnings.append(f"material '{material.name}': FIRESMOKE shades it as a diffuse surface of its viewport "
                        f"colour (a textured or non-diffuse colour is not read)")
    return tuple(float(min(max(c, 0.0), 1.0)) for c in material.diffuse_color[:3])


def surfaces(depsgraph, to_local: Matrix, warnings: list | None = None) -> Surfaces | None:
    """Every visible mesh (and curve, text... as Blender tessellates them) as triangles in
    the volume's frame, float32 (n, 3, 3), with each triangle's albedo, (n, 3)."""
    warnings = [] if warnings is None else warnings
    triangles, albedo = [], []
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
            m = np.array(to_local @ instance.matrix_world, np.float64)
            points = co.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]
            triangles.append(points[corners.reshape(-1, 3)].astype(np.float32))
            slots = [material_albedo(slot.material, warnings) for slot in obj.material_slots] or [DEFAULT_ALBEDO]
            table = np.array(slots, np.float32)
            albedo.append(table[np.clip(material_index, 0, len(table) - 1)])
        finally:
            obj.to_mesh_clear()
    if not triangles:
        return None
    return Surfaces(np.ascontiguousarray(np.concatenate(triangles)), np.ascontiguousarray(np.concatenate(albedo)))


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
