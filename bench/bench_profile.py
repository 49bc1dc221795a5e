"""Where a training iteration's time goes, by phase, at several image and surfel counts.

For each case (a generated scene at ``--res`` pixels, the default model with ``--surfels``
initial surfels, the clay phase on so that both branches render) it times, each closed by
``dr.sync_thread`` and as the median of ``--reps``:

* ``forward refl`` / ``forward clay``: one branch's render alone (the primal march);
* ``backward refl`` / ``backward clay``: its render and the adjoint of the mean of its RGB,
  less the forward (the adjoint re-trace and the scatter of gradients into the surfels);
* ``losses``: the training loss of one view from renders already evaluated (SSIM, normal
  consistency, masks) with its backward;
* ``step``: a whole ``Trainer.step`` (both renders, losses, one backward pass, Adam, the
  constraints, the proxy update; no densification: it is off in the timed window);
* ``adam + update``: the optimiser step and writing the parameters back (the proxy and BVH);
* ``rebuild``: the proxy and Mitsuba's BVH alone (what every geometry change costs);
* ``step rgb``: a whole ``Trainer.step`` of the RGB phase (the reflective branch alone);
* ``host syncs``: how many times a step waits for the device (``dr.sync_thread`` calls are
  not counted: the reads that force evaluation are, through the kernel history).

and the kernels a step launches (Dr.Jit's kernel history) with the share of the five largest.

    python bench/bench_profile.py                       # 64² and 128², 10k and 20k surfels
    python bench/bench_profile.py --res 64,128,256 --surfels 10000,50000
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

from common import write_results


def timed(fn, reps: int, warmup: int = 3) -> float:
    """Median wall seconds of ``fn()`` over ``reps`` calls after ``warmup`` untimed ones (the
    first calls compile kernels), each closed by ``dr.sync_thread``."""
    import drjit as dr

    for _ in range(warmup):
        fn()
    dr.sync_thread()
    out = []
    for _ in range(reps):
        dr.sync_thread()
        t0 = time.perf_counter()
        fn()
        dr.sync_thread()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def profile(data, surfels: int, reps: int) -> dict:
    """The phase times (seconds) and kernel counts of one case."""
    import drjit as dr

    from mi_claygs.render.differentiable import render
    from mi_claygs.train import Trainer, preset
    from mi_claygs.train.losses import Renders, training_loss

    c = preset("default")
    c.data.res, c.model.surfels, c.run.checkpoint_every = 1, surfels, 0
    c.schedule.iters, c.schedule.clay_iters = 20_000, 10_000
    c.densify = replace(c.densify, densify_from=10 ** 9)
    tr = Trainer(c, data, progress=False)
    tr.step()
    view, it = tr.views[0], tr.iteration
    tr._set_phase(it)

    def forward(integ):
        dr.eval(render(tr.scene, tr.params, view.sensor, integ, 1, 1))

    def backward(integ):
        img = render(tr.scene, tr.params, view.sensor, integ, 1, 1)
        dr.backward(dr.mean(img[:, :, 0:3], axis=None))

    with dr.suspend_grad():
        renders = Renders(render(tr.scene, tr.params, view.sensor, tr.refl, 1, 1),
                          render(tr.scene, tr.params, view.sensor, tr.clay, 1, 1), tr.channels)
        dr.eval(renders.rgb, renders.clay)

    def losses():
        img, cimg = (dr.detach(x) for x in (renders.rgb, renders.clay))
        dr.enable_grad(img, cimg)
        dr.backward(training_loss(c, view, Renders(img, cimg, tr.channels), it=it)[0])

    def adam_update():
        tr.opt.step()
        tr.update_params()

    def rebuild():   # the proxy and Mitsuba's Embree BVH, as a geometry change makes them
        tr.params.set_dirty("surfels.centers")
        tr.params.update()

    out = {"surfels": tr.surfel_count, "pixels": view.camera.width * view.camera.height,
           "forward refl": timed(lambda: forward(tr.refl), reps),
           "forward clay": timed(lambda: forward(tr.clay), reps)}
    out["backward refl"] = timed(lambda: backward(tr.refl), reps) - out["forward refl"]
    out["backward clay"] = timed(lambda: backward(tr.clay), reps) - out["forward clay"]
    out["losses"] = timed(losses, reps)
    out["adam + update"] = timed(adam_update, reps)
    out["rebuild"] = timed(rebuild, reps)
    out["step"] = timed(tr.step, reps)
    out["proxy"] = tr.shape.proxy
    clay_it = tr.iteration
    tr.iteration = c.schedule.clay_iters   # the RGB phase: the reflective branch alone
    out["step rgb"] = timed(tr.step, reps)
    tr.iteration = clay_it
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    tr.step()
    dr.sync_thread()
    history = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    times = sorted((k.get("execution_time", 0.0) for k in history), reverse=True)
    out["kernels"] = len(history)
    out["top5 share"] = sum(times[:5]) / max(sum(times), 1e-12)
    return out


PHASES = ("forward refl", "backward refl", "forward clay", "backward clay", "losses", "adam + update",
          "rebuild", "step", "step rgb")


def main(argv: list[str] | None = None) -> int:
    import common

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--res", default="64,128", help="image sizes, comma-separated")
    p.add_argument("--surfels", default="10000,20000", help="initial surfel counts, comma-separated")
    p.add_argument("--views", type=int, default=16, help="training views of the generated scenes")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--name", default="profile", help="results file stem in bench/results")
    args = p.parse_args(argv)
    try:
        sizes = [int(x) for x in args.res.split(",")]
        counts = [int(x) for x in args.surfels.split(",")]
    except ValueError:
        p.error("--res and --surfels take comma-separated integers, e.g. --res 64,128")

    import mitsuba as mi

    import mi_claygs
    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.data.loaders import load_dataset

    mi_claygs.set_variant("llvm_ad_rgb")
    t0 = time.perf_counter()
    rows = []
    for res in sizes:
        path = common.build_named_scene(p, "chrome-dimpled", res=res, views=args.views, spp=16)
        data = attach_clay(load_dataset(path), "rendered")
        for n in counts:
            rows.append({"res": res, **profile(data, n, args.reps)})
            print(rows[-1], flush=True)
    lines = [f"# Where a training iteration's time goes ({mi.variant()}, clay phase, default model)", "",
             "| image | surfels | proxy | " + " | ".join(PHASES) + " | kernels | top-5 kernels' share |",
             "|---" * (len(PHASES) + 5) + "|"]
    for r in rows:
        lines.append(f"| {r['res']}² | {r['surfels']} | {r['proxy']} | "
                     + " | ".join(f"{1000 * r[k]:.0f} ms" for k in PHASES)
                     + f" | {r['kernels']} | {100 * r['top5 share']:.0f}% |")
    lines += ["", "Backward: the render with its adjoint, less its forward. `adam + update`: the "
              "optimiser step and the parameters written back (with the proxy's rebuild); `rebuild`: "
              "the proxy and the BVH alone; `step`: a clay-phase `Trainer.step` (both branches from "
              "one march); `step rgb`: an RGB-phase one; proxy: the one `render.proxy = auto` "
              f"picked. Medians of {args.reps} repetitions after 3 warm-up calls each (they compile "
              "the kernels); the kernels are a clay-phase step's."]
    write_results(args.name, "\n".join(lines) + "\n", {"args": vars(args), "rows": rows},
                  time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
