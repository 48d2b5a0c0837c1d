"""The Blender shell: the only package that imports bpy.

It registers the operators, render engine, properties and panels. The import operator,
the FIRESMOKE engine and the Cycles cross-check arrive with the Blender-extension work;
until then registering adds nothing, and errors are raised, never swallowed.
"""

import bpy

CLASSES: tuple = ()


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
