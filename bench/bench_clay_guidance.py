"""Does clay guidance help? Clay-guided vs the RGS baseline, and the paper's detaching ablation.

For each generated reflective scene (none of them used by the tests), the same
optimisation runs twice at equal iterations: ``--clay rendered`` (the method, the
product's defaults) and ``--lambda-clay 0 --init-carve 0`` (Reflective Gaussian
Splatting without the clay branch, from the uncarved visual hull: no clay read).
Chamfer (NeRO protocol), normal MAE and PSNR on the test views go to
``bench/results/clay_guidance.{json,md}``. ``--ablation SCENE`` adds the
detaching ablation (none / p / pts without N_smooth / pts / ptsn).

    python bench/bench_clay_guidance.py                 # 4 scenes x 2 runs, 600 iterations
    python bench/bench_clay_guidance.py --quick         # smaller, for a smoke test
    python bench/bench_clay_guidance.py --iters 2400 --clay-iters 2400 \
        --scenes gold-knot,chrome-dimpled,ceramic-torus  # the README's evidence
    python bench/bench_clay_guidance.py --scenes "" --ablation chrome-dimpled --name ablation
"""

from __future__ import annotations

import argparse
import json

from common import (ABLATION, METHODS, RESULTS, SCENES, Reference, add_run_options, build_scene,
                    depth_error_figure, floor_chamfer, fmt, make_trainer, parse_set, run,
                    settings_line, split_methods, starts, where_cell)

