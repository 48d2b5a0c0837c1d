"""Shared paths and fixtures. Sample cases ship in tests/data/fds; the other real cases
are read from ../shared/fds_cases when that folder is there, and skipped otherwise."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import warnings

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE_DIR = os.path.join(ROOT, "tests", "data", "fds")
SHARED_DIR = os.path.normpath(os.path.join(ROOT, "..", "shared", "fds_cases"))

SAMPLE_CASES = ["room_fire_small", "tiny_burner"]
SHARED_ONLY = ["multimesh", "room_fire", "tiny_burner_fds5"]
FDS6_CASES = ["room_fire_small", "tiny_burner", "multimesh", "room_fire"]
ALL_CASES = FDS6_CASES + ["tiny_burner_fds5"]


def case_dir(name: str) -> str:
    """The folder of a real FDS case: the shipped copy if there is one, else shared/."""
    shipped = os.path.join(SAMPLE_DIR, name)
    if os.path.isdir(shipped):
        return shipped
    shared = os.path.join(SHARED_DIR, name)
    if not os.path.isdir(shared):
        pytest.skip(f"case {name} needs {SHARED_DIR} (the project's shared FDS cases), which is absent")
    return shared


def smv_path(name: str) -> str:
    return os.path.join(case_dir(name), f"{name}.smv")


@pytest.fixture
def copy_case(tmp_path):
    """Copy a real case into a writable folder, for tests that damage files."""

    def _copy(name: str) -> str:
        dest = tmp_path / name
        shutil.copytree(case_dir(name), dest)
        for path in dest.iterdir():
            path.chmod(0o644)
        return str(dest / f"{name}.smv")

    return _copy


def fdsreader_simulation(name: str):
    fdsreader = pytest.importorskip("fdsreader")
    # fdsreader would write a pickle cache into the (read-only) case folder.
    fdsreader.settings.ENABLE_CACHING = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fdsreader.Simulation(case_dir(name))


def snapshot_files(folder) -> dict:
    """Every file under `folder` (links not followed) with its size and modification time:
    what a test compares to see that nothing else was written."""
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(root, name)
            st = os.lstat(path)
            out[os.path.relpath(path, folder)] = (st.st_size, st.st_mtime_ns)
    return out


def run_scenario(driver: str, *args, timeout: float = 300, env: dict | None = None, cwd: str = ROOT):
    """Run one scenario of a bpy driver (tests/blender_driver.py, driver_*.py) in a child
    process: (its RESULT as JSON, its stdout). A child that prints no result fails the test
    with the end of its output."""
    proc = subprocess.run([sys.executable, driver, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, check=False, env=env)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert lines, f"no result from {args}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return json.loads(lines[-1][len("RESULT "):]), proc.stdout


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory):
    """The extension zip, built once per test run by .ci/build_extension.py (Blender's
    blender_ext.py validate and build)."""
    out = tmp_path_factory.mktemp("dist")
    build = subprocess.run([sys.executable, os.path.join(ROOT, ".ci", "build_extension.py"), "--out", str(out)],
                           capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    (zip_path,) = out.glob("firesmoke-*.zip")
    return zip_path
