"""The case summary behind `python -m firesmoke_addon.fds info`: what was read, from where."""

from __future__ import annotations

import numpy as np

from .case import FIELDS, FdsCase

PEAK_NAMES = {key: field for key, (field, _, _) in FIELDS.items()}


def timeline(case: FdsCase, source: str = "auto") -> np.ndarray:
    """The frame times an export walks: those of the soot density's source, else of the
    first quantity the case has."""
    for key in ("soot_density", *FIELDS):
        times = case.times(key, source)
        if len(times):
            return times
    return np.zeros(0)


# Peaks read at most this many frames per quantity (evenly spaced, both ends included):
# `info` on a 20,000-frame Smoke3D series took 57 s reading every one.
PEAK_FRAMES = 64


def summarise(case: FdsCase, source: str = "auto", peaks: bool = True) -> dict:
    """A JSON-ready description of the case (keys documented in docs/importer.md)."""
    meshes = [{"id": m.id, "number": m.number, "ijk": list(m.ijk), "bounds": [round(v, 6) for v in m.bounds_m],
               "uniform": bool(m.uniform)} for m in case.meshes]
    quantities = {}
    warnings = list(case.warnings)
    for key in FIELDS:
        if case.available(key, source):
            srcs = [case.source(key, m.number, source) for m in case.meshes]
            kinds = sorted({s.kind for s in srcs})
            quantities[key] = {
                "source": kinds[0] if len(kinds) == 1 else "+".join(kinds),
                "files": sorted({p for s in srcs for p in s.paths}),
                "times": [round(float(t), 4) for t in srcs[0].times_s],
                "complete_frames": int(min(s.complete_frames for s in srcs)),
                "truncated": bool(any(s.truncated for s in srcs)),
            }
            continue
        rule = case.derivation(key, source)
        if rule:
            base = "soot_density" if key == "extinction" else "extinction" if key == "soot_density" else "temperature"
            times = case.times(base, source)
            quantities[key] = {"source": "derived", "rule": rule, "times": [round(float(t), 4) for t in times],
                               "complete_frames": len(times), "truncated": False}
            warnings.append(f"{key}: not in the case, derived as {rule}")
        else:
            quantities[key] = {"source": None, "times": [], "complete_frames": 0, "truncated": False}
            warnings.append(f"{key}: not in the case and no rule derives it; left out")
    result = {
        "fds_version": case.fds_version,
        "chid": case.chid,
        "smv": case.path,
        "meshes": meshes,
        "global_grid": {"min_corner_m": list(case.global_grid().min_corner_m),
                        "spacing_m": list(case.global_grid().spacing_m),
                        "shape": list(case.global_grid().shape)},
        "mass_extinction_m2_kg": case.mass_extinction_m2_kg,
        "hrrpuv_cut_kw_m3": case.index.hrrpuv_cut_kw_m3,
        "albedo": case.index.albedo,
        "quantities": quantities,
        "warnings": warnings,
    }
    if peaks:
        result["peaks"] = peak_values(case, quantities, source)
    return result


def peak_values(case: FdsCase, quantities: dict, source: str = "auto", max_frames: int = PEAK_FRAMES) -> dict:
    """Largest value of each quantity over gas cells and its source's complete frames: every
    frame up to `max_frames`, else that many evenly spaced (the first and last among them)."""
    out = {}
    for key, info in quantities.items():
        if not info["times"]:
            out[PEAK_NAMES[key]] = None
            continue
        peak = -np.inf
        times = info["times"]
        if len(times) > max_frames:
            times = [times[i] for i in np.unique(np.linspace(0, len(times) - 1, max_frames).round().astype(int))]
        for t in times:
            value = case.read_sparse(t, [key], source=source).peak(PEAK_NAMES[key])
            if value is not None:
                peak = max(peak, value)
        out[PEAK_NAMES[key]] = None if not np.isfinite(peak) else peak
    return out


def format_text(summary: dict) -> str:
    lines = [f"{summary['chid']}  ({summary['fds_version']})", f"  index: {summary['smv']}", "  meshes:"]
    for m in summary["meshes"]:
        b = m["bounds"]
        lines.append(f"    {m['number']}: {m['id']}  {m['ijk'][0]}x{m['ijk'][1]}x{m['ijk'][2]} cells  "
                     f"x {b[0]:g}..{b[1]:g}  y {b[2]:g}..{b[3]:g}  z {b[4]:g}..{b[5]:g} m  "
                     f"{'uniform' if m['uniform'] else 'stretched'}")
    g = summary["global_grid"]
    lines.append(f"  global grid: {'x'.join(map(str, g['shape']))} cells of "
                 f"{' x '.join(f'{d:.4g}' for d in g['spacing_m'])} m")
    lines.append("  quantities:")
    for key, q in summary["quantities"].items():
        times = q["times"]
        span = f"{len(times)} frames, t = {times[0]:g}..{times[-1]:g} s" if times else "no frames"
        cut = "  (file cut: FDS still writing?)" if q["truncated"] else ""
        src = q["source"] if q["source"] != "derived" else f"derived: {q['rule']}"
        lines.append(f"    {key:13s} {src!s:10s} {span}{cut}")
    if "peaks" in summary:
        longest = max((len(q["times"]) for q in summary["quantities"].values()), default=0)
        lines.append("  peaks over gas cells, " + ("all frames:" if longest <= PEAK_FRAMES else
                                                   f"{PEAK_FRAMES} frames spread over each series:"))
        for name, v in summary["peaks"].items():
            lines.append(f"    {name:17s} {'-' if v is None else f'{v:.4g}'}")
    if summary["warnings"]:
        lines.append("  warnings:")
        lines.extend(f"    - {w}" for w in summary["warnings"])
    return "\n".join(lines)


def frame_time_warnings(case: FdsCase, frame, source: str = "auto") -> list[str]:
    """What a frame mixes or stretches in time: a quantity whose data lie more than half
    its output interval from the frame's time (another quantity's file was cut short, or
    the time is past the run), or a time outside a quantity's data (clamped to its ends)."""
    out = []
    t = frame.time_s
    for key, used in sorted(frame.source_times_s.items()):
        times = case.times(key, source)
        if not len(times) or not used:
            continue
        interval = float(np.median(np.diff(times))) if len(times) > 1 else float("inf")
        label = FIELDS[key][0]
        if t < times[0] - 0.5 * interval or t > times[-1] + 0.5 * interval:
            out.append(f"{label}: {t:g} s is outside its data ({times[0]:g}..{times[-1]:g} s); the frame at "
                       f"{', '.join(f'{u:g}' for u in used)} s is used")
        elif max(abs(u - t) for u in used) > 0.5 * interval + 1e-9:
            out.append(f"{label}: data from {', '.join(f'{u:g}' for u in used)} s used for {t:g} s, more than half "
                       f"its output interval ({interval:g} s) apart")
    return out


def strict_json(value):
    """`value` with every non-finite float made None, so json.dumps writes strict JSON."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value
