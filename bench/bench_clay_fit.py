"""How well can the shaded clay explain a scene's clay images, given a set of surfels?

The forward-shaded clay is linear in its light's nine degree-2 SH coefficients (up to the
clamp at 0), so the light that fits the clay images best is a least-squares solve: each
coefficient's image is rendered once (on top of a large constant term, which keeps the
clamp inactive), and the fit is solved per colour channel over the test views' interior
pixels (true mask and rendered alpha above 0.99). Reported: the rms of what is left, in
linear units, for the unshadowed clay and for the clay transfer at each ``--offsets``
(fractions of the surfels' bounding radius), with a picture of the first test view per
model (true clay | best fit | 5x the error).

Surfels come from a run (``--surfels-from RUN_DIR``, its ``surfels.ply``) or are placed on
the true mesh (``--surfels-from mesh:N``): the floor of each model at this surfel density.

    python bench/bench_clay_fit.py --scene gold-knot --surfels-from mesh:24000
    python bench/bench_clay_fit.py --scene ceramic-torus \\
        --surfels-from bench/results/runs/64px-32v-32spp-6000s-2400it-2400clay/ceramic-torus/shaded-forward
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS_DIR, write_results  # noqa: E402

#: The constant SH term the coefficient images are rendered on (E/pi ~ 2.8, above any |Y_k|).
_DC = 10.0


def load_surfels(source: str, dataset: Path):
    """The surfels named by ``--surfels-from``."""
    from mi_claygs.surfels import SurfelSet

    if source.startswith("mesh:"):
        if not source[5:].isdigit() or int(source[5:]) < 1:
            raise SystemExit(f"--surfels-from {source}: give the surfel count, e.g. mesh:24000")
        return SurfelSet.on_mesh(dataset / "mesh_gt.ply", int(source[5:]), opacities=0.99, seed=0)
    ply = Path(source) / "surfels.ply" if Path(source).is_dir() else Path(source)
    if not ply.is_file():
        raise SystemExit(f"--surfels-from {source}: no surfels.ply there; give a run folder, a .ply "
                         f"or mesh:N")
    return SurfelSet.load_ply(ply)


def fit(scene, integrator, views, target: np.ndarray, interior_mask: np.ndarray, spp: int):
    """The best-fitting SH light's render and the interior pixels it was fitted on."""
    import mitsuba as mi

    params = mi.traverse(integrator)

    def render(coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        params["clay_light_sh"] = mi.TensorXf(coeffs.astype(np.float32))
        params.update()
        imgs = [np.array(mi.render(scene, sensor=v.sensor, spp=spp, seed=0)) for v in views]
        return (np.concatenate([im[..., 0].reshape(-1) for im in imgs]),
                np.concatenate([im[..., -1].reshape(-1) for im in imgs]))

    base = np.zeros((9, 3))
    base[0] = _DC
    dc, alpha = render(base)
    columns = [dc / _DC]
    for k in range(1, 9):
        c = base.copy()
        c[k] += 1.0
        columns.append(render(c)[0] - dc)
    a = np.stack(columns, 1)
    m = interior_mask & (alpha > 0.99)
    out = np.stack([a @ np.linalg.lstsq(a[m], target[m, ch], rcond=None)[0] for ch in range(3)], 1)
    return out, m


def main(argv: list[str] | None = None) -> int:
    import common

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", default="gold-knot", choices=[s[0] for s in common.SCENES])
    p.add_argument("--surfels-from", required=True, help="a run folder, a surfels .ply, or mesh:N")
    p.add_argument("--offsets", default="0.01,0.03",
                   help="transfer ray offsets, as fractions of the surfels' bounding radius")
    p.add_argument("--res", type=int, default=64)
    p.add_argument("--views", type=int, default=32)
    p.add_argument("--spp", type=int, default=32, help="samples per pixel of the dataset")
    p.add_argument("--render-spp", type=int, default=4)
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.add_argument("--name", default="", help="results stem (default clay_fit_<scene>)")
    args = p.parse_args(argv)
    try:
        offsets = [float(x) for x in args.offsets.split(",") if x]
    except ValueError:
        p.error(f"--offsets {args.offsets!r}: give comma-separated fractions, e.g. 0.01,0.03")
    if any(not o > 0 for o in offsets):
        p.error("--offsets: each must be > 0")

    import mitsuba as mi

    mi.set_variant(args.variant)
    import mi_claygs
    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.scene import surfels_shape
    from mi_claygs.shape import bounding_radius
    from mi_claygs.parameters import CLAY_REFLECTANCE
    from mi_claygs.train import prepare_views

    mi_claygs.register()
    t0 = time.perf_counter()
    data = common.build_named_scene(p, args.scene, res=args.res, views=args.views, spp=args.spp)
    views = prepare_views(attach_clay(load_dataset(data), "rendered"), "test", 1, with_clay=True)
    target = np.concatenate([np.array(v.clay_linear).reshape(-1, 3) for v in views])
    interior = np.concatenate([np.array(v.mask).reshape(-1) for v in views]) > 0.99
    surfels = load_surfels(args.surfels_from, data)
    shape = surfels_shape(surfels)
    radius = bounding_radius(shape)

    rows, pictures = [], []
    h, w = views[0].clay_linear.shape[:2]
    for offset in [None] + offsets:
        integrator = mi.load_dict({
            "type": "claygs", "aovs": "alpha", "indirect": "off", "visibility": "off",
            "clay_reflectance": CLAY_REFLECTANCE, "clay_light": "sh", "clay_shading": "forward",
            "clay_transfer": offset is not None,
            **({"clay_transfer_offset": offset * radius} if offset is not None else {})})
        scene = mi.load_dict({"type": "scene", "surfels": shape, "env": {"type": "constant"},
                              "integrator": integrator})
        got, m = fit(scene, integrator, views, target, interior, args.render_spp)
        label = "unshadowed" if offset is None else f"transfer, offset {offset:g} r"
        rows.append({"model": label, "offset": offset, "rms": float(np.sqrt(((got - target)[m] ** 2).mean())),
                     "pixels": int(m.sum())})
        g, f, mm = target[:h * w].reshape(h, w, 3), got[:h * w].reshape(h, w, 3), m[:h * w].reshape(h, w)
        err = np.repeat((np.abs(g - f).mean(-1) * mm * 5.0)[..., None], 3, -1)
        pictures.append(np.concatenate([g, f, err], 1))

    import cv2

    from mi_claygs.imageio import linear_to_srgb

    name = args.name or f"clay_fit_{args.scene}"
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    picture = np.clip(linear_to_srgb(np.clip(np.concatenate(pictures, 0), 0.0, 1.0)), 0.0, 1.0)
    cv2.imwrite(str(RESULTS_DIR / f"{name}.png"), (picture[..., ::-1] * 255).round().astype(np.uint8))
    lines = [f"# The best SH clay light's residual, {args.scene}, surfels from {args.surfels_from} "
             f"({shape.surfel_count()} surfels, bounding radius {radius:.3f})", "",
             "| model | rms (linear) | interior pixels |", "|---|---|---|"]
    lines += [f"| {r['model']} | {r['rms']:.4f} | {r['pixels']} |" for r in rows]
    lines += ["", f"{len(views)} test views; picture (first view, a row per model: true clay | best fit | "
              f"5x error): results/{name}.png"]
    write_results(name, "\n".join(lines) + "\n", {"args": vars(args), "radius": radius, "rows": rows},
                  time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
