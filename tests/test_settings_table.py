"""The one settings table (native/src/fs_settings.c, read through firesmoke_addon/core.py)
and everything derived from it: the library's defaults, the Blender properties, the
headless --set and docs/settings.md agree with it; no Python file restates a default or a
range of a core setting; every setting at its min, max and default is accepted and a value
outside is refused with a message naming it, in the library, in Blender and in --set; the
rows of fire lights and lamps are built by the core's fields."""

from __future__ import annotations

import ast
import glob
import json
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, run_scenario, smv_path

_core = pytest.importorskip("firesmoke_native._core", reason="the native core is built by `make test`")

from firesmoke_addon import core
from firesmoke_addon.render.marcher import Camera, Marcher
from firesmoke_addon.render.scene import Lamp, RenderScene

SPECS = core.settings()
NUMERIC = [s for s in SPECS.values() if s.kind in ("int", "float", "vec3")]


def _beyond(spec: core.Setting) -> tuple:
    """Values just outside the range: one below min and one above max. Far enough that the
    float32 the core stores cannot round them back in (0.1% of the limit, at least 1e-3)."""
    if spec.kind == "int":
        return spec.min - 1, spec.max + 1
    return (spec.min - max(abs(spec.min), 1.0) * 1e-3, spec.max + max(abs(spec.max), 1.0) * 1e-3)


def _accepted(spec: core.Setting) -> list:
    if spec.kind == "enum":
        return [*spec.item_names, *(item.value for item in spec.items)]
    if spec.kind == "bool":
        return [True, False, 0, 1, np.True_]  # numpy's too (what mask.any() gives)
    if spec.kind == "vec3":
        return [(spec.min,) * 3, (spec.max,) * 3, spec.default, np.asarray(spec.default, np.float32)]
    numpy_type = np.int64 if spec.kind == "int" else np.float32
    return [spec.min, spec.max, spec.default, numpy_type(spec.default)]


# ---------------------------------------------------------------- the table itself
def test_the_table_covers_every_field_of_fs_settings():
    """Each field of FsSettings in firesmoke.h has its row (a field added to the struct
    without one would keep a zero default and be unreachable from Python)."""
    with open(os.path.join(ROOT, "native", "include", "firesmoke.h"), encoding="utf-8") as fh:
        header = fh.read()
    body = re.search(r"typedef struct FsSettings \{(.*?)\} FsSettings;", header, re.DOTALL).group(1)
    body = re.sub(r"/\*.*?\*/", "", body, flags=re.DOTALL)
    fields = re.findall(r"\b(\w+)\s*(?:\[\d+\])?\s*;", body)
    assert sorted(fields) == sorted(SPECS)


def test_every_row_is_complete():
    for spec in SPECS.values():
        assert spec.kind in ("int", "float", "bool", "enum", "vec3"), spec
        assert spec.description and spec.description[0].isupper(), spec.name
        if spec.kind == "enum":
            assert spec.min is None and spec.max is None and spec.default in spec.item_names
            assert len(set(spec.item_names)) == len(spec.items) >= 2
            assert all(i.description and i.description != spec.description for i in spec.items)
            assert len({i.description for i in spec.items}) == len(spec.items), spec.name
        elif spec.kind == "bool":
            assert spec.min is None and isinstance(spec.default, bool)
        elif spec.kind == "vec3":
            assert len(spec.default) == 3 and all(spec.min <= v <= spec.max for v in spec.default)
        else:
            assert spec.min <= spec.default <= spec.max, spec.name
            assert type(spec.default) is type(spec.min) is type(spec.max) is {"int": int, "float": float}[spec.kind]


def test_the_issue_15_disagreements_are_resolved():
    """Decided once, here: the core's defaults are what every user of the library had
    (importance, volume), and ms_directions takes the core's range everywhere."""
    assert SPECS["light_selection"].default == "importance" and SPECS["placement"].default == "volume"
    assert (SPECS["ms_directions"].min, SPECS["ms_directions"].max) == (0, 4096)


