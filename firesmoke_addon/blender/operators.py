"""File > Import > FDS Simulation (.smv): the case as Blender objects.

Creates, in a collection named after the CHID: a Volume object whose .vdb sequence follows
the frames (next to the .blend in firesmoke_cache/, or in the temporary folder for an
unsaved file), the light-emitting voxels of each frame (a small octahedron each, with
colour and intensity attributes, shown on their frames), the obstructions as one box
mesh, and a camera framing the fire. What it
writes and reads is done by the library (importer.py); this only makes objects.
"""

import os
import tempfile

import bpy
import numpy as np
from bpy_extras.io_utils import ImportHelper
from mathutils import Vector

from ..fds import FdsFormatError, open_case
from ..importer import export_sequence, framing_camera, obstruction_boxes


def cache_folder(chid: str) -> str:
    base = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else tempfile.gettempdir()
    return os.path.join(base, "firesmoke_cache", chid)


def box_mesh(name: str, boxes) -> bpy.types.Mesh:
    verts, faces = [], []
    quads = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))
    for x0, x1, y0, y1, z0, z1 in boxes:
        base = len(verts)
        verts += [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
        faces += [tuple(base + i for i in q) for q in quads]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    return mesh


# Each light-emitting voxel is drawn as a small octahedron, so the artist sees them in the
# viewport (loose vertices are not drawn outside Edit Mode).
_OCTAHEDRON = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], np.float32)
_OCTAHEDRON_FACES = np.array([(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5),
                              (0, 3, 5)], np.int32)


def fire_lights_mesh(name: str, lights: np.ndarray, size_m: float) -> bpy.types.Mesh:
    """The fire lights (n, 6: x y z, r g b W/sr) as octahedra of half-width size_m, with
    per-vertex attributes `colour` (the light's colour, brightest channel 1) and
    `intensity_w_sr` (its luminous-weighted intensity)."""
    n = len(lights)
    verts = (lights[:, None, :3] + size_m * _OCTAHEDRON[None]).reshape(-1, 3)
    faces = (_OCTAHEDRON_FACES[None] + 6 * np.arange(n)[:, None, None]).reshape(-1, 3)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces.tolist())
    rgb = lights[:, 3:6]
    peak = np.maximum(rgb.max(axis=1, keepdims=True), 1e-30)
    colour = np.repeat(np.concatenate([rgb / peak, np.ones((n, 1), np.float32)], axis=1), 6, axis=0)
    mesh.color_attributes.new("colour", "FLOAT_COLOR", "POINT").data.foreach_set("color", colour.ravel())
    intensity = np.repeat(rgb @ np.array([0.2126, 0.7152, 0.0722], np.float32), 6)
    mesh.attributes.new("intensity_w_sr", "FLOAT", "POINT").data.foreach_set("value", intensity)
    mesh.update()
    return mesh


def link_fire_lights(collection, chid: str, sequence, size_m: float) -> list:
    """One object per FDS frame, shown (viewport and render) only on the Blender frames
    that show that FDS frame, by keyframed visibility (booleans keyframe as steps). The FIRESMOKE engine takes the fire
    from the visible one: hiding it renders the smoke without fire, and its `intensity`
    property scales the fire's light."""
    group = bpy.data.collections.new(f"{chid} fire lights")
    collection.children.link(group)
    objects = []
    for n, lights in sequence.fire_lights.items():
        obj = bpy.data.objects.new(f"{chid} fire lights {n:04d}", fire_lights_mesh(f"{chid} fire {n:04d}", lights,
                                                                                    size_m))
        obj["firesmoke_role"] = "fire_lights"
        obj["intensity"] = 1.0
        obj.id_properties_ui("intensity").update(min=0.0, soft_max=10.0,
                                                 description="Multiplier on this frame's fire light (FIRESMOKE)")
        group.objects.link(obj)
        shown = [f + 1 for f, m in enumerate(sequence.source_frames) if m == n]
        if len(sequence.fire_lights) > 1:
            for frame in range(1, len(sequence.source_frames) + 1):
                hidden = frame not in shown
                obj.hide_viewport = obj.hide_render = hidden
                obj.keyframe_insert("hide_viewport", frame=frame)
                obj.keyframe_insert("hide_render", frame=frame)
        objects.append(obj)
    return objects


