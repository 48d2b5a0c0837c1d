"""The Python package's structure (docs/architecture.md, "The Python package"), read from the
code's own imports (every import statement, inside functions too): one direction, blender/ ->
pipeline/ -> render/ -> fds/ and optics/ -> core.py and files.py; only blender/ imports bpy;
only core.py imports the native module, with a plain import; one module per name."""

from __future__ import annotations

import ast
import glob
import os
from collections import Counter

import pytest
from conftest import ROOT

PACKAGE = "firesmoke_addon"
# Each part of the package and its floor: a module imports only from its own part or lower.
FLOOR = {
    "__init__": 5,
    "demo": 5,
    "blender": 4,
    "pipeline": 3,
    "render": 2,
    "fds": 1,
    "optics": 1,
    "core": 0,
    "files": 0,
}
# The imports that run upward, each for a public command whose name must not change.
UPWARD = {
    ("render/__main__.py", "blender"): "`python -m firesmoke_addon.render` launches the Blender shell's command",
    ("fds/__main__.py", "render"): "`python -m firesmoke_addon.fds export` writes VDB files (lazily)",
    ("blender/cli.py", "__init__"): "the headless command registers the add-on as Blender would",
}
BLENDER_MODULES = {"bpy", "bpy_extras", "mathutils", "gpu", "gpu_extras", "addon_utils"}
MODULES = sorted(glob.glob(os.path.join(ROOT, PACKAGE, "**", "*.py"), recursive=True))


def _relative(path: str) -> str:
    return os.path.relpath(path, os.path.join(ROOT, PACKAGE)).replace(os.sep, "/")


def _module_name(path: str) -> list[str]:
    parts = [PACKAGE, *_relative(path)[: -len(".py")].split("/")]
    return parts[:-1] if parts[-1] == "__init__" else parts


def _exists(dotted: list[str]) -> bool:
    base = os.path.join(ROOT, *dotted)
    return os.path.isfile(base + ".py") or os.path.isfile(os.path.join(base, "__init__.py"))


def imported(path: str) -> list[str]:
    """Every module this file imports, as dotted names (a name imported from a package is
    the submodule when there is one)."""
    with open(path) as fh:
        tree = ast.parse(fh.read(), path)
    own = _module_name(path)
    package = own if path.endswith("__init__.py") else own[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = (package[: len(package) - node.level + 1] if node.level else []) + (
                node.module.split(".") if node.module else []
            )
            for alias in node.names:
                sub = [*base, alias.name]
                out.append(".".join(sub if base and base[0] == PACKAGE and _exists(sub) else base))
    return out


def part_of(dotted: str) -> str:
    """The part of the package a module belongs to: its first name under the package."""
    names = dotted.split(".")
    return "__init__" if len(names) == 1 else names[1]


def test_every_module_has_a_part():
    assert {part_of(".".join(_module_name(p))) for p in MODULES} == set(FLOOR)


@pytest.mark.parametrize("path", MODULES, ids=_relative)
def test_imports_run_one_way(path):
    """A module imports from its own part or from a lower floor, but for the commands' few
    upward imports (UPWARD, each with its reason)."""
    here = part_of(".".join(_module_name(path)))
    for name in imported(path):
        if not name.startswith(PACKAGE):
            continue
        there = part_of(name)
        if there == here or FLOOR[there] < FLOOR[here]:
            continue
        assert (_relative(path), there) in UPWARD, f"{_relative(path)} imports {name}: {here} sits above {there}"


def test_the_upward_imports_are_still_there():
    """UPWARD lists only imports that exist (a stale entry would hide a new one)."""
    for path, there in UPWARD:
        assert there in {part_of(n) for n in imported(os.path.join(ROOT, PACKAGE, path)) if n.startswith(PACKAGE)}


def test_only_the_blender_shell_imports_bpy():
    for path in MODULES:
        if _relative(path).startswith("blender/"):
            continue
        used = {name.split(".")[0] for name in imported(path)} & BLENDER_MODULES
        assert not used, f"{_relative(path)} imports {', '.join(sorted(used))}; only blender/ may"


def test_the_native_core_is_one_plain_import():
    """core.py alone imports firesmoke_native, as `from firesmoke_native import _core`; no
    module loads anything by importlib (readers and tools could not follow it)."""
    importers = {_relative(p) for p in MODULES if any(n.startswith("firesmoke_native") for n in imported(p))}
    assert importers == {"core.py"}
    with open(os.path.join(ROOT, PACKAGE, "core.py")) as fh:
        assert "from firesmoke_native import _core\n" in fh.read()
    for path in MODULES:
        with open(path) as fh:
            text = fh.read()
        if "import_module(" in text:
            # The one use: vdb.py trying openvdb, then pyopenvdb (its name before Blender 4.4).
            assert _relative(path) == "render/vdb.py" and "firesmoke_native" not in text


def test_one_module_per_name():
    """No two modules share a name (a package's __init__ and __main__ aside): one name per concept."""
    names = Counter(os.path.basename(p) for p in MODULES)
    assert [n for n, count in names.items() if count > 1 and n not in ("__init__.py", "__main__.py")] == []