# ---------------------------------------------------------------- the library
def _scene() -> RenderScene:
    from firesmoke_addon.fds.grid import GridSpec
    from firesmoke_addon.optics.fire import point_lights

    n, d = (8, 8, 8), 1 / 8
    sigma_t = np.full(n, 3.0, np.float32)
    emission = np.zeros(n + (3,), np.float32)
    emission[3:5, 3:5, 2:4] = (800.0, 300.0, 60.0)
    emission[1, 6, 5] = (50.0, 40.0, 30.0)
    return RenderScene(
        GridSpec((0, 0, 0), (d,) * 3, n),
        sigma_t,
        (0.4 * sigma_t).astype(np.float32),
        emission,
        None,
        None,
        point_lights(emission, (0, 0, 0), (d,) * 3),
    )


CAMERA = Camera((0.5, -1.2, 0.5), (0.5, 0.5, 0.5), 45.0, 10, 8)


def test_the_cores_defaults_are_the_tables():
    """fs_settings_default (used when a setting is left out) sets what the table exports:
    an image with no settings is bit for bit the image with every default spelled out,
    while another mode or photon count changes it."""
    scene = _scene()

    def image(settings):
        handle = _core.create(
            scene.sigma_t,
            sigma_s=scene.sigma_s,
            emission=scene.emission,
            lights=scene.lights,
            spacing=scene.grid.spacing_m,
            camera=CAMERA.as_dict(),
            settings=settings,
        )
        _core.render_pass(handle, 2)
        out = np.zeros((CAMERA.height, CAMERA.width, 4), np.float32)
        _core.read(handle, 0, out)
        return out

    implicit = image({})
    np.testing.assert_array_equal(implicit, image(core.defaults()))
    assert implicit[..., :3].max() > 0
    for other in ({"mode": "thesis"}, {"cache_photons": 1000}):
        assert not np.array_equal(implicit, image(other)), other
    assert Marcher(scene, CAMERA).settings == core.defaults()


@pytest.mark.parametrize("name", list(SPECS))
def test_library_accepts_the_range_and_refuses_outside_it(name):
    spec = SPECS[name]
    for value in _accepted(spec):
        core.check({name: value})
    if spec.kind in ("int", "float"):
        for value in _beyond(spec):
            with pytest.raises(ValueError, match=rf"setting {name} = .* is outside \["):
                core.check({name: value})
    elif spec.kind == "vec3":
        for value in _beyond(spec):
            with pytest.raises(ValueError, match=rf"setting {name} = .* is outside \["):
                core.check({name: (spec.default[0], value, spec.default[2])})
        with pytest.raises(TypeError, match=name):
            core.check({name: (1.0, 2.0)})
    elif spec.kind == "bool":
        with pytest.raises(ValueError, match=rf"setting {name} = 2 is outside"):
            core.check({name: 2})
    else:
        with pytest.raises(ValueError, match=rf"setting {name} = 'no_such_choice' is not one of "):
            core.check({name: "no_such_choice"})
        unused = max(i.value for i in spec.items) + 1
        with pytest.raises(ValueError, match=rf"setting {name} = {unused} is not one of "):
            core.check({name: unused})
    if spec.kind == "float":
        with pytest.raises(ValueError, match=name):
            core.check({name: math.nan})
    if spec.kind in ("int", "float", "bool"):
        with pytest.raises(TypeError, match=name):
            core.check({name: "x"})
    with pytest.raises(KeyError, match="unknown setting"):
        core.check({name + "_typo": spec.default})


def test_float_limits_are_checked_as_the_float32_stored():
    """Blender stores a float property in float32: its limit read back is a few ulps off
    the table's double and still accepted."""
    for spec in SPECS.values():
        if spec.kind == "float":
            core.check({spec.name: float(np.float32(spec.min))})
            core.check({spec.name: float(np.float32(spec.max))})