class FIRESMOKE_OT_import_fds(bpy.types.Operator, ImportHelper):
    """Import an FDS case (.smv) as a volume sequence, obstruction boxes and a camera"""

    bl_idname = "firesmoke.import_fds"
    bl_label = "Import FDS Simulation"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012 - Blender reads a set
    filename_ext = ".smv"
    filter_glob: bpy.props.StringProperty(default="*.smv", options={"HIDDEN"})
    source: bpy.props.EnumProperty(
        name="Source", default="auto",
        items=[("auto", "Automatic", "3D slices, else Plot3D, else Smoke3D"), ("slice", "3D Slices", ""),
               ("plot3d", "Plot3D", ""), ("smoke3d", "Smoke3D", "FDS's default 8-bit output")],
        description="Which FDS output files to read the quantities from")
    time_start: bpy.props.FloatProperty(name="Start (s)", default=-1.0,
                                        description="First FDS time to import (negative: the first frame)")
    time_end: bpy.props.FloatProperty(name="End (s)", default=-1.0,
                                      description="Last FDS time to import (negative: the last frame)")

    def execute(self, context):
        try:
            case = open_case(self.filepath)
        except FdsFormatError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        scene = context.scene
        fps = scene.render.fps / scene.render.fps_base
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            sequence = export_sequence(
                case, cache_folder(case.chid), fps, None if self.time_start < 0 else self.time_start,
                None if self.time_end < 0 else self.time_end, self.source,
                progress=lambda done, total: wm.progress_update(int(100 * done / total)))
        except (FdsFormatError, ValueError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        collection = bpy.data.collections.new(case.chid)
        scene.collection.children.link(collection)
        volume = bpy.data.volumes.new(case.chid)
        volume.filepath = sequence.first_file
        volume.is_sequence = len(sequence.files) > 1
        volume.frame_duration = len(sequence.files)
        volume.frame_start = 1
        volume.sequence_mode = "CLIP"
        volume_object = bpy.data.objects.new(f"{case.chid} smoke", volume)
        collection.objects.link(volume_object)
        spacing = min(case.global_grid().spacing_m)
        link_fire_lights(collection, case.chid, sequence, 0.25 * spacing)
        boxes = obstruction_boxes(case)
        if boxes:
            obstructions = bpy.data.objects.new(f"{case.chid} obstructions", box_mesh(f"{case.chid} obstructions",
                                                                                     boxes))
            obstructions["firesmoke_role"] = "obstructions"  # the Cycles cross-check renders these surfaces
            collection.objects.link(obstructions)
        position, target = framing_camera(case, sequence.frame_times_s[len(sequence.frame_times_s) // 2])
        camera = bpy.data.objects.new(f"{case.chid} camera", bpy.data.cameras.new(f"{case.chid} camera"))
        camera.location = position
        camera.rotation_euler = (Vector(target) - Vector(position)).to_track_quat("-Z", "Y").to_euler()
        collection.objects.link(camera)
        scene.camera = camera
        scene.frame_start, scene.frame_end = 1, len(sequence.files)
        for warning in case.warnings:
            self.report({"WARNING"}, warning)
        self.report({"INFO"}, f"{case.chid}: {len(sequence.files)} frames at {fps:g} fps from "
                              f"{len(set(sequence.source_frames))} FDS frames, {len(boxes)} obstructions")
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(FIRESMOKE_OT_import_fds.bl_idname, text="FDS Simulation (.smv)")


CLASSES = (FIRESMOKE_OT_import_fds,)
