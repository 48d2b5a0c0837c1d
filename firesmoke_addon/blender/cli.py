"""python -m firesmoke_addon.render CASE.smv --time T --out IMAGE [options]

Imports an FDS case into an empty scene with the bpy module, renders the frame nearest
time T with the FIRESMOKE engine (or, with `--engine cycles`, with Cycles from the same
grids: blender/cycles.py), writes PNG, EXR or .npy (by the extension of IMAGE), linear
radiance in W/(m2 sr) for EXR and .npy, and prints the time spent. `--set NAME=VALUE` sets
any render setting by its property name (as in Render Properties > FIRESMOKE); `--json
STATS` writes the timings, the settings used and the number of fire-light voxels.

The PNG goes through the scene's colour management, as F12's image does: Blender's view
transform at the case's exposure (exposure.py: one for the whole run, so separate
commands for the frames of a sequence give one exposure; `--exposure EV` sets it). The
world (`--background R,G,B`, W/(m2 sr), black by default as in the cases' own
renders) and lamps (`--sun IRRADIANCE[,AZIMUTH,ELEVATION]` in W/m2 and degrees, `--lamp
X,Y,Z,POWER` in m and W) are the scene's, as the engine renders them in Blender.

It prints its own results, not Blender's render log (Blender's standard output is
silenced while it renders), shows a progress bar with an estimate on a terminal (plain
lines otherwise), and runs the code it was started from, whether or not a firesmoke extension is
installed and enabled in that Blender (another enabled copy is disabled in this process
only; started from the enabled extension itself, it uses it as registered). A render that fails leaves with exit code 1 and one line on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import time

import bpy
import numpy as np

from .. import core, register
from ..fds import open_case
from ..fds.summary import timeline
from ..files import output_folder
from ..render.exposure import case_reference_radiance, exposure_ev
from ..render.marcher import cost_warning
from . import final
from .cycles import compare_engines, cycles_scene, render_exr
from .operators import DEFAULT_SUN_IRRADIANCE_W_M2, ROLE, surface_material


class RenderFailed(Exception):
    """The render reported an error (the message is the engine's)."""


# The package this command belongs to: "firesmoke_addon" from the repository, or
# "bl_ext.REPO.firesmoke" inside an installed extension.
PACKAGE = __package__.rsplit(".", 1)[0]
_registered_by_main = False


def _register_this_copy() -> list[str]:
    """Make this copy of firesmoke the registered one, in this process only (the
    preferences are left alone): where another copy is enabled (an installed extension
    beside the repository's, or the other way round) that one is disabled; where this
    copy is the enabled extension it is already registered and is left as it is.
    Returns the copies it disabled."""
    import addon_utils

    global _registered_by_main
    enabled = {addon.module for addon in bpy.context.preferences.addons}
    disabled = []
    for module in sorted(enabled):
        if module.split(".")[-1] in ("firesmoke", "firesmoke_addon") and module != PACKAGE:
            addon_utils.disable(module, default_set=False)
            disabled.append(module)
    if PACKAGE not in enabled and not _registered_by_main:
        register()
        _registered_by_main = True
    return disabled


@contextlib.contextmanager
def _blender_quiet():
    """Silence Blender's standard output (its per-sample render log: it writes to the C
    stdout, which sys.stdout does not reach) by pointing file descriptor 1 elsewhere."""
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 1)
        try:
            yield
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)