# ---------------------------------------------------------------- Blender and the headless --set
def _texts(spec: core.Setting) -> dict:
    """Texts for --set: accepted ones (the value each should give), refused ones (None)."""
    if spec.kind == "bool":
        return {"true": True, "off": False, "2": None, "maybe": None}
    if spec.kind == "enum":
        return {**{name: name for name in spec.item_names}, "no_such_choice": None}
    below, above = _beyond(spec)
    return {
        repr(spec.min): spec.min,
        repr(spec.max): spec.max,
        repr(spec.default): spec.default,
        repr(below): None,
        repr(above): None,
        "fast": None,
    }


@pytest.fixture(scope="module")
def blender():
    texts = {name: list(_texts(spec)) for name, spec in SPECS.items() if spec.kind != "vec3"}
    return run_scenario(os.path.join(ROOT, "tests", "driver_settings.py"), "properties", json.dumps(texts))[0]


def test_blender_properties_are_the_tables(blender):
    """Every core setting but those Blender holds elsewhere (the World's background) is a
    property with the table's default, hard range, description and items."""
    rna = blender["rna"]
    assert sorted(set(SPECS) - set(rna)) == blender["from_blender"] == ["background"]
    for name, info in rna.items():
        spec = SPECS[name]
        assert info["description"] == spec.description, name
        if spec.kind == "enum":
            assert info["type"] == "ENUM" and info["default"] == spec.default
            assert info["items"] == [[i.name, i.description] for i in spec.items]
        elif spec.kind == "bool":
            assert info["type"] == "BOOLEAN" and info["default"] is spec.default
        else:
            assert info["type"] == spec.kind.upper(), name
            # Blender keeps float limits and defaults in float32.
            assert info["hard"] == pytest.approx([spec.min, spec.max], rel=1e-6), name
            assert info["default"] == pytest.approx(spec.default, rel=1e-6), name


def test_blender_properties_round_trip_through_the_core(blender):
    """Set to its min, max and default (or each item), a property reads back that value
    and the core accepts what it reads; the settings the engine hands the core pass."""
    for name, trips in blender["round_trip"].items():
        for trip in trips:
            assert trip["core"] == {"ok": None}, (name, trip)
            if isinstance(trip["set"], float):
                assert trip["read"] == pytest.approx(trip["set"], rel=1e-6), (name, trip)
            else:
                assert trip["read"] == trip["set"], (name, trip)
    assert blender["marcher_settings"] == {"ok": "accepted"}


def test_headless_set_takes_the_tables_range(blender):
    """--set NAME=TEXT gives the value the table's kind parses, and refuses a value outside
    the range (Blender would clamp it without a word), an unknown choice or text of the
    wrong kind, with a message naming the setting."""
    for name, outcomes in blender["set"].items():
        for text, want in _texts(SPECS[name]).items():
            got = outcomes[text]
            if want is None:
                assert "error" in got and f"--set {name}={text}" in got["error"], (name, text, got)
            elif isinstance(want, float):
                assert got["ok"] == pytest.approx(want), (name, text, got)
            else:
                assert got == {"ok": want}, (name, text, got)
    assert "outside [0, 4096]" in blender["set"]["ms_directions"]["4097"]["error"]


