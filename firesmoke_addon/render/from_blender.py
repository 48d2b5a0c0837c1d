"""Blender's cameras, lamps and meshes in the core's terms, without bpy.

blender/sync.py reads the values from Blender's data on the main thread and hands them here
as plain numbers and arrays; Blender's conventions are applied here, where they are tested
without Blender (tests/test_from_blender.py):

- a camera (or a 3D view) looks along its local -z with +y up, and its lens angle is across
  the sensor's fitted side, where the core takes the vertical field of view;
- a point or spot lamp's power P (W) is an intensity of P / (4 pi) W/sr, as Cycles; a sun's
  strength is its irradiance (W/m2); an area lamp of power P is a one-sided Lambertian point
  emitter of on-axis intensity P / pi at its centre;
- a mesh is triangles moved into the volume's frame, each with its material's albedo.

Matrices are 4x4 with column vectors (a Blender Matrix as `numpy.array(m)`) and take the
object's frame to the volume's local frame (OpenVDB's metres), where the core renders.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .marcher import Camera
from .scene import Lamp, Surfaces

# A mesh with no material renders as a 0.8 grey diffuse surface in Cycles and EEVEE.
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
# Blender's light types the core renders, as the core's lamp kinds (core.lamp_fields()["type"]).
LAMP_KIND_OF_LIGHT = {"SUN": "sun", "POINT": "point", "SPOT": "spot", "AREA": "area"}


def _unit(v: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(c) for c in v / np.linalg.norm(v))


def pinhole(camera_to_local: np.ndarray, fov_y_rad: float, width: int, height: int) -> Camera:
    """The core's camera for a Blender camera or view whose frame (looking along -z, +y
    up) is `camera_to_local`, with vertical field of view `fov_y_rad`."""
    m = np.asarray(camera_to_local, np.float64)
    position = m[:3, 3]
    forward = _unit(-m[:3, 2])
    up = _unit(m[:3, 1])
    return Camera(
        tuple(float(c) for c in position),
        tuple(float(c) for c in position + forward),
        math.degrees(fov_y_rad),
        width,
        height,
        up,
    )


def vertical_fov(angle_rad: float, sensor_fit: str, width: int, height: int) -> float:
    """The vertical field of view (rad) of a Blender camera whose lens angle `angle_rad` is
    across the side its `sensor_fit` (AUTO: the longer side, HORIZONTAL, VERTICAL) fits to."""
    if sensor_fit == "VERTICAL" or (sensor_fit == "AUTO" and height > width):
        return angle_rad
    return 2.0 * math.atan(math.tan(angle_rad / 2.0) / (width / height))


def lamp_of_light(
    light_type: str,
    energy: float,
    colour,
    light_to_local: np.ndarray,
    spot_size_rad: float = 0.0,
    spot_blend: float = 0.0,
) -> Lamp | None:
    """The core's lamp for a Blender light of type `light_type` (SUN, POINT, SPOT, AREA),
    `energy` (W; a sun's W/m2) and linear `colour`; None for a type the core does not
    render. BIASED: an area lamp is a point at its centre with a cosine falloff, exact a
    few sizes away, too bright and sharp-shadowed closer."""
    kind = LAMP_KIND_OF_LIGHT.get(light_type)
    if kind is None:
        return None
    m = np.asarray(light_to_local, np.float64)
    position = tuple(float(c) for c in m[:3, 3])
    direction = _unit(-m[:3, 2])  # the way the light travels: the lamp's local -z
    colour = tuple(float(c) for c in colour[:3])
    if kind == "sun":
        return Lamp("sun", tuple(c * energy for c in colour), direction=direction)
    if kind == "area":
        return Lamp("area", tuple(c * energy / math.pi for c in colour), position, direction)
    rgb = tuple(c * energy / (4.0 * math.pi) for c in colour)
    if kind == "spot":
        return Lamp("spot", rgb, position, direction, spot_size_rad, spot_blend)
    return Lamp("point", rgb, position)


def clamped_albedo(rgb) -> tuple[float, float, float]:
    """A colour as a diffuse reflectance: its first three channels, each in [0, 1]."""
    return tuple(float(min(max(c, 0.0), 1.0)) for c in rgb[:3])


@dataclass
class Mesh:
    """One object's triangles as Blender tessellates them: `vertices_m` (n, 3) in the
    object's frame, `corners` (t, 3) vertex numbers per triangle, `material_index` (t,) into
    `slot_albedo` (one RGB per material slot; empty: the default grey)."""

    vertices_m: np.ndarray
    corners: np.ndarray
    material_index: np.ndarray
    object_to_local: np.ndarray
    slot_albedo: list


def surfaces_of_meshes(meshes: Iterable[Mesh]) -> Surfaces | None:
    """Every mesh's triangles in the volume's frame with each triangle's albedo (an index
    past the slots takes the last slot's); None without a triangle."""
    triangles, albedo = [], []
    for mesh in meshes:
        if len(mesh.corners) == 0:
            continue
        m = np.asarray(mesh.object_to_local, np.float64)
        points = np.asarray(mesh.vertices_m, np.float64).reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        triangles.append(points[np.asarray(mesh.corners).reshape(-1, 3)].astype(np.float32))
        table = np.array(mesh.slot_albedo or [DEFAULT_ALBEDO], np.float32)
        albedo.append(table[np.clip(mesh.material_index, 0, len(table) - 1)])
    if not triangles:
        return None
    return Surfaces(np.ascontiguousarray(np.concatenate(triangles)), np.ascontiguousarray(np.concatenate(albedo)))
