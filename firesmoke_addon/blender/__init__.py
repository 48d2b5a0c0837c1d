"""The Blender shell: the only package that imports bpy.

Registers Scene.firesmoke (every render setting), the FIRESMOKE render engine and its
panels (and joins Blender's own panels that apply to it), the Cycles cross-check, and File > Import > FDS Simulation (.smv). Errors are raised, never swallowed.
"""

import bpy

from . import cycles, engine, operators, properties

CLASSES = operators.CLASSES + cycles.CLASSES


def register():
    properties.register()
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    engine.register()
    bpy.types.TOPBAR_MT_file_import.append(operators.menu_import)
    operators.register_handlers()


def unregister():
    operators.unregister_handlers()
    bpy.types.TOPBAR_MT_file_import.remove(operators.menu_import)
    engine.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    properties.unregister()
