"""Final renders of the FIRESMOKE engine: progressive passes, progress with an estimate,
Esc, every enabled pass (passes.py) written, results kept.

Nothing raised inside the render callback reaches Blender (an exception there can take
Blender down): every failure becomes one engine.report ERROR, a black image and a clean
end_result, and `last_render["error"]` holds the message for the headless command.
"""

import time

import bpy
import numpy as np

from ..render.marcher import Marcher, cost_warning
from ..render.passes import pass_pixels, passes
from ..render.planner import Planner
from . import sync

# What the last final render used, for the headless command's --json stats and the
# planner's report panel.
last_render: dict = {}
# One planner for the session, so frames of an animation reuse what does not change.
planner = Planner()
# Called as progress_listener(done, total) after every pass of a final render (samples
# done, samples asked for): the headless command's terminal progress bar. None in Blender.
progress_listener = None


# The renderer of the last final render and what it was made from. The next frame of the
# same scene and settings (an animation whose frames show one FDS frame, a camera moving
# over it) takes it with its new camera, keeping its lighting cache and tables: the same
# bits as a new renderer, without building them again.
_kept: dict = {}


def _renderer(render_scene, camera, settings: dict) -> Marcher:
    key = (render_scene.digest(), tuple(sorted((k, repr(v)) for k, v in settings.items())))
    marcher = _kept.get(key)
    if marcher is not None:
        marcher.set_camera(camera)
        return marcher
    _kept.clear()  # one renderer kept, not one per frame
    marcher = Marcher(render_scene, camera, **settings)
    _kept[key] = marcher
    return marcher


class RenderRefused(Exception):
    """A scene the engine cannot render as asked; the message says what to change."""


def unsupported_camera(camera_object) -> str | None:
    """Why the core's pinhole camera (vertical field of view, centred, everything in
    focus) cannot render this Blender camera, with what to change; None if it can."""
    data, name = camera_object.data, camera_object.name
    if data.type != "PERSP":
        kind = {"ORTHO": "orthographic", "PANO": "panoramic"}.get(data.type, data.type.lower())
        return (f"camera '{name}' is {kind}; FIRESMOKE renders perspective cameras only: set Camera "
                "Properties > Lens > Type to Perspective")
    if data.shift_x != 0.0 or data.shift_y != 0.0:
        return (f"camera '{name}' has a lens shift ({data.shift_x:g}, {data.shift_y:g}); FIRESMOKE renders "
                "centred lenses only: set Camera Properties > Lens > Shift X and Y to 0")
    if data.dof.use_dof:
        return (f"camera '{name}' uses depth of field; FIRESMOKE renders pinhole cameras (everything in "
                "focus) only: turn off Camera Properties > Depth of Field")
    return None


def enabled_passes(view_layer) -> list:
    """The passes of passes.PASS_TABLE this view layer asks for, Combined first."""
    out = []
    for spec in passes():
        if spec.toggle is None:
            on = True
        elif spec.toggle == "use_pass_z":
            on = bool(getattr(view_layer, "use_pass_z", False))
        else:
            settings = getattr(view_layer, "firesmoke", None)
            on = bool(getattr(settings, spec.toggle, False))
        if on:
            out.append(spec)
    return out


def enable_all_passes(view_layer) -> None:
    """Turn every FIRESMOKE pass of the view layer on (Depth through Blender's own Z)."""
    for spec in passes():
        if spec.toggle == "use_pass_z":
            view_layer.use_pass_z = True
        elif spec.toggle:
            setattr(view_layer.firesmoke, spec.toggle, True)


