"""Sequences on Dask and Flamenco (docs/scale.md): a 20-frame sequence of room_fire rendered
serially in one process and on a 2-worker LocalCluster (wall times and their ratio, both
measured in this run), the 2-worker run again with one worker killed mid-run (every frame
written once, byte-identical to the serial run), and the Flamenco job types: the commands
of a 100-frame job, and two frames executed from a .blend and from the case, equal to the
command line's.

    python bench/bench_sequence.py [--size 48x27] [--spp 4] [--frames 0:9.5:0.5]

Writes bench/results/sequence.json and only the text between `<!-- sequences:begin -->`
and `<!-- sequences:end -->` in docs/scale.md. Times include each command's start (bpy,
the case's import, the cluster's processes), as a person running it meets them.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, os.path.join(ROOT, "bench"))

from machine import machine

CASE = os.path.normpath(os.path.join(ROOT, "..", "shared", "fds_cases", "room_fire", "room_fire.smv"))
SMALL = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
BEGIN, END = "<!-- sequences:begin -->", "<!-- sequences:end -->"


def command(smv, out, frames, size, spp, *extra):
    width, height = size.split("x")
    return [
        sys.executable,
        "-m",
        "firesmoke_addon.render",
        smv,
        "--frames",
        frames,
        "--out",
        out,
        "--width",
        width,
        "--height",
        height,
        "--spp",
        str(spp),
        *extra,
    ]


def timed(cmd) -> float:
    started = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    if proc.returncode:
        raise RuntimeError(proc.stderr[-3000:])
    return time.perf_counter() - started


def read_text(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.read()
    except FileNotFoundError:
        return ""


def files(folder) -> dict[str, bytes]:
    return {n: open(os.path.join(folder, n), "rb").read() for n in sorted(os.listdir(folder)) if n.endswith(".exr")}


def killed_run(cmd, folder, log) -> dict:
    """The 2-worker run with one worker SIGKILLed once a frame is logged."""
    import psutil

    started = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    killed_after = None
    while proc.poll() is None and killed_after is None:
        workers = []
        for child in psutil.Process(proc.pid).children():
            try:
                if "spawn_main" in " ".join(child.cmdline()) and child.status() != psutil.STATUS_ZOMBIE:
                    workers.append(child)
            except psutil.Error:
                continue
        logged = read_text(log).splitlines()
        if logged and len(workers) == 2:
            killed_after = len(logged)
            os.kill(workers[0].pid, signal.SIGKILL)
        time.sleep(0.05)
    _, stderr = proc.communicate()
    if proc.returncode:
        raise RuntimeError(stderr[-3000:])
    lines = [json.loads(line) for line in read_text(log).splitlines() if line.strip()]
    return {
        "seconds": time.perf_counter() - started,
        "killed_after_frames": killed_after,
        "log_lines": len(lines),
        "frames_logged": sorted(e["frame"] for e in lines),
        "workers": sorted({e["worker"] for e in lines}),
    }


def flamenco(work: str) -> dict:
    """The job compilers under node: the 100-frame job's commands, and frames 25-26 executed
    from a .blend and from the case (tests/test_flamenco.py's helpers)."""
    import shutil
    from pathlib import Path

    import numpy as np
    import test_flamenco as tf

    from firesmoke_addon.pipeline.sequence import read_exr

    tmp = Path(work)
    case_job = tf.compile_job(tmp, "firesmoke_case.js", tf.CASE)
    blend_job = tf.compile_job(tmp, "firesmoke_blend.js", tf.BLEND)
    shared = tmp / "shared"
    shared.mkdir()
    blend = shared / "tiny.blend"
    eye, target, fov = tf.CAMERA
    smv = os.path.join(ROOT, "tests", "data", "fds", "tiny_burner", "tiny_burner.smv")
    make = tf.MAKE_BLEND.format(smv=smv, cache=str(shared), eye=eye, target=target, fov=fov, blend=str(blend))
    subprocess.run([sys.executable, tf.STANDIN, "-b", "--python-expr", make], capture_output=True, cwd=ROOT, check=True)
    two_blend = tf.compile_job(
        tmp,
        "firesmoke_blend.js",
        {
            **tf.BLEND,
            "frames": "25-26",
            "chunk_size": 2,
            "blendfile": str(blend),
            "render_output_path": str(shared / "b" / "f_######"),
        },
    )
    two_case = tf.compile_job(
        tmp,
        "firesmoke_case.js",
        {
            **tf.CASE,
            "smv": smv,
            "frames": "25-26",
            "chunk_size": 1,
            "width": 48,
            "height": 32,
            "samples": 4,
            "render_output_path": str(shared / "c" / "t_####.exr"),
            "extra_args": f"--camera {','.join(map(str, eye))} --look-at {','.join(map(str, target))} --fov {fov}",
        },
    )
    tf.execute(two_blend)
    tf.execute(two_case)
    equal = all(
        np.array_equal(read_exr(str(shared / "b" / f"f_{n:06d}.exr")), read_exr(str(shared / "c" / f"t_{n:04d}.exr")))
        for n in (25, 26)
    )
    shutil.rmtree(shared)
    return {
        "case_tasks": len(case_job["tasks"]),
        "blend_tasks": len(blend_job["tasks"]),
        "case_first": shlex.join(tf.argv(case_job["tasks"][0]["commands"][0])[1:]),
        "blend_last": " ".join(
            a if "\n" not in a else "'<VDB cache check>'" for a in tf.argv(blend_job["tasks"][-1]["commands"][0])[2:]
        ),
        "executed_frames_equal": bool(equal),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", default="48x27")
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--frames", default="0:9.5:0.5", help="20 frames of FDS time")
    args = parser.parse_args()
    smv = CASE if os.path.exists(CASE) else SMALL
    results = {
        "machine": machine(),
        "case": os.path.basename(smv),
        "size": args.size,
        "spp": args.spp,
        "frames": args.frames,
    }
    with tempfile.TemporaryDirectory(prefix="bench_sequence_") as work:
        runs = {}
        for name, extra in (("serial", []), ("workers2", ["--workers", "2"])):
            out = os.path.join(work, name, "room_####.exr")
            runs[name] = timed(command(smv, out, args.frames, args.size, args.spp, *extra))
            print(f"{name}: {runs[name]:.1f} s", flush=True)
        serial = files(os.path.join(work, "serial"))
        assert files(os.path.join(work, "workers2")) == serial, "2 workers differ from serial"
        folder = os.path.join(work, "killed")
        kill = killed_run(
            command(smv, os.path.join(folder, "room_####.exr"), args.frames, args.size, args.spp, "--workers", "2"),
            folder,
            os.path.join(folder, "room_frames.jsonl"),
        )
        kill["identical_to_serial"] = files(folder) == serial
        kill["each_frame_once"] = kill["frames_logged"] == list(range(1, len(serial) + 1))
        print(f"killed worker: {kill}", flush=True)
        results.update(
            {
                "count": len(serial),
                "serial_s": runs["serial"],
                "workers2_s": runs["workers2"],
                "ratio": runs["serial"] / runs["workers2"],
                "killed": kill,
                "flamenco": flamenco(work),
            }
        )
    os.makedirs(os.path.join(ROOT, "bench", "results"), exist_ok=True)
    with open(os.path.join(ROOT, "bench", "results", "sequence.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    write_docs(results)
    print(json.dumps(results, indent=1))
    return 0


def write_docs(r: dict) -> None:
    k, f = r["killed"], r["flamenco"]
    text = f"""{BEGIN}
Measured by `bench/bench_sequence.py` on {r["machine"]}, with other work running on the
same cores: the times are noisy, the ratio only roughly right.

| run | {r["count"]} frames of {r["case"]} (`--frames {r["frames"]}`, {r["size"]}, {r["spp"]} spp) |
|---|---|
| one process (`--workers 0`) | {r["serial_s"]:.1f} s |
| LocalCluster of 2 workers (`--workers 2`) | {r["workers2_s"]:.1f} s: {r["ratio"]:.2f}x the serial speed |
| 2 workers, one killed after {k["killed_after_frames"]} frame(s) | {k["seconds"]:.1f} s; {k["log_lines"]} log lines for {r["count"]} frames ({"each frame once" if k["each_frame_once"] else "NOT each frame once"}), files {"byte-identical" if k["identical_to_serial"] else "DIFFERENT"} to the serial run's |

Both runs use the machine's two cores (the serial run renders with 2 threads, each worker
with 1), so the ratio is what the per-frame overlap of reading, building and writing adds,
less the cluster's start (about 3 s of processes importing numpy and the core).

Flamenco, compiled under node with tests/flamenco_author.js: a 100-frame case job is
{f["case_tasks"]} tasks of 10 frames, the first one

    {{firesmoke_python}} {f["case_first"]}

and a 100-frame .blend job {f["blend_tasks"]} tasks, the last one

    {{blender}} {f["blend_last"]}

Frames 25 and 26 of tiny_burner executed from a .blend (through a blender stand-in on the
bpy wheel) and from the case job's headless commands: {"equal pixels" if f["executed_frames_equal"] else "DIFFERENT pixels"}.
{END}"""
    path = os.path.join(ROOT, "docs", "scale.md")
    doc = read_text(path) if os.path.exists(path) else "# Scale\n\n" + BEGIN + "\n" + END + "\n"
    if BEGIN not in doc:
        doc = doc.rstrip("\n") + "\n\n" + BEGIN + "\n" + END + "\n"
    doc = re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), lambda _: text, doc, flags=re.DOTALL)
    with open(path, "w") as fh:
        fh.write(doc)


if __name__ == "__main__":
    raise SystemExit(main())
