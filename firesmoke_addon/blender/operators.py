"""File > Import > FDS Simulation (.smv): the case as Blender objects.

Creates, in a collection named after the CHID, under one parent empty `CHID` (tagged
`firesmoke_role = "case"`; moving it moves the whole case):
- a Volume object whose .vdb sequence follows the frames, with an editable Principled
  Volume material, so Cycles and EEVEE show the case as it is (`volume_material`);
- the light-emitting voxels of each frame (a small octahedron each, with colour and
  intensity attributes, shown on their frames) for the FIRESMOKE engine, invisible to
  Cycles and EEVEE (`hide_from_other_engines`);
- the obstructions as one box mesh with the case's Smokeview colours;
- the domain's walls (the solid parts of its boundary: fds/boundary.py) as one mesh;
- a camera looking at the fire as a person in the room would (importer.import_camera);
- a sun (`firesmoke_role = "default_light"`) when no imported frame has fire, so cold
  smoke is not black.
It sets the scene's view exposure once for the case (exposure.py: the same for every
frame, FIRESMOKE, Cycles and EEVEE) and the current frame to the one whose fire is
strongest, so F12 right after the import shows the fire as a camera would.
The cache folder is new for every import (`importer.unique_cache_folder`), next to the
.blend as a relative `//firesmoke_cache/CHID[_n]/` path, or in a chosen folder. What it
writes and reads is done by the library (importer.py); this only makes objects.
"""

import os
import shutil
import tempfile

import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy_extras.io_utils import ImportHelper
from mathutils import Vector

from ..fds import FdsFormatError, open_case
from ..fds.boundary import boundary_walls
from ..fds.case import FIELDS
from ..optics.medium import SOOT_ALBEDO
from ..pipeline.importer import (
    IMPORT_CAMERA_FOV_DEG,
    export_sequence,
    import_camera,
    obstruction_boxes,
    obstruction_colours,
    srgb_to_linear,
    unique_cache_folder,
)
from ..render.exposure import case_reference_radiance, exposure_ev
from ..render.vdb import EMISSION_GRID_W_PER_UNIT

ROLE = "firesmoke_role"
DEFAULT_SUN_IRRADIANCE_W_M2 = 5.0  # the default light's strength (a sun's strength is its irradiance)
WALL_COLOUR_LINEAR = (0.5, 0.5, 0.5)  # the domain's walls: FDS's INERT is Smokeview's cream; a camera sees paint


def cache_base(location: str, directory: str) -> str:
    """The folder that holds firesmoke_cache/: next to the saved .blend ("blend"; the
    temporary folder for an unsaved file), or the chosen directory ("folder")."""
    if location == "folder":
        if not directory:
            raise ValueError("Cache Location is 'Folder' but no cache folder was chosen")
        return bpy.path.abspath(directory)
    return os.path.dirname(bpy.data.filepath) if bpy.data.filepath else tempfile.gettempdir()


def blend_relative(path: str) -> str:
    """`//...` relative to the saved .blend when there is one (Blender's relative paths),
    else the absolute path (made relative when the file is saved: `make_cache_paths_relative`)."""
    if bpy.data.filepath:
        try:
            return bpy.path.relpath(path)
        except ValueError:  # another drive (Windows): cannot be relative
            return path
    return path