def test_headless_command_accepts_what_the_library_does(tmp_path):
    """The issue's example: --set ms_directions=100 was refused by the command (the UI's
    0..64) while the library took it; now both take the core's range, and 4097 is refused
    before anything is imported or rendered."""
    base = [
        sys.executable,
        "-m",
        "firesmoke_addon.render",
        smv_path("tiny_burner"),
        "--time",
        "3",
        "--width",
        "4",
        "--height",
        "4",
        "--spp",
        "1",
        "--out",
        str(tmp_path / "x.npy"),
    ]
    ok = subprocess.run(
        [*base, "--set", "ms_directions=100", "--set", "mode=reference", "--json", str(tmp_path / "s.json")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
    )
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert json.loads((tmp_path / "s.json").read_text())["settings"]["ms_directions"] == 100
    bad = subprocess.run(
        [*base, "--set", "ms_directions=4097"], capture_output=True, text=True, timeout=300, cwd=ROOT, check=False
    )
    assert bad.returncode != 0 and "setting ms_directions = 4097 is outside [0, 4096]" in bad.stderr, bad.stderr[-800:]


# ---------------------------------------------------------------- rows of lights and lamps
@pytest.mark.parametrize("fields, floats", [(core.light_fields, "LIGHT_FLOATS"), (core.lamp_fields, "LAMP_FLOATS")])
def test_row_fields_tile_the_row(fields, floats):
    covered = []
    for f in fields().values():
        covered += range(f.offset, f.offset + f.width)
    assert sorted(covered) == list(range(getattr(_core, floats))) == list(range(core.row_floats(fields())))


@pytest.mark.parametrize("kind", [item.name for item in core.lamp_fields()["type"].items])
def test_lamp_rows_by_field(kind):
    lamp = Lamp(kind, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.0, 1.0, 0.0), np.pi / 3, 0.5)
    row, fields = lamp.row(), core.lamp_fields()
    assert row.dtype == np.float32 and row.shape == (_core.LAMP_FLOATS,)
    assert row[fields["type"].columns][0] == fields["type"].value_of(kind)
    np.testing.assert_array_equal(row[fields["rgb"].columns], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(row[fields["position"].columns], np.float32([0.1, 0.2, 0.3]))
    np.testing.assert_array_equal(row[fields["direction"].columns], [0.0, 1.0, 0.0])
    assert row[fields["cos_outer"].columns][0] == pytest.approx(np.cos(np.pi / 6))
    assert row[fields["cos_inner"].columns][0] == pytest.approx(np.cos(np.pi / 12))


def test_bad_lamp_kinds_and_types_are_refused_by_name():
    with pytest.raises(ValueError, match="type 'torch' is not one of point, spot, sun, area"):
        Lamp("torch", (1, 1, 1)).row()
    row = Lamp("point", (1, 1, 1)).row()[None].copy()
    row[0, core.lamp_fields()["type"].offset] = 7
    with pytest.raises(ValueError, match=r"lamp 0 type 7 is not 0 \(point\), 1 \(spot\), 2 \(sun\) or 3 \(area\)"):
        _core.create(np.zeros((2, 2, 2), np.float32), lamps=row, camera=CAMERA.as_dict())


def test_fire_light_rows_by_field():
    from firesmoke_addon.optics.fire import point_lights

    emission = np.zeros((2, 3, 4, 3), np.float32)
    emission[1, 2, 3] = (10.0, 20.0, 30.0)
    lights, fields = point_lights(emission, (1.0, 2.0, 3.0), (0.1, 0.2, 0.4)), core.light_fields()
    assert lights.shape == (1, _core.LIGHT_FLOATS)
    np.testing.assert_allclose(lights[0, fields["position"].columns], [1.15, 2.5, 4.4], rtol=1e-6)
    np.testing.assert_allclose(lights[0, fields["rgb"].columns], np.array([10, 20, 30]) * 0.1 * 0.2 * 0.4, rtol=1e-6)
    assert lights[0, fields["radius"].columns][0] == pytest.approx(0.05)


def test_layers_are_the_cores():
    assert core.layers() == tuple(layer.name for layer in core.layer_table())
    assert all(layer.description for layer in core.layer_table())


# ---------------------------------------------------------------- docs
def test_the_docs_table_is_up_to_date():
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "docs", "make_settings_table.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr


# ---------------------------------------------------------------- nothing restated in Python
SCANNED = sorted(
    glob.glob(os.path.join(ROOT, "firesmoke_addon", "**", "*.py"), recursive=True)
    + glob.glob(os.path.join(ROOT, "bench", "*.py"))
    + glob.glob(os.path.join(ROOT, "docs", "*.py"))
)


def _constant(node):
    """The value of a literal (a number, string, bool, or a tuple of them, -x included), or
    a sentinel when the node is not one."""
    try:
        return ast.literal_eval(node)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return _NOT_LITERAL


_NOT_LITERAL = object()


def _same(a, b) -> bool:
    if isinstance(a, tuple) or isinstance(b, tuple):
        return isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)
    return a == b


