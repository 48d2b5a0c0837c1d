"""Sequences from the headless command (firesmoke_addon/pipeline/sequence.py): frame ranges and
names, resuming after a kill, atomic frames, and a Dask LocalCluster of two workers
giving the serial run's bits, also after one worker is killed mid-run.

The reference for "identical" is the serial run of the same command: the core draws every
sample from a stream keyed by (seed, pixel, sample), so any process and thread count must
give the same bits, and the EXR files carry no time stamp, so the files compare byte for
byte. Frames are small (tiny_burner, 64x48 at 16 spp: about half a second each) so the
kills land mid-run and the file stays within its CI budget (about a minute)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from conftest import ROOT, smv_path

from firesmoke_addon.pipeline.sequence import SequenceError, frame_name, log_name, parse_frames

FRAMES = "1:3"  # tiny_burner's output frames nearest 1 s to nearest 3 s: 9 frames
SIZE = ["--width", "64", "--height", "48", "--spp", "16"]


def command(out, *extra) -> list[str]:
    return [
        sys.executable,
        "-m",
        "firesmoke_addon.render",
        smv_path("tiny_burner"),
        "--frames",
        FRAMES,
        "--out",
        str(out),
        *SIZE,
        *extra,
    ]


def run(out, *extra, timeout=300) -> subprocess.CompletedProcess:
    proc = subprocess.run(command(out, *extra), capture_output=True, text=True, timeout=timeout, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


def frames_of(folder) -> dict[str, bytes]:
    return {name: (folder / name).read_bytes() for name in sorted(os.listdir(folder)) if name.endswith(".exr")}


def log_lines(folder) -> list[dict]:
    return [json.loads(line) for line in (folder / "tiny_frames.jsonl").read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The serial run: every frame rendered in the command's own process."""
    folder = tmp_path_factory.mktemp("serial")
    run(folder / "tiny_####.exr")
    return folder


def test_frame_ranges_and_names():
    times = np.array([0.0, 0.5, 1.0038, 1.5, 2.0041, 2.5])
    # Without a step: the output frames from the one nearest A to the one nearest B (FDS's step times).
    frames, warnings = parse_frames("1:2", times)
    assert frames == [(1, 1.0038), (2, 1.5), (3, 2.0041)] and warnings == []
    frames, _ = parse_frames("0.25:1.25:0.5", times)
    assert frames == [(1, 0.25), (2, 0.75), (3, 1.25)]
    # Blender frames at 4 fps: frame n shows (n - 1) / 4 s after the run's start; past the end is clamped.
    frames, warnings = parse_frames("1:13:4", times, fps=4.0)
    assert frames == [(1, 0.0), (5, 1.0), (9, 2.0), (13, 2.5)] and "outside" in warnings[0]
    for bad, says in (("2:1", "before the start"), ("1:2:0", "step"), ("1", "A:B"), ("a:b", "A:B"), ("1:nan", "A:B")):
        with pytest.raises(SequenceError, match=says):
            parse_frames(bad, times)
    with pytest.raises(SequenceError, match="integers"):
        parse_frames("1.5:3", times, fps=24.0)
    # Blender's convention: the last run of # is the number, padded to its length.
    assert frame_name("room_####.exr", 12) == "room_0012.exr"
    assert frame_name("a#_b###.png", 7) == "a#_b007.png"
    assert frame_name("f#.npy", 12345) == "f12345.npy"
    assert log_name("room_####.exr") == "room_frames.jsonl" and log_name("####.exr") == "frames.jsonl"
    with pytest.raises(SequenceError, match="needs #"):
        frame_name("room.exr", 1)


