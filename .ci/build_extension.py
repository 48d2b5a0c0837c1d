"""Stage and build the Blender extension with Blender's own tool.

    python .ci/build_extension.py [--out dist]

Stages firesmoke_addon/ as the package with the top-level blender_manifest.toml beside its
__init__.py and the native wheel(s) in wheels/, then runs `blender_ext.py validate` and
`build` from the bpy wheel (they run under plain Python). Prints the zip's path.
"""

from __future__ import annotations

import argparse
import glob
import importlib.util
import os
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def blender_ext() -> str:
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.origin:
        raise SystemExit("the bpy wheel is needed for blender_ext.py (make test installs it)")
    found = glob.glob(os.path.join(os.path.dirname(spec.origin), "*", "scripts", "addons_core", "bl_pkg", "cli",
                                   "blender_ext.py"))
    if not found:
        raise SystemExit("blender_ext.py not found in the bpy wheel")
    return found[0]


def stage(out: str) -> str:
    staged = os.path.join(ROOT, "build", "extension", "firesmoke")
    shutil.rmtree(staged, ignore_errors=True)
    shutil.copytree(os.path.join(ROOT, "firesmoke_addon"), staged,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copy(os.path.join(ROOT, "blender_manifest.toml"), staged)
    os.makedirs(os.path.join(staged, "wheels"))
    wheels = glob.glob(os.path.join(ROOT, "dist", "firesmoke_native-*.whl"))
    if not wheels:
        raise SystemExit("no native wheel in dist/: run `make native` first")
    for wheel in wheels:
        shutil.copy(wheel, os.path.join(staged, "wheels"))
    return staged


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=os.path.join(ROOT, "dist"))
    args = parser.parse_args()
    staged = stage(args.out)
    tool = blender_ext()
    subprocess.run([sys.executable, tool, "validate", staged], check=True)
    os.makedirs(args.out, exist_ok=True)
    subprocess.run([sys.executable, tool, "build", "--source-dir", staged, "--output-dir", args.out], check=True)
    zips = sorted(glob.glob(os.path.join(args.out, "firesmoke-*.zip")))
    print(zips[-1])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
