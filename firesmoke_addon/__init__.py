"""firesmoke: NIST FDS results as physically rendered fire and smoke in Blender.

The package by role, each part importing only the ones below it:

    blender/    the Blender shell, the only code that imports bpy (imported inside register())
    pipeline/   whole-case jobs: the import's VDB sequence, the headless frame sequence
    render/     the render-ready scene (in memory: scene.py; on disk: vdb.py) and what renders
                it without Blender: marcher, planner, passes, images, exposure, cross-check
    fds/        FDS readers and the case model; optics/: fire colour, emission, the medium
    core.py     the native core: its one import and the tables it declares
    files.py    safe names and atomic, confined writes

Everything but blender/ works in plain Python without Blender (docs/architecture.md).
"""


def register():
    from . import blender

    blender.register()


def unregister():
    from . import blender

    blender.unregister()
