"""Digests of a tiny, deterministic run, to show that a refactor changes nothing, bit for bit.

Trains three 60-iteration runs on a 32² synthetic scene with one thread (the adjoint's atomics
are order-dependent with several): the default model (forward-shaded clay with a reflectance per
surfel, the carved hull, densification, the clay phase then RGB), the paper's model and the RGS
baseline. For each it prints SHA-256 digests of every checkpoint array (surfels, Adam moments,
densification statistics), of the loss history, of a render of the first training view and of
the fused mesh. Run it at two commits on the same machine and compare the lines::

    git worktree add /tmp/before REV          # the commit before the change
    cp bench/bench_equivalence.py /tmp/before/bench/   # this script runs there too
    (cd /tmp/before && PYTHONPATH=. python bench/bench_equivalence.py /tmp/eq-before)
    python bench/bench_equivalence.py /tmp/eq-after --data /tmp/eq-before/scene
    diff /tmp/eq-before/digests.json /tmp/eq-after/digests.json

Digests depend on the machine's LLVM code generation: compare runs of one machine only.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

#: The runs: (name, configuration overrides of the tiny setting).
RUNS = (("default", {}),
        ("paper", {"clay_branch": "colour", "lambda_normal": 0.05, "normal_edges": "keep", "init_carve": 0.0}),
        ("baseline", {"lambda_clay": 0.0, "init_carve": 0.0}))


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path, help="folder for the data, the runs and digests.json")
    p.add_argument("--data", type=Path, help="reuse this scene (e.g. the other commit's) instead of rendering one")
    args = p.parse_args(argv)

    import drjit as dr

    import mi_claygs

    mi_claygs.set_variant("llvm_ad_rgb")
    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.synth.scene import default_scene_config, render_dataset
    try:
        from mi_claygs.train import Trainer, apply_overrides, fuse_mesh, preset
    except ImportError:   # a commit from before mi_claygs.train's face (up to 9ed4ea6)
        from mi_claygs.train.config import apply_overrides, preset
        from mi_claygs.train.outputs import fuse_mesh
        from mi_claygs.train.trainer import Trainer

    args.out.mkdir(parents=True, exist_ok=True)
    data = args.out / "scene"
    if args.data is not None and args.data.resolve() != data.resolve():
        shutil.rmtree(data, ignore_errors=True)
        shutil.copytree(args.data, data)
    elif not (data / "scene.json").is_file():
        render_dataset(replace(default_scene_config(), views=16, test_views=2, width=32, height=32,
                               spp=8, clay_spp=8, max_depth=3), data, progress=False)
    dataset = attach_clay(load_dataset(data), "rendered")
    dr.set_thread_count(1)   # after loading: Mitsuba's parallel scene loading needs its pool
    out = {}
    for name, overrides in RUNS:
        c = preset("fast")
        c.data.res, c.model.surfels, c.model.env_height, c.render.max_hits = 1, 1500, 8, 24
        c.schedule.iters, c.schedule.clay_iters = 60, 30
        c.densify = replace(c.densify, densify_from=20, densify_until=50, densify_every=20, max_surfels=2500)
        c.run.out, c.run.checkpoint_every = str(args.out / name), 0
        apply_overrides(c, overrides, source="bench_equivalence")
        trainer = Trainer(c, dataset, progress=False)
        history = [{k: v for k, v in h.items() if k != "seconds"} for h in trainer.train()]
        arrays = trainer.state_arrays()
        arrays.pop("meta")
        render = trainer.render_view(trainer.views[0], spp=2)
        mesh = fuse_mesh(trainer, resolution=48)
        out[name] = {
            "arrays": _digest(*(np.frombuffer(k.encode(), np.uint8) for k in sorted(arrays)),
                              *(arrays[k] for k in sorted(arrays))),
            "history": hashlib.sha256(json.dumps(history, sort_keys=True).encode()).hexdigest()[:16],
            "render": _digest(*(render[k] for k in sorted(render))),
            "mesh": _digest(np.asarray(mesh.vertices)),
            "surfels": trainer.surfel_count, "last": history[-1]}
        print(name, json.dumps(out[name]), flush=True)
    (args.out / "digests.json").write_text(json.dumps(out, indent=1, sort_keys=True))
    print(f"wrote {args.out / 'digests.json'}")


if __name__ == "__main__":
    main()
