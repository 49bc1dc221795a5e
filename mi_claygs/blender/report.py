"""``report.md``: the validation's numbers as tables a person reads, with the pictures."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

#: How each compared pair is named in the tables.
PAIRS = {"mitsuba_vs_blender": "Mitsuba vs Blender",
         "noise_floor": "noise floor (Blender vs Blender, other seed)",
         "mitsuba_noise_floor": "Mitsuba vs Mitsuba, other seed",
         "expected": "expected if only noise differs",
         "principled_clay_vs_blender": "Mitsuba principled clay (Burley) vs Blender",
         "blender_vs_ground_truth": "Blender vs ground truth",
         "mitsuba_vs_ground_truth": "Mitsuba vs ground truth",
         "claygs_vs_ground_truth": "the run's own render (claygs) vs ground truth"}


def _fmt(d: dict[str, float] | None, key: str) -> str:
    if not d or key not in d:
        return ""
    v = d[key]
    return "inf" if v == float("inf") else f"{v:.4g}" if key != "psnr" else f"{v:.2f}"


#: Normals and depth are at the noise floor when their mean difference is at most this many
#: times Mitsuba's against itself with another seed.
NOISE_MARGIN = 1.25
#: Geometry channels agree when their mean difference is below these (degrees; scene units).
GEOMETRY_TOLERANCE = {"normal": ("mean_angle_deg", 1.0, "°"), "depth": ("mean_abs", 0.01, "")}


def verdict(entry: dict[str, Any], channel: str = "rgb", margin_db: float = 1.5) -> str:
    """For colour channels: 'at the noise floor' when Mitsuba vs Blender is within ``margin_db``
    of what noise alone gives (``expected``: both renderers' floors combined; else Blender's
    floor). For normals and depth: whether the mean difference is below
    :data:`GEOMETRY_TOLERANCE`, or within :data:`NOISE_MARGIN` of Mitsuba's own (a pixel's
    normal is an average over its footprint: noisy on a rough mesh)."""
    a = entry.get("mitsuba_vs_blender")
    if not a:
        return ""
    if channel in GEOMETRY_TOLERANCE:
        key, tol, unit = GEOMETRY_TOLERANCE[channel]
        v = a.get(key)
        if v is None:
            return ""
        floor = (entry.get("mitsuba_noise_floor") or {}).get(key)
        if v < tol:
            return f"agrees (mean {v:.3g}{unit} < {tol:g}{unit})"
        if floor is not None and v <= NOISE_MARGIN * floor:
            return f"at the noise floor (mean {v:.3g}{unit}; Mitsuba vs itself {floor:.3g}{unit})"
        return f"differs: mean {v:.3g}{unit} >= {tol:g}{unit}"
    b = entry.get("expected") or entry.get("noise_floor")
    if not b:
        return ""
    gap = b["psnr"] - a["psnr"]
    return ("at the noise floor" if gap <= margin_db
            else f"{gap:.1f} dB below the noise floor: a real difference")


def write_markdown(path: str | os.PathLike, report: dict[str, Any]) -> Path:
    """Writes ``report.md`` for a report dictionary (``validation.validate``'s)."""
    path = Path(path)
    s, sc = report["settings"], report["scene"]
    lines = [f"# Blender vs Mitsuba: {Path(sc['source']).name or sc['source']}", "",
             f"Scene `{sc['source']}` ({sc['kind']}); Blender {report['blender']['version']} "
             f"(Cycles, CPU) against Mitsuba `path` (max_depth {sc['max_depth']}); "
             f"{s['views']} views at {s['width']}x{s['height']}, {s['spp']} spp each; "
             f"Cycles {report['seconds']['cycles']:.1f} s, Mitsuba {report['seconds']['mitsuba']:.1f} s.",
             "", "Objects: " + "; ".join(f"{o['name']}: {o['material']}" for o in sc["objects"]), "",
             "PSNR in dB (sRGB of premultiplied colour; normals as (n+1)/2; depth over its range), "
             "SSIM, mean normal angle in degrees, mean depth difference in scene units. The noise "
             "floor compares two Cycles renders with different seeds (and two Mitsuba renders); "
             "'expected' is what the two renderers reach against each other if only their noise "
             "differs. Normals and depth are judged by their mean difference, against Mitsuba's "
             "own with another seed (a pixel's normal is an average over its footprint).", "", "## Summary (mean over views)", "",
             "| channel | pair | PSNR | SSIM | angle ° | depth | |", "|---|---|---|---|---|---|---|"]
    for ch, entry in report["summary"].items():
        first = True
        for key, name in PAIRS.items():
            if key not in entry:
                continue
            d = entry[key]
            lines.append(f"| {ch if first else ''} | {name} | {_fmt(d, 'psnr')} | {_fmt(d, 'ssim')} "
                         f"| {_fmt(d, 'mean_angle_deg')} | {_fmt(d, 'mean_abs')} | "
                         f"{verdict(entry, ch) if key == 'mitsuba_vs_blender' else ''} |")
            first = False
    lines += ["", "## Views", ""]
    for v in report["views"]:
        cells = [f"{ch}: {_fmt(c['mitsuba_vs_blender'], 'psnr')} dB"
                 + (f" (floor {_fmt(c['noise_floor'], 'psnr')})" if c.get("noise_floor") else "")
                 for ch, c in v["channels"].items()]
        lines += [f"### View {v['view']}", "", "; ".join(cells), "",
                  f"![view {v['view']}: Blender, Mitsuba, difference]({v['picture']})", ""]
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path