def test_bad_sequence_options_are_one_error_line(tmp_path):
    for extra, says in (
        (["--time", "2"], "--time"),
        (["--engine", "cycles"], "cycles"),
        (["--budget", "final", "--max-seconds", "3"], "--max-seconds"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
    ):
        proc = subprocess.run(
            command(tmp_path / "x_####.exr", *extra), capture_output=True, text=True, timeout=300, cwd=ROOT, check=False
        )
        assert proc.returncode == 2 and says in proc.stderr.strip().splitlines()[-1], (extra, proc.stderr[-1500:])
    proc = subprocess.run(
        command(tmp_path / "no_number.exr"), capture_output=True, text=True, timeout=300, cwd=ROOT, check=False
    )
    assert proc.returncode == 2 and "needs #" in proc.stderr
    lone = subprocess.run(
        [
            sys.executable,
            "-m",
            "firesmoke_addon.render",
            smv_path("tiny_burner"),
            "--time",
            "2",
            "--out",
            str(tmp_path / "a.npy"),
            "--workers",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
    )
    assert lone.returncode == 2 and "needs --frames" in lone.stderr
    assert not any(tmp_path.iterdir())


def test_the_sequence_resumes_after_a_kill(tmp_path, serial):
    """Killed after its third frame, the command leaves only complete frames under final
    names; run again, it renders the rest and skips the done ones, and the sequence is the
    uninterrupted run's, with one log line per frame."""
    out = tmp_path / "tiny_####.exr"
    proc = subprocess.Popen(command(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    log = tmp_path / "tiny_frames.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and len(log.read_text().splitlines()) >= 3:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    partial = frames_of(tmp_path)
    assert 3 <= len(partial) < 9, "the kill should land mid-run"
    reference = frames_of(serial)
    for name, data in partial.items():  # every final-named frame is complete
        assert data == reference[name], name
    again = run(out)
    assert f"{9 - len(partial)} frames, {len(partial)} already complete" in again.stdout
    assert frames_of(tmp_path) == reference
    assert sorted(entry["frame"] for entry in log_lines(tmp_path)) == list(range(1, 10))
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".part")]  # the killed write's temporary file is gone
    # A third run has nothing to do; other settings into the same names are refused, not mixed in.
    assert "rendered 0 frames, 9 already complete" in run(out).stdout
    other = subprocess.run(
        command(out, "--set", "seed=7"), capture_output=True, text=True, timeout=300, cwd=ROOT, check=False
    )
    assert other.returncode == 2 and "another job" in other.stderr
    assert frames_of(tmp_path) == reference


def test_a_write_killed_midway_leaves_no_final_file(tmp_path):
    """files.atomic_output, as every frame and stats file is written: a process killed while
    writing leaves its temporary file, never the final name."""
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {ROOT!r})
        from firesmoke_addon.files import atomic_output
        with atomic_output({str(tmp_path)!r}, "frame_0001.exr") as temporary:
            with open(temporary, "wb") as fh:
                fh.write(b"half an image")
                fh.flush()
                print("writing", flush=True)
                time.sleep(120)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    proc.kill()
    proc.wait(timeout=60)
    names = os.listdir(tmp_path)
    assert "frame_0001.exr" not in names
    assert len(names) == 1 and names[0].startswith(".frame_0001.exr.") and names[0].endswith(".part")


def _worker_processes(pid: int) -> list:
    import psutil

    workers = []
    for child in psutil.Process(pid).children():
        try:
            if "spawn_main" in " ".join(child.cmdline()) and child.status() != psutil.STATUS_ZOMBIE:
                workers.append(child)
        except psutil.Error:  # gone or a zombie meanwhile
            continue
    return workers


def test_two_workers_give_the_serial_bits_also_after_a_worker_dies(tmp_path, serial):
    """--workers 2: a LocalCluster; one worker is killed (SIGKILL) after the first frame is
    logged. Its task runs again on a worker the nanny restarts: every frame is written once
    (one log line each), and every file equals the serial run's byte for byte."""
    out = tmp_path / "tiny_####.exr"
    proc = subprocess.Popen(
        command(out, "--workers", "2"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT
    )
    log = tmp_path / "tiny_frames.jsonl"
    deadline = time.monotonic() + 240
    killed = None
    while time.monotonic() < deadline and proc.poll() is None and killed is None:
        workers = _worker_processes(proc.pid)
        if log.exists() and log.read_text().strip() and len(workers) == 2:
            killed = workers[0].pid
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.02)
    stdout, stderr = proc.communicate(timeout=300)
    assert killed is not None, "no worker to kill: " + stderr[-2000:]
    assert proc.returncode == 0, stdout[-2000:] + stderr[-3000:]
    entries = log_lines(tmp_path)
    assert sorted(e["frame"] for e in entries) == list(range(1, 10))  # each frame once
    assert len({e["worker"] for e in entries}) >= 2
    assert frames_of(tmp_path) == frames_of(serial)
    stats = json.loads((tmp_path / "tiny_0005.exr.json").read_text())
    assert stats["frame"] == 5 and stats["samples"] == 16 and stats["job"] == entries[0]["job"]


def test_workers_need_no_bpy(tmp_path, serial):
    """The per-frame task on an existing cluster (--scheduler path of sequence.run), with a
    job built without Blender: the workers never import bpy, and the frames are the
    command's where the job is the same (here: another camera, so only the mechanics)."""
    distributed = pytest.importorskip("distributed")
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.pipeline.importer import import_camera
    from firesmoke_addon.pipeline.sequence import SequenceJob, read_exr
    from firesmoke_addon.pipeline.sequence import run as run_sequence
    from firesmoke_addon.render.marcher import SETTINGS, Camera

    case = open_case(smv_path("tiny_burner"))
    position, target = import_camera(case, 2.0)
    job = SequenceJob(
        smv_path("tiny_burner"),
        str(tmp_path / "lib_##.npy"),
        [(1, 1.0), (2, 2.0)],
        Camera(position, target, 50.0, 24, 16),
        dict(SETTINGS),
        samples=2,
    )
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        result = run_sequence(job, scheduler=cluster.scheduler_address, progress=False)
        with distributed.Client(cluster) as client:
            loaded = client.run(lambda: "bpy" in sys.modules)
    assert sorted(result.rendered) == [1, 2] and loaded and not any(loaded.values())
    local = run_sequence(job, progress=False)  # everything is complete already
    assert local.rendered == [] and local.skipped == [1, 2]
    image = np.load(tmp_path / "lib_02.npy")
    assert image.shape == (16, 24, 4) and np.isfinite(image).all() and image[..., :3].max() > 0
    assert read_exr(str(serial / "tiny_0001.exr")).shape == (48, 64, 4)


def test_png_frames_go_through_blender_colour_management(tmp_path):
    """A PNG frame is the EXR/npy frame through Blender's OpenColorIO configuration: with the
    Standard view, the sRGB curve at the job's exposure (images.to_srgb8, an independent
    implementation of the same curve; OpenColorIO evaluates it from a table, hence 1/255);
    with AgX, the pixels the PNG holds are display_rgb's."""
    from PIL import Image

    from firesmoke_addon.fds import open_case
    from firesmoke_addon.pipeline.importer import import_camera
    from firesmoke_addon.pipeline.sequence import SequenceJob, ViewSettings, display_rgb
    from firesmoke_addon.pipeline.sequence import run as run_sequence
    from firesmoke_addon.render.images import to_srgb8
    from firesmoke_addon.render.marcher import SETTINGS, Camera

    position, target = import_camera(open_case(smv_path("tiny_burner")), 2.0)
    camera = Camera(position, target, 50.0, 24, 16)

    def job(name, view):
        return SequenceJob(
            smv_path("tiny_burner"), str(tmp_path / name), [(1, 2.0)], camera, dict(SETTINGS), samples=2, view=view
        )

    run_sequence(job("lin_#.npy", ViewSettings()), progress=False)
    linear = np.load(tmp_path / "lin_1.npy")
    standard = ViewSettings(exposure_ev=-12.0, view_transform="Standard")
    run_sequence(job("std_#.png", standard), progress=False)
    png = np.asarray(Image.open(tmp_path / "std_1.png"), np.float64)
    assert png.shape == (16, 24, 3) and png.max() > 100
    np.testing.assert_allclose(png, np.rint(to_srgb8(linear, 2.0**-12.0)), atol=1.0)
    agx = ViewSettings(exposure_ev=-12.0)
    run_sequence(job("agx_#.png", agx), progress=False)
    expected = np.rint(np.clip(display_rgb(linear, agx), 0, 1) * 255)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "agx_1.png"), np.float64), expected)
    assert np.abs(expected - png).max() > 10  # AgX is not the plain sRGB curve
