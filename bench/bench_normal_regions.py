"""Where a reconstruction's normals are lost: its normal error split by image region.

For each run folder (``OUT/<scene>`` of ``mi-claygs-optimize``, with ``mesh.ply`` and the test
views' normal renders) and its dataset (``metrics.json``'s ``dataset``), every test view with
true normals and depth is split into four regions of its true mask:

- ``band``: within ``--band`` pixels of the outer silhouette (the mask's edge);
- ``edges``: within ``--band`` pixels of a depth discontinuity inside the mask (a limb in front
  of the body: an inner silhouette);
- ``detail``: the rest where the true normal turns by more than ``--detail`` degrees from its
  Gaussian-blurred neighbourhood (sigma ``--sigma`` pixels): creases, small features;
- ``smooth``: everything else.

Per region: its share of the mask's pixels and the mean normal angle of the run's mesh
(``mesh``), of its surfels' rendered normals (``rendered``), and of the visual-hull floor
(``hull``, ``hull_smooth``; built once per dataset as the evaluator builds them), and each
region's part of the whole mean (share x mean: the parts add up to the image's MAE).
Also the true mesh seen through the same mesh renderer (``truth``: what the evaluator's
rendering of a perfect mesh costs), and the true mesh's depth fused as the run's mesh was
(``truth_fused``: what the fusion alone costs), and the same refined onto surfels sampled on the
true mesh, as many as the run's (``truth_surfels``: what the whole extraction, the refinement onto
the surfels' planes included, leaves of a perfect surfel model). A Markdown table goes to stdout
and ``--out``.

    python bench/bench_normal_regions.py runs/dev/default-s0 [more run roots] --out F.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REGIONS = ("band", "edges", "detail", "smooth")


def region_masks(mask: np.ndarray, normals: np.ndarray, depth: np.ndarray, *, band: float,
                 detail_deg: float, sigma: float, depth_jump: float = 0.03) -> dict[str, np.ndarray]:
    """The four disjoint regions of one view's true ``mask`` (``[H, W]`` bool), from its true
    ``normals`` (``[H, W, 3]``) and ray ``depth`` (``[H, W]``)."""
    import cv2

    inside = mask.astype(np.uint8)
    to_edge = cv2.distanceTransform(inside, cv2.DIST_L2, 3)
    outer = mask & (to_edge <= band)
    d = np.where(mask, depth, 0.0).astype(np.float32)
    jump = np.zeros_like(mask)
    for axis in (0, 1):
        a, b = (d[1:], d[:-1]) if axis == 0 else (d[:, 1:], d[:, :-1])
        both = ((a > 0) & (b > 0))
        rel = np.abs(a - b) / np.maximum(np.minimum(a, b), 1e-6)
        j = both & (rel > depth_jump)
        if axis == 0:
            jump[1:] |= j
            jump[:-1] |= j
        else:
            jump[:, 1:] |= j
            jump[:, :-1] |= j
    to_jump = cv2.distanceTransform((~jump).astype(np.uint8), cv2.DIST_L2, 3)
    edges = mask & ~outer & (to_jump <= band)
    n = np.where(mask[..., None], normals, 0.0).astype(np.float32)
    blur = cv2.GaussianBlur(n, (0, 0), sigma)
    cos = np.sum(n * blur, -1) / np.maximum(np.linalg.norm(n, axis=-1) * np.linalg.norm(blur, axis=-1), 1e-9)
    turn = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    detail = mask & ~outer & ~edges & (turn > detail_deg)
    smooth = mask & ~outer & ~edges & ~detail
    return {"band": outer, "edges": edges, "detail": detail, "smooth": smooth}


def truth_trainer(run: Path, dataset):
    """A Trainer of the run's ``config.toml`` on ``dataset`` for the true mesh's fusions: its
    training views' cameras, grid and fusion settings are all they take."""
    from mi_claygs.train import Trainer
    from mi_claygs.train.config_io import load_toml

    config = load_toml(run / "config.toml")
    config.data.clay, config.model.init_carve = "none", 0.0   # the views' cameras are all it needs
    return Trainer(config, dataset, progress=False)


