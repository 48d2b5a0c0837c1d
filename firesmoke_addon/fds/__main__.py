"""Command line: `python -m firesmoke_addon.fds info|export CASE.smv ...` (see docs/importer.md)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from .case import FIELDS, SOURCE_PREFERENCE, open_case
from .errors import FdsFormatError
from .summary import format_text, summarise, timeline


def _frame_range(text: str, n: int) -> range:
    """'A:B' (B exclusive, either may be omitted) or 'A' over n frames."""
    try:
        if ":" in text:
            a, b = text.split(":", 1)
            return range(n)[slice(int(a) if a else None, int(b) if b else None)]
        return range(n)[int(text):int(text) + 1]
    except ValueError:
        raise SystemExit(f"--frames {text!r}: expected A:B frame numbers") from None


def _progress(done: int, total: int, label: str) -> None:
    width = 30
    filled = int(width * done / max(total, 1))
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} {label}   ")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firesmoke_addon.fds", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="describe a case: meshes, quantities and sources, frames, peaks, warnings")
    info.add_argument("smv")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.add_argument("--source", default="auto", choices=("auto",) + SOURCE_PREFERENCE)
    export = sub.add_parser("export", help="write one OpenVDB file per frame")
    export.add_argument("smv")
    when = export.add_mutually_exclusive_group(required=True)
    when.add_argument("--time", type=float, help="one time (s)")
    when.add_argument("--frames", help="frame numbers A:B of the case's timeline (B exclusive)")
    export.add_argument("--out", required=True, help="output folder")
    export.add_argument("--source", default="auto", choices=("auto",) + SOURCE_PREFERENCE)
    export.add_argument("--interpolation", default="nearest", choices=("nearest", "linear"))
    export.add_argument("--mesh", type=int, help="write this mesh on its own grid instead of the global grid")
    export.add_argument("--quantities", default=",".join(FIELDS),
                        help=f"comma-separated subset of {','.join(FIELDS)}")
    args = parser.parse_args(argv)
    try:
        return _run(args)
    except FdsFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _run(args) -> int:
    started = time.perf_counter()
    case = open_case(args.smv)
    if args.command == "info":
        summary = summarise(case, args.source)
        print(json.dumps(summary, indent=1) if args.json else format_text(summary))
        return 0
    from ..vdb import write_frame  # OpenVDB is only needed to export

    keys = [k.strip() for k in args.quantities.split(",") if k.strip()]
    if args.mesh is not None and not 1 <= args.mesh <= len(case.meshes):
        raise SystemExit(f"--mesh {args.mesh}: the case has meshes 1..{len(case.meshes)}")
    times = timeline(case, args.source)
    if args.time is not None:
        jobs = [(None, args.time)]
    else:
        jobs = [(n, float(times[n])) for n in _frame_range(args.frames, len(times))]
    if not jobs:
        raise SystemExit("no frames selected")
    os.makedirs(args.out, exist_ok=True)
    mesh_tag = f"_m{args.mesh:02d}" if args.mesh else ""
    written = []
    for done, (n, t) in enumerate(jobs):
        frame = case.read(t, keys, args.interpolation, args.source, args.mesh)
        name = f"{case.chid}{mesh_tag}_{n:04d}.vdb" if n is not None else f"{case.chid}{mesh_tag}_t{t:08.3f}.vdb"
        written.append(write_frame(os.path.join(args.out, name), frame, case.chid, case.fds_version))
        _progress(done + 1, len(jobs), f"frames  t = {t:.2f} s")
    summary = summarise(case, args.source, peaks=False)
    summary["exported"] = [{"file": os.path.basename(p), "time_s": t} for p, (_, t) in zip(written, jobs)]
    with open(os.path.join(args.out, f"{case.chid}{mesh_tag}_summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    print(f"wrote {len(written)} VDB files to {args.out} in {time.perf_counter() - started:.2f} s")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # Blender's openvdb binding reports spurious nanobind "leaks" during interpreter
    # teardown; a command line tool has nothing left to clean up, so skip it.
    os._exit(code)
