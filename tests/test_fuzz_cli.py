"""Fuzz the command line as a user meets it: a copy of a real case with its `.smv` text and
one binary file mutated, through `fds info --json` and `fds export`, and through a small
headless render, each in a subprocess with a time limit. Allowed: exit 0 (with strict JSON
from info), 1 (a render that failed), 2 (one `error:` line) or 3 (--strict); never a crash, a
hang, a traceback, or a file written outside --out. FIRESMOKE_FUZZ_EXAMPLES scales it
(default 25 cases through the fds commands and 6 through the render, about a minute)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

from conftest import ROOT, case_dir, snapshot_files
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

EXAMPLES = max(5, int(os.environ.get("FIRESMOKE_FUZZ_EXAMPLES", "150")) // 6)
CLI = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
TOKENS = ["", "0", "-1", "1e308", "nan", "inf", "16.7", "2147483648", "../../outside.sf", "/etc/passwd",
          "CHID", "GRID", "OBST", "SLCC     1 # STRUCTURED &     0    16     0    16     0    24", "\x00", "é"]


def run(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "firesmoke_addon.fds", *args], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, check=False)


MUTATION = {"line": st.integers(0, 400), "token": st.sampled_from(TOKENS), "delete": st.booleans(),
            "binary": st.sampled_from(["tiny_burner_1_1.sf", "tiny_burner_1_2.s3d", "tiny_burner_1_1p00.q"]),
            "offset": st.integers(0, 300), "value": st.integers(0, 255),
            "cut": st.one_of(st.none(), st.integers(0, 60000))}


def mutated_case(work, line, token, delete, binary, offset, value, cut):
    """A copy of tiny_burner in work/case with one .smv line replaced or deleted and one
    byte of one binary file changed, the file perhaps cut short; returns the .smv."""
    case = work / "case"
    shutil.copytree(case_dir("tiny_burner"), case)
    smv = case / "tiny_burner.smv"
    lines = smv.read_text(encoding="latin-1").splitlines()
    at = line % len(lines)
    if delete:
        del lines[at]
    else:
        lines[at] = token
    smv.write_bytes("\n".join(lines).encode("utf-8", "surrogateescape") + b"\n")
    data = bytearray((case / binary).read_bytes())
    data[offset % len(data)] = value
    (case / binary).write_bytes(bytes(data[:cut] if cut is not None else data))
    return smv


def check_exit(proc, allowed):
    assert proc.returncode in allowed, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    if proc.returncode:
        assert proc.stderr.strip().splitlines()[-1].startswith("error: "), proc.stderr[-2000:]


@CLI
@given(**MUTATION)
def test_mutated_cases_through_the_command_line(tmp_path_factory, line, token, delete, binary, offset, value, cut):
    work = tmp_path_factory.mktemp("fuzz")
    smv = mutated_case(work, line, token, delete, binary, offset, value, cut)
    out = work / "out"
    before = snapshot_files(str(work))
    info = run("info", str(smv), "--json")
    export = run("export", str(smv), "--time", "3", "--out", str(out))
    for proc in (info, export):
        check_exit(proc, (0, 2, 3))
    if info.returncode == 0:
        json.loads(info.stdout, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    changed = {p for p, v in snapshot_files(str(work)).items() if before.get(p) != v}
    assert all(p.startswith("out" + os.sep) for p in changed), changed


@settings(max_examples=max(3, EXAMPLES // 4), deadline=None, suppress_health_check=list(HealthCheck))
@given(**MUTATION)
def test_mutated_cases_through_a_small_render(tmp_path_factory, line, token, delete, binary, offset, value, cut):
    """The same mutations through the headless render (bpy, the FIRESMOKE engine, 16x16
    at 1 spp): exit 0 with an image, 1 (the render failed) or 2 (the case or an option is
    wrong), one `error:` line, nothing written in the case folder or beside the image."""
    work = tmp_path_factory.mktemp("fuzz_render")
    smv = mutated_case(work, line, token, delete, binary, offset, value, cut)
    out = work / "out"
    out.mkdir()
    before = snapshot_files(str(work))
    proc = subprocess.run([sys.executable, "-m", "firesmoke_addon.render", str(smv), "--time", "3", "--out",
                           str(out / "frame.png"), "--width", "16", "--height", "16", "--spp", "1"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
    check_exit(proc, (0, 1, 2))
    changed = {p for p, v in snapshot_files(str(work)).items() if before.get(p) != v}
    assert changed <= ({os.path.join("out", "frame.png")} if proc.returncode == 0 else set()), changed
    if proc.returncode == 0:
        assert (out / "frame.png").stat().st_size > 0