def scene_table(run: Path, args, cache: dict) -> list[dict]:
    """Rows (one per source, each with every region) for one run folder. ``cache`` keeps what a
    dataset gives (its views, regions, hulls and truth) and, per dataset and run configuration,
    the fused truth; each row's ``key`` names what it belongs to (a dataset, a dataset and
    configuration, or the run), so a table prints the shared rows once."""
    import trimesh

    from mi_claygs.data import load_dataset
    from mi_claygs.evaluate import normal_render_path
    from mi_claygs.geometry.hull import floor_meshes, mesh_normal_maps
    from mi_claygs.imageio import read_image
    from mi_claygs.metrics import normal_angles_deg

    metrics = json.loads((run / "metrics.json").read_text())
    root = metrics.get("dataset")
    if not root or not Path(root).is_dir() or not (run / "mesh.ply").is_file():
        sys.exit(f"bench_normal_regions: {run} needs its mesh.ply and its dataset folder "
                 f"(metrics.json's 'dataset': {root!r}); pass a finished run of this machine")
    if root not in cache:
        ds = load_dataset(root)
        keep = [i for i, v in enumerate(ds.test) if v.normals() is not None and v.depth() is not None]
        views = [ds.test[i] for i in keep]
        cams = [v.camera for v in views]
        gts = [v.normals() for v in views]
        regions = [region_masks(v.mask() > 0.5, n, v.depth(), band=args.band, detail_deg=args.detail,
                                sigma=args.sigma) for v, n in zip(views, gts)]
        maps = {name: mesh_normal_maps(m, cams) for name, m in floor_meshes(ds).items()}
        if ds.mesh_path is not None:
            maps["truth"] = mesh_normal_maps(trimesh.load(ds.mesh_path, force="mesh"), cams)
        cache[root] = (ds, keep, views, gts, regions, maps)
    ds, keep, views, gts, regions, floor = cache[root]
    sources = {name: (root, imgs) for name, imgs in floor.items()}
    setup = (root, (run / "config.toml").read_text())
    if ds.mesh_path is not None:
        # The true depth fused alone (truth_fused) depends on the dataset and the run's settings;
        # refined onto as many true surfels as the run has (truth_surfels), on its count too.
        from common import fused_truth_mesh, perfect_surfel_mesh

        from mi_claygs.surfels import SurfelSet

        cams = [v.camera for v in views]
        if setup not in cache:
            trainer = truth_trainer(run, ds)
            cache[setup] = trainer, mesh_normal_maps(fused_truth_mesh(trainer, ds.mesh_path), cams)
        trainer, fused = cache[setup]
        count = len(SurfelSet.load_ply(run / "surfels.ply"))
        counted = (*setup, count)
        if counted not in cache:
            cache[counted] = mesh_normal_maps(perfect_surfel_mesh(trainer, ds.mesh_path, count), cams)
        sources["truth_fused"] = (setup, fused)
        sources["truth_surfels"] = (counted, cache[counted])
    sources["mesh"] = (run, mesh_normal_maps(trimesh.load(run / "mesh.ply", force="mesh"),
                                             [v.camera for v in views]))
    paths = [normal_render_path(run, i) for i in keep]
    if all(p.is_file() for p in paths):
        sources["rendered"] = (run, [read_image(p, channels=3) for p in paths])
    rows = []
    for source, (key, imgs) in sources.items():
        per = {k: [] for k in REGIONS}
        for img, gt, reg in zip(imgs, gts, regions):
            a = normal_angles_deg(img, gt)
            for k in REGIONS:
                vals = a[reg[k]]
                per[k].append(vals[~np.isnan(vals)])   # skipped where a normal is missing, as the evaluator does
        whole = np.concatenate([np.concatenate(per[k]) for k in REGIONS])
        total = len(whole)
        row = {"scene": run.name, "source": source, "key": key, "mae": float(whole.mean())}
        for k in REGIONS:
            vals = np.concatenate(per[k])
            row[f"{k}_share"] = len(vals) / total
            row[f"{k}_mean"] = float(vals.mean()) if len(vals) else float("nan")
            row[f"{k}_part"] = float(vals.sum()) / total
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("roots", nargs="+", type=Path, help="run roots (OUT of mi-claygs-optimize) or run folders")
    ap.add_argument("--band", type=float, default=2.0, help="silhouette and edge band in pixels")
    ap.add_argument("--detail", type=float, default=8.0, help="normal turn (degrees) that marks detail")
    ap.add_argument("--sigma", type=float, default=2.0, help="blur of the detail measure in pixels")
    ap.add_argument("--out", type=Path, help="also write the table here")
    args = ap.parse_args(argv)
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    runs = []
    for r in args.roots:
        runs += [r] if (r / "metrics.json").is_file() else sorted(p.parent for p in r.glob("*/metrics.json"))
    if not runs:
        sys.exit("bench_normal_regions: no run folder (with metrics.json) under " + ", ".join(map(str, args.roots)))
    cache: dict = {}
    printed: set = set()
    lines = ["| run | scene | source | MAE | " + " | ".join(f"{k}: share / mean / part" for k in REGIONS) + " |",
             "|---|---|---|---:|" + "---:|" * len(REGIONS)]
    for run in runs:
        for row in scene_table(run, args, cache):
            if (row["source"], row["key"]) in printed:
                continue   # the floor and the truth once per dataset, the fused truth once per setup
            printed.add((row["source"], row["key"]))
            cells = " | ".join(f"{row[k + '_share']:.2f} / {row[k + '_mean']:.1f} / {row[k + '_part']:.2f}"
                               for k in REGIONS)
            lines.append(f"| {run.parent.name} | {row['scene']} | {row['source']} | {row['mae']:.2f} | {cells} |")
            print(lines[-1], flush=True)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
