"""What one training iteration costs, per method: the RGS baseline, the clay colour and the
shaded clay (its own SH light, with and without shadows, and the environment's), on one
evidence scene.

Each method's trainer (``common.make_trainer``: the fast preset at full
resolution, the clay phase for the whole run so that every iteration renders both
branches) runs ``--warmup`` iterations (the first ones JIT-compile), then ``--reps``
rounds of ``--steps`` iterations each, the methods taking turns within each round so
that load from other processes hits them alike. Reported: the median seconds per
iteration and its ratio to the baseline's, measured in the same run.

The second table splits the clay render of each clay method into forward and
forward + backward (``render`` then ``dr.backward`` of its mean, closed by
``dr.sync_thread``): where the clay branch's cost lies. The third gives one refresh of
the clay transfer (``update_clay_transfer``, every ``clay_transfer_every`` iterations and
not part of the per-iteration times above: the timed steps hold none) and that cost spread
over its interval.

    python bench/bench_step.py                       # chrome dimpled sphere, 64², 6k surfels
    python bench/bench_step.py --scene gold-knot --surfels 24000
    python bench/bench_step.py --methods "shaded clay (SH light, forward),shaded clay (SH light, forward, surfel albedo)"
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import write_results  # noqa: E402

#: The label of the reference every ratio is taken against (always timed).
BASELINE = "RGS baseline"
#: The timed methods: (label, overrides of make_trainer's settings).
METHODS = ((BASELINE, {"lambda_clay": 0.0, "init_carve": 0.0}),
           ("clay colour", {"clay_branch": "colour"}),
           ("shaded clay (SH light)", {"clay_light": "sh", "clay_shading": "deferred"}),
           ("shaded clay (environment light)", {"clay_light": "environment", "clay_shading": "deferred"}),
           ("shaded clay (SH light, shadows)", {"clay_light": "sh", "clay_shading": "deferred",
                                                "clay_shadows": True}),
           ("shaded clay (SH light, forward)", {"clay_light": "sh", "clay_albedo": "constant"}),
           ("shaded clay (SH light, forward, transfer)", {"clay_light": "sh", "clay_albedo": "constant",
                                                          "clay_transfer": True}),
           ("shaded clay (SH light, forward, surfel albedo)", {}))   # the defaults


def timed(fn, reps: int) -> float:
    """Median wall seconds of ``fn()`` over ``reps`` calls (each closed by ``dr.sync_thread``)."""
    import drjit as dr

    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        dr.sync_thread()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main(argv: list[str] | None = None) -> int:
    import common

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    names = [s[0] for s in common.SCENES]
    p.add_argument("--scene", default="chrome-dimpled", choices=names)
    p.add_argument("--res", type=int, default=64)
    p.add_argument("--views", type=int, default=32)
    p.add_argument("--spp", type=int, default=32, help="samples per pixel of the dataset")
    p.add_argument("--surfels", type=int, default=6000)
    p.add_argument("--steps", type=int, default=5, help="iterations per timed round")
    p.add_argument("--reps", type=int, default=3, help="timed rounds (median)")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.add_argument("--name", default="step", help="results file stem in bench/results")
    p.add_argument("--methods", default="",
                   help="comma-separated labels of the methods to time (default: all; the RGS "
                        "baseline is always timed, as the ratios' reference)")
    args = p.parse_args(argv)
    labels = [label for label, _ in METHODS]
    chosen, unknown = common.split_methods(args.methods, labels)
    if unknown:
        p.error(f"--methods: unknown {', '.join(map(repr, unknown))}; choose from {', '.join(labels)}")
    methods = [(label, extra) for label, extra in METHODS
               if not chosen or label in chosen or label == BASELINE]
    for key in ("steps", "reps", "warmup", "surfels", "res", "views", "spp"):
        if getattr(args, key) < 1:
            p.error(f"--{key} must be >= 1")

    import drjit as dr
    import mitsuba as mi

    mi.set_variant(args.variant)
    from mi_claygs.render.differentiable import render

    t_start = time.perf_counter()
    data = common.build_named_scene(p, args.scene, res=args.res, views=args.views, spp=args.spp)
    iters = 10 * (args.warmup + args.steps * args.reps)   # the clay phase covers every timed step
    trainers = {label: common.make_trainer(data, None, iters=iters, clay_iters=iters,
                                        surfels=args.surfels, **extra) for label, extra in methods}
    for t in trainers.values():
        for _ in range(args.warmup):
            t.step()
    dr.sync_thread()
    rounds: dict[str, list[float]] = {label: [] for label in trainers}
    for _ in range(args.reps):
        for label, t in trainers.items():
            rounds[label].append(timed(lambda: [t.step() for _ in range(args.steps)], 1) / args.steps)
    step = {label: statistics.median(v) for label, v in rounds.items()}

    split = {}
    for label, t in trainers.items():
        if t.config.loss.lambda_clay == 0:
            continue
        view = t.views[0]

        def forward(t=t, view=view):
            dr.eval(render(t.scene, t.params, view.sensor, t.clay, 1, t.config.render.spp))

        def backward(t=t, view=view):
            img = render(t.scene, t.params, view.sensor, t.clay, 1, t.config.render.spp)
            dr.backward(dr.mean(img[:, :, 0:3], axis=None))

        for fn in (forward, backward):   # warm-up (compiles)
            fn()
        # Last: the probe's gradients stay in the parameters, and no step follows.
        split[label] = {"forward": timed(forward, args.reps), "backward": timed(backward, args.reps)}

    refresh = {}
    for label, t in trainers.items():
        if getattr(t.clay, "clay_transfer", False):
            t.clay.update_clay_transfer(t.scene, seed=1)   # warm-up (compiles)
            refresh[label] = {"seconds": timed(lambda t=t: t.clay.update_clay_transfer(t.scene, seed=1), args.reps),
                              "every": t.config.loss.clay_transfer_every, "surfels": t.surfel_count}

    base = step[BASELINE]
    lines = [f"# One training iteration, {args.scene} ({args.res}², {args.views} views, "
             f"{args.surfels} initial surfels, {args.variant})", "",
             "| method | s / iteration | × baseline |", "|---|---|---|"]
    lines += [f"| {label} | {s:.3f} | {s / base:.2f} |" for label, s in step.items()]
    lines += ["", "| clay render of | forward (s) | forward + backward (s) |", "|---|---|---|"]
    lines += [f"| {label} | {v['forward']:.3f} | {v['backward']:.3f} |" for label, v in split.items()]
    if refresh:
        lines += ["", "| clay transfer of | surfels | one refresh (s) | refreshed every | per iteration (s) |",
                  "|---|---|---|---|---|"]
        lines += [f"| {label} | {v['surfels']} | {v['seconds']:.2f} | {v['every']} | {v['seconds'] / v['every']:.3f} |"
                  for label, v in refresh.items()]
    lines += ["", f"Medians of {args.reps} rounds of {args.steps} iterations after {args.warmup} "
              f"warm-up ones, the methods taking turns."]
    wall = time.perf_counter() - t_start
    write_results(args.name, "\n".join(lines) + "\n",
                  {"args": vars(args), "step_seconds": step, "clay_render_seconds": split,
                                       "transfer_refresh": refresh}, wall)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
