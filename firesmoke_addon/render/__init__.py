"""The render without Blender: the render-ready scene and everything that turns it into an image.

    scene.py        RenderScene: the plain arrays the native core takes, built from FDS fields
    vdb.py          the same fields on disk: OpenVDB files written and read back
    from_blender.py Blender's cameras, lamps and meshes in the core's terms (no bpy)
    marcher.py      Marcher: the core's renderer with settings by name, passes, progress, cancel
    planner.py      the effect planner: which effects and samples a frame needs
    passes.py       the render passes: one table from the core's layers to Blender's
    exposure.py     one exposure per case, from its flame's radiance
    images.py       sRGB, error measures, PNG and multilayer EXR files
    crosscheck.py   the grids Cycles renders and the image comparison (blender/cycles.py runs it)
    __main__.py     `python -m firesmoke_addon.render`: the headless command (blender/cli.py)

No bpy here (but for the launcher, which runs the Blender shell's command).
"""
