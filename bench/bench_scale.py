"""Scale: import and render time and peak memory at 10^6, 10^7 and 10^8 cells, many meshes.

Run: `make bench-scale` or `.venv/bin/python bench/bench_scale.py [--sizes 1e6,1e7,1e8] [--work DIR]`
(about 5 minutes; 10^8 cells needs about 5 GB of free disk and is skipped when the machine
has less memory available than it needs, about 13 GB). Writes bench/results/scale.json and the text
between `<!-- grids:begin -->` and `<!-- grids:end -->` in docs/scale.md (nothing else).

The cases are made by firesmoke_addon/fds/synth.py from the real room_fire_small (80x40x20
cells, 3D slices of five quantities and Smoke3D), resampled and tiled: a block of rooms
(tiles touching) and a site of buildings 50 m apart (a sparse union). Every step runs in a
child process of its own, so its peak resident memory (getrusage of that child) is the
step's alone; the memory at rest (Python, numpy, OpenVDB and the native core imported) is
measured the same way and subtracted. Baseline, measured in the same run: reading the same
frame's bytes with numpy alone (np.fromfile of every 3D slice), the floor of any importer.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

from machine import machine

SOURCE = os.path.join(ROOT, "tests", "data", "fds", "room_fire_small", "room_fire_small.smv")
DOC = os.path.join(ROOT, "docs", "scale.md")
BEGIN, END = "<!-- grids:begin -->", "<!-- grids:end -->"
# Tiles (meshes along x, y, z) per size: many meshes, each 10^5 to 10^6 cells as in real studies.
TILES = {1e6: (4, 2, 2), 1e7: (4, 4, 2), 1e8: (8, 4, 4)}
FAR_GAP_M = 50.0
RENDER_PIXELS = 64
RENDER_SAMPLES = 4
SLICE_FRAMES = [2, 3]  # room_fire_small's 3D slice frames at t = 12 and 18 s
GiB = 2**30

# The child processes: each prints one JSON line.
CHILD = textwrap.dedent(
    """
    import json, os, sys, time
    sys.path.insert(0, {root!r})
    import numpy as np
    from firesmoke_addon.fds import open_case
    from firesmoke_addon.render.vdb import import_openvdb
    from firesmoke_addon.render.marcher import Camera, Marcher  # and with it the native core (core.py)
    from firesmoke_addon.render.scene import scene_from_sparse
    import_openvdb()
    step, smv, t = sys.argv[1], sys.argv[2], float(sys.argv[3])
    out = {{}}
    if step == "raw":
        case = open_case(smv)
        started = time.perf_counter()
        total = 0
        for (key, number), kinds in case.sources.items():
            src = kinds.get("slice")
            if src is None:
                continue
            r = src._reader
            n = int(np.argmin(np.abs(src.times_s - t)))
            offset = r._header_bytes + n * r._frame_bytes + 16
            total += np.fromfile(src.paths[0], "<f4", r._values_bytes // 4, offset=offset).nbytes
            # a frame read and dropped at once: the floor in time, not in memory
        out = {{"seconds": time.perf_counter() - started, "bytes": total}}
    elif step in ("read", "render"):
        started = time.perf_counter()
        case = open_case(smv)
        out["open_s"] = time.perf_counter() - started
        started = time.perf_counter()
        frame = case.read_sparse(t)
        out["read_s"] = time.perf_counter() - started
        out["frame_bytes"] = frame.nbytes
        out["cells"] = frame.cells
        out["lattice_cells"] = float(np.prod(frame.lattice.shape, dtype=np.float64))
        out["blocks"] = len(frame.blocks)
        if step == "render":
            try:
                started = time.perf_counter()
                box = frame.occupied_box()  # what one dense grid around the smoke and fire would be
                out["box_cells"] = float(np.prod(box[1] - box[0], dtype=np.float64)) if box is not None else 0.0
                scene = scene_from_sparse(frame)  # one block: its grid; several: the blocks, no space between
                del frame
                out["scene_s"] = time.perf_counter() - started
                out["render_cells"] = int(scene.cells)
                g = scene.grid
                centre = [0.5 * (a + b) for a, b in zip(g.min_corner_m, g.max_corner_m)]
                size = [b - a for a, b in zip(g.min_corner_m, g.max_corner_m)]
                eye = (centre[0], g.min_corner_m[1] - 0.8 * max(size[0], size[2]), centre[2] + 0.3 * size[2])
                camera = Camera(eye, tuple(centre), 60.0, {pixels}, {pixels})
                started = time.perf_counter()
                marcher = Marcher(scene, camera, step_m=max(g.spacing_m))
                out["core_setup_s"] = time.perf_counter() - started
                started = time.perf_counter()
                marcher.render({samples})
                out["render_s"] = time.perf_counter() - started
                out["mean_radiance"] = float(marcher.image()[..., :3].mean())
                out["core"] = {{k: marcher.stats()[k] for k in ("grid_blocks", "grid_cells", "grid_bytes")}}
            except Exception as exc:  # a refusal over the limit: its message is the result
                out["refused"] = str(exc)
    print("RESULT " + json.dumps(out))
    sys.stdout.flush()
    os._exit(0)
    """
)


def spawn(args: list[str], env: dict | None = None) -> dict:
    """Like run_child, with the child's own peak resident memory from wait4 (bytes)."""
    started = time.perf_counter()
    out_path = os.path.join(WORK, f".child_{os.getpid()}.out")
    with open(out_path, "w") as out, open(out_path + ".err", "w") as err:
        proc = subprocess.Popen(args, stdout=out, stderr=err, cwd=ROOT, env={**os.environ, **(env or {})})
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - started
    result = {"wall_s": wall, "returncode": proc.returncode, "peak_rss_bytes": usage.ru_maxrss * 1024}
    with open(out_path) as fh:
        for line in fh:
            if line.startswith("RESULT "):
                result.update(json.loads(line[7:]))
    if proc.returncode != 0:
        with open(out_path + ".err") as fh:
            result["stderr"] = fh.read().strip().splitlines()[-3:]
    return result


def child(step: str, smv: str = "-", t: float = 0.0) -> dict:
    code = CHILD.format(root=ROOT, pixels=RENDER_PIXELS, samples=RENDER_SAMPLES)
    return spawn([sys.executable, "-c", code, step, smv, str(t)])


def available_bytes() -> int:
    with open("/proc/meminfo") as fh:
        for line in fh:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return 0


def measure(cells: float, tiles, gap_m: float, label: str) -> dict:
    folder = os.path.join(WORK, label)
    shutil.rmtree(folder, ignore_errors=True)
    row = {
        "label": label,
        "target_cells": cells,
        "tiles": list(tiles),
        "meshes": int(tiles[0] * tiles[1] * tiles[2]),
        "gap_m": gap_m,
    }
    gen = spawn(
        [
            sys.executable,
            "-m",
            "firesmoke_addon.fds.synth",
            SOURCE,
            "--out",
            folder,
            "--cells",
            f"{cells:g}",
            "--tiles",
            ",".join(map(str, tiles)),
            "--gap",
            str(gap_m),
            "--frames",
            ",".join(map(str, SLICE_FRAMES)),
            "--chid",
            label,
        ]
    )
    if gen["returncode"] != 0:
        row["error"] = gen.get("stderr")
        return row
    smv = os.path.join(folder, f"{label}.smv")
    row["generate_s"] = gen["wall_s"]
    row["case_bytes"] = sum(os.path.getsize(os.path.join(folder, f)) for f in os.listdir(folder))
    t = 12.0
    raw = child("raw", smv, t)
    row["raw_read_s"] = raw.get("seconds")
    read = child("read", smv, t)
    row["read"] = read
    out = os.path.join(folder, "vdb")
    export = spawn([sys.executable, "-m", "firesmoke_addon.fds", "export", smv, "--time", str(t), "--out", out])
    row["export"] = export
    if export["returncode"] == 0:
        row["vdb_bytes"] = sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out) if f.endswith(".vdb"))
    row["render"] = child("render", smv, t)
    shutil.rmtree(folder, ignore_errors=True)
    return row


