"""Command line: `python -m firesmoke_addon.fds info|export CASE.smv ...` (see docs/importer.md)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

from ..files import OutputError, output_folder, output_path, safe_name, write_text
from .case import FIELDS, SOURCE_PREFERENCE, open_case
from .errors import FdsFormatError
from .summary import format_text, frame_time_warnings, strict_json, summarise, timeline

# Exit codes: 0 done; 2 bad input (a file of the case, an argument, an output that must not
# be written), with one line on stderr naming what is wrong; 3 --strict refused a frame.
EXIT_BAD_INPUT, EXIT_STRICT = 2, 3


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
    info.add_argument("--no-peaks", action="store_true", help="skip the peak values (they read frames)")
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
    export.add_argument("--overwrite", action="store_true", help="replace files that already exist in --out "
                                                                 "(they are kept otherwise)")
    export.add_argument("--strict", action="store_true", help="refuse a frame whose quantities come from times "
                                                              "more than half an output interval apart")
    args = parser.parse_args(argv)
    try:
        return _run(args)
    except (FdsFormatError, OutputError, ValueError, MemoryError, OSError) as exc:
        what = "out of memory: " if isinstance(exc, MemoryError) else ""
        print(f"error: {what}{exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SystemExit as exc:  # an argument the parser could not check: one line, the same code
        if isinstance(exc.code, str):
            print(f"error: {exc.code}", file=sys.stderr)
            return EXIT_BAD_INPUT
        raise


def _run(args) -> int:
    started = time.perf_counter()
    case = open_case(args.smv)
    if args.command == "info":
        summary = strict_json(summarise(case, args.source, peaks=not args.no_peaks))
        print(json.dumps(summary, indent=1, allow_nan=False) if args.json else format_text(summary))
        return 0
    from ..render.vdb import write_frame  # OpenVDB is only needed to export

    keys = [k.strip() for k in args.quantities.split(",") if k.strip()]
    unknown = [k for k in keys if k not in FIELDS]
    if unknown or not keys:
        raise SystemExit(f"--quantities {args.quantities!r}: expected a comma-separated subset of "
                         f"{','.join(FIELDS)}")
    if args.mesh is not None and not 1 <= args.mesh <= len(case.meshes):
        raise SystemExit(f"--mesh {args.mesh}: the case has meshes 1..{len(case.meshes)}")
    if args.time is not None and not math.isfinite(args.time):
        raise SystemExit(f"--time {args.time}: expected a finite time in seconds")
    times = timeline(case, args.source)
    if args.time is not None:
        jobs = [(None, args.time)]
    else:
        jobs = [(n, float(times[n])) for n in _frame_range(args.frames, len(times))]
    if not jobs:
        raise SystemExit("no frames selected")
    # Names come from the case's CHID, which is untrusted text: a plain name, in --out.
    folder = output_folder(args.out)
    stem = safe_name(case.chid) + (f"_m{args.mesh:02d}" if args.mesh else "")
    names = [f"{stem}_{n:04d}.vdb" if n is not None else f"{stem}_t{t:08.3f}.vdb" for n, t in jobs]
    summary_name = f"{stem}_summary.json"
    for name in names + [summary_name]:  # before anything is read or written: all or nothing
        output_path(folder, name, args.overwrite)
    written, warnings = [], []
    for done, ((n, t), name) in enumerate(zip(jobs, names)):
        # All meshes: blocks of touching meshes on the global grid (meshes far apart cost only their cells).
        frame = case.read(t, keys, args.interpolation, args.source, args.mesh) if args.mesh else \
            case.read_sparse(t, keys, args.interpolation, args.source)
        mixed = frame_time_warnings(case, frame, args.source)
        for line in mixed:
            print(f"warning: t = {t:g} s: {line}", file=sys.stderr)
        if mixed and args.strict:
            print(f"error: --strict: the frame at {t:g} s mixes data from different times; nothing more written",
                  file=sys.stderr)
            return EXIT_STRICT
        warnings += [f"t = {t:g} s: {line}" for line in mixed]
        written.append(write_frame(os.path.join(folder, name), frame, case.chid, case.fds_version,
                                   overwrite=args.overwrite))
        _progress(done + 1, len(jobs), f"frames  t = {t:.2f} s")
    summary = summarise(case, args.source, peaks=False)
    summary["exported"] = [{"file": os.path.basename(p), "time_s": t} for p, (_, t) in zip(written, jobs)]
    summary["warnings"] = summary.get("warnings", []) + warnings
    write_text(folder, summary_name, json.dumps(strict_json(summary), indent=1, allow_nan=False), args.overwrite)
    print(f"wrote {len(written)} VDB files to {folder} in {time.perf_counter() - started:.2f} s")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # Blender's openvdb binding reports spurious nanobind "leaks" during interpreter
    # teardown; a command line tool has nothing left to clean up, so skip it.
    os._exit(code)
