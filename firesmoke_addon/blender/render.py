"""Final renders of the FIRESMOKE engine: progressive passes, progress, Esc, results kept."""

import time

import numpy as np

from ..marcher import Marcher
from ..planner import Planner
from . import sync

# What the last final render used, for the headless command's --json stats and the
# planner's report panel.
last_render: dict = {}
# One planner for the session, so frames of an animation reuse what does not change.
planner = Planner()


def render_final(engine, depsgraph) -> None:
    scene = depsgraph.scene
    props = scene.firesmoke
    scale = scene.render.resolution_percentage / 100.0
    width = max(1, int(scene.render.resolution_x * scale))
    height = max(1, int(scene.render.resolution_y * scale))
    try:
        render_scene, to_local = sync.lit_scene(depsgraph, props)
        camera = sync.camera(depsgraph, to_local, width, height)
    except (sync.SyncError, ValueError, OSError) as exc:
        engine.report({"ERROR"}, f"FIRESMOKE: {exc}")
        return
    settings, samples, plan = props.marcher_settings(), props.samples, None
    if props.budget() is not None:
        try:
            plan = planner.plan(render_scene, camera, settings, props.budget(), props.time_budget_s or None)
        except ValueError as exc:
            engine.report({"ERROR"}, f"FIRESMOKE planner: {exc}")
            return
        render_scene, settings, samples = plan.scene, plan.settings, plan.samples
    marcher = Marcher(render_scene, camera, **settings)
    last_render.clear()
    last_render["fire_light_voxels"] = len(render_scene.lights)
    last_render["plan"] = [d.as_dict() for d in plan.decisions] if plan else []
    last_render["samples"] = samples
    plan_text = f" | {plan.summary()}" if plan else ""
    result = engine.begin_result(0, 0, width, height)
    combined = result.layers[0].passes["Combined"]
    started = time.perf_counter()

    def show(done, total):
        # Blender's rows run bottom to top; the core's top to bottom.
        combined.rect.foreach_set(np.ascontiguousarray(marcher.image()[::-1]).ravel())
        engine.update_result(result)
        engine.update_progress(done / total)
        engine.update_stats("", f"FIRESMOKE | sample {done}/{total} | {time.perf_counter() - started:.1f} s | "
                                f"{len(render_scene.lights)} fire lights{plan_text}")

    done = marcher.render(samples, props.samples_per_pass, progress=show, cancel=engine.test_break)
    last_render["samples_done"] = done
    if done == 0:
        combined.rect.foreach_set(np.zeros(width * height * 4, np.float32))
    engine.end_result(result)
