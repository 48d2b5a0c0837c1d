"""firesmoke: NIST FDS results as physically rendered fire and smoke in Blender.

Only `firesmoke_addon.blender` imports `bpy`; it is imported inside `register()` so the
readers (`firesmoke_addon.fds`) and the OpenVDB writer (`firesmoke_addon.vdb`) work in
plain Python without Blender.
"""


def register():
    from . import blender

    blender.register()


def unregister():
    from . import blender

    blender.unregister()