def render_final(engine, depsgraph) -> None:
    scene = depsgraph.scene
    scale = scene.render.resolution_percentage / 100.0
    width = max(1, int(scene.render.resolution_x * scale))
    height = max(1, int(scene.render.resolution_y * scale))
    last_render.clear()
    job = _Job(engine, depsgraph, width, height)
    try:
        job.run()
    except Exception as exc:  # noqa: BLE001 - reported to the artist, never raised into Blender
        # The core's and the readers' messages name the setting or file; anything else
        # also says what kind of failure it was.
        known = (RenderRefused, sync.SyncError, ValueError, OSError)
        message = str(exc) if isinstance(exc, known) else f"{type(exc).__name__}: {exc}"
        last_render["error"] = f"FIRESMOKE: {message}"
        engine.report({"ERROR"}, last_render["error"])
        try:
            job.end_black()
        except Exception as end_exc:  # noqa: BLE001 - as above: reported, never raised into Blender
            engine.report({"ERROR"}, f"FIRESMOKE: could not end the render result: {end_exc}")


class _Job:
    """One final render: begin_result, passes of samples, end_result (once)."""

    def __init__(self, engine, depsgraph, width, height):
        self.engine, self.depsgraph, self.width, self.height = engine, depsgraph, width, height
        self.result = None
        self.ended = False

    def begin(self):
        self.result = self.engine.begin_result(0, 0, self.width, self.height,
                                               layer=self.depsgraph.view_layer.name)

    def end_black(self):
        """Whatever failed: a black image in every pass, and the result ended."""
        if self.ended:
            return
        try:
            if self.result is None:
                self.begin()
            for render_pass in self.result.layers[0].passes:
                render_pass.rect.foreach_set(np.zeros(self.width * self.height * render_pass.channels, np.float32))
        finally:
            if self.result is not None:
                self.engine.end_result(self.result)
            self.ended = True

    def run(self):
        engine, depsgraph = self.engine, self.depsgraph
        scene = depsgraph.scene
        props = scene.firesmoke
        if scene.camera is None:
            raise RenderRefused("the scene has no camera (Scene Properties > Camera)")
        problem = unsupported_camera(scene.camera)
        if problem:
            raise RenderRefused(problem)
        engine.update_stats("", "FIRESMOKE | reading the volume")
        warnings: list[str] = []
        render_scene, to_local = sync.lit_scene(depsgraph, props, warnings)
        camera = sync.camera(depsgraph, to_local, self.width, self.height)
        settings, samples, plan = props.marcher_settings(warnings), props.samples, None
        costly = cost_warning(settings)
        if costly:
            warnings.append(costly)
        for line in dict.fromkeys(warnings):  # what is approximated or left out, once each
            engine.report({"WARNING"}, f"FIRESMOKE: {line}")
        last_render["warnings"] = list(dict.fromkeys(warnings))
        if props.budget() is not None:
            engine.update_stats("", "FIRESMOKE | planning the effects")
            plan = planner.plan(render_scene, camera, settings, props.budget(), props.time_budget_s or None,
                                samples=samples)
            render_scene, settings, samples = plan.scene, plan.settings, plan.samples
        marcher = _renderer(render_scene, camera, settings)
        last_render["fire_light_voxels"] = len(render_scene.lights)
        last_render["plan"] = [d.as_dict() for d in plan.decisions] if plan else []
        last_render["samples"] = samples
        plan_text = f" | {plan.summary()}" if plan else ""

        self.begin()
        blender_passes = {p.name: p for p in self.result.layers[0].passes}
        wanted = [spec for spec in enabled_passes(depsgraph.view_layer) if spec.name in blender_passes]
        transparent = bool(scene.render.film_transparent)
        background = tuple(settings["background"])

        def write(specs):
            for spec in specs:
                blender_passes[spec.name].rect.foreach_set(pass_pixels(spec, marcher.image, transparent, background))

        started = time.perf_counter()

        def show(done, total):
            write(wanted[:1])  # Combined, so the image grows; the other passes at the end
            engine.update_result(self.result)
            engine.update_progress(done / total)
            elapsed = time.perf_counter() - started
            # none done yet: a pass cancelled before any pixel finished (or the cache's build)
            left = f"about {elapsed / done * (total - done):.0f} s left" if done else "cancelled"
            engine.update_stats("", f"FIRESMOKE | sample {done}/{total} | {elapsed:.1f} s, {left} | "
                                    f"{len(render_scene.lights)} fire lights{cache_text(marcher.stats())}{plan_text}")
            if progress_listener is not None:
                progress_listener(done, total)

        render = marcher.render_adaptive if props.adaptive_samples else marcher.render
        done = render(samples, props.samples_per_pass, progress=show, cancel=engine.test_break)
        last_render["samples_done"] = done
        stats = marcher.stats()  # the blocks the core held the cells in, and its bytes for them
        last_render["core"] = {k: stats[k] for k in ("grid_blocks", "grid_cells", "grid_bytes", "cache_photons",
                                                     "cache_noise", "samples", "samples_mean")}
        if done == 0:
            self.end_black()
            return
        write(wanted)
        engine.end_result(self.result)
        self.ended = True


