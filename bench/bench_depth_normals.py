"""How far off are the normals from depth that the normal consistency pulls towards?

2DGS's normal consistency pulls each pixel's rendered normal towards the normal of its rendered
depth, taken by central differences (``regularizers.depth_to_normal``). Where a pixel's neighbours lie
on different surfaces (one strand of a knot in front of another, the rim of a fold) that normal
is meaningless, and the stronger the weight the more it bends the surfels. This measures it on
the *true* depth of the benchmark scenes' test views, against their true normals, with every
depth normal kept (2DGS; ``--normal-edges keep``) and with the ones across depth edges weighted
out (``--normal-edges skip``, ``regularizers.depth_edge_weight``):

* the share of the depth normals' weight that is kept;
* the weighted mean and median angle to the true normal, and the weighted share above 30°.

A picture per scene (first test view, enlarged 4x): angle error of every depth normal (black 0°,
white 45° and above) | edge weight | error of the kept ones.

With ``--run DIR`` (one scene) the same for a trained run's surfels instead, from the depth the
trainer differences: their *expected* depth rendered by ``claygs_clay``, whose steps at an edge
are blended over about a pixel (on the pixels inside the true mask that the surfels cover).

    python bench/bench_depth_normals.py --scenes gold-knot,ceramic-torus,chrome-dimpled
    python bench/bench_depth_normals.py --scenes gold-knot --run bench/results/runs/.../gold-knot/RGS
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS_DIR, run_folder, write_results  # noqa: E402


def weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    order = np.argsort(x)
    c = np.cumsum(w[order])
    return float(x[order][np.searchsorted(c, 0.5 * c[-1])])


def run_depths(run: Path, views) -> list[np.ndarray]:
    """The expected depth ``[H, W]`` of a run's surfels (its ``surfels.ply``) in each view."""
    import mitsuba as mi

    import mi_claygs
    from mi_claygs.render.base import aov_channel
    from mi_claygs.scene import surfels_shape
    from mi_claygs.surfels import SurfelSet
    from mi_claygs.data.cameras import NEAR_CLIP

    mi_claygs.register()
    integrator = mi.load_dict({"type": "claygs_clay", "aovs": "alpha,depth"})
    alpha, depth = aov_channel(integrator, "alpha"), aov_channel(integrator, "depth")
    scene = mi.load_dict({"type": "scene", "surfels": surfels_shape(SurfelSet.load_ply(run / "surfels.ply")),
                          "integrator": integrator})
    out = []
    for v in views:
        sensor = v.camera.sensor(near_clip=NEAR_CLIP, pixel_format="rgb")
        img = np.array(mi.render(scene, sensor=sensor, spp=1, seed=0))
        out.append(np.where(img[..., alpha] > 1e-4, img[..., depth], 0.0))
    return out


def measure(data: Path, run: Path | None = None) -> tuple[dict[str, dict[str, float]], np.ndarray]:
    """{keep|skip: statistics} over the test views of ``data`` (of the true depth, or of the
    run's surfels' expected depth), and the first view's picture."""
    import mitsuba as mi

    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.train import regularizers
    from mi_claygs.data.cameras import NEAR_CLIP

    views = load_dataset(data).views("test")
    if not views or views[0].depth() is None or views[0].normals() is None:
        raise SystemExit(f"{data}: its test views need depth and normal maps")
    depths = run_depths(run, views) if run is not None else [v.depth() for v in views]
    near = NEAR_CLIP if run is not None else 0.0
    angles, weights, picture = [], {"keep": [], "skip": []}, None
    for k, (v, d) in enumerate(zip(views, depths)):
        h, w = v.height, v.width
        depth = mi.TensorXf(np.asarray(d).reshape(h, w).astype(np.float32))
        truth = v.normals().reshape(h, w, 3)
        nd = np.array(regularizers.depth_to_normal(depth, v.camera, near_clip=near))
        ok = (np.linalg.norm(nd, axis=-1) > 0.5) & (np.linalg.norm(truth, axis=-1) > 0.5)
        cos = (nd * truth).sum(-1) / np.maximum(np.linalg.norm(truth, axis=-1), 1e-9)
        ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        edge = np.array(regularizers.depth_edge_weight(depth, v.camera, near_clip=near)).reshape(h, w)
        angles.append(ang[ok])
        weights["keep"].append(np.ones(ok.sum()))
        weights["skip"].append(edge[ok])
        if k == 0:
            err = np.clip(ang / 45.0, 0, 1) * ok
            tiles = [err, edge * ok, err * (edge > 0.5)]
            picture = np.kron(np.concatenate(tiles, 1), np.ones((4, 4)))
    a = np.concatenate(angles)
    out = {}
    for mode, ws in weights.items():
        wt = np.concatenate(ws)
        out[mode] = {"pixels": int(len(a)), "weight_kept": float(wt.sum() / len(a)),
                     "mean_deg": float((wt * a).sum() / wt.sum()),
                     "median_deg": weighted_median(a, wt),
                     "over_30deg": float((wt * (a > 30)).sum() / wt.sum())}
    return out, picture


def main(argv: list[str] | None = None) -> int:
    import common

    names = [s[0] for s in common.SCENES]
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", default="gold-knot,ceramic-torus,chrome-dimpled",
                   help=f"comma-separated, of: {', '.join(names)}")
    p.add_argument("--res", type=int, default=64)
    p.add_argument("--views", type=int, default=32)
    p.add_argument("--spp", type=int, default=32, help="samples per pixel of the dataset")
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.add_argument("--run", default=None, help="a finished run's folder (its surfels.ply): measure "
                   "its expected depth instead of the true one (one scene)")
    p.add_argument("--name", default="depth_normals", help="results stem")
    args = p.parse_args(argv)
    scenes = [s for s in args.scenes.split(",") if s]
    unknown = [s for s in scenes if s not in names]
    if unknown or not scenes:
        p.error(f"--scenes: unknown {unknown or 'none given'}; choose from {', '.join(names)}")
    run = run_folder(p, "--run", args.run) if args.run else None
    if run is not None and len(scenes) != 1:
        p.error(f"--run measures one run: give the one scene it was trained on (--scenes {names[0]})")

    import cv2

    import mi_claygs

    mi_claygs.set_variant(args.variant)
    t0 = time.perf_counter()
    rows, lines = {}, ["| scene | depth normals | weight kept | mean | median | > 30° |",
                       "|---|---|---|---|---|---|"]
    for scene in scenes:
        data = common.build_named_scene(p, scene, res=args.res, views=args.views, spp=args.spp)
        rows[scene], picture = measure(data, run)
        for mode, r in rows[scene].items():
            lines.append(f"| {scene} | {mode} | {r['weight_kept']:.1%} | {r['mean_deg']:.2f}° | "
                         f"{r['median_deg']:.2f}° | {r['over_30deg']:.1%} |")
        RESULTS_DIR.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(RESULTS_DIR / f"{args.name}_{scene}.png"), (picture * 255).round().astype(np.uint8))
    what = f"the expected depth of `{run}`" if run is not None else "the true depth"
    md = (f"# Normals from {what} against the true normals ({args.res}², test views)\n\n"
          + "\n".join(lines) + "\n\nPictures: `" + args.name + "_<scene>.png` (error of every depth "
          "normal, 0-45° | edge weight | error of the kept ones).\n")
    write_results(args.name, md, {"args": vars(args), "rows": rows}, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
