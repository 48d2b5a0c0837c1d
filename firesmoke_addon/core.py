"""What the native core declares, read from it once: its render settings (name, kind,
default, range, unit, description, enum items with their own descriptions), its output
layers, and the fields of the rows of fire lights and lamps it reads.

The core holds the one table (native/src/fs_settings.c); everything in Python derives
from this module: marcher.py's defaults and checks, scene.py's rows, the Blender
properties (blender/properties.py), the headless command's --set (blender/cli.py) and
docs/settings.md (docs/make_settings_table.py).

The compiled module is imported here, once, with a plain import, and every caller of the
core takes it from here (`from ..core import _core`: render/marcher.py, render/planner.py),
so a missing build is one clear error. The FDS readers (fds/) do not import this module and
work without it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

try:
    from firesmoke_native import _core
except ImportError as exc:
    raise ImportError(
        "the firesmoke native core is not installed: run `make test` or `make demo` once "
        "(they build native/ into the venv)"
    ) from exc

BOOL_WORDS = {"1": True, "true": True, "yes": True, "on": True, "0": False, "false": False, "no": False, "off": False}


@dataclass(frozen=True)
class Item:
    """One choice of an enum setting (or of a row field holding one, the lamp's type)."""

    name: str
    value: int  # what the core stores; several names may share one (closest, strongest)
    description: str


@dataclass(frozen=True)
class Setting:
    """One row of the core's settings table. kind: 'int', 'float', 'bool', 'enum' or
    'vec3'; min and max (inclusive; each component of a vec3) are None for bool and enum."""

    name: str
    kind: str
    default: object
    min: float | int | None
    max: float | int | None
    unit: str
    description: str
    items: tuple[Item, ...] = ()

    @property
    def item_names(self) -> tuple[str, ...]:
        return tuple(item.name for item in self.items)

    def from_text(self, text: str):
        """A value of this setting's kind from text (a command line's): true/false, an
        integer, a number, an item's name, or three numbers X,Y,Z. ValueError says what
        was expected; the range is checked by check()."""
        text = text.strip()
        if self.kind == "bool":
            if text.lower() not in BOOL_WORDS:
                raise ValueError("expected true or false")
            return BOOL_WORDS[text.lower()]
        if self.kind == "enum":
            return text
        expected = {"int": "an integer", "float": "a float", "vec3": "three numbers X,Y,Z"}[self.kind]
        try:
            if self.kind == "int":
                return int(text)
            if self.kind == "float":
                return float(text)
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise ValueError(f"expected {expected}") from None
        if len(values) != 3:
            raise ValueError(f"expected {expected}")
        return values


@dataclass(frozen=True)
class Field:
    """One field of a row the core reads: floats offset .. offset + width."""

    name: str
    offset: int
    width: int
    unit: str
    description: str
    items: tuple[Item, ...] = ()

    @property
    def columns(self) -> slice:
        return slice(self.offset, self.offset + self.width)

    def value_of(self, name: str) -> int:
        """The value stored for an item's name (the lamp type's)."""
        for item in self.items:
            if item.name == name:
                return item.value
        raise ValueError(f"{self.name} {name!r} is not one of {', '.join(i.name for i in self.items)}")


def _items(rows) -> tuple[Item, ...]:
    return tuple(Item(r["name"], r["value"], r["description"]) for r in rows)


@functools.cache
def settings() -> dict[str, Setting]:
    """The core's settings by name, in the table's order."""
    return {
        row["name"]: Setting(
            row["name"],
            row["kind"],
            row["default"],
            row["min"],
            row["max"],
            row["unit"],
            row["description"],
            _items(row["items"]),
        )
        for row in _core.settings()
    }


def defaults() -> dict:
    """Every setting at its default (a new dict each call)."""
    return {name: spec.default for name, spec in settings().items()}


def check(values: dict) -> None:
    """Raise what the core would for these settings (KeyError for an unknown name,
    TypeError for a wrong kind, ValueError outside the range or the items); else None."""
    _core.check_settings(values)


@dataclass(frozen=True)
class Layer:
    """One output layer of the core: width x height x 4 floats (RGBA, or a value in RGB)."""

    name: str
    unit: str
    description: str


@functools.cache
def layers() -> tuple[str, ...]:
    """The output layers' names, in the order the core numbers them."""
    return tuple(_core.layers())


@functools.cache
def layer_table() -> tuple[Layer, ...]:
    """The output layers with their units and descriptions, in the core's order."""
    return tuple(Layer(r["name"], r["unit"], r["description"]) for r in _core.layer_table())


def _fields(rows) -> dict[str, Field]:
    return {
        r["name"]: Field(r["name"], r["offset"], r["width"], r["unit"], r["description"], _items(r["items"]))
        for r in rows
    }


@functools.cache
def light_fields() -> dict[str, Field]:
    """The fields of a fire-light row (position, rgb, radius), by name."""
    return _fields(_core.light_fields())


@functools.cache
def lamp_fields() -> dict[str, Field]:
    """The fields of a lamp row (type, position, direction, rgb, cos_outer, cos_inner), by name."""
    return _fields(_core.lamp_fields())


def row_floats(fields: dict[str, Field]) -> int:
    """Floats in a row of these fields."""
    return max(f.offset + f.width for f in fields.values())
