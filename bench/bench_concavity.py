"""How far did a run's surfels descend into the concavities that the visual hull covers?

Every run starts on the visual hull, which spans a concavity (the chrome sphere's dimples) at
the height of its rim. For each surfel of a trained run (its ``surfels.ply``) this measures the
*gap* at the surfel: how far the hull stands above the true surface there (the surfel's signed
distance from the truth minus that from the hull, in bounding radii). It bands the surfels by
the gap and reports, per band, the opaque surfels' (opacity above 0.5) median signed distance
from the hull and from the truth, and the **descent**: how much deeper below the hull they sit
than the opaque surfels where the hull lies on the truth (the first band), as a fraction of the
band's mean gap. 0 is a run that drifts over a concavity as it drifts everywhere; 1 is a run
that reaches the true floor. Where a run folder has a ``mesh.ply``, a second table bands the
mesh's points the same way: what share of the mesh's distance from the truth (one side of the
Chamfer) each depth of concavity holds. A first table says how tight the scene's hull is
(its signed distance from the truth at points spread over it), which bounds what a run can
gain by carving; given no run folder, the bench prints that table alone. Results go to
``bench/results/<name>.{json,md}``.

    python bench/bench_concavity.py --scene gold-knot        # how tight is the knot's hull?

    python bench/bench_concavity.py --scene chrome-dimpled RUN_FOLDER [RUN_FOLDER ...]
    python bench/bench_concavity.py --scene chrome-dimpled \\
        results/runs/64px-32v-32spp-6000s-2400it-2400clay/lambda_normal-0.5/normal_edges-skip/chrome-dimpled/*

Run folders are as ``bench_clay_guidance.py`` writes them (relative paths are taken from the
current directory, then from ``bench/``); the data are that bench's, built if missing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import SCENES, Reference, build_named_scene, fmt  # noqa: E402
from common import run_folder, write_results  # noqa: E402

#: Bands of the gap (radii): where the hull lies within 1% of the radius of the truth (the
#: reference band), and three depths of concavity.
BANDS = ((-np.inf, 0.01), (0.01, 0.03), (0.03, 0.06), (0.06, np.inf))


def _band_key(lo: float, hi: float) -> list:
    """A band's bounds as the results' JSON holds them (``None`` for an open end)."""
    return [None if np.isinf(lo) else float(lo), None if np.isinf(hi) else float(hi)]


def descent_by_band(ref: Reference, centers: np.ndarray, opacities: np.ndarray,
                    bands=BANDS) -> list[dict]:
    """Per gap band: surfels, opaque share, the opaque surfels' median signed distances from
    the hull and the truth, the band's mean gap, and the descent (see the module docstring;
    ``None`` in the reference band, or where a band has no opaque surfel)."""
    centers = np.asarray(centers, dtype=np.float64)
    opaque = np.asarray(opacities).ravel() > 0.5
    from_truth = ref.signed_offsets(centers, "truth")[0]
    from_hull = ref.signed_offsets(centers, "hull")[0]
    gap = from_truth - from_hull
    rows = []
    for lo, hi in bands:
        band = (gap >= lo) & (gap < hi)
        sel = band & opaque
        row = {"band": _band_key(lo, hi),
               "surfels": int(band.sum()),
               "opaque_fraction": float(sel.sum() / band.sum()) if band.any() else None,
               "mean_gap": float(gap[band].mean()) if band.any() else None,
               "from_hull": float(np.median(from_hull[sel])) if sel.any() else None,
               "from_truth": float(np.median(from_truth[sel])) if sel.any() else None}
        rows.append(row)
    base = rows[0]["from_hull"]
    for row in rows:
        known = row is not rows[0] and None not in (base, row["from_hull"]) and row["mean_gap"]
        row["descent"] = (base - row["from_hull"]) / row["mean_gap"] if known else None
    return rows


def mesh_error_by_band(ref: Reference, points: np.ndarray, bands=BANDS) -> list[dict]:
    """Where a run's mesh is wrong, by the same bands of the gap: for ``points`` sampled
    uniformly on the mesh, per band the share of them (so of the mesh's area), their mean
    unsigned and signed distance from the truth (radii), and the band's share of the whole
    mean distance (what the band holds of the mesh's one-sided error)."""
    points = np.asarray(points, dtype=np.float64)
    from_truth = ref.signed_offsets(points, "truth")[0]
    gap = from_truth - ref.signed_offsets(points, "hull")[0]
    total = float(np.abs(from_truth).sum())
    rows = []
    for lo, hi in bands:
        band = (gap >= lo) & (gap < hi)
        rows.append({"band": _band_key(lo, hi),
                     "area_fraction": float(band.mean()),
                     "mean_error": float(np.abs(from_truth[band]).mean()) if band.any() else None,
                     "mean_signed": float(from_truth[band].mean()) if band.any() else None,
                     "error_share": float(np.abs(from_truth[band]).sum() / total) if total > 0 else None})
    return rows


def hull_tightness(ref: Reference, points: int = 100_000,
                   percentiles=(50, 75, 90, 95, 99)) -> dict:
    """How far the visual hull stands off the truth: at ``points`` spread uniformly over the
    hull, their signed distance from the truth (radii, + outside), its ``percentiles``, the
    share of the hull's area more than 0.01 radii outside (room a run could carve) and the
    mean unsigned distance (the hull's own one-sided error)."""
    import trimesh

    d = ref.signed_offsets(trimesh.sample.sample_surface(ref.hull, points, seed=0)[0], "truth")[0]
    return {"percentiles": {str(q): float(np.percentile(d, q)) for q in percentiles},
            "loose_fraction": float((d > 0.01).mean()), "mean_unsigned": float(np.abs(d).mean())}


def _label(folder: Path) -> str:
    """A run folder as the table names it: the part after ``runs/<sizes>/`` when it has one."""
    parts = folder.resolve().parts
    if "runs" in parts:
        i = len(parts) - 1 - parts[::-1].index("runs")
        return "/".join(parts[i + 2:]) or folder.name
    return str(folder)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*", help="run folders (each with a surfels.ply); none: the hull's "
                    "tightness alone")
    ap.add_argument("--scene", default="chrome-dimpled", choices=[s[0] for s in SCENES])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--views", type=int, default=32)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--samples", type=int, default=400_000, help="points sampled on each surface")
    ap.add_argument("--name", default="concavity")
    ap.add_argument("--variant", default="llvm_ad_rgb")
    args = ap.parse_args(argv)
    folders = [run_folder(ap, "run folder", r) for r in args.runs]
    if args.samples < 1000:
        ap.error("--samples must be >= 1000")

    import trimesh

    import mi_claygs
    from mi_claygs.surfels import SurfelSet

    mi_claygs.set_variant(args.variant)
    t0 = time.perf_counter()
    ref = Reference(build_named_scene(ap, args.scene, res=args.res, views=args.views, spp=args.spp),
                    samples=args.samples)
    hull = hull_tightness(ref, max(args.samples // 4, 1000))
    runs, meshes = {}, {}
    for f in folders:
        s = SurfelSet.load_ply(f / "surfels.ply")
        runs[str(f)] = descent_by_band(ref, np.asarray(s.centers), np.asarray(s.opacities))
        if (f / "mesh.ply").is_file():
            mesh = trimesh.load(f / "mesh.ply", force="mesh")
            meshes[str(f)] = mesh_error_by_band(ref, trimesh.sample.sample_surface(mesh, args.samples // 4,
                                                                                    seed=0)[0])
    wall = time.perf_counter() - t0
    names = ["hull within 0.01 of the truth" if np.isinf(lo) else f"gap {lo:.2f}–{hi:.2f}"
             if np.isfinite(hi) else f"gap ≥ {lo:.2f}" for lo, hi in BANDS]
    qs = hull["percentiles"]
    lines = [f"# Descent into the hull's concavities, {args.scene}", "",
             "The visual hull against the truth: its signed distance from the truth (radii, + "
             "outside) at points spread over it, by percentile; the share of its area more than "
             "0.01 outside (room to carve); its mean distance.", "",
             "| " + " | ".join(f"p{q}" for q in qs) + " | > 0.01 outside | mean |",
             "|" + "---|" * (len(qs) + 2),
             "| " + " | ".join(f"{v:+.4f}" for v in qs.values())
             + f" | {hull['loose_fraction']:.1%} | {hull['mean_unsigned']:.4f} |", ""]
    if not runs:
        write_results(args.name, "\n".join(lines) + "\n", {"args": vars(args), "hull": hull}, wall)
        return
    lines += [
             "Per band of the gap (how far the hull stands above the truth at the surfel, radii): "
             "surfels, opaque share, the opaque surfels' median signed distance from the hull / "
             "from the truth, and the descent (0: as deep as where the hull is right; 1: the "
             "true floor).", "",
             "| run | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for run, rows in runs.items():
        cells = [f"{r['surfels']}, {fmt(r['opaque_fraction'], '.2f')}, "
                 f"{fmt(r['from_hull'], '+.4f')} / {fmt(r['from_truth'], '+.4f')}"
                 + ("" if r["descent"] is None else f", **{r['descent']:.2f}**") for r in rows]
        lines.append(f"| {_label(Path(run))} | " + " | ".join(cells) + " |")
    if meshes:
        lines += ["", "Where each run's mesh (`mesh.ply`) is wrong, by the same bands (at the mesh's "
                  "points): share of its area, mean distance from the truth (signed), and the band's "
                  "share of the mesh's mean distance.", "",
                  "| run | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for run, rows in meshes.items():
            cells = [f"{r['area_fraction']:.2f}, {fmt(r['mean_error'], '.4f')} "
                     f"({fmt(r['mean_signed'], '+.4f')}), **{fmt(r['error_share'], '.0%')}**" for r in rows]
            lines.append(f"| {_label(Path(run))} | " + " | ".join(cells) + " |")
    write_results(args.name, "\n".join(lines) + "\n",
                  {"args": vars(args), "hull": hull, "runs": runs, "meshes": meshes}, wall)


if __name__ == "__main__":
    main()
