"""Scenarios of tests/test_settings_table.py on the bpy wheel, in a child process (python
tests/driver_settings.py NAME ARGS...), printing one RESULT line (tests/scenario.py)."""

from __future__ import annotations

import faulthandler
import os
import sys

faulthandler.dump_traceback_later(240, exit=True)
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bpy

import firesmoke_addon
from firesmoke_addon import core


def _outcome(call):
    """The call's value, or the text of the error it raised (SystemExit's message too)."""
    try:
        return {"ok": call()}
    except (SystemExit, ValueError, TypeError, KeyError) as exc:
        return {"error": str(exc)}


def properties(texts_json):
    """Each core setting's Blender property (its RNA: default, hard range, description,
    items), what it reads back after being set to its min, max and default, whether the
    core accepts those read-back values, and what the headless --set makes of each text of
    `texts_json` ({name: [text, ...]})."""
    import json

    from firesmoke_addon.blender import cli
    from firesmoke_addon.blender.properties import FROM_BLENDER

    firesmoke_addon.register()
    props = bpy.context.scene.firesmoke
    rna_props = props.bl_rna.properties
    out = {"rna": {}, "round_trip": {}, "set": {}, "from_blender": sorted(FROM_BLENDER)}
    for name, spec in core.settings().items():
        if name not in rna_props:
            continue
        prop = rna_props[name]
        info = {"type": prop.type, "description": prop.description}
        if prop.type == "ENUM":
            info["default"] = prop.default
            info["items"] = [[item.identifier, item.description] for item in prop.enum_items]
        elif prop.type == "BOOLEAN":
            info["default"] = bool(prop.default)
        else:
            info.update(default=prop.default, hard=[prop.hard_min, prop.hard_max])
        out["rna"][name] = info
        if spec.kind in ("int", "float"):
            values = [spec.min, spec.max, spec.default]
        elif spec.kind == "bool":
            values = [True, False]
        else:
            values = list(spec.item_names)
        trips = []
        for value in values:
            setattr(props, name, value)
            back = getattr(props, name)
            trips.append({"set": value, "read": back, "core": _outcome(lambda n=name, b=back: core.check({n: b}))})
        out["round_trip"][name] = trips
    for name, texts in json.loads(texts_json).items():
        out["set"][name] = {text: _outcome(lambda n=name, t=text: cli._value(n, t)) for text in texts}
    # The settings the engine hands the core are accepted as they are.
    for name, spec in core.settings().items():
        if name in rna_props:
            setattr(props, name, spec.default)
    out["marcher_settings"] = _outcome(lambda: core.check(props.marcher_settings()) or "accepted")
    return out


if __name__ == "__main__":
    from scenario import main

    main(globals())
