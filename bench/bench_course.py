"""How the fused surface's Chamfer evolves over one run of a preset.

Trains one run of a preset (default: ``default`` on the bundled default scene, what
``python -m mi_claygs.optimize`` runs) and, at the ``--checks`` iterations, fuses the surfels into
a mesh as the run's outputs would (``train.outputs.fuse_mesh``) and scores it against the dataset's
true mesh (NeRO protocol, test views). Results go to ``bench/results/<name>.{json,md}``.

    python bench/bench_course.py                                  # default command (~10 min)
    python bench/bench_course.py --set lambda_clay=0 --set init_carve=0 --name course_baseline
    python bench/bench_course.py --set surfels=40000 --set densify_until=0 --name course_40k
"""

from __future__ import annotations

import argparse
import json
import time

from common import RESULTS, parse_set


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default="", help="dataset folder with a true mesh (default: the "
                    "bundled default scene, built once into data/default as the optimiser does)")
    ap.add_argument("--preset", default="default", help="fast, default or paper")
    ap.add_argument("--checks", default="0,100,200,350,500,750,1000",
                    help="iterations to fuse and score at (those past the run's end are dropped)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a configuration field, e.g. --set lambda_clay=0 --set init_carve=0 (the RGS "
                         "baseline)")
    ap.add_argument("--name", default="course")
    args = ap.parse_args()

    from mi_claygs.train import apply_overrides, preset

    settings = parse_set(ap, args.set, reserved=(), base=args.preset)
    try:
        config = apply_overrides(preset(args.preset), settings, source="--set")
        if args.dataset:
            config.data.dataset = args.dataset
        config.run.checkpoint_every = 0
        config.validate()
        checks = sorted({int(x) for x in args.checks.split(",")})
    except ValueError as e:
        ap.error(str(e))
    checks = [c for c in checks if 0 <= c <= config.schedule.iters]

    import trimesh

    from mi_claygs.metrics import chamfer_nero
    from mi_claygs.train import Trainer, fuse_mesh, load_data

    dataset = load_data(config, progress=True)
    if dataset.mesh_path is None:
        ap.error(f"dataset {config.data.dataset or 'data/default'}: no true mesh to score against")
    truth = trimesh.load(dataset.mesh_path, force="mesh")
    cameras = [v.camera for v in dataset.test] or [v.camera for v in dataset.train]
    trainer = Trainer(config, dataset, progress=False)
    rows, t0 = [], time.perf_counter()
    for it in range(config.schedule.iters + 1):
        if it in checks:
            r = chamfer_nero(fuse_mesh(trainer), truth, cameras)
            rows.append({"iteration": it, "chamfer": r.chamfer,
                         "surfels": trainer.surfel_count, "seconds": round(time.perf_counter() - t0)})
            print(json.dumps(rows[-1]), flush=True)
        if it < config.schedule.iters:
            trainer.step()
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps({"args": vars(args), "rows": rows}, indent=2))
    lines = [f"preset {args.preset}, settings {settings or 'none'}", "",
             "| iteration | Chamfer | surfels |", "|---|---|---|"]
    lines += [f"| {r['iteration']} | {r['chamfer']:.4f} | {r['surfels']} |" for r in rows]
    (RESULTS / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
