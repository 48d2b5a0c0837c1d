"""Builds firesmoke_native._core on CPython's stable ABI: one cp311-abi3 wheel per
platform serves every Python from 3.11 on (Blender 4.2 through 5.x)."""

import os
import sys

from setuptools import Extension, setup

SANITIZE = os.environ.get("FIRESMOKE_SANITIZE") == "1"
if sys.platform == "win32":
    compile_args = ["/O2", "/std:c11"]
    link_args = []
else:
    # -fno-math-errno: sqrt and friends inline without errno bookkeeping (the core never reads errno).
    compile_args = [
        "-O3",
        "-fno-math-errno",
        "-std=c11",
        "-Wall",
        "-Wextra",
        "-Wno-unused-parameter",
        "-fno-strict-aliasing",
    ]
    link_args = ["-lm"]
    if SANITIZE:
        flags = ["-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-g", "-O1"]
        compile_args = [a for a in compile_args if a != "-O3"] + flags
        link_args += flags

core = Extension(
    "firesmoke_native._core",
    sources=[
        # the CPython binding (fs_py.h)
        "src/fs_module.c",
        "src/fs_py_functions.c",
        "src/fs_py_args.c",
        "src/fs_py_scene.c",
        # the core (fs_internal.h)
        "src/fs_render.c",
        "src/fs_grid.c",
        "src/fs_lights.c",
        "src/fs_light_tables.c",
        "src/fs_thesis.c",
        "src/fs_reference.c",
        "src/fs_cache.c",
        "src/fs_cache_read.c",
        "src/fs_bvh.c",
        "src/fs_sample.c",
        "src/fs_platform.c",
        "src/fs_settings.c",
    ],
    include_dirs=["include"],
    define_macros=[("Py_LIMITED_API", "0x030B0000")],
    py_limited_api=True,
    extra_compile_args=compile_args,
    extra_link_args=link_args,
)

setup(
    packages=["firesmoke_native"],
    ext_modules=[core],
    options={"bdist_wheel": {"py_limited_api": "cp311"}},
)
