"""Headless rendering with the bpy module: `python -m firesmoke_addon.render CASE.smv ...`.

A thin launcher: the command itself lives in firesmoke_addon/blender/cli.py, the only
layer that imports bpy. It always leaves by os._exit, because the bpy module's normal
interpreter teardown can hang in a headless process."""

if __name__ == "__main__":
    import os
    import sys
    import traceback

    try:
        from ..blender.cli import main

        code = main()
    except SystemExit as exc:
        if isinstance(exc.code, str):
            print(f"error: {exc.code}", file=sys.stderr)
            code = 2
        else:
            code = exc.code or 0
    except BaseException:  # noqa: BLE001 - whatever happens, leave by os._exit below
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
