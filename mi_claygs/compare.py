"""Comparing methods over scenes and seeds: ``mi-claygs-compare NAME=ROOT[,ROOT...] ...``.

Each ``NAME=ROOT,...`` is one method (a configuration) and its runs: every ``ROOT`` is a run
folder (with ``metrics.json``) or a batch folder of them (``mi-claygs-optimize D1 D2 ... --out
ROOT``), typically one per seed. The runs are matched by scene (the run folder's name, as a
batch names it after its dataset) and by seed (``[run] seed`` of each run's ``config.toml``).
The Markdown report holds, per scene:

* each method's metrics as the mean over its seeds +- half their range, and its wall time;
* the floor every method must beat (``hull_*`` of ``metrics.json``: the visual hull of the
  full-resolution masks, raw and smoothed; docs/protocol.md);
* with ``--baseline NAME``, each other method's change against the baseline, seed by seed
  (the same seed of both) and their mean;
* the true mesh's own faces, flat-shaded, scored as a mesh (``truth_facets_normal_mae_deg``):
  what an exact geometry scores against smooth-shaded true normals;
* how many seeds beat the floor: each metric against the better of the two hulls.

It reads only what the runs wrote, so it compares runs made by any version of the package.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from .evaluate import FACET_KEY

#: Metrics of ``metrics.json`` the report shows by default, and how each prints.
DEFAULT_METRICS = ("chamfer", "mesh_normal_mae_deg", "normal_mae_deg", "psnr")
#: Metrics where a larger value is better (every other one: smaller is better).
HIGHER_BETTER = frozenset({"psnr", "ssim"})
#: Short column titles.
TITLES = {"chamfer": "Chamfer", "mesh_normal_mae_deg": "mesh normal", "normal_mae_deg": "rendered normal",
          "psnr": "PSNR", "ssim": "SSIM", "wall_seconds": "wall"}
#: The floor a metric must beat: (the raw hull's key, the smoothed hull's key); the better of the
#: two is the floor.
FLOORS = {"chamfer": ("hull_chamfer", "hull_smooth_chamfer"),
          "mesh_normal_mae_deg": ("hull_normal_mae_deg", "hull_smooth_normal_mae_deg")}


class CompareError(ValueError):
    """A bad argument or run folder; the message names it and the fix."""


@dataclass
class Run:
    """One run's metrics: its scene, seed and ``metrics.json``."""

    scene: str
    seed: int
    path: Path
    metrics: dict[str, Any]


@dataclass
class Method:
    """A method's runs, by (scene, seed)."""

    name: str
    runs: dict[tuple[str, int], Run] = field(default_factory=dict)

    def seeds(self, scene: str) -> list[int]:
        return sorted(s for sc, s in self.runs if sc == scene)

    def values(self, scene: str, metric: str) -> list[float]:
        return [v for s in self.seeds(scene) if (v := _number(self.runs[scene, s].metrics.get(metric))) is not None]


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def read_run(folder: Path) -> Run:
    """The run in ``folder`` (``metrics.json`` and ``config.toml``)."""
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError) as e:
        raise CompareError(f"{folder}/metrics.json cannot be read ({e}); evaluate the run first "
                           f"(mi-claygs-evaluate {folder} DATASET)") from None
    seed = 0
    config = folder / "config.toml"
    if config.is_file():
        try:
            seed = int(tomllib.loads(config.read_text()).get("run", {}).get("seed", 0))
        except (tomllib.TOMLDecodeError, TypeError, ValueError) as e:
            raise CompareError(f"{config} is not a run's configuration ({e})") from None
    return Run(folder.name, seed, folder, metrics)


def read_root(root: str | os.PathLike) -> list[Run]:
    """The runs of ``root``: a run folder, or a batch folder of run folders."""
    root = Path(root)
    if not root.is_dir():
        raise CompareError(f"{str(root)!r} is not a folder; give a run folder or a batch folder "
                           f"(mi-claygs-optimize ... --out FOLDER)")
    if (root / "metrics.json").is_file():
        return [read_run(root)]
    runs = [read_run(p) for p in sorted(root.iterdir()) if (p / "metrics.json").is_file()]
    if not runs:
        raise CompareError(f"{str(root)!r} holds no run (no metrics.json in it or in its sub-folders)")
    return runs


