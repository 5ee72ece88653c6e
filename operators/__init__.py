"""Operators: thin wrappers over Python functions that scripts and tests call directly."""
import bpy

from . import demo, phases

CLASSES = demo.CLASSES + phases.CLASSES


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_add.append(demo.menu_func)


def unregister():
    bpy.types.VIEW3D_MT_add.remove(demo.menu_func)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
