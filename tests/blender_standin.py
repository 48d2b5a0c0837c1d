"""A stand-in for the `blender` executable on the bpy wheel, for the Flamenco test: the
command-line options a job type's `blender-render` commands use, processed in order as
Blender does. `-b`/`-y` (already headless; scripts allowed), FILE.blend (open it),
`--python-expr CODE` (run it; its sys.exit code ends the run), `-o`/`--render-output PATH`,
`-F`/`--render-format FORMAT`, `-f`/`--render-frame 1,3..5` (render and save each frame as
an animation of one frame: the name from the output path's #, as Blender's). The
firesmoke extension is this repository's, registered first as an installed one would be."""

from __future__ import annotations

import faulthandler
import os
import sys

faulthandler.dump_traceback_later(240, exit=True)
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def frames(spec: str) -> list[int]:
    out = []
    for part in spec.split(","):
        first, _, last = part.partition("..")
        out += list(range(int(first), int(last or first) + 1))
    return out


def main(argv: list[str]) -> int:
    import bpy

    import firesmoke_addon

    firesmoke_addon.register()
    args = list(argv)
    while args:
        arg = args.pop(0)
        if arg in ("-b", "--background", "-y", "--enable-autoexec"):
            continue
        if arg == "--python-expr":
            exec(compile(args.pop(0), "<python-expr>", "exec"), {"__name__": "__main__"})  # noqa: S102 - as Blender
        elif arg in ("-o", "--render-output"):
            bpy.context.scene.render.filepath = args.pop(0)
        elif arg in ("-F", "--render-format"):
            bpy.context.scene.render.image_settings.file_format = args.pop(0)
        elif arg in ("-f", "--render-frame"):
            scene = bpy.context.scene
            for frame in frames(args.pop(0)):
                scene.frame_start = scene.frame_end = frame
                bpy.ops.render.render(animation=True)
                print(f"Saved: '{scene.render.frame_path(frame=frame)}'", flush=True)
        elif arg.endswith(".blend"):
            bpy.ops.wm.open_mainfile(filepath=arg)
        else:
            print(f"blender stand-in: unknown option {arg}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    try:
        code = main(sys.argv[1:])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
