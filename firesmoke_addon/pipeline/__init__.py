"""Whole-case jobs that put a case on disk for Blender and for a render farm. No bpy.

importer.py  what the Blender import operator does: the VDB sequence of a time range,
             its fire lights per frame, the obstruction boxes, a camera on the fire
sequence.py  the headless frame sequence: one task per frame (read, build, render,
             write atomically), serial or on a Dask cluster
"""
