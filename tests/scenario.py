"""The command line of the scenario drivers (tests/blender_driver.py, driver_*.py): run the
scenario named by argv[1] with the other arguments, print one `RESULT <json>` line, and
leave by os._exit (the bpy module's teardown is slow and can hang). Imports nothing of
firesmoke, so a driver that must use only the installed extension can use it too."""

from __future__ import annotations

import json
import os
import sys
import traceback


def main(scenarios: dict) -> None:
    name, args = sys.argv[1], sys.argv[2:]
    try:
        print("RESULT " + json.dumps(scenarios[name](*args)), flush=True)
        code = 0
    except BaseException:  # noqa: BLE001 - report it, then leave by os._exit: bpy's teardown can hang
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