def per_cell(step: dict | None, rest: int, cells: int) -> float | None:
    """Bytes a cell of a step's peak resident memory over the process at rest."""
    if not step or step.get("returncode") != 0 or not cells:
        return None
    return (step["peak_rss_bytes"] - rest) / cells


def core_per_cell(render: dict) -> float | None:
    """The core's own bytes a cell it holds (stats grid_bytes / grid_cells)."""
    core = render.get("core")
    return core["grid_bytes"] / core["grid_cells"] if core and core.get("grid_cells") else None


def _f(value, spec: str, missing: str = "-") -> str:
    return missing if value is None else format(value, spec)


def read_seconds(r: dict) -> float:
    """The case's read time: the faster of its two cold reads (the read step's and the render's)."""
    times = [t for t in (r.get("read", {}).get("read_s"), r.get("render", {}).get("read_s")) if t]
    return min(times) if times else float("nan")


def report(rows: list[dict], rest: int, skipped: list[str], where: str) -> str:
    intro = (
        f"Measured by `bench/bench_scale.py` on {where}, with other jobs "
        "sharing the machine (times are noisy; memory is not). Cases made from room_fire_small by `fds/synth.py` "
        "(tiles of its 8 x 4 x 2.1 m domain, resampled), one frame at t = 12 s, five quantities from 3D "
        "slices. Memory: each step's peak resident memory in a process of its own, over the "
        f"{rest / 2**20:.0f} MiB of a process at rest (Python, numpy, OpenVDB, the core). Read: "
        "`FdsCase.read_sparse` in a fresh process, the faster of two runs (it includes the first touch of the "
        "output's memory and the grid's masks, made once per case); raw read: the same frame's bytes with "
        "np.fromfile (the baseline, same run); export: "
        "`fds export --time 12` (read, emission, VDB written); render: read, the scene "
        "(`scene.scene_from_sparse`: one block renders as its dense grid, several as blocks without the space "
        f"between them), the core, {RENDER_SAMPLES} samples at {RENDER_PIXELS}x{RENDER_PIXELS} pixels in the "
        "default mode (the lighting cache); core: the blocks it holds the cells in and its own count of the bytes "
        "it holds for them (`grid_bytes`: the medium, the brick tables, the lights' and the cache's per-cell "
        "tables; C allocations, which no Python tool sees)."
    )
    header = (
        "| case | meshes | cells | read s | read / raw read | read MiB | read / frame's arrays | export s "
        "| export B/cell | render cells | scene + core s | render s | render B/cell | core blocks | core B/cell |"
    )
    lines = [intro, "", header, "|" + "---|" * header.count(" | ") + "---|"]
    for r in rows:
        read, export, render = r.get("read", {}), r.get("export", {}), r.get("render", {})
        cells = read.get("cells", 0)
        if not cells:
            lines.append(f"| {r['label']} | {r['meshes']} | failed: {r.get('error') or read.get('stderr')} |")
            continue
        read_extra = read["peak_rss_bytes"] - rest
        refused = bool(render.get("refused"))
        setup = None if refused else render.get("scene_s", 0) + render.get("core_setup_s", 0)
        cols = [
            r["label"],
            str(r["meshes"]),
            f"{cells:.3g}",
            f"{read_seconds(r):.2f}",
            f"{read_seconds(r) / r['raw_read_s']:.0f}x",
            f"{read_extra / 2**20:.0f}",
            f"{read_extra / read['frame_bytes']:.2f}",
            _f(export.get("wall_s"), ".1f"),
            _f(per_cell(export, rest, cells), ".0f"),
            "refused" if refused else _f(render.get("render_cells"), ".3g"),
            _f(setup, ".1f"),
            _f(render.get("render_s"), ".2f"),
            _f(per_cell(render, rest, render.get("render_cells", 0)), ".0f"),
            _f(render.get("core", {}).get("grid_blocks"), "d"),
            _f(core_per_cell(render), ".0f"),
        ]
        lines.append("| " + " | ".join(cols) + " |")
    lines.append("")
    touching = [r for r in rows if not r["gap_m"] and r.get("read", {}).get("cells")]
    if len(touching) > 1:
        first = touching[0]
        lines += ["Growth per cell against the smallest case (1.00 = linear in cells):", ""]
        for r in touching[1:]:
            f = r["read"]["cells"] / first["read"]["cells"]
            parts = [
                (
                    f"read time {read_seconds(r) / read_seconds(first) / f:.2f} (raw read "
                    f"{r['raw_read_s'] / first['raw_read_s'] / f:.2f})"
                )
            ]
            if r.get("export", {}).get("wall_s"):
                parts.append(f"export time {r['export']['wall_s'] / first['export']['wall_s'] / f:.2f}")
            for step in ("read", "export", "render"):
                a = per_cell(r.get(step), rest, r["read"]["cells"])
                b = per_cell(first.get(step), rest, first["read"]["cells"])
                if a and b:
                    parts.append(f"{step} memory {a / b:.2f}")
            lines.append(f"- {r['label']} ({f:.0f}x the cells): " + ", ".join(parts))
        lines.append("")
    # The largest case's bytes a cell: fixed costs (module imports, per-file state) fade with size.
    largest = touching[-1] if touching else None
    render_b = export_b = None
    if largest is not None:
        render_b = per_cell(largest.get("render"), rest, largest.get("render", {}).get("render_cells", 0))
        export_b = per_cell(largest.get("export"), rest, largest["read"]["cells"])
    if render_b and export_b:
        worst = max(render_b, export_b)
        verdict = "covers that" if worst <= 96 else f"is {worst / 96:.2f}x too small for it"
        lines += [
            (
                f"Per cell at {largest['read']['cells']:.2g} cells, export peaks at {export_b:.0f} bytes and a render "
                f"at {render_b:.0f} (the frame's 25 bytes: five float32 fields, the solid and inside masks; the "
                "scene's 28: extinction, scattering, RGB emission, solid; the core's own copies of the grids it "
                "takes; the VDB trees). The budget checked before allocating, `BYTES_PER_CELL` = 96 (fds/smv.py), "
                f"{verdict}. At {worst:.0f} bytes a cell the 24 GB machine holds about {24e9 / worst:.2g} cells in "
                f"one frame; 10^9 cells would need about {1e9 * worst / GiB:.0f} GiB."
            ),
            "",
        ]
    for r in rows:
        if not r["gap_m"] or not r.get("read", {}).get("cells"):
            continue
        read = r["read"]
        lattice = read["lattice_cells"]
        lines.append(
            f"Sparse union ({r['label']}: {r['meshes']} meshes {r['gap_m']:g} m apart): the {read['blocks']} "
            f"blocks hold {read['cells']:.3g} cells; one dense grid over them would be {lattice:.3g} cells, "
            f"about {lattice * 96 / GiB:.0f} GiB at 96 bytes a cell. Read and export cost the blocks' cells "
            "only (the VDB holds them as sparse trees on one transform)."
        )
        render = r.get("render", {})
        refused, core = render.get("refused"), render.get("core")
        if refused:
            lines.append(f'Its render is refused: "{refused.split(": ", 1)[-1]}"')
        elif core:
            per = core["grid_bytes"] / core["grid_cells"]
            box = render.get("box_cells", 0.0)
            lines.append(
                f"It renders from its blocks: the core holds {core['grid_blocks']} blocks of {core['grid_cells']:.3g} "
                f"cells (each cropped to its smoke and fire) in {core['grid_bytes'] / 2**20:.0f} MiB ({per:.0f} bytes "
                f"a cell, its own count), where one dense grid around the smoke and fire (what it took before, "
                f"refused then over the limit) would be {box:.3g} cells, {box * per / GiB:.1f} GiB at the same bytes a "
                f"cell ({box / core['grid_cells']:.0f}x). The whole render process peaked at "
                f"{(render['peak_rss_bytes'] - rest) / 2**20:.0f} MiB over the process at rest; scene and core "
                f"{render.get('scene_s', 0) + render.get('core_setup_s', 0):.1f} s, {RENDER_SAMPLES} samples "
                f"{render.get('render_s', 0):.2f} s."
            )
        lines.append("")
    for r in rows:
        refused = r.get("render", {}).get("refused")
        if refused and not r["gap_m"]:
            lines.append(f"{r['label']} render refused: {refused}")
    lines += [f"Not measured: {s}" for s in skipped]
    return "\n".join(lines).rstrip() + "\n"