def box_mesh(name: str, boxes, material_indices=None) -> bpy.types.Mesh:
    verts, faces = [], []
    quads = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))
    for x0, x1, y0, y1, z0, z1 in boxes:
        base = len(verts)
        verts += [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
        faces += [tuple(base + i for i in q) for q in quads]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    if material_indices is not None:
        mesh.polygons.foreach_set("material_index", np.repeat(np.asarray(material_indices, np.int32), 6))
    mesh.update()
    return mesh


def surface_material(name: str, rgb_linear) -> bpy.types.Material:
    """A Principled BSDF (roughness 1, no specular sheen to speak of) of one base colour:
    the obstruction surfaces as Cycles, EEVEE and the FIRESMOKE cross-check render them."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (*rgb_linear, 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    mat.diffuse_color = (*rgb_linear, 1.0)  # the Solid viewport's colour
    return mat


def volume_material(name: str, albedo: float, anisotropy: float) -> bpy.types.Material:
    """The imported volume's material for Cycles and EEVEE, from the VDB's grids:
    Principled Volume with Density = 1 x the `extinction` grid (Cycles' density is an
    extinction coefficient in 1/m), Color = the soot albedo (scattering = albedo x
    extinction; absorption colour black, so absorption = (1 - albedo) x extinction, the
    FIRESMOKE "soot" medium), Anisotropy = the scene's g, and emission = the `emission`
    grid (the fire's source term j in kW/(m3 sr)) x 1000: physical radiance, as FIRESMOKE
    renders it, so the scene's one view exposure (exposure.py) suits every engine. The node
    labels state it."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    out.location = (400, 0)
    volume = nodes.new("ShaderNodeVolumePrincipled")
    volume.label = "Smoke: density = extinction grid (1/m) x Density"
    volume.inputs["Density"].default_value = 1.0
    volume.inputs["Density Attribute"].default_value = "extinction"
    volume.inputs["Color"].default_value = (albedo, albedo, albedo, 1.0)
    volume.inputs["Absorption Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    volume.inputs["Anisotropy"].default_value = anisotropy
    volume.inputs["Emission Strength"].default_value = EMISSION_GRID_W_PER_UNIT
    volume.inputs["Blackbody Intensity"].default_value = 0.0
    emission = nodes.new("ShaderNodeAttribute")
    emission.attribute_type = "GEOMETRY"
    emission.attribute_name = "emission"
    emission.label = "Fire j, kW/(m3 sr); strength 1000: W/(m3 sr)"
    emission.location = (-300, -200)
    links.new(emission.outputs["Color"], volume.inputs["Emission Color"])
    links.new(volume.outputs[0], out.inputs["Volume"])
    return mat


def wall_mesh(name: str, walls) -> bpy.types.Mesh:
    """The domain's walls (fds/boundary.py Wall rectangles) as one mesh of quads."""
    verts, faces = [], []
    for wall in walls:
        u_axis, v_axis = [a for a in range(3) if a != wall.axis]
        base = len(verts)
        for u, v in ((wall.u_m[0], wall.v_m[0]), (wall.u_m[1], wall.v_m[0]), (wall.u_m[1], wall.v_m[1]),
                     (wall.u_m[0], wall.v_m[1])):
            p = [0.0, 0.0, 0.0]
            p[wall.axis], p[u_axis], p[v_axis] = wall.coordinate_m, u, v
            verts.append(tuple(p))
        # Wound so the normal points into the domain (Blender's front face, for EEVEE's culling).
        quad = (base, base + 1, base + 2, base + 3)
        faces.append(quad if (wall.normal_sign > 0) == (wall.axis != 1) else quad[::-1])
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    return mesh


def _invisible_material() -> bpy.types.Material:
    mat = bpy.data.materials.get("firesmoke fire lights (invisible)")
    if mat is None:
        mat = bpy.data.materials.new("firesmoke fire lights (invisible)")
        mat.use_nodes = True
        nodes = mat.node_tree.nodes
        nodes.clear()
        transparent = nodes.new("ShaderNodeBsdfTransparent")
        transparent.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)  # passes everything through
        mat.node_tree.links.new(transparent.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
        if hasattr(mat, "surface_render_method"):  # EEVEE (4.2+): stochastic transparency
            mat.surface_render_method = "DITHERED"
        if hasattr(mat, "use_transparent_shadow"):
            mat.use_transparent_shadow = True
        mat.diffuse_color = (1.0, 0.4, 0.1, 1.0)  # orange in the Solid viewport
    return mat


def hide_from_other_engines(obj) -> None:
    """The fire-light octahedra are data for the FIRESMOKE engine (it reads which one is
    visible, not their geometry): off for every Cycles/EEVEE ray type, and a fully
    transparent material besides (for engines that ignore ray visibility). `hide_render`
    stays free for the frame keyframes."""
    for ray in ("visible_camera", "visible_diffuse", "visible_glossy", "visible_transmission",
                "visible_volume_scatter", "visible_shadow"):
        if hasattr(obj, ray):
            setattr(obj, ray, False)
    obj.data.materials.clear()
    obj.data.materials.append(_invisible_material())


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


def link_fire_lights(collection, chid: str, sequence, size_m: float, parent=None, frame_start: int = 1) -> list:
    """One object per FDS frame (or, with linear interpolation, per Blender frame), shown
    (viewport and render) only on the Blender frames that show it, by keyframed visibility
    (booleans keyframe as steps). The FIRESMOKE engine takes the fire from the visible one:
    hiding it renders the smoke without fire, and its `intensity` property scales the
    fire's light."""
    group = bpy.data.collections.new(f"{chid} fire lights")
    collection.children.link(group)
    objects = []
    for n, lights in sequence.fire_lights.items():
        label = f"{n:04d}" if n >= 0 else f"f{-n:04d}"
        obj = bpy.data.objects.new(f"{chid} fire lights {label}", fire_lights_mesh(f"{chid} fire {label}", lights,
                                                                                    size_m))
        obj[ROLE] = "fire_lights"
        obj["intensity"] = 1.0
        obj.id_properties_ui("intensity").update(min=0.0, soft_max=10.0,
                                                 description="Multiplier on this frame's fire light (FIRESMOKE)")
        hide_from_other_engines(obj)
        group.objects.link(obj)
        obj.parent = parent
        shown = {f for f, m in enumerate(sequence.source_frames) if m == n}
        if len(sequence.fire_lights) > 1:
            for f in range(len(sequence.source_frames)):
                obj.hide_viewport = obj.hide_render = f not in shown
                obj.keyframe_insert("hide_viewport", frame=frame_start + f)
                obj.keyframe_insert("hide_render", frame=frame_start + f)
        objects.append(obj)
    return objects


def add_default_light(collection, chid: str, position, target, parent=None):
    """A sun from above and behind the camera, for a case whose frames have no fire: the
    smoke is lit (not black) in every engine. Tagged `firesmoke_role = "default_light"`;
    delete it freely."""
    sun = bpy.data.lights.new(f"{chid} default light", "SUN")
    sun.energy = DEFAULT_SUN_IRRADIANCE_W_M2
    obj = bpy.data.objects.new(f"{chid} default light", sun)
    obj[ROLE] = "default_light"
    forward = Vector(target) - Vector(position)
    forward.z = 0.0
    forward = forward.normalized() if forward.length > 1e-9 else Vector((0.0, -1.0, 0.0))
    direction = (forward + Vector((0.0, 0.0, -1.0))).normalized()  # travelling away from the camera, 45 deg down
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    obj.location = Vector(position) + Vector((0.0, 0.0, 1.0))
    collection.objects.link(obj)
    obj.parent = parent
    return obj


QUANTITY_ITEMS = [(key, key.replace("_", " ").title(), f"The {grid} grid ({units})")
                  for key, (_, grid, units) in FIELDS.items()]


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
    time_start: bpy.props.FloatProperty(
        name="Start", default=-1.0, unit="TIME_ABSOLUTE",
        description="First FDS time to import, in seconds of simulation time (negative: the run's first frame; "
                    "times outside the run are clamped to it, with a warning)")
    time_end: bpy.props.FloatProperty(
        name="End", default=-1.0, unit="TIME_ABSOLUTE",
        description="Last FDS time to import, in seconds of simulation time (negative: the run's last frame)")
    stride: bpy.props.IntProperty(name="Stride", default=1, min=1, soft_max=20,
                                  description="Use every n-th FDS output frame (fewer files, coarser motion)")
    time_scale: bpy.props.FloatProperty(
        name="Time Scale", default=1.0, min=1e-4, soft_max=100.0,
        description="Blender seconds per FDS second: 1 plays the fire in real time at the scene's frame rate, "
                    "2 at half speed")
    frame_start: bpy.props.IntProperty(name="First Frame", default=1, min=-100000, max=1000000,
                                       description="The Blender frame that shows the start time")
    mesh: bpy.props.IntProperty(name="Mesh", default=0, min=0,
                                description="Import one FDS mesh (its number, 1..) on its own grid; 0: every mesh")
    quantities: bpy.props.EnumProperty(
        name="Quantities", items=QUANTITY_ITEMS, options={"ENUM_FLAG"}, default=set(FIELDS),
        description="The grids written to the VDB files (the emission grid and the fire lights always come from "
                    "extinction, temperature and HRRPUV)")
    interpolation: bpy.props.EnumProperty(
        name="Interpolation", default="nearest",
        items=[("nearest", "Nearest", ("Each Blender frame shows the FDS frame nearest its time (one file per "
                                       "FDS frame, hard-linked)")),
               ("linear", "Linear", ("Frames between FDS frames blend the two around them (one file per Blender "
                                     "frame)"))],
        description="How Blender frames between FDS output frames are filled")
    import_fire_lights: bpy.props.BoolProperty(
        name="Fire Lights", default=True,
        description="The light-emitting voxels of each frame, which the FIRESMOKE engine lights the smoke with")
    import_obstructions: bpy.props.BoolProperty(name="Obstructions", default=True,
                                                description="The OBST boxes as one mesh with their FDS colours")
    import_camera: bpy.props.BoolProperty(name="Camera", default=True,
                                          description="A camera framing the fire, made the scene camera")
    cache_location: bpy.props.EnumProperty(
        name="Cache", default="blend",
        items=[("blend", "Next to .blend", ("firesmoke_cache/ next to the saved .blend, stored as a relative "
                                            "path (the temporary folder for an unsaved file)")),
               ("folder", "Folder", "firesmoke_cache/ in the folder below")],
        description="Where the VDB files are written (a new folder for every import; nothing is overwritten)")
    cache_directory: bpy.props.StringProperty(name="Cache Folder", subtype="DIR_PATH", default="",
                                              description="The folder for firesmoke_cache/ (Cache: Folder)")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "source")
        col = layout.column(heading="Time (FDS s)")
        col.prop(self, "time_start")
        col.prop(self, "time_end")
        col.prop(self, "stride")
        col.prop(self, "time_scale")
        col.prop(self, "frame_start")
        col.prop(self, "interpolation")
        layout.prop(self, "mesh")
        layout.prop(self, "quantities")
        col = layout.column(heading="Create")
        col.prop(self, "import_fire_lights")
        col.prop(self, "import_obstructions")
        col.prop(self, "import_camera")
        layout.prop(self, "cache_location")
        if self.cache_location == "folder":
            layout.prop(self, "cache_directory")

    def execute(self, context):
        try:
            case = open_case(self.filepath)
        except FdsFormatError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if self.mesh > len(case.meshes):
            self.report({"ERROR"}, f"{case.path}: mesh {self.mesh} asked for, the case has {len(case.meshes)}")
            return {"CANCELLED"}
        scene = context.scene
        fps = scene.render.fps / scene.render.fps_base
        options = {"stride": self.stride, "time_scale": self.time_scale, "interpolation": self.interpolation,
                   "mesh": self.mesh or None, "quantities": sorted(self.quantities)}
        t_start = None if self.time_start < 0 else self.time_start
        t_end = None if self.time_end < 0 else self.time_end
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            folder = unique_cache_folder(cache_base(self.cache_location, self.cache_directory), case.chid)
            sequence = export_sequence(case, folder, fps, t_start, t_end, self.source,
                                       progress=lambda done, total: wm.progress_update(int(100 * done / total)),
                                       **options)
        except (FdsFormatError, ValueError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        collection = bpy.data.collections.new(case.chid)
        scene.collection.children.link(collection)
        parent = bpy.data.objects.new(case.chid, None)
        parent.empty_display_type = "CUBE"
        g = case.global_grid()
        parent.empty_display_size = 0.05 * max(b - a for a, b in zip(g.min_corner_m, g.max_corner_m))
        parent[ROLE] = "case"
        # What re-timing (FIRESMOKE_OT_retime_import) needs to redo the sequence.
        parent["firesmoke_smv"] = os.path.abspath(self.filepath)
        parent["firesmoke_cache"] = blend_relative(folder)
        parent["firesmoke_source"] = self.source
        parent["firesmoke_time_range_s"] = [-1.0 if t_start is None else t_start, -1.0 if t_end is None else t_end]
        parent["firesmoke_stride"] = self.stride
        parent["firesmoke_time_scale"] = self.time_scale
        parent["firesmoke_frame_start"] = self.frame_start
        parent["firesmoke_interpolation"] = self.interpolation
        parent["firesmoke_mesh"] = self.mesh
        parent["firesmoke_quantities"] = ",".join(sorted(self.quantities))
        parent["firesmoke_fps"] = fps
        parent["firesmoke_fire_light_size_m"] = 0.25 * min(case.global_grid().spacing_m)
        collection.objects.link(parent)

        # The frame whose fire is strongest: where the camera aims and what F12 first shows.
        peak_frame = sequence.strongest_frame()
        position, target = import_camera(case, sequence.frame_times_s[peak_frame])
        volume = bpy.data.volumes.new(case.chid)
        volume.materials.append(volume_material(f"{case.chid} smoke", scene.firesmoke.albedo
                                                if hasattr(scene, "firesmoke") else SOOT_ALBEDO,
                                                scene.firesmoke.g if hasattr(scene, "firesmoke") else 0.0))
        volume_object = bpy.data.objects.new(f"{case.chid} smoke", volume)
        volume_object[ROLE] = "volume"
        set_sequence(volume, sequence, self.frame_start)
        collection.objects.link(volume_object)
        volume_object.parent = parent
        spacing = min(case.global_grid().spacing_m)
        if self.import_fire_lights:
            link_fire_lights(collection, case.chid, sequence, 0.25 * spacing, parent, self.frame_start)
        boxes = obstruction_boxes(case) if self.import_obstructions else []
        if boxes:
            colours = obstruction_colours(case)
            palette = sorted(set(colours))
            mesh = box_mesh(f"{case.chid} obstructions", boxes, [palette.index(c) for c in colours])
            for rgb in palette:
                hex_colour = "".join(f"{round(255 * c):02x}" for c in rgb)
                mesh.materials.append(surface_material(f"{case.chid} obstruction #{hex_colour}", srgb_to_linear(rgb)))
            obstructions = bpy.data.objects.new(f"{case.chid} obstructions", mesh)
            obstructions[ROLE] = "obstructions"  # the Cycles cross-check renders these surfaces
            collection.objects.link(obstructions)
            obstructions.parent = parent
        walls = boundary_walls(case.index) if self.import_obstructions else []
        if walls:
            wall_object = bpy.data.objects.new(f"{case.chid} walls", wall_mesh(f"{case.chid} walls", walls))
            wall_object.data.materials.append(surface_material(f"{case.chid} walls", WALL_COLOUR_LINEAR))
            wall_object[ROLE] = "walls"
            collection.objects.link(wall_object)
            wall_object.parent = parent
        if self.import_camera:
            camera = bpy.data.objects.new(f"{case.chid} camera", bpy.data.cameras.new(f"{case.chid} camera"))
            camera.location = position
            camera.rotation_euler = (Vector(target) - Vector(position)).to_track_quat("-Z", "Y").to_euler()
            camera.data.angle = np.radians(IMPORT_CAMERA_FOV_DEG)  # across the wider side (sensor fit Auto)
            camera.data.clip_start = 0.01
            collection.objects.link(camera)
            camera.parent = parent
            scene.camera = camera
        if not sequence.has_fire:
            add_default_light(collection, case.chid, position, target, parent)
            self.report({"INFO"}, f"{case.chid}: no imported frame has fire (nothing burns); added the sun "
                                  f"'{case.chid} default light' so the smoke is lit (delete it freely)")
        scene.frame_start, scene.frame_end = self.frame_start, self.frame_start + len(sequence.files) - 1
        scene.frame_set(self.frame_start + peak_frame)
        # One exposure for the case, from its flame's radiance over the imported times.
        level = case_reference_radiance(case, sorted(set(sequence.frame_times_s)), self.source,
                                        mesh=self.mesh or None)
        scene.view_settings.exposure = exposure_ev(level, 0.0 if sequence.has_fire else DEFAULT_SUN_IRRADIANCE_W_M2)
        for warning in case.warnings + sequence.warnings:
            self.report({"WARNING"}, warning)
        self.report({"INFO"}, f"{case.chid}: {len(sequence.files)} frames at {fps:g} fps from "
                              f"{len(set(sequence.source_frames))} FDS frames, {len(boxes)} obstructions, "
                              f"files in {folder}")
        return {"FINISHED"}


def set_sequence(volume, sequence, frame_start: int) -> None:
    """Point a Volume datablock at a sequence: file 1 shows at frame_start."""
    volume.filepath = blend_relative(sequence.first_file)
    volume.is_sequence = len(sequence.files) > 1
    volume.frame_duration = len(sequence.files)
    volume.frame_start = frame_start
    volume.frame_offset = 0
    volume.sequence_mode = "CLIP"
    # Half floats end at 65504: the emission grid (j up to about 1e6 W/(m3 sr)) would turn
    # to infinity in EEVEE's textures (black and green blocks). Full precision keeps it.
    volume.render.precision = "FULL"


def case_objects(parent) -> list:
    return [o for o in parent.children_recursive]


class FIRESMOKE_OT_retime_import(bpy.types.Operator):
    """Write the selected FDS import's frames again for the scene's current frame rate
    (the VDB sequence, the fire-light keyframes and the frame range), in its own cache folder"""

    bl_idname = "firesmoke.retime_import"
    bl_label = "Re-time FDS Import"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012 - Blender reads a set

    @classmethod
    def poll(cls, context):
        return find_case(context) is not None

    def execute(self, context):
        parent = find_case(context)
        scene = context.scene
        fps = scene.render.fps / scene.render.fps_base
        try:
            case = open_case(parent["firesmoke_smv"])
            folder = bpy.path.abspath(parent["firesmoke_cache"])
            t0, t1 = parent["firesmoke_time_range_s"]
            # Written beside the cache first: if the export fails, the import's files stay as they were.
            staging = f"{folder}.retime"
            shutil.rmtree(staging, ignore_errors=True)
            sequence = export_sequence(
                case, staging, fps, None if t0 < 0 else t0, None if t1 < 0 else t1, parent["firesmoke_source"],
                stride=int(parent["firesmoke_stride"]), time_scale=float(parent["firesmoke_time_scale"]),
                interpolation=parent["firesmoke_interpolation"], mesh=int(parent["firesmoke_mesh"]) or None,
                quantities=parent["firesmoke_quantities"].split(","))
        except (FdsFormatError, ValueError, OSError, KeyError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for name in os.listdir(folder):  # this import's own frames only
            if name.startswith(f"{case.chid}_") and name.endswith(".vdb"):
                os.remove(os.path.join(folder, name))
        for name in os.listdir(staging):  # a rename keeps the hard links linked
            os.replace(os.path.join(staging, name), os.path.join(folder, name))
        os.rmdir(staging)
        sequence.folder = folder
        sequence.files = [os.path.join(folder, os.path.basename(p)) for p in sequence.files]
        frame_start = int(parent["firesmoke_frame_start"])
        children = case_objects(parent)
        for obj in children:
            if obj.get(ROLE) == "volume":
                set_sequence(obj.data, sequence, frame_start)
                obj.data.grids.load()
        old = [o for o in children if o.get(ROLE) == "fire_lights"]
        if old:
            intensity = old[0].get("intensity", 1.0)
            collections = list(old[0].users_collection)
            size = float(parent.get("firesmoke_fire_light_size_m", 0.01))
            group = collections[0]
            owner = next((c for c in bpy.data.collections if group.name in c.children), scene.collection)
            for obj in old:
                mesh = obj.data
                bpy.data.objects.remove(obj)
                bpy.data.meshes.remove(mesh)
            owner.children.unlink(group)
            bpy.data.collections.remove(group)
            for obj in link_fire_lights(owner, case.chid, sequence, size, parent, frame_start):
                obj["intensity"] = intensity
        parent["firesmoke_fps"] = fps
        scene.frame_start, scene.frame_end = frame_start, frame_start + len(sequence.files) - 1
        self.report({"INFO"}, f"{case.chid}: re-timed to {len(sequence.files)} frames at {fps:g} fps")
        return {"FINISHED"}


def find_case(context):
    """The import the active object belongs to (its `case` parent), else the scene's only one."""
    obj = context.active_object
    while obj is not None:
        if obj.get(ROLE) == "case":
            return obj
        obj = obj.parent
    cases = [o for o in context.scene.objects if o.get(ROLE) == "case"]
    return cases[0] if len(cases) == 1 else None


@persistent
def make_cache_paths_relative(*args):
    """Before a save: the imported volumes' file paths (and the cases' cache records)
    become `//` paths relative to the file being saved, so the .blend and its
    firesmoke_cache/ can move together."""
    target = next((a for a in args if isinstance(a, str) and a), "") or bpy.data.filepath
    if not target:
        return
    start = os.path.dirname(os.path.abspath(target))
    for obj in bpy.data.objects:
        role = obj.get(ROLE)
        try:
            if role == "volume" and obj.data and not obj.data.filepath.startswith("//"):
                obj.data.filepath = bpy.path.relpath(bpy.path.abspath(obj.data.filepath), start=start)
            elif role == "case" and "firesmoke_cache" in obj and not obj["firesmoke_cache"].startswith("//"):
                obj["firesmoke_cache"] = bpy.path.relpath(bpy.path.abspath(obj["firesmoke_cache"]), start=start)
        except ValueError:  # another drive: stays absolute
            continue


class FIRESMOKE_PT_import(bpy.types.Panel):
    """Object Properties > FDS Import: what the active object's import holds, and re-timing."""

    bl_label = "FDS Import"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        return find_case(context) is not None

    def draw(self, context):
        parent = find_case(context)
        layout = self.layout
        col = layout.column(align=True)
        col.label(text=f"Case: {os.path.basename(parent.get('firesmoke_smv', '?'))}")
        t0, t1 = parent.get("firesmoke_time_range_s", (-1.0, -1.0))
        col.label(text=f"FDS time {'start' if t0 < 0 else f'{t0:g} s'} .. {'end' if t1 < 0 else f'{t1:g} s'}, "
                       f"stride {parent.get('firesmoke_stride', 1)}, x{parent.get('firesmoke_time_scale', 1.0):g}")
        col.label(text=f"Cache: {parent.get('firesmoke_cache', '?')}")
        fps = context.scene.render.fps / context.scene.render.fps_base
        imported = float(parent.get("firesmoke_fps", fps))
        if abs(imported - fps) > 1e-6:
            col.label(text=f"Imported at {imported:g} fps, the scene runs at {fps:g}", icon="ERROR")
        layout.operator(FIRESMOKE_OT_retime_import.bl_idname, icon="TIME")


def menu_import(self, context):
    self.layout.operator(FIRESMOKE_OT_import_fds.bl_idname, text="FDS Simulation (.smv)")


def register_handlers():
    if make_cache_paths_relative not in bpy.app.handlers.save_pre:
        bpy.app.handlers.save_pre.append(make_cache_paths_relative)


def unregister_handlers():
    if make_cache_paths_relative in bpy.app.handlers.save_pre:
        bpy.app.handlers.save_pre.remove(make_cache_paths_relative)


CLASSES = (FIRESMOKE_OT_import_fds, FIRESMOKE_OT_retime_import, FIRESMOKE_PT_import)