def cache_text(stats: dict) -> str:
    """The lighting cache in the render's status line: the photons it was built from and its
    own noise in the image (it takes more photons, up to 16x, while that is above Cache
    Noise; what is left shows where few photons reach what the camera sees)."""
    if not stats.get("cache_photons"):
        return ""
    return f" | lighting cache {stats['cache_photons']:,} photons, its noise {100 * stats['cache_noise']:.1f}%"


DENOISE_NODE = "FIRESMOKE Denoise"


def _compositor_tree(scene, create: bool):
    """The scene's compositor node tree (Blender 4: scene.node_tree; 5: a node group in
    scene.compositing_node_group), made with Render Layers -> output when `create`."""
    if hasattr(scene, "compositing_node_group"):  # Blender 5
        tree = scene.compositing_node_group
        if tree is None and create:
            tree = bpy.data.node_groups.new("Compositing", "CompositorNodeTree")
            tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
            tree.nodes.new("CompositorNodeRLayers")
            tree.nodes.new("NodeGroupOutput").location = (600, 0)
            scene.compositing_node_group = tree
        return tree
    if create and not scene.use_nodes:
        scene.use_nodes = True  # Blender 4 makes Render Layers -> Composite
    return scene.node_tree if scene.use_nodes else None


def set_denoise(scene, on: bool) -> None:
    """Put Blender's Denoise compositor node (OpenImageDenoise, HDR) after the Render
    Layers node's image, or take it out again and reconnect what it fed. The artist sees
    it in the Compositor; the rest of their node tree is left as it was."""
    tree = _compositor_tree(scene, create=on)
    if tree is None:
        return
    nodes, links = tree.nodes, tree.links
    node = nodes.get(DENOISE_NODE)
    if not on:
        if node is not None:
            sources = [link.from_socket for link in node.inputs["Image"].links]
            targets = [link.to_socket for link in node.outputs["Image"].links]
            nodes.remove(node)
            for source in sources:
                for target in targets:
                    links.new(source, target)
        return
    if node is not None:
        return
    layers = next((n for n in nodes if n.bl_idname == "CompositorNodeRLayers"), None) or \
        nodes.new("CompositorNodeRLayers")
    targets = [link.to_socket for link in layers.outputs["Image"].links]
    if not targets:
        output = next((n for n in nodes if n.bl_idname in ("CompositorNodeComposite", "NodeGroupOutput")), None)
        if output is None:
            raise RenderRefused("the compositor has no output node to denoise into (add a Composite or Group "
                                "Output node)")
        targets = [output.inputs[0]]
    denoise = nodes.new("CompositorNodeDenoise")
    denoise.name = denoise.label = DENOISE_NODE
    denoise.location = (layers.location.x + 300, layers.location.y)
    if "HDR" in denoise.inputs:  # radiance, not a 0-1 image
        denoise.inputs["HDR"].default_value = True
    elif hasattr(denoise, "use_hdr"):
        denoise.use_hdr = True
    links.new(layers.outputs["Image"], denoise.inputs["Image"])
    for target in targets:
        links.new(denoise.outputs["Image"], target)
