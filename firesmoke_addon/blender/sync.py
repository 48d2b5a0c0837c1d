"""Blender data -> plain data for the library, on the main thread only.

Renders happen in the frame of the first volume object: the camera and lamps are moved
into the volume's local space (OpenVDB's metres) by the inverse of its world matrix, so
the grids stay axis-aligned. That is exact for rotations and translations; a scaled
volume object also scales distances, which the core does not (the fields are used as
they are in the file).
"""

import math

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..fds.grid import GridSpec
from ..marcher import Camera
from ..scene import Lamp, RenderScene, scene_from_fields
from ..vdb import read_vdb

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
    grids, _ = read_vdb(path)
    fields = {FIELD_OF_GRID[name]: values for name, (values, _) in grids.items() if name in FIELD_OF_GRID}
    if "density" not in grids and "extinction" not in grids:
        raise SyncError(f"{path}: the volume has neither a density nor an extinction grid")
    shape = next(iter(grids.values()))[0].shape
    transform = (grids.get("extinction") or grids.get("density"))[1]
    if "extinction_per_m" not in fields:
        fields["extinction_per_m"] = (fields["soot_kg_m3"] * np.float32(props.density_to_extinction)).astype(np.float32)
    fields.setdefault("temperature_k", np.full(shape, 293.15, np.float32))
    fields.setdefault("hrrpuv_kw_m3", np.zeros(shape, np.float32))
    solid = grids["solid"][0] if "solid" in grids else None
    scene = scene_from_fields(fields, grid_spec(transform, shape), solid, props.medium_model, props.albedo,
                              props.power, props.colour, props.radiative_fraction,
                              props.fire_intensity * fire_lights_multiplier(depsgraph))
    if with_object:
        return scene, obj.matrix_world.copy(), obj.original
    return scene, obj.matrix_world.copy()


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


def lit_scene(depsgraph, props) -> tuple[RenderScene, Matrix]:
    """The first volume's scene with the scene's lamps, and the matrix taking world space
    to the volume's local frame (where the core renders)."""
    scene, matrix = render_scene(depsgraph, props)
    to_local = matrix.inverted()
    scene.lamps = lamps(depsgraph, to_local)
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


def lamps(depsgraph, to_local: Matrix) -> list[Lamp]:
    """Blender point, spot and sun lamps. Point/spot power P (W) is an intensity of P/(4 pi)
    W/sr; a sun's strength is its irradiance (W/m2)."""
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
    return out
