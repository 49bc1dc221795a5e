"""Traversal speed: ``claygs_clay`` against Mitsuba's ``volprim_rf_basic``.

Both integrators render the same object -- N primitives on a unit sphere, the
same camera, resolution and 1 spp -- and are timed in the same run:

* **forward**: ``mi.render(scene, spp=1)``, ``dr.eval``, ``dr.sync_thread``;
* **step**: one optimisation step -- render with ``params``, L2 loss against
  a fixed grey target, ``dr.backward``, ``dr.sync_thread`` (see DESIGN.md,
  "Races"), ``mi.ad.Adam.step``, ``params.update(opt)`` (for ``surfels`` this
  rebuilds the proxy; for both the scene rebuilds its BVH). The step is
  split into render / backward / Adam / update, each closed by
  ``dr.sync_thread``. Each method renders as its optimisation does: ours
  through :func:`mi_claygs.render.differentiable.render`, as the optimiser
  (the adjoint replays the primal pass's recorded hits), volprim through
  ``mi.render`` (the adjoint re-traces the primal pass). Ours through
  ``mi.render`` is timed too (*ours via mi.render*: Mitsuba's adjoint traces
  the rays again, with a second seed), the cost of a hand-written loop that
  calls ``mi.render``.

Ours renders 2D surfels (``surfels`` shape; the proxy as the optimiser picks it
for a training step, ``--proxy``). ``volprim_rf_basic``
renders analytic ``ellipsoids`` with the same centres, rotations, in-plane
scales and opacities, a third scale of ``--thickness`` times the smaller
in-plane one (flatter ones miss hits, DESIGN.md "Proxy choice") and SH degree
0 colours equal to our clay colour.

Hits per ray are counted by each method's own loop: ours with
:func:`mi_claygs.render.traversal.march` on the integrator's camera rays, and
``volprim_rf_basic`` with a replica of its primal loop (same intersection,
transmission, re-launch offset and stopping rule) that counts iterations.
Throughput is ``rays * mean hits / time`` in Mrays-hits/s. Ours composites
more hits per ray for the same image (a surfel's alpha is lower than a thin
ellipsoid's peak, and ours stops at T < 1e-3 against 1e-2; the proxy's hits
outside the disk count for nothing and are not in the count), so the tables
give both the time per image (the issue's target) and the per-ray-hit
throughput.

Times are medians over ``--reps`` repetitions after two warm-up calls (the
first one JIT-compiles or loads kernels from Dr.Jit's disk cache; its time
is reported as ``first``); the two methods take turns within each
repetition, so that load from other processes hits both alike.

Usage::

    python bench/bench_traversal.py [--counts 1000,10000,50000] [--res 64,128,256]
                                    [--reps 5] [--variant llvm_ad_rgb] [--quick]
                                    [--min-transmittance 0.01] [--aovs alpha,depth,normal]
                                    [--proxy auto|quad|triangle]

Writes ``bench/results/<out>.json`` and ``bench/results/<out>.md`` (``--out``,
default ``traversal``).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np
from common import write_results
from traversal_scenes import (CAMERA_ORIGIN, BenchConfig, Method, make_surfels, ours_method, ours_proxy,
                              volprim_method)


def parse_args(argv: list[str] | None = None) -> BenchConfig:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--counts", default="1000,10000,50000", help="primitive counts (comma-separated)")
    p.add_argument("--res", default="64,128,256", help="square resolutions (comma-separated)")
    p.add_argument("--reps", type=int, default=5, help="timed repetitions (median reported)")
    p.add_argument("--big-reps", type=int, default=3,
                   help="repetitions for the largest case (N * pixels >= 50k * 256^2)")
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.add_argument("--thickness", type=float, default=0.2,
                   help="third ellipsoid scale / smaller in-plane scale (default 0.2)")
    p.add_argument("--aovs", default="", help="claygs_clay AOVs (default none: clay RGB only)")
    p.add_argument("--min-transmittance", type=float, default=None,
                   help="claygs_clay early-termination threshold (default: the integrator's, 1e-3; "
                        "0.01 matches volprim_rf_basic)")
    p.add_argument("--out", default="traversal", help="results file stem in bench/results (default traversal)")
    p.add_argument("--volprim-shape", default="ellipsoids", choices=("ellipsoids", "ellipsoidsmesh"))
    p.add_argument("--proxy", default="auto", choices=("auto", "quad", "triangle"),
                   help="our surfels' proxy (default auto: as the optimiser picks it for a training step)")
    p.add_argument("--quick", action="store_true", help="1k/10k at 64^2/128^2, 3 reps")
    a = p.parse_args(argv)

    def ints(text: str, name: str) -> tuple[int, ...]:
        try:
            vals = tuple(int(x) for x in text.split(",") if x.strip())
        except ValueError:
            p.error(f"--{name}={text!r}: expected comma-separated integers, e.g. 1000,10000")
        if not vals or min(vals) < 1:
            p.error(f"--{name}={text!r}: need at least one positive integer")
        return vals

    counts, res, reps = ints(a.counts, "counts"), ints(a.res, "res"), a.reps
    if a.quick:
        counts, res, reps = (1000, 10000), (64, 128), min(reps, 3)
    if reps < 1 or a.big_reps < 1:
        p.error(f"--reps={reps} and --big-reps={a.big_reps} must be >= 1")
    if not 0 < a.thickness <= 1:
        p.error(f"--thickness={a.thickness} must lie in (0, 1]")
    return BenchConfig(counts=counts, resolutions=res, reps=reps, big_reps=min(a.big_reps, reps),
                       variant=a.variant, thickness=a.thickness, aovs=a.aovs,
                       min_transmittance=a.min_transmittance, volprim_shape=a.volprim_shape,
                       out=a.out, proxy=a.proxy)


# ---------------------------------------------------------------------- timing

def _now() -> float:
    return time.perf_counter()


def forward_runner(scene: Any) -> Callable[[int], dict]:
    """One forward render (ms), closed by ``dr.sync_thread``."""
    import drjit as dr
    import mitsuba as mi

    def once(seed: int) -> dict:
        t0 = _now()
        img = mi.render(scene, spp=1, seed=seed)
        dr.eval(img)
        dr.sync_thread()
        return {"total": 1e3 * (_now() - t0)}

    return once


def step_runner(method: Method, lr: float, render: Callable[..., Any] | None = None
                ) -> Callable[[int], dict]:
    """One optimisation step (ms), in total and by phase, each closed by ``dr.sync_thread``;
    ``render`` (default the method's own) renders with the parameters."""
    import drjit as dr
    import mitsuba as mi

    render = render or method.render

    scene = method.scene
    params = mi.traverse(scene)
    params.keep(method.keys)
    opt = mi.ad.Adam(lr=lr)
    for k in method.keys:
        opt[k] = params[k]
    params.update(opt)
    dr.sync_thread()
    target: list = []

    def once(seed: int) -> dict:
        t0 = _now()
        img = render(scene, params, spp=1, seed=seed)
        dr.eval(img)
        dr.sync_thread()
        t1 = _now()
        if not target:
            target.append(dr.full(mi.TensorXf, 0.5, img.shape))
        loss = dr.mean(dr.square(img - target[0]), axis=None)
        dr.backward(loss)
        dr.sync_thread()  # DESIGN.md "Races": before the optimiser step
        t2 = _now()
        opt.step()
        dr.sync_thread()
        t3 = _now()
        params.update(opt)
        dr.sync_thread()
        t4 = _now()
        return {"total": 1e3 * (t4 - t0), "render": 1e3 * (t1 - t0), "backward": 1e3 * (t2 - t1),
                "adam": 1e3 * (t3 - t2), "update": 1e3 * (t4 - t3), "loss": float(np.array(loss).ravel()[0])}

    return once


def update_runner(method: Method) -> Callable[[int], dict]:
    """``params.update()`` alone after touching the geometry (ours: proxy + BVH; volprim: bboxes + BVH)."""
    import drjit as dr
    import mitsuba as mi

    params = mi.traverse(method.scene)
    key = method.keys[0]  # the geometry parameter (centers / data)
    one = dr.opaque(mi.Float, 1.0)  # a new variable each time, so that update() sees a change

    def once(seed: int) -> dict:
        params[key] = params[key] * one
        dr.eval(params[key])
        dr.sync_thread()
        t0 = _now()
        params.update()
        dr.sync_thread()
        return {"total": 1e3 * (_now() - t0)}

    return once


def interleaved(runners: list[Callable[[int], dict]], reps: int) -> list[dict]:
    """Times each runner: two warm-ups (the first compiles), then ``reps`` runs.

    The runners take turns within each repetition, so that both methods see
    the same machine state (this 2-core machine's timings drift by ~30%).

    Returns:
        Per runner: the median of every phase, ``first`` (the first call's
        total), ``min`` and all ``runs`` (totals).
    """
    first = [r(0)["total"] for r in runners]
    for r in runners:
        r(1)
    runs: list[list[dict]] = [[] for _ in runners]
    for i in range(reps):
        for j, r in enumerate(runners):
            runs[j].append(r(2 + i))
    out = []
    for j in range(len(runners)):
        med = {k: statistics.median(x[k] for x in runs[j]) for k in runs[j][0]}
        totals = [x["total"] for x in runs[j]]
        med.update(first=first[j], min=min(totals), runs=totals)
        out.append(med)
    return out


# ------------------------------------------------------------------------ run

@dataclass
class MethodResult:
    name: str
    hits_per_ray: float
    hit_fraction: float
    disk_hits_per_ray: float | None
    mean_value: float
    forward: dict = field(default_factory=dict)
    step: dict = field(default_factory=dict)
    update_only: dict = field(default_factory=dict)
    mrh_forward: float = 0.0
    mrh_step: float = 0.0


@dataclass
class CaseResult:
    count: int
    res: int
    rays: int
    reps: int
    ours: MethodResult
    volprim: MethodResult
    ratios: dict = field(default_factory=dict)
    loadavg: float = 0.0
    proxy: str = ""
    ours_mi_step: dict = field(default_factory=dict)


def probe(method: Method) -> MethodResult:
    """Hit counts and the mean image value (sanity) of one method."""
    import mitsuba as mi

    hs = method.count_hits(method.scene)
    img = np.array(mi.render(method.scene, spp=1, seed=0))
    return MethodResult(method.name, hs["hits"], hs["hit_fraction"], hs.get("disk_hits"),
                        float(img[:, :, :3].mean()))


def run_case(cfg: BenchConfig, count: int, res: int) -> CaseResult:
    surfels = make_surfels(cfg, count)
    rays = res * res
    reps = cfg.big_reps if count * rays >= cfg.big_work else cfg.reps
    methods = [ours_method(cfg, surfels, res), volprim_method(cfg, surfels, res)]
    results = [probe(m) for m in methods]
    fwd = interleaved([forward_runner(m.scene) for m in methods], reps)
    import mitsuba as mi

    step = interleaved([step_runner(m, cfg.lr) for m in methods]
                       + [step_runner(methods[0], cfg.lr, mi.render)], reps)
    upd = interleaved([update_runner(m) for m in methods], reps)
    ours_mi_step = step.pop()
    for r, f, st, u in zip(results, fwd, step, upd):
        work = rays * r.hits_per_ray / 1e6
        r.forward, r.step, r.update_only = f, st, u
        r.mrh_forward = work / (f["total"] / 1e3)
        r.mrh_step = work / (st["total"] / 1e3)
    ours, vp = results
    ratios = {
        "forward_time": ours.forward["total"] / vp.forward["total"],
        "step_time": ours.step["total"] / vp.step["total"],
        "forward_per_hit": ours.mrh_forward / vp.mrh_forward,
        "step_per_hit": ours.mrh_step / vp.mrh_step,
        "step_time_mi_render": ours_mi_step["total"] / vp.step["total"],
    }
    if ours.disk_hits_per_ray:
        scale = ours.disk_hits_per_ray / ours.hits_per_ray
        ratios["forward_per_disk_hit"] = ratios["forward_per_hit"] * scale
        ratios["step_per_disk_hit"] = ratios["step_per_hit"] * scale
    return CaseResult(count, res, rays, reps, ours, vp, ratios, loadavg=os.getloadavg()[0],
                      proxy=ours_proxy(cfg, count, res), ours_mi_step=ours_mi_step)


def machine_info(cfg: BenchConfig) -> dict:
    import drjit as dr
    import mitsuba as mi

    llvm = ".".join(str(v) for v in dr.detail.llvm_version()) if cfg.variant.startswith("llvm") else None
    return {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "host": platform.node(), "platform": platform.platform(), "python": platform.python_version(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(), "drjit_threads": dr.thread_count(),
        "mitsuba": mi.__version__, "drjit": dr.__version__, "llvm": llvm, "variant": cfg.variant,
        "loadavg_start": os.getloadavg()[0],
    }


# --------------------------------------------------------------------- report

def _f(x: float, nd: int = 1) -> str:
    return f"{x:.{nd}f}"


def markdown(cases: list[CaseResult], info: dict, cfg: BenchConfig) -> str:
    lines = [
        "# Traversal benchmark: claygs_clay vs volprim_rf_basic",
        "",
        f"{info['date']}, {info['processor']}, {info['cpu_count']} cores, Dr.Jit {info['drjit']} "
        f"({info['drjit_threads']} threads), Mitsuba {info['mitsuba']}, LLVM {info['llvm']}, "
        f"`{info['variant']}`. Unit sphere, camera at {CAMERA_ORIGIN}, 1 spp; volprim on "
        f"`{cfg.volprim_shape}` of thickness {cfg.thickness}·s; opacity {cfg.opacity}; "
        f"claygs_clay AOVs: {cfg.aovs or 'none'}, min_transmittance "
        f"{cfg.min_transmittance if cfg.min_transmittance is not None else 'default (1e-3)'} "
        f"(volprim stops at 1e-2). Times are medians (ms), ours and volprim interleaved. "
        f"1-min load average {info['loadavg_start']:.2f} at the start, {info.get('loadavg_end', 0):.2f} "
        f"at the end (other processes share the cores).",
        "",
        "Ratios: time ours/volprim (< 1: ours faster); per-hit = Mrays·hits/s ours/volprim "
        "(>= 1: target met). Hits are each loop's composited primitives (ours: surfels met inside "
        "their κσ disk, as counted by the features in brackets; volprim: ellipsoid shells); Mrh/s = "
        "rays × hits/ray / time / 1e6.",
        "",
        "## Forward",
        "",
        "| N | res | hits/ray ours (disk) | hits/ray vp | ms ours | ms vp | time ratio | Mrh/s ours | Mrh/s vp | per-hit ratio |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in cases:
        o, v = c.ours, c.volprim
        lines.append(f"| {c.count} | {c.res}² | {_f(o.hits_per_ray, 2)} ({_f(o.disk_hits_per_ray, 2)}) | "
                     f"{_f(v.hits_per_ray, 2)} | "
                     f"{_f(o.forward['total'])} | {_f(v.forward['total'])} | {_f(c.ratios['forward_time'], 2)} | "
                     f"{_f(o.mrh_forward)} | {_f(v.mrh_forward)} | **{_f(c.ratios['forward_per_hit'], 2)}** |")
    lines += [
        "",
        "## Forward + backward + Adam + update (one optimisation step)",
        "",
        "Each renders as its optimisation does: ours through `mi_claygs.render.differentiable.render` "
        "(the adjoint replays the recorded hits), volprim through `mi.render` (the adjoint re-traces "
        "the primal). *ours via mi.render*: the same step of ours through `mi.render` (its adjoint "
        "traces the rays again), as a hand-written loop calling `mi.render` pays. Proxy: ours, as "
        "the optimiser picks it for a training step.",
        "",
        "| N | res | proxy | ms ours | ms vp | time ratio | Mrh/s ours | Mrh/s vp | per-hit ratio | ms ours via mi.render | its ratio |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in cases:
        o, v = c.ours, c.volprim
        lines.append(f"| {c.count} | {c.res}² | {c.proxy} | {_f(o.step['total'])} | {_f(v.step['total'])} | "
                     f"{_f(c.ratios['step_time'], 2)} | {_f(o.mrh_step)} | {_f(v.mrh_step)} | "
                     f"**{_f(c.ratios['step_per_hit'], 2)}** | {_f(c.ours_mi_step['total'])} | "
                     f"{_f(c.ratios['step_time_mi_render'], 2)} |")
    lines += [
        "",
        "## Where the step's time goes (ms; ours / volprim)",
        "",
        "render = primal pass with AD bookkeeping; backward = `dr.backward` (ours: the replayed "
        "hits' adjoint; volprim: re-traced primal + adjoint pass); update = `params.update(opt)` (ours: proxy + BVH; volprim: bboxes + BVH); "
        "update-only = `params.update()` after touching the geometry; first = first step "
        "(JIT compile or kernel-cache load).",
        "",
        "| N | res | render | backward | adam | update | update-only | first fwd | first step |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in cases:
        o, v = c.ours, c.volprim

        def pair(a: float, b: float) -> str:
            return f"{_f(a)} / {_f(b)}"

        lines.append(f"| {c.count} | {c.res}² | {pair(o.step['render'], v.step['render'])} | "
                     f"{pair(o.step['backward'], v.step['backward'])} | {pair(o.step['adam'], v.step['adam'])} | "
                     f"{pair(o.step['update'], v.step['update'])} | {pair(o.update_only['total'], v.update_only['total'])} | "
                     f"{pair(o.forward['first'], v.forward['first'])} | {pair(o.step['first'], v.step['first'])} |")
    lines += ["", "Sanity: mean RGB of the forward image (ours / volprim) and fraction of rays with a hit:", ""]
    for c in cases:
        lines.append(f"- N={c.count}, {c.res}²: mean {_f(c.ours.mean_value, 3)} / {_f(c.volprim.mean_value, 3)}, "
                     f"hit rays {_f(c.ours.hit_fraction, 3)} / {_f(c.volprim.hit_fraction, 3)}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    import drjit as dr
    import mitsuba as mi

    mi.set_variant(cfg.variant)
    import mi_claygs

    mi_claygs.register()
    info = machine_info(cfg)
    print(f"bench_traversal: {info['cpu_count']} cores, {info['drjit_threads']} Dr.Jit threads, "
          f"{cfg.variant}, counts {list(cfg.counts)}, res {list(cfg.resolutions)}, reps {cfg.reps}", flush=True)
    cases: list[CaseResult] = []
    t_all = _now()
    for count in cfg.counts:
        for res in cfg.resolutions:
            t0 = _now()
            c = run_case(cfg, count, res)
            cases.append(c)
            print(f"  N={count:>6} {res:>4}²: hits/ray {c.ours.hits_per_ray:.2f} / {c.volprim.hits_per_ray:.2f}; "
                  f"fwd {c.ours.forward['total']:.1f} / {c.volprim.forward['total']:.1f} ms; "
                  f"step {c.ours.step['total']:.1f} / {c.volprim.step['total']:.1f} ms "
                  f"(update {c.ours.step['update']:.1f} / {c.volprim.step['update']:.1f}); "
                  f"per-hit ratio fwd {c.ratios['forward_per_hit']:.2f}, step {c.ratios['step_per_hit']:.2f} "
                  f"[{_now() - t0:.0f} s, load {c.loadavg:.2f}]", flush=True)
            dr.flush_malloc_cache()
    info["wall_s"] = _now() - t_all
    info["loadavg_end"] = os.getloadavg()[0]
    md = markdown(cases, info, cfg)
    write_results(cfg.out, md, {"machine": info, "config": asdict(cfg),
                                 "cases": [asdict(x) for x in cases]}, info["wall_s"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