def parse_method(spec: str) -> Method:
    """A method from ``NAME=ROOT[,ROOT...]``."""
    name, sep, roots = spec.partition("=")
    if not sep or not name.strip() or not roots.strip():
        raise CompareError(f"{spec!r}: expected NAME=ROOT[,ROOT...] (e.g. default=out/s0,out/s1)")
    method = Method(name.strip())
    for root in (r for r in roots.split(",") if r.strip()):
        for run in read_root(root.strip()):
            key = (run.scene, run.seed)
            if key in method.runs:
                raise CompareError(f"method {method.name!r}: scene {run.scene!r} with seed {run.seed} is "
                                   f"given twice ({method.runs[key].path} and {run.path}); give each "
                                   f"seed's runs once")
            method.runs[key] = run
    return method


# ------------------------------------------------------------------ formatting

def _fmt(metric: str, v: float, *, unit: bool = True) -> str:
    if "chamfer" in metric:
        return f"{v:.5f}"
    if metric.endswith("_deg"):
        return f"{v:.2f}" + ("°" if unit else "")
    if metric == "psnr":
        return f"{v:.2f}" + (" dB" if unit else "")
    if metric.endswith("seconds"):
        return f"{v:.0f}" + (" s" if unit else "")
    return f"{v:.4g}"


def mean_spread(metric: str, values: Sequence[float]) -> str:
    """``mean ± half the range`` (the mean alone for one value, a dash for none)."""
    if not values:
        return "—"
    m = sum(values) / len(values)
    if len(values) == 1:
        return _fmt(metric, m)
    return f"{_fmt(metric, m)} ± {_fmt(metric, (max(values) - min(values)) / 2, unit=False)}"


def change(metric: str, value: float, base: float) -> float:
    """The relative change of ``value`` against ``base``, negative where it is better."""
    rel = value / base - 1.0 if base else math.inf
    return -rel if metric in HIGHER_BETTER else rel


def _scenes(methods: Sequence[Method]) -> list[str]:
    return sorted({sc for m in methods for sc, _ in m.runs})


def _floor(methods: Sequence[Method], scene: str, key: str) -> float | None:
    for m in methods:
        for s in m.seeds(scene):
            if (v := _number(m.runs[scene, s].metrics.get(key))) is not None:
                return v
    return None


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _table(head: Sequence[str], rows: list[str]) -> list[str]:
    return [_row(head), "|" + "---|" * len(head), *rows]


def _means(methods: Sequence[Method], scenes: Sequence[str], metrics: Sequence[str]) -> list[str]:
    """Each method's mean ± half the range per scene, and the scene's floor."""
    rows = []
    for sc in scenes:
        for m in methods:
            if seeds := m.seeds(sc):
                rows.append(_row([sc, m.name, ", ".join(map(str, seeds)),
                                  *(mean_spread(k, m.values(sc, k)) for k in metrics),
                                  mean_spread("wall_seconds", m.values(sc, "wall_seconds"))]))
        floor = []
        for k in metrics:
            if k in FLOORS:
                raw, smooth = (_floor(methods, sc, key) for key in FLOORS[k])
                floor.append("; ".join(_fmt(k, v) if v is not None else "—" for v in (raw, smooth)))
            else:
                floor.append("")
        if any(floor):
            rows.append(_row([sc, "floor: hull; smoothed", "", *floor, ""]))
        facets = _floor(methods, sc, FACET_KEY)
        if facets is not None and "mesh_normal_mae_deg" in metrics:
            rows.append(_row([sc, "true mesh, flat-shaded", "", *(
                _fmt(k, facets) if k == "mesh_normal_mae_deg" else "" for k in metrics), ""]))
    return _table(["scene", "method", "seeds", *(TITLES.get(k, k) for k in metrics), "wall"], rows)