def _restates(name: str, value) -> str | None:
    """Why a literal next to a setting's name restates the table, or None."""
    spec = SPECS[name]
    if _same(value, spec.default) and not (spec.kind == "int" and isinstance(value, bool)):
        return f"the default of {name} ({value!r})"
    if spec.kind in ("int", "float") and isinstance(value, tuple) and len(value) == 2:
        return f"the range of {name} ({value!r})"  # a scalar's pair of numbers is a range, right or wrong
    return None


def _setting_of(node) -> str | None:
    """The core setting a node names: "name" (a string), x.name or x["name"]."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in SPECS:
        return node.value
    if isinstance(node, ast.Attribute) and node.attr in SPECS:
        return node.attr
    if isinstance(node, ast.Subscript):
        return _setting_of(node.slice) if isinstance(node.slice, ast.Constant) else None
    return None


def _settings_dict(node) -> bool:
    """A dict literal whose string keys are all core settings (there is at least one)."""
    if not isinstance(node, ast.Dict):
        return False
    keys = [k for k in node.keys if k is not None]
    return bool(keys) and all(isinstance(k, ast.Constant) and k.value in SPECS for k in keys)


# Calls that take settings as keywords (elsewhere `mode=` is numpy's or open()'s).
SETTINGS_CALLS = {"Marcher", "render_halves", "dict", "run", "timed", "_render", "check"}


def _callee(node: ast.Call) -> str:
    return node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", "")


def _restatements(tree) -> list[str]:
    found = []
    for node in ast.walk(tree):
        # {"mode": "thesis", "step_m": 0.05, ...} or {"ms_directions": (0, 64)}: a copy of the
        # table (a dict keyed by settings; one override that happens to equal its default,
        # {**settings, "ms_directions": 0}, is a choice and passes).
        if _settings_dict(node):
            entries = [(key.value, value) for key, value in zip(node.keys, node.values) if key is not None]
            reasons = [(_restates(name, _constant(value)), value) for name, value in entries]
            defaults = [why for why, _ in reasons if why and why.startswith("the default")]
            if len(defaults) >= 2 and len(defaults) == len(entries):
                found += [f"line {node.lineno}: a dict holds {why}" for why in defaults]
            found += [f"line {node.lineno}: a dict holds {why}" for why, _ in reasons if why and "range" in why]
            for name, value in entries:
                if isinstance(value, ast.Call) and any(
                    k.arg in ("default", "min", "max") and _constant(k.value) is not _NOT_LITERAL
                    for k in value.keywords
                ):
                    found.append(f"line {node.lineno}: a property of {name} with a literal default or limit")
        # settings.get("step_m", 0.05), settings.setdefault("light_selection", ...): a fallback default.
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.args:
            name = _setting_of(node.args[0])
            fallback = node.func.attr == "setdefault" or (node.func.attr == "get" and len(node.args) > 1)
            if name and isinstance(node.args[0], ast.Constant) and fallback:
                found.append(f"line {node.lineno}: .{node.func.attr}({name!r}, ...) restates its default")
        # def f(step_m=0.05): a parameter that restates the default.
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            args = node.args.args + node.args.kwonlyargs
            defaults = (
                [None] * (len(node.args.args) - len(node.args.defaults)) + node.args.defaults + node.args.kw_defaults
            )
            for arg, default in zip(args, defaults):
                if default is not None and arg.arg in SPECS:
                    why = _restates(arg.arg, _constant(default))
                    if why:
                        found.append(f"line {node.lineno}: parameter {why}")
        # lo <= settings["ms_directions"] <= hi: a range check of its own.
        if isinstance(node, ast.Compare) and len(node.ops) == 2:
            name = _setting_of(node.comparators[0])
            if name and SPECS[name].kind in ("int", "float"):
                lo, hi = _constant(node.left), _constant(node.comparators[1])
                if _same(lo, SPECS[name].min) or _same(hi, SPECS[name].max):
                    found.append(f"line {node.lineno}: a range check of {name}")
    return found


def test_the_scanner_finds_what_it_should():
    """The scanner on the copies the table replaced (marcher.py's SETTINGS, properties.py's
    LIMITS, the planner's setdefault) and on code that only uses the table."""
    bad = """
SETTINGS = {"mode": "cache", "step_m": 0.05, "light_selection": "importance"}
LIMITS = {"ms_directions": (0, 64), "step_m": (1e-4, 10.0)}
settings.setdefault("light_selection", "importance")
steps = settings.get("ms_directions", 0)
def render(scene, placement="volume"):
    pass
ok = 0 <= props.ms_directions <= 4096
UI = {"seed": bpy.props.IntProperty(default=1, min=0)}
"""
    found = _restatements(ast.parse(bad))
    assert len(found) == 10, found
    good = """
settings = {**core.defaults(), **given}
settings["ms_directions"] = 0
m = Marcher(scene, camera, ms_directions=5, light_selection="power")
multiple = props.ms_directions > 0
"""
    assert _restatements(ast.parse(good)) == []


# The FDS readers' `interpolation` is between a case's frames in time (nearest or linear),
# not the render setting of the same word (between cell centres in space): not a copy.
TIME_INTERPOLATION = {os.path.join("firesmoke_addon", "fds", "case.py"),
                      os.path.join("firesmoke_addon", "pipeline", "importer.py"),
                      os.path.join("firesmoke_addon", "render", "vdb.py")}


@pytest.mark.parametrize("path", SCANNED, ids=lambda p: os.path.relpath(p, ROOT))
def test_no_python_file_restates_a_default_or_a_range(path):
    with open(path, encoding="utf-8") as fh:
        tree = ast.parse(fh.read(), path)
    found = _restatements(tree)
    if os.path.relpath(path, ROOT) in TIME_INTERPOLATION:
        found = [f for f in found if "interpolation" not in f]
    assert found == [], os.path.relpath(path, ROOT)


ENUMS = {name for name, spec in SPECS.items() if spec.kind == "enum"}


def _enum_literals(tree):
    """(setting, literal, line) for every string literal Python compares with, passes as,
    or stores into an enum setting (x.mode == "reference", light_selection in ("all",),
    Marcher(..., placement="point"), {"combine": "thesis"})."""
    for node in ast.walk(tree):
        pairs = []
        if isinstance(node, ast.Compare) and len(node.ops) == 1:
            pairs.append((_setting_of(node.left), node.comparators[0]))
        elif isinstance(node, ast.Call) and _callee(node) in SETTINGS_CALLS:
            pairs += [(k.arg, k.value) for k in node.keywords if k.arg]
        elif _settings_dict(node):
            pairs += [(k.value, v) for k, v in zip(node.keys, node.values) if k is not None]
        elif isinstance(node, ast.Assign) and len(node.targets) == 1:
            pairs.append((_setting_of(node.targets[0]), node.value))
        for name, value in pairs:
            if name not in ENUMS:
                continue
            literal = _constant(value)
            for text in literal if isinstance(literal, (tuple, list, set)) else (literal,):
                if isinstance(text, str):
                    yield name, text, node.lineno


ALL_PYTHON = SCANNED + sorted(glob.glob(os.path.join(ROOT, "tests", "*.py")))


@pytest.mark.parametrize("path", ALL_PYTHON, ids=lambda p: os.path.relpath(p, ROOT))
def test_every_enum_literal_is_one_of_the_cores_choices(path):
    """A choice renamed or removed in the core fails here, where Python still spells it."""
    with open(path, encoding="utf-8") as fh:
        tree = ast.parse(fh.read(), path)
    wrong = [(n, t, line) for n, t, line in _enum_literals(tree) if t not in SPECS[n].item_names]
    if os.path.basename(path) in ("test_settings_table.py", "test_marcher.py"):
        # The tests that check an unknown choice is refused spell one on purpose.
        wrong = [w for w in wrong if w[1] not in ("no_such_choice", "nearest")]
    assert wrong == []