def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="64 px, 24 views, 200 iterations (clay 70), the first scene; options given "
                        "with it override these")
    add_run_options(p)
    p.add_argument("--scenes", default=",".join(s[0] for s in SCENES))
    p.add_argument("--methods", default="clay-guided,RGS baseline",
                   help=f"comma-separated, of: {', '.join(METHODS)}")
    p.add_argument("--baseline-from", default="",
                   help="results stem whose RGS-baseline rows the averages compare against "
                        "when --methods leaves the baseline out")
    p.add_argument("--ablation", default="", help="scene name for the detaching ablation")
    p.add_argument("--seed", type=int, default=0,
                   help="training seed (initialisation, view order); repeat a run with others to "
                        "measure the run-to-run spread (runs in results/runs/<sizes>/.../seed-N)")
    p.add_argument("--name", default="clay_guidance",
                   help="results file stem in bench/results (run the ablation apart with another name)")
    quick = {"res": 64, "iters": 200, "clay_iters": 70, "views": 24}
    if p.parse_known_args()[0].quick:   # its sizes are defaults: an option given with it counts
        p.set_defaults(**quick, scenes=SCENES[0][0])
    args = p.parse_args()

    settings = parse_set(p, args.set)
    methods, unknown = split_methods(args.methods)
    if unknown:
        p.error(f"--methods: unknown {unknown}; choose from {', '.join(METHODS)}")
    baseline_rows = None
    if args.baseline_from:   # checked before any work: the baseline rows of an earlier run
        path = RESULTS / f"{args.baseline_from}.json"
        if not path.is_file():
            p.error(f"--baseline-from {args.baseline_from}: no {path}; run the baseline first")
        old = json.loads(path.read_text())
        was = {"init": "hull", "seed": 0, "set": []}   # settings older results files do not record
        # Not clay_iters: without clay (--lambda-clay 0) there is no clay phase to time.
        differ = [k for k in ("res", "iters", "views", "spp", "surfels", "init", "seed", "set")
                  if old["args"].get(k, was.get(k)) != getattr(args, k)]
        if differ:
            p.error(f"--baseline-from {args.baseline_from}: its {', '.join(differ)} differ from this run's")
        baseline_rows = [r for r in old["rows"] if r["method"] == "RGS baseline"]
    # The default run keeps the historical figure names; any other gets its name as a suffix.
    suffix = "" if methods == ["clay-guided", "RGS baseline"] and args.name == "clay_guidance" \
        else "_" + args.name

    import mi_claygs

    mi_claygs.set_variant(args.variant)
    RESULTS.mkdir(parents=True, exist_ok=True)
    common = dict(iters=args.iters, clay_iters=args.clay_iters, surfels=args.surfels, init=args.init,
                  seed=args.seed, **settings)
    # One folder per set of sizes: a --quick run must not replace a full run's outputs.
    sizes = (f"{args.res}px-{args.views}v-{args.spp}spp-{args.surfels}s-{args.iters}it-"
             f"{args.clay_iters}clay")
    runs = RESULTS / "runs" / sizes / ("" if args.init == "hull" else f"init-{args.init}")
    if args.seed:
        runs = runs / f"seed-{args.seed}"
    for key, value in settings.items():
        runs = runs / f"{key}-{value}"
    start_of = starts(common, methods)   # label -> overrides, the same for every scene
    rows = []
    for name, mesh, material, env in SCENES:
        if name not in args.scenes.split(","):
            continue
        try:
            data = build_scene(name, mesh, material, env, res=args.res, views=args.views,
                               spp=args.spp)
        except ValueError as e:   # an environment that is not installed
            print(f"[{name}] skipped: {e}", flush=True)
            continue
        ref = Reference(data)
        rows.append({"scene": name, "method": "visual hull", "chamfer": ref.chamfer(ref.hull),
                     "normal_mae_deg": None, "psnr": None, "ssim": None, "surfels": None,
                     "wall_seconds": None, "from_hull": 0.0, "from_truth": ref.hull_from_truth(),
                     "signed_truth": ref.hull_signed_from_truth()})
        # The untrained surfels of each start the methods use (the hull, carved or not), fused
        # as a run's mesh: what training starts from. The first also gives the floor (any
        # trainer of the scene renders the same training views).
        from mi_claygs.geometry import FusionError
        from mi_claygs.train import fuse_mesh

        for k, (label, extra) in enumerate(start_of.items()):
            untrained = make_trainer(data, None, **{**common, **extra})
            if k == 0:
                rows.append({"scene": name, "method": "true surface, fused (the floor)",
                             "chamfer": floor_chamfer(untrained, ref), "normal_mae_deg": None,
                             "psnr": None, "ssim": None, "surfels": None, "wall_seconds": None})
            try:
                start_chamfer = ref.chamfer(fuse_mesh(untrained))
            except FusionError as e:   # random surfels may fuse to nothing
                print(f"[{name}] the untrained surfels give no mesh: {e}", flush=True)
                start_chamfer = None
            del untrained
            rows.append({"scene": name, "method": f"untrained surfels {label}",
                         "chamfer": start_chamfer, "normal_mae_deg": None,
                         "psnr": None, "ssim": None, "surfels": args.surfels, "wall_seconds": None})
        folders = {}
        for method, (folder, extra) in METHODS.items():
            if method not in methods:
                continue
            print(f"[{name}] {method} ...", flush=True)
            folders[method] = runs / name / folder
            m = run(data, folders[method], **{**common, **extra})
            m.update(ref.surfel_distances(folders[method]))
            rows.append({"scene": name, "method": method, **m})
            print(f"   {m}", flush=True)
        fig = depth_error_figure(data, folders, RESULTS / f"depth_error_{name}{suffix}.png")
        print(f"   depth error (clay | {' | '.join(folders)}): {fig}", flush=True)
    ablation = []
    if args.ablation:
        spec = next(s for s in SCENES if s[0] == args.ablation)
        data = build_scene(*spec, res=args.res, views=args.views, spp=args.spp)
        ref = Reference(data)
        for label, detach, smooth in ABLATION:
            print(f"[ablation {label}] ...", flush=True)
            folder = runs / f"ablation-{detach}-{int(smooth)}"
            m = run(data, folder, **{**common, "detach": detach, "smooth_normal": smooth})
            m.update(ref.surfel_distances(folder))
            ablation.append({"detach": label, **m})
    (RESULTS / f"{args.name}.json").write_text(json.dumps({"args": vars(args), "rows": rows,
                                                            "ablation": ablation}, indent=2))
    lines = [settings_line(args, settings), "",
             "| scene | method | Chamfer ↓ | normal MAE ° ↓ | PSNR ↑ | surfels | s | "
             "opaque surfels from the hull / from the truth / signed from the truth (median, radii; "
             "− inside) |", "|" + "---|" * 8]
    for r in rows:
        where = where_cell(r)
        lines.append(f"| {r['scene']} | {r['method']} | {fmt(r['chamfer'])} | {fmt(r['normal_mae_deg'])} | "
                     f"{fmt(r['psnr'])} | {r['surfels'] or '—'} | "
                     f"{'—' if r['wall_seconds'] is None else round(r['wall_seconds'])} | {where} |")
    by = {}
    for r in rows:
        by.setdefault(r["method"], []).append(r)
    if baseline_rows is not None and "RGS baseline" not in by:
        scenes = {r["scene"] for r in rows}
        by["RGS baseline"] = [r for r in baseline_rows if r["scene"] in scenes]
        lines.append(f"\n(baseline rows from {args.baseline_from}.json)")
    import numpy as np

    if "RGS baseline" in by:
        b = by["RGS baseline"]
        for method in (m for m in by if m in METHODS and m != "RGS baseline"):
            a = by[method]
            for key, label in (("chamfer", "Chamfer"), ("normal_mae_deg", "normal MAE")):
                va = np.mean([r[key] for r in a if r[key] is not None])
                vb = np.mean([r[key] for r in b if r[key] is not None])
                lines.append(f"\naverage {label}: {method} {va:.4f} vs baseline {vb:.4f} "
                             f"({100 * (va - vb) / vb:+.1f}%)")
    hull = [r["chamfer"] for r in by.get("visual hull", [])]
    if hull:
        start = " (the initialisation)" if args.init == "hull" else ""
        lines.append(f"\naverage Chamfer of the visual hull{start}: {np.mean(hull):.4f}")
    floor = [r["chamfer"] for r in by.get("true surface, fused (the floor)", [])]
    if floor:
        lines.append(f"\naverage Chamfer of the true surface's depth fused as a run's mesh (the "
                     f"floor of the mesh extraction): {np.mean(floor):.4f}")
    for label in start_of:
        untrained = [r["chamfer"] for r in by.get(f"untrained surfels {label}", [])
                     if r["chamfer"] is not None]
        if untrained:
            lines.append(f"\naverage Chamfer of the untrained surfels {label} (where runs start): "
                         f"{np.mean(untrained):.4f}")
    if ablation:
        lines += ["", "| detached for RGB | Chamfer ↓ | normal MAE ° ↓ | PSNR ↑ | "
                  "opaque surfels from the hull / from the truth / signed |", "|---|---|---|---|---|"]
        for r in ablation:
            lines.append(f"| {r['detach']} | {fmt(r['chamfer'])} | {fmt(r['normal_mae_deg'])} | "
                         f"{fmt(r['psnr'])} | {where_cell(r)} |")
    text = "\n".join(lines) + "\n"
    (RESULTS / f"{args.name}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