def _changes(methods: Sequence[Method], base: Method, scenes: Sequence[str],
             metrics: Sequence[str]) -> list[str]:
    """Each other method's change against ``base``, seed by seed (the seeds both have) and mean."""
    rows = []
    for sc in scenes:
        for m in methods:
            common = [s for s in m.seeds(sc) if (sc, s) in base.runs]
            if m is base or not common:
                continue
            cells = [sc, f"{m.name} (seeds {', '.join(map(str, common))})"]
            for k in metrics:
                ch = [change(k, a, b) for s in common
                      if (a := _number(m.runs[sc, s].metrics.get(k))) is not None
                      and (b := _number(base.runs[sc, s].metrics.get(k))) is not None]
                cells.append("—" if not ch else
                             ", ".join(f"{100 * c:+.1f}%" for c in ch)
                             + (f" (mean {100 * sum(ch) / len(ch):+.1f}%)" if len(ch) > 1 else ""))
            rows.append(_row(cells))
    return _table(["scene", "method", *(TITLES.get(k, k) for k in metrics)], rows)


def _beats_floor(methods: Sequence[Method], scenes: Sequence[str]) -> list[str]:
    """How many seeds of each method beat each metric's floor."""
    rows = []
    for sc in scenes:
        for m in methods:
            if not m.seeds(sc):
                continue
            cells = [sc, m.name]
            for k, keys in FLOORS.items():
                floors = [f for key in keys if (f := _floor(methods, sc, key)) is not None]
                vals = m.values(sc, k)
                cells.append("—" if not floors or not vals else
                             f"{sum(v < min(floors) for v in vals)} of {len(vals)}")
            rows.append(_row(cells))
    return _table(["scene", "method", "Chamfer", "mesh normal"], rows)


def report(methods: Sequence[Method], *, baseline: str | None = None,
           metrics: Sequence[str] = DEFAULT_METRICS) -> str:
    """The Markdown report (see the module docstring)."""
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise CompareError(f"method names repeat ({', '.join(names)}); give each a name of its own")
    if baseline is not None and baseline not in names:
        raise CompareError(f"--baseline {baseline!r} is not one of the methods ({', '.join(names)})")
    scenes = _scenes(methods)
    lines = ["Mean ± half the range over the seeds; the floor is the visual hull of the "
             "full-resolution masks (raw; smoothed).", "", *_means(methods, scenes, metrics)]
    if baseline is not None:
        base = next(m for m in methods if m.name == baseline)
        lines += ["", f"Change against {baseline} (same seed; negative is better), per seed and mean:", "",
                  *_changes(methods, base, scenes, metrics)]
    lines += ["", "Seeds that beat the floor (each metric: the better of the two hulls):", "",
              *_beats_floor(methods, scenes)]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    from .cli import Parser, add_quiet, fail, prog

    parser = Parser(
        prog=prog("compare"),
        description="Compare methods over scenes and seeds from their runs' metrics.json: a Markdown "
                    "table of means and spreads, each method's change against a baseline, and how "
                    "many seeds beat the visual-hull floor.")
    parser.add_argument("methods", nargs="+", metavar="NAME=ROOT[,ROOT...]",
                        help="a method and its run or batch folders (typically one per seed)")
    parser.add_argument("--baseline", metavar="NAME", help="the method the others are compared with")
    parser.add_argument("--metrics", metavar="KEYS",
                        help=f"metrics.json keys to show, comma-separated (default: those of "
                             f"{','.join(DEFAULT_METRICS)} that the runs hold)")
    parser.add_argument("--out", metavar="FILE", help="also write the report to this Markdown file")
    add_quiet(parser, "print nothing but errors (--out is still written)")
    args = parser.parse_args(argv)
    try:
        methods = [parse_method(s) for s in args.methods]
        known = sorted({k for m in methods for r in m.runs.values() for k, v in r.metrics.items()
                        if _number(v) is not None})
        if args.metrics is None:
            metrics = [k for k in DEFAULT_METRICS if k in known]
        else:
            metrics = [k.strip() for k in args.metrics.split(",") if k.strip()]
            if not metrics:
                raise CompareError("--metrics is empty; give metrics.json keys such as chamfer,psnr")
        unknown = [k for k in metrics if k not in known]
        if unknown:
            raise CompareError(f"--metrics: {', '.join(unknown)} is a number in no run's metrics.json "
                               f"(they hold: {', '.join(known)})")
        text = report(methods, baseline=args.baseline, metrics=metrics)
    except CompareError as e:
        fail(parser.prog, str(e))
    if not args.quiet:
        print(text, end="")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
