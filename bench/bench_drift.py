"""Which way do the surfels move, and which loss term moves them?

Trains one run of ``bench_clay_guidance.py``'s settings and, at chosen iterations, reports where
the opaque surfels (opacity above 0.5) sit against the true surface (median signed distance along
the outward normal of the nearest surface sample, negative inside; median absolute distance) and,
for each loss term, the centre gradient summed over every training view (black background, one
seed), projected on that outward normal: the mean outward push that a descent step along minus
the gradient gives the opaque surfels, and the fraction of them it pushes inward. Results go to
``bench/results/<name>.{json,md}``.

    python bench/bench_drift.py                                       # RGS baseline, 600 its (~6 min)
    python bench/bench_drift.py --set lambda_dist=1000 --name drift_dist1000
    python bench/bench_drift.py --set max_surfels=48000 --name drift_48k
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from common import (METHODS, RESULTS, SCENES, Reference, add_run_options, build_scene,
                                 make_trainer, parse_set)

#: The loss terms the trainer reports and the configuration weight of each.
TERMS = {"rgb": None, "clay": "lambda_clay", "clay_albedo": "lambda_clay_albedo",
         "mask": "lambda_mask", "normal": "lambda_normal", "dist": "lambda_dist"}


#: Pixel regions of ``--regions``: where the true silhouette lies, inside it and outside it.
REGIONS = ("silhouette", "interior", "exterior")


def region_masks(mask: np.ndarray) -> dict[str, np.ndarray]:
    """The ``REGIONS`` of one view from its true coverage ``mask`` ``[H, W]`` (fractional at the
    silhouette): the silhouette band is every pixel within one pixel (3 x 3) of a partly covered
    one or of a covered/uncovered step; the interior and exterior are the rest, covered or not."""
    partial = (mask > 0.02) & (mask < 0.98)
    step = np.zeros_like(partial)
    covered = mask >= 0.5
    step[:, 1:] |= covered[:, 1:] != covered[:, :-1]
    step[1:, :] |= covered[1:, :] != covered[:-1, :]
    seed = partial | step
    band = np.zeros_like(seed)
    padded = np.pad(seed, 1)
    for dy in range(3):
        for dx in range(3):
            band |= padded[dy:dy + seed.shape[0], dx:dx + seed.shape[1]]
    return {"silhouette": band, "interior": covered & ~band, "exterior": ~covered & ~band}


class _RegionLoss:
    """Swaps ``losses.dssim_l1`` for a surrogate whose gradient with respect to the rendered image
    is the true loss's, zeroed outside one pixel region (``where``, ``[H, W]``, or None: the true
    loss). The surrogate's value is meaningless; only its gradient is used."""

    def __init__(self) -> None:
        from mi_claygs.train import losses

        self.losses, self.original, self.where = losses, losses.dssim_l1, None

    def __call__(self, img, ref, lambda_dssim):
        import drjit as dr
        import mitsuba as mi

        if self.where is None:
            return self.original(img, ref, lambda_dssim)
        x = dr.detach(img)
        dr.enable_grad(x)
        dr.backward(self.original(x, ref, lambda_dssim))
        w = mi.TensorXf(np.repeat(self.where[..., None], img.shape[2], axis=2).astype(np.float32))
        return dr.sum(img * dr.detach(dr.grad(x) * w), axis=None)

    def __enter__(self) -> "_RegionLoss":
        self.losses.dssim_l1 = self
        return self

    def __exit__(self, *exc) -> None:
        self.losses.dssim_l1 = self.original


