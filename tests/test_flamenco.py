"""The Flamenco job types of flamenco/, compiled under node with a small stand-in for
Flamenco Manager's job-compiler runtime (tests/flamenco_author.js), and their commands
executed here: `blender-render` through a stand-in for the blender executable on the bpy
wheel (tests/blender_standin.py), `exec` as it is. The frames a .blend job renders in
Blender equal, pixel for pixel, those the case job's headless commands render from the same
case with the same camera (the FIRESMOKE engine's scene either way: blender/sync.py)."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, smv_path

from firesmoke_addon.pipeline.sequence import read_exr

NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(NODE is None, reason="the job compiler test needs node")
STANDIN = os.path.join(ROOT, "tests", "blender_standin.py")
# Flamenco Manager's variables as flamenco-manager.yaml would set them on a Worker.
VARIABLES = {
    "{blender}": [sys.executable, STANDIN],
    "{blenderArgs}": ["-b", "-y"],
    "{firesmoke_python}": [sys.executable],
}


def compile_job(tmp_path, script: str, settings: dict) -> dict:
    path = tmp_path / f"settings_{len(list(tmp_path.glob('settings_*')))}.json"
    path.write_text(json.dumps(settings))
    proc = subprocess.run(
        [NODE, os.path.join(ROOT, "tests", "flamenco_author.js"), os.path.join(ROOT, "flamenco", script), str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    if proc.returncode:
        raise ValueError(proc.stdout.strip())
    return json.loads(proc.stdout)


def argv(command: dict) -> list[str]:
    """The command line a Flamenco Worker runs for a command (its documented forms)."""
    p = command["parameters"]
    if command["name"] == "blender-render":
        return [
            *VARIABLES[p["exe"]],
            *VARIABLES.get(p["exeArgs"], shlex.split(p["exeArgs"])),
            *p["argsBefore"],
            p["blendfile"],
            *p["args"],
        ]
    assert command["name"] == "exec", command["name"]
    return [*VARIABLES.get(p["exe"], [p["exe"]]), *p["args"]]


def execute(job: dict) -> None:
    for task in job["tasks"]:
        for command in task["commands"]:
            proc = subprocess.run(argv(command), capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
            assert proc.returncode == 0, (task["name"], proc.stdout[-2000:], proc.stderr[-3000:])


CASE = {
    "smv": "/shared/room_fire.smv",
    "frames": "1-100",
    "fps": 24,
    "chunk_size": 10,
    "render_output_path": "/shared/renders/room_####.exr",
    "width": 640,
    "height": 360,
    "samples": 15,
    "extra_args": "--budget final --camera 1,2,0.5 --look-at '4, 2, 0.6'",
}
BLEND = {
    "frames": "1-100",
    "chunk_size": 10,
    "render_output_path": "/shared/renders/job/{timestamp}/######",
    "blendfile": "/shared/room_fire.blend",
    "format": "OPEN_EXR",
    "firesmoke_cache": "/shared/firesmoke_cache/x",
}


def test_the_commands_of_a_100_frame_job(tmp_path):
    case = compile_job(tmp_path, "firesmoke_case.js", CASE)
    assert [t["name"] for t in case["tasks"]] == [f"render-{a}-{a + 9}" for a in range(1, 101, 10)]
    first = case["tasks"][0]["commands"]
    assert len(first) == 1 and first[0]["name"] == "exec"
    assert argv(first[0])[1:] == [
        "-m",
        "firesmoke_addon.render",
        "/shared/room_fire.smv",
        "--frames",
        "1:10",
        "--fps",
        "24",
        "--out",
        "/shared/renders/room_####.exr",
        "--width",
        "640",
        "--height",
        "360",
        "--spp",
        "15",
        "--budget",
        "final",
        "--camera",
        "1,2,0.5",
        "--look-at",
        "4, 2, 0.6",
    ]
    blend = compile_job(tmp_path, "firesmoke_blend.js", BLEND)
    assert (
        len(blend["tasks"]) == 10
        and blend["settings"]["render_output_path"] == "/shared/renders/job/2025-01-02_030405/######"
    )
    command = blend["tasks"][-1]["commands"][0]
    line = argv(command)
    assert command["name"] == "blender-render" and line[2:5] == ["-b", "-y", "/shared/room_fire.blend"]
    assert line[line.index("--render-frame") + 1] == "91..100"
    assert line[line.index("--render-output") + 1] == "/shared/renders/job/2025-01-02_030405/######"
    assert "the VDB cache is not on this worker" in line[line.index("--python-expr") + 1]
    # A chunk that is not one run of frames: one command per run (the case), Blender's list (the .blend).
    gaps = compile_job(tmp_path, "firesmoke_case.js", {**CASE, "frames": "1-3,7,9-10", "chunk_size": 4})
    assert [[argv(c)[argv(c).index("--frames") + 1] for c in t["commands"]] for t in gaps["tasks"]] == [
        ["1:3", "7:7"],
        ["9:10"],
    ]
    gaps = compile_job(tmp_path, "firesmoke_blend.js", {**BLEND, "frames": "1-3,7", "chunk_size": 4})
    assert argv(gaps["tasks"][0]["commands"][0])[-1] == "1..3,7"


def test_bad_jobs_are_refused(tmp_path):
    with pytest.raises(ValueError, match="needs # for the frame number"):
        compile_job(tmp_path, "firesmoke_case.js", {**CASE, "render_output_path": "/shared/room.exr"})
    with pytest.raises(ValueError, match="renders images"):
        compile_job(tmp_path, "firesmoke_blend.js", {**BLEND, "format": "FFMPEG"})
    with pytest.raises(ValueError, match="invalid range"):
        compile_job(tmp_path, "firesmoke_case.js", {**CASE, "frames": "1-x"})


CAMERA = ((0.5, -1.2, 0.6), (0.5, 0.5, 0.5), 50.0)  # tiny_burner from the front, as --camera/--look-at/--fov
MAKE_BLEND = """
import bpy, math
from mathutils import Vector
for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)
bpy.ops.firesmoke.import_fds(filepath={smv!r}, cache_location="folder", cache_directory={cache!r})
scene = bpy.context.scene
camera = scene.camera
eye, target = Vector({eye!r}), Vector({target!r})
camera.location = eye
camera.rotation_euler = (target - eye).to_track_quat("-Z", "Y").to_euler()
camera.data.sensor_fit = "VERTICAL"
camera.data.angle = math.radians({fov!r})
scene.render.engine = "FIRESMOKE"
scene.world = None  # black, as the headless command's default --background
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 48, 32, 100
scene.render.image_settings.file_format = "OPEN_EXR"
scene.render.image_settings.color_depth = "32"
scene.firesmoke.samples = 4
bpy.ops.wm.save_as_mainfile(filepath={blend!r})
"""


def test_two_executed_frames_equal_the_command_line(tmp_path):
    """A .blend of tiny_burner on the 'shared storage' (its VDB cache beside it), rendered by
    the .blend job's commands for frames 25-26 (one chunk), and the case job's for the same
    frames (two chunks), both executed: the same pixels. A worker without the cache fails
    with a message naming the missing file."""
    shared = tmp_path / "shared"
    shared.mkdir()
    blend = shared / "tiny.blend"
    eye, target, fov = CAMERA
    make = MAKE_BLEND.format(
        smv=smv_path("tiny_burner"), cache=str(shared), eye=eye, target=target, fov=fov, blend=str(blend)
    )
    proc = subprocess.run(
        [sys.executable, STANDIN, "-b", "--python-expr", make],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 0 and blend.exists(), proc.stdout[-2000:] + proc.stderr[-3000:]
    frames = "25-26"  # FDS t = 1.0 and 1.04 s at 24 fps
    blend_job = compile_job(
        tmp_path,
        "firesmoke_blend.js",
        {
            **BLEND,
            "frames": frames,
            "chunk_size": 2,
            "blendfile": str(blend),
            "render_output_path": str(shared / "blend" / "frame_######"),
        },
    )
    case_job = compile_job(
        tmp_path,
        "firesmoke_case.js",
        {
            **CASE,
            "smv": smv_path("tiny_burner"),
            "frames": frames,
            "chunk_size": 1,
            "width": 48,
            "height": 32,
            "samples": 4,
            "render_output_path": str(shared / "case" / "tiny_####.exr"),
            "extra_args": f"--camera {','.join(map(str, eye))} --look-at {','.join(map(str, target))} --fov {fov}",
        },
    )
    assert len(blend_job["tasks"]) == 1 and len(case_job["tasks"]) == 2
    execute(blend_job)
    execute(case_job)
    for frame in (25, 26):
        from_blend = read_exr(str(shared / "blend" / f"frame_{frame:06d}.exr"))
        from_case = read_exr(str(shared / "case" / f"tiny_{frame:04d}.exr"))
        assert from_blend.shape == (32, 48, 4) and from_blend[..., :3].max() > 0
        np.testing.assert_array_equal(from_blend, from_case)
    # The cache moved away: the task stops before rendering, naming the file.
    shutil.move(str(shared / "firesmoke_cache"), str(tmp_path / "elsewhere"))
    proc = subprocess.run(
        argv(blend_job["tasks"][0]["commands"][0]), capture_output=True, text=True, timeout=300, cwd=ROOT, check=False
    )
    assert proc.returncode == 3 and "the VDB cache is not on this worker" in proc.stdout