def write_doc(text: str) -> None:
    if os.path.exists(DOC):
        with open(DOC) as fh:
            doc = fh.read()
    else:
        doc = "# Scale\n\n" + BEGIN + "\n" + END + "\n"
    if BEGIN not in doc or END not in doc:
        doc = doc.rstrip() + "\n\n" + BEGIN + "\n" + END + "\n"
    head, rest = doc.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    with open(DOC + ".part", "w") as fh:
        fh.write(head + BEGIN + "\n" + text + END + tail)
    os.replace(DOC + ".part", DOC)


def main() -> int:
    global WORK
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="1e6,1e7,1e8")
    parser.add_argument("--work", default=os.path.join("/tmp", "firesmoke_scale"))
    parser.add_argument("--no-far", action="store_true", help="skip the case of meshes far apart")
    parser.add_argument(
        "--from-json",
        action="store_true",
        help="write docs/scale.md again from bench/results/scale.json, measuring nothing",
    )
    args = parser.parse_args()
    if args.from_json:
        with open(os.path.join(HERE, "results", "scale.json")) as fh:
            saved = json.load(fh)
        text = report(saved["runs"], saved["rest_rss_bytes"], saved["skipped"], f"{saved['machine']}, {saved['date']}")
        print(text)
        write_doc(text)
        return 0
    WORK = args.work
    os.makedirs(WORK, exist_ok=True)
    rest = child("rest")["peak_rss_bytes"]
    print(f"machine: {machine()}; at rest {rest / 2**20:.0f} MiB")
    rows, skipped = [], []
    for text in args.sizes.split(","):
        cells = float(text)
        tiles = TILES.get(cells, (4, 4, 2))
        # Export and render hold about 100 bytes a cell at once (docs/scale.md): ask for 1.3x that.
        need = 1.3 * 100 * cells + rest
        if available_bytes() < need:
            skipped.append(
                f"{cells:.0e} cells: {available_bytes() / GiB:.1f} GiB available, about {need / GiB:.1f} GiB needed"
            )
            print(skipped[-1])
            continue
        label = f"tiled_{cells:.0e}".replace("+", "")
        row = measure(cells, tiles, 0.0, label)
        rows.append(row)
        print(json.dumps(row, indent=None, default=str)[:2000])
    if not args.no_far:
        row = measure(1e6, TILES[1e6], FAR_GAP_M, "far_1e06")
        rows.append(row)
        print(json.dumps(row, indent=None, default=str)[:2000])
    text = report(rows, rest, skipped, f"{machine()}, {time.strftime('%Y-%m-%d')}")
    print(text)
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "scale.json"), "w") as fh:
        json.dump(
            {
                "machine": machine(),
                "date": time.strftime("%Y-%m-%d"),
                "rest_rss_bytes": rest,
                "runs": rows,
                "skipped": skipped,
            },
            fh,
            indent=1,
            default=str,
        )
    write_doc(text)
    return 0


WORK = ""

if __name__ == "__main__":
    raise SystemExit(main())
