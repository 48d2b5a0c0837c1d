"""Fuzz the command line as a user meets it: a copy of a real case with its `.smv` text and
one binary file mutated, through `fds info --json` and `fds export`, each in a subprocess
with a time limit. Allowed: exit 0 (with strict JSON from info), 2 (one `error:` line) or
3 (--strict); never a crash, a hang, a traceback, or a file written outside --out.
FIRESMOKE_FUZZ_EXAMPLES scales it (default 25 cases, about a minute)."""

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


@CLI
@given(line=st.integers(0, 400), token=st.sampled_from(TOKENS), delete=st.booleans(),
       binary=st.sampled_from(["tiny_burner_1_1.sf", "tiny_burner_1_2.s3d", "tiny_burner_1_1p00.q"]),
       offset=st.integers(0, 300), value=st.integers(0, 255), cut=st.one_of(st.none(), st.integers(0, 60000)))
def test_mutated_cases_through_the_command_line(tmp_path_factory, line, token, delete, binary, offset, value, cut):
    work = tmp_path_factory.mktemp("fuzz")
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
    out = work / "out"
    before = snapshot_files(str(work))
    info = run("info", str(smv), "--json")
    export = run("export", str(smv), "--time", "3", "--out", str(out))
    for proc in (info, export):
        assert proc.returncode in (0, 2, 3), (proc.returncode, proc.stderr[-2000:])
        assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
        if proc.returncode:
            assert proc.stderr.strip().splitlines()[-1].startswith("error: "), proc.stderr[-2000:]
    if info.returncode == 0:
        json.loads(info.stdout, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    changed = {p for p, v in snapshot_files(str(work)).items() if before.get(p) != v}
    assert all(p.startswith("out" + os.sep) for p in changed), changed