def term_pushes(trainer, it: int, normals_at, opaque, *,
                regions: bool = False) -> dict[str, dict[str, float]]:
    """Per loss term of iteration ``it``: the mean outward push (descent step along minus the
    centre gradient summed over all training views, dotted with the true outward normal) over the
    ``opaque`` surfels, and the fraction of them that it pushes inward. With ``regions``, the
    image terms (RGB, clay) are also split by where their pixels lie (``REGIONS``: terms
    ``rgb@silhouette`` and so on; the three add up to the whole term)."""
    import drjit as dr

    key = "surfels.centers"
    sums: dict[str, np.ndarray] = {}

    def add(tag: str, name: str, terms: dict) -> None:
        """Adds the centre gradient of term ``name`` (weighted as in the loss) to ``sums[tag]``."""
        for k in trainer.opt.keys():
            dr.clear_grad(trainer.opt[k])
        weight = 1.0 if TERMS.get(name) is None else getattr(trainer.config.loss, TERMS[name])
        dr.backward(weight * terms[name])
        dr.sync_thread()
        sums[tag] = sums.get(tag, 0.0) + np.array(dr.grad(trainer.opt[key]))

    for view in trainer.views:
        terms = trainer.objective(it, view, 1)[1]
        for j, name in enumerate(list(terms)):
            if j:   # a fresh render for each further term: a backward pass consumes its graph
                terms = trainer.objective(it, view, 1)[1]
            add(name, name, terms)
    if regions:
        split = [n for n in ("rgb", "clay") if n in sums]   # the image terms this phase has
        with _RegionLoss() as swap:
            for view in trainer.views:
                masks = region_masks(np.array(view.mask)[..., 0])
                for r in REGIONS:
                    swap.where = masks[r]
                    for name in split:
                        add(f"{name}@{r}", name, trainer.objective(it, view, 1)[1])
    for k in trainer.opt.keys():
        dr.clear_grad(trainer.opt[k])
    out = {}
    for name, g in sums.items():
        outward = -np.einsum("ij,ij->i", g, normals_at)[opaque]
        out[name] = {"push": float(outward.mean()), "inward_fraction": float((outward < 0).mean())}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="chrome-dimpled", choices=[s[0] for s in SCENES])
    add_run_options(ap, init_help="initial surfels, as for bench_clay_guidance.py (mesh: on the "
                    "true surface, so that any push at iteration 0 comes from the representation)")
    ap.add_argument("--checks", default="100,300,600", help="iterations to report at (the table "
                    "names each one's phase: the clay term exists only before --clay-iters)")
    ap.add_argument("--method", default="RGS baseline", choices=("RGS baseline", "clay-guided"))
    ap.add_argument("--regions", action="store_true", help="also split the RGB and clay terms' "
                    "pushes by where their pixels lie: the true silhouette's band, inside, outside")
    ap.add_argument("--name", default="drift")
    args = ap.parse_args()
    settings = parse_set(ap, args.set)
    try:
        checks = sorted({int(x) for x in args.checks.split(",")})
    except ValueError:
        ap.error(f"--checks {args.checks!r}: give comma-separated iterations, e.g. 100,300,600")
    if not 0 <= args.clay_iters <= args.iters:
        ap.error(f"--clay-iters {args.clay_iters} must lie in [0, --iters={args.iters}]")
    if checks[0] < 0 or checks[-1] > args.iters:
        ap.error(f"--checks must lie in [0, --iters={args.iters}]")

    import mi_claygs

    mi_claygs.set_variant(args.variant)
    spec = next(s for s in SCENES if s[0] == args.scene)
    data = build_scene(*spec, res=args.res, views=args.views, spp=args.spp)
    ref = Reference(data)
    extra = METHODS[args.method][1]
    trainer = make_trainer(data, None, iters=args.iters, clay_iters=args.clay_iters,
                           surfels=args.surfels, init=args.init,
                           **{**extra, **settings})
    rows = []
    t0 = time.perf_counter()
    for it in range(args.iters + 1):
        if it in checks:
            p = np.array(trainer.opt["surfels.centers"])
            opaque = np.asarray(trainer.surfels().opacities).ravel() > 0.5
            signed, normals = ref.signed_offsets(p)
            row = {"iteration": it, "phase": "clay" if trainer.phase(it).clay else "rgb",
                   "surfels": int(len(p)), "opaque_fraction": float(opaque.mean())}
            if opaque.any():
                row.update(signed=float(np.median(signed[opaque])),
                           distance=float(np.median(np.abs(signed[opaque]))),
                           terms=term_pushes(trainer, it, normals, opaque, regions=args.regions))
            rows.append(row)
            print(json.dumps(row), flush=True)
        if it < args.iters:
            trainer.step()
    wall = time.perf_counter() - t0
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps({"args": vars(args), "rows": rows,
                                                            "wall_seconds": wall}, indent=2))
    names = [t for t in [*TERMS, *(f"{n}@{g}" for n in ("rgb", "clay") for g in REGIONS)]
             if any(t in r.get("terms", {}) for r in rows)]
    lines = [f"{args.scene}, {args.method}, init {args.init}, {args.iters} iterations, settings {settings or 'none'} "
             f"({wall:.0f} s)", "",
             "| iteration | phase | surfels | opaque | signed from the truth | distance | "
             + " | ".join(f"{t}: outward push / inward" for t in names) + " |",
             "|" + "---|" * (6 + len(names))]
    for r in rows:
        cells = [f"{r['terms'][t]['push']:+.2e} / {r['terms'][t]['inward_fraction']:.2f}"
                 if t in r.get("terms", {}) else "—" for t in names]
        sd = f"{r['signed']:+.4f} | {r['distance']:.4f}" if "signed" in r else "— | —"
        lines.append(f"| {r['iteration']} | {r['phase']} | {r['surfels']} | {r['opaque_fraction']:.2f} | {sd} | "
                     + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (RESULTS / f"{args.name}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