class _Progress:
    """The terminal's view of a final render's passes: a tqdm bar with an estimate on a
    terminal (when tqdm is installed), plain lines at every tenth otherwise."""

    def __init__(self, label: str, stream=None):
        self.label, self.stream, self.bar, self.shown, self.started = label, stream or sys.stderr, None, -1, None

    def __call__(self, done: int, total: int) -> None:
        if self.started is None:
            self.started = time.perf_counter()
            if self.stream.isatty():
                try:
                    from tqdm import tqdm

                    try:  # the terminal the bar draws on (stdout is silenced meanwhile); 0 = unknown
                        columns = os.get_terminal_size(self.stream.fileno()).columns
                    except OSError:
                        columns = 0
                    self.bar = tqdm(total=total, desc=self.label, unit="spp", file=self.stream, leave=False,
                                    ncols=columns or 80)
                except ImportError:
                    self.bar = None
        if self.bar is not None:
            self.bar.update(done - self.bar.n)
            return
        tenth = 10 * done // total
        if tenth > self.shown:
            self.shown = tenth
            elapsed = time.perf_counter() - self.started
            left = elapsed / done * (total - done)
            print(f"{self.label}: {done}/{total} spp, {elapsed:.1f} s, about {left:.0f} s left", file=self.stream,
                  flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _render(call, *args, label: str = "FIRESMOKE"):
    """call(*args) (something that runs bpy.ops.render.render) with Blender quiet, the
    FIRESMOKE passes on a progress bar, and the engine's reported error raised as
    RenderFailed."""
    progress = _Progress(label)
    final.progress_listener = progress
    try:
        with _blender_quiet():
            try:
                result = call(*args)
            except RuntimeError as exc:  # Blender turns an ERROR report into an exception
                raise RenderFailed(final.last_render.get("error") or str(exc).strip()) from None
    finally:
        final.progress_listener = None
        progress.close()
    if final.last_render.get("error"):
        raise RenderFailed(final.last_render["error"])
    return result


def _value(name: str, text: str):
    """A --set value in the type of the setting it names: a core setting's by the core's
    table (its kind, range and items, the message the library gives), the add-on's own
    by its Blender property."""
    props = bpy.context.scene.firesmoke
    if not hasattr(props, name):
        raise SystemExit(f"--set {name}: no such setting; known: {', '.join(sorted(props.__annotations__))}")
    spec = core.settings().get(name)
    if spec is not None:
        try:
            value = spec.from_text(text)
            core.check({name: value})
        except (ValueError, TypeError) as exc:
            raise SystemExit(f"--set {name}={text}: {exc}") from None
        return value
    current = getattr(props, name)
    if isinstance(current, bool):
        if text.lower() not in core.BOOL_WORDS:
            raise SystemExit(f"--set {name}={text}: expected true or false")
        return core.BOOL_WORDS[text.lower()]
    if isinstance(current, (int, float)):
        try:
            value = type(current)(text)
        except ValueError:
            raise SystemExit(f"--set {name}={text}: expected a {type(current).__name__}") from None
        # Blender clamps an out-of-range number silently; a headless run says so instead.
        rna = props.bl_rna.properties[name]
        if not rna.hard_min <= value <= rna.hard_max:
            raise SystemExit(f"--set {name}={text}: outside [{rna.hard_min:g}, {rna.hard_max:g}]")
        return value
    if isinstance(current, str):
        items = [item.identifier for item in props.bl_rna.properties[name].enum_items]
        if text not in items:
            raise SystemExit(f"--set {name}={text}: not one of {', '.join(items)}")
        return text
    return tuple(float(v) for v in text.split(","))


def _write_exr(path: str, pixels: np.ndarray) -> None:
    """A float32 RGBA EXR through Blender's image writer (rows bottom to top)."""
    h, w = pixels.shape[:2]
    image = bpy.data.images.new("firesmoke_out", w, h, alpha=True, float_buffer=True)
    image.pixels.foreach_set(np.ascontiguousarray(pixels[::-1], np.float32).ravel())
    image.filepath_raw = path
    image.file_format = "OPEN_EXR"
    image.save()
    bpy.data.images.remove(image)


def _write_png(path: str, pixels: np.ndarray, scene) -> None:
    """An 8-bit PNG through the scene's colour management (view transform, look, exposure),
    as Blender writes F12's image."""
    h, w = pixels.shape[:2]
    image = bpy.data.images.new("firesmoke_out", w, h, alpha=True, float_buffer=True)
    image.pixels.foreach_set(np.ascontiguousarray(pixels[::-1], np.float32).ravel())
    settings = scene.render.image_settings
    saved = (settings.file_format, settings.color_mode, settings.color_depth)
    settings.file_format, settings.color_mode, settings.color_depth = "PNG", "RGB", "8"
    try:
        image.save_render(path, scene=scene)
    finally:
        settings.file_format, settings.color_mode, settings.color_depth = saved
        bpy.data.images.remove(image)


def _numbers(text: str, option: str, counts: tuple[int, ...], what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) not in counts or not all(math.isfinite(v) for v in values):
        raise SystemExit(f"{option} {text}: expected {what}")
    return values


def _triple(text: str, option: str) -> tuple[float, float, float]:
    return _numbers(text, option, (3,), "three numbers X,Y,Z")


def _set_world(scene, rgb) -> None:
    """A world of uniform radiance `rgb` (W/(m2 sr)): a plain Background node, strength 1."""
    if any(c < 0 for c in rgb):
        raise SystemExit(f"--background {','.join(map(str, rgb))}: radiance must be >= 0")
    world = scene.world or bpy.data.worlds.new("firesmoke world")
    scene.world = world
    world.use_nodes = True
    nodes = world.node_tree.nodes
    nodes.clear()
    background = nodes.new("ShaderNodeBackground")
    background.inputs["Color"].default_value = (*rgb, 1.0)
    background.inputs["Strength"].default_value = 1.0
    world.node_tree.links.new(background.outputs[0], nodes.new("ShaderNodeOutputWorld").inputs["Surface"])


def _add_lamps(scene, suns: list[str], lamps: list[str]) -> None:
    """--sun IRRADIANCE[,AZIMUTH,ELEVATION] (W/m2, degrees; default from above at 45 degrees)
    and --lamp X,Y,Z,POWER (m, W): Blender lamps in the scene, rendered as Blender renders them."""
    from mathutils import Vector

    for n, text in enumerate(suns):
        values = _numbers(text, "--sun", (1, 3), "IRRADIANCE or IRRADIANCE,AZIMUTH,ELEVATION")
        irradiance, azimuth, elevation = (*values, 0.0, 45.0) if len(values) == 1 else values
        if irradiance < 0 or not -90 <= elevation <= 90:
            raise SystemExit(f"--sun {text}: irradiance >= 0 W/m2 and elevation -90..90 degrees expected")
        light = bpy.data.lights.new(f"--sun {n + 1}", "SUN")
        light.energy = irradiance
        obj = bpy.data.objects.new(f"--sun {n + 1}", light)
        a, e = math.radians(azimuth), math.radians(elevation)
        towards = Vector((math.cos(e) * math.sin(a), math.cos(e) * math.cos(a), math.sin(e)))  # towards the sun
        obj.rotation_euler = (-towards).to_track_quat("-Z", "Y").to_euler()
        scene.collection.objects.link(obj)
    for n, text in enumerate(lamps):
        x, y, z, power = _numbers(text, "--lamp", (4,), "X,Y,Z,POWER (m and W)")
        if power < 0:
            raise SystemExit(f"--lamp {text}: power must be >= 0 W")
        light = bpy.data.lights.new(f"--lamp {n + 1}", "POINT")
        light.energy = power
        obj = bpy.data.objects.new(f"--lamp {n + 1}", light)
        obj.location = (x, y, z)
        scene.collection.objects.link(obj)


def _black_surfaces(scene) -> None:
    """The library's scene of a frame in Blender: the domain's walls not rendered, the
    obstructions black (they only hide what is behind them, as opaque cells do)."""
    black = surface_material("firesmoke black obstructions", (0.0, 0.0, 0.0))
    for obj in scene.objects:
        if obj.get(ROLE) == "walls":
            obj.hide_render = True
        elif obj.get(ROLE) == "obstructions":
            obj.data.materials.clear()
            obj.data.materials.append(black)


def _place_camera(camera, position: str, look_at: str | None, fov_deg: float) -> None:
    """The scene camera at `position` looking at `look_at`, +z up, `fov_deg` vertical."""
    from mathutils import Vector

    if look_at is None:
        raise SystemExit("--camera needs --look-at")
    if not 0.1 <= fov_deg <= 170.0:
        raise SystemExit(f"--fov {fov_deg}: expected 0.1..170 degrees")
    eye, target = Vector(_triple(position, "--camera")), Vector(_triple(look_at, "--look-at"))
    if (target - eye).length < 1e-9:
        raise SystemExit("--camera and --look-at are the same point")
    camera.location = eye
    camera.rotation_euler = (target - eye).to_track_quat("-Z", "Y").to_euler()
    camera.data.sensor_fit = "VERTICAL"
    camera.data.angle = math.radians(fov_deg)  # across the fitted side, here the vertical one


def _compare(args, scene, started: float, imported: float) -> int:
    out = os.path.abspath(args.out)
    stem = os.path.splitext(os.path.basename(out))[0]
    print(f"rendering with FIRESMOKE ({args.spp} spp), then with Cycles ({args.compare_cycles} spp)", file=sys.stderr,
          flush=True)
    info = _render(compare_engines, scene, os.path.dirname(out), args.compare_cycles, stem)
    if out.endswith(".png"):  # the FIRESMOKE image goes where --out says; the others beside it
        os.replace(info["images"]["firesmoke"], out)
        info["images"]["firesmoke"] = out
    info.update({"smv": os.path.abspath(args.smv), "time_s": args.time, "width": args.width, "height": args.height,
                 "spp": args.spp, "import_s": imported - started})
    print(f"imported in {info['import_s']:.2f} s; {args.width}x{args.height}: FIRESMOKE {args.spp} spp "
          f"{info['firesmoke_s']:.2f} s, Cycles {args.compare_cycles} spp {info['cycles_s']:.2f} s")
    print(f"FIRESMOKE against Cycles: RMS {info['rms_255']:.2f} / 255 (sRGB), relative L2 "
          f"{100 * info['rel_l2']:.1f}% (includes Cycles' own noise at {args.compare_cycles} spp)")
    print("wrote " + ", ".join(info["images"].values()))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(info, fh, indent=1)
    return 0


def _sequence_frames(args):
    """With --frames: (the frames [(number, FDS time)], warnings), after checking the
    options a sequence takes; args.time becomes the time of the run's strongest fire, which
    the import's camera aims at (sequence.aim_time: one camera for any range of the case).
    None without."""
    from ..pipeline.sequence import SequenceError, aim_time, frame_name, parse_frames

    sequence_only = [name for name in ("fps", "scheduler") if getattr(args, name) is not None]
    if args.frames is None:
        if sequence_only or args.workers:
            raise SystemExit(f"--{(sequence_only or ['workers'])[0]} needs --frames")
        if args.time is None:
            raise SystemExit("give --time T (one frame) or --frames A:B[:STEP] (a sequence)")
        return None
    refused = {"--time": args.time is not None, "--engine cycles": args.engine != "firesmoke",
               "--compare-cycles": args.compare_cycles > 0, "--json (the frames' stats go to the log beside them)":
               args.json is not None, "--max-seconds (a frame's samples would depend on the worker's speed)":
               args.max_seconds is not None, "--workers with --scheduler": bool(args.workers and args.scheduler)}
    for what, given in refused.items():
        if given:
            raise SystemExit(f"--frames does not take {what}")
    if args.workers < 0:
        raise SystemExit(f"--workers {args.workers}: expected a number of worker processes >= 1")
    try:
        case = open_case(os.path.abspath(args.smv))
        frames, warnings = parse_frames(args.frames, timeline(case), args.fps)
        frame_name(os.path.basename(args.out), frames[0][0])  # the name has its #
    except SequenceError as exc:
        raise SystemExit(str(exc)) from None
    args.time = aim_time(case)
    return frames, warnings


def _sequence(args, scene, frames, warnings) -> int:
    """Render the frames with the FIRESMOKE engine's scene as it stands (camera, lamps,
    surfaces, world, settings, exposure), each frame's volume read from the case by the
    workers (sequence.py, no bpy there)."""
    from ..files import OutputError
    from ..pipeline.sequence import SequenceError, SequenceJob, ViewSettings, run
    from . import sync

    depsgraph = bpy.context.evaluated_depsgraph_get()
    props = scene.firesmoke
    problem = final.unsupported_camera(scene.camera)
    if problem:
        raise SystemExit(problem)
    warnings = list(warnings)
    lit, to_local = sync.lit_scene(depsgraph, props, warnings)
    settings = props.marcher_settings(warnings)
    view = scene.view_settings
    try:
        job = SequenceJob(
            os.path.abspath(args.smv), os.path.abspath(args.out), frames,
            sync.camera(depsgraph, to_local, args.width, args.height), settings, props.samples,
            props.samples_per_pass, sync.fire_model(depsgraph, props), list(lit.lamps),
            None if lit.surfaces is None else (lit.surfaces.triangles, lit.surfaces.albedo),
            bool(scene.render.film_transparent), props.budget(),
            ViewSettings(view.exposure, view.view_transform, view.look, view.gamma,
                         scene.display_settings.display_device),
            warnings=list(dict.fromkeys(warnings)), adaptive_samples=props.adaptive_samples)
        for line in job.warnings:
            print(f"warning: {line}", file=sys.stderr, flush=True)
        where = (f"the Dask cluster at {args.scheduler}" if args.scheduler else
                 f"a LocalCluster of {args.workers} workers" if args.workers else "this process")
        print(f"rendering {len(frames)} frames of {os.path.basename(args.smv)} with FIRESMOKE in {where}",
              file=sys.stderr, flush=True)
        result = run(job, workers=args.workers, scheduler=args.scheduler)
    except (SequenceError, OutputError) as exc:
        raise SystemExit(str(exc)) from None
    print(f"rendered {len(result.rendered)} frames, {len(result.skipped)} already complete, in "
          f"{result.seconds:.1f} s: {os.path.dirname(job.out)}; stats: {result.log}")
    return 0


def main(argv=None) -> int:
    """The command (module docstring). The VDB cache of its import lives in a temporary
    folder of its own, removed when it ends: a headless render leaves only its outputs."""
    with tempfile.TemporaryDirectory(prefix="firesmoke_render_") as cache:
        return _main(argv, cache)


def _main(argv, cache: str) -> int:
    parser = argparse.ArgumentParser(prog="python -m firesmoke_addon.render", description=__doc__.split("\n")[0])
    parser.add_argument("smv")
    parser.add_argument("--time", type=float, help="FDS time to render (s)")
    parser.add_argument("--out", required=True, help="image file: .png, .exr or .npy; with --frames, a name with # "
                                                     "for the frame number (DIR/NAME_####.exr)")
    parser.add_argument("--frames", metavar="A:B[:STEP]", help="render a sequence instead of --time: FDS seconds A to "
                                                               "B (every output frame, or every STEP s), or Blender "
                                                               "frames with --fps; resumable (docs/scale.md)")
    parser.add_argument("--fps", type=float, help="with --frames: A, B and STEP are Blender frames at this rate "
                                                  "(frame 1 shows the run's start)")
    parser.add_argument("--workers", type=int, default=0, metavar="N", help="with --frames: render on a Dask "
                                                                           "LocalCluster of N worker processes")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="with --frames: render on the Dask cluster whose "
                                                               "scheduler is at ADDRESS (tcp://host:8786)")
    parser.add_argument("--engine", default="firesmoke", choices=("firesmoke", "cycles"))
    parser.add_argument("--width", type=int, default=200)
    parser.add_argument("--height", type=int, default=200)
    parser.add_argument("--spp", type=int, default=15)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--camera", metavar="X,Y,Z", help="camera position (m, FDS coordinates); default: the "
                                                          "importer's camera framing the fire")
    parser.add_argument("--look-at", metavar="X,Y,Z", help="point the camera looks at (with --camera)")
    parser.add_argument("--budget", metavar="PRESET|RMS", help="let the effect planner choose the effects and "
                                                                   "samples within this error: preview, final, "
                                                                   "reference or an RMS in 0-255 (overrides --spp)")
    parser.add_argument("--max-seconds", type=float, metavar="S", help="with --budget: the render's time budget; "
                                                                         "the planner takes the samples that fit")
    parser.add_argument("--fov", type=float, default=60.0, help="vertical field of view with --camera (degrees)")
    parser.add_argument("--json", metavar="STATS")
    parser.add_argument("--exposure", type=float, metavar="EV", help="the view exposure (stops); default: the "
                                                                       "case's, from its whole run (exposure.py)")
    parser.add_argument("--background", metavar="R,G,B", default="0,0,0",
                        help="the world's radiance (W/(m2 sr)); it lights the smoke and the surfaces")
    parser.add_argument("--sun", action="append", default=[], metavar="E[,AZ,EL]",
                        help="add a sun of irradiance E (W/m2) from azimuth AZ and elevation EL (degrees)")
    parser.add_argument("--lamp", action="append", default=[], metavar="X,Y,Z,P",
                        help="add a point lamp of power P (W) at X,Y,Z (m)")
    parser.add_argument("--surfaces", default="imported", choices=("imported", "black"),
                        help="imported: the domain's walls and the obstructions in their colours, as the import "
                             "makes them; black: no walls and black obstructions, the scene the library renders "
                             "from a frame (scene_from_frame: opaque cells, an open domain), for benchmarks")
    parser.add_argument("--compare-cycles", type=int, metavar="SPP", default=0,
                        help="also render with Cycles at SPP samples from the same grids and write "
                             "IMAGE_cycles.png and IMAGE_difference.png; prints the RMS difference")
    args = parser.parse_args(argv)

    started = time.perf_counter()
    for module in _register_this_copy():
        print(f"note: {module} is disabled for this run (this command uses {PACKAGE} from "
              f"{os.path.dirname(os.path.dirname(os.path.abspath(__file__)))})", file=sys.stderr)
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    frames = _sequence_frames(args)  # None without --frames; sets args.time to the frame the camera aims at
    if not math.isfinite(args.time):
        raise SystemExit(f"--time {args.time}: expected a finite time in seconds")
    background = _triple(args.background, "--background")
    for option, value in (("--width", args.width), ("--height", args.height), ("--spp", args.spp)):
        low = 1 if option == "--spp" else 4  # Blender makes a smaller image 4 pixels without a word
        if value < low:
            raise SystemExit(f"{option} {value}: expected at least {low}")
    for path in (args.out, args.json):  # before the import: a bad output is an error now, not after it
        if path:
            output_folder(os.path.dirname(os.path.abspath(path)))
    try:
        result = bpy.ops.firesmoke.import_fds(filepath=os.path.abspath(args.smv), time_start=args.time,
                                              time_end=args.time, cache_location="folder", cache_directory=cache)
    except RuntimeError as exc:  # the operator reported an ERROR: the case's own message
        raise SystemExit(str(exc).removeprefix("Error: ").strip()) from None
    if "FINISHED" not in result:
        return 2
    imported = time.perf_counter()
    # One exposure for the whole run, as the import of every frame would set (a single
    # frame's own would flicker along a sequence rendered one command per frame).
    if args.exposure is not None:
        if not math.isfinite(args.exposure):
            raise SystemExit(f"--exposure {args.exposure}: expected a number of stops")
        scene.view_settings.exposure = args.exposure
    else:
        case = open_case(os.path.abspath(args.smv))
        has_fire = any(o.get("firesmoke_role") == "fire_lights" for o in scene.objects)
        scene.view_settings.exposure = exposure_ev(case_reference_radiance(case, timeline(case)),
                                                   0.0 if has_fire else DEFAULT_SUN_IRRADIANCE_W_M2)
    _set_world(scene, background)
    _add_lamps(scene, args.sun, args.lamp)
    if args.surfaces == "black":
        _black_surfaces(scene)
    if args.camera:
        _place_camera(scene.camera, args.camera, args.look_at, args.fov)
    scene.render.engine = "FIRESMOKE"
    scene.render.resolution_x, scene.render.resolution_y = args.width, args.height
    scene.render.resolution_percentage = 100
    scene.firesmoke.samples = args.spp
    if args.budget is not None:
        from ..render.planner import PRESETS, budget_rms

        try:
            rms = budget_rms(args.budget)
        except ValueError as exc:
            raise SystemExit(f"--budget: {exc}") from None
        if args.budget in PRESETS:
            scene.firesmoke.error_budget = args.budget
        else:
            scene.firesmoke.error_budget, scene.firesmoke.error_budget_rms = "custom", rms
    if args.max_seconds is not None:
        if args.budget is None or not args.max_seconds > 0:
            raise SystemExit("--max-seconds needs --budget and a number of seconds > 0")
        scene.firesmoke.time_budget_s = args.max_seconds
    for item in args.set:
        name, _, text = item.partition("=")
        setattr(scene.firesmoke, name, _value(name, text))
    scene.frame_set(1)
    costly = cost_warning(scene.firesmoke.marcher_settings()) if args.engine == "firesmoke" else None
    if costly:  # before the render starts, where the person can still stop it
        print(f"warning: {costly}", file=sys.stderr, flush=True)
    if frames is not None:
        return _sequence(args, scene, *frames)
    try:
        if args.compare_cycles > 0:
            return _compare(args, scene, started, imported)
        with tempfile.NamedTemporaryFile(suffix=".exr", delete=False) as handle:
            exr = handle.name
        scale = 1.0
        if args.engine == "cycles":
            print(f"rendering with Cycles ({args.spp} spp)", file=sys.stderr, flush=True)
            with cycles_scene(scene, samples=args.spp) as setup:
                pixels = _render(render_exr, scene, exr)
            scale = setup.emission_scale
        else:
            pixels = _render(render_exr, scene, exr)
    except RenderFailed as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    rendered = time.perf_counter()
    pixels[..., :3] *= np.float32(scale)  # Cycles rendered the sources divided by K
    out = os.path.abspath(args.out)
    if out.endswith(".exr") and scale == 1.0:
        os.replace(exr, out)
    else:
        os.remove(exr)
        if out.endswith(".exr"):
            _write_exr(out, pixels)
        elif out.endswith(".npy"):
            np.save(out, pixels)
        else:
            _write_png(out, pixels, scene)
    from .final import last_render

    lights = last_render.get("fire_light_voxels", 0)
    stats = {"smv": os.path.abspath(args.smv), "time_s": args.time, "image": out, "engine": args.engine,
             "width": args.width, "height": args.height, "spp": args.spp, "import_s": imported - started,
             "render_s": rendered - imported, "fire_light_voxels": lights, "emission_scale": scale,
             "plan": last_render.get("plan", []), "samples_rendered": last_render.get("samples", args.spp),
             "warnings": last_render.get("warnings", []), "core": last_render.get("core", {}),
             "settings": {name: (list(v) if isinstance(v, tuple) else v)
                          for name, v in scene.firesmoke.marcher_settings().items() if name in core.settings()}}
    print(f"imported in {stats['import_s']:.2f} s, rendered {args.width}x{args.height} at {args.spp} spp in "
          f"{stats['render_s']:.2f} s, {lights} fire-light voxels: {out}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(stats, fh, indent=1)
    return 0
