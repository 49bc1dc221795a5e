"""Per-iteration speed of the default model against a baseline commit, measured in one run.

For each case (image size, initial surfels, the clay phase with both branches or the RGB phase
with the reflective one) a fresh process per commit builds the trainer of the default
configuration on the generated chrome dimpled sphere (densification off in the timed window),
takes ``--warmup`` iterations (they compile the kernels) and then times ``--iters`` more, each
closed by ``dr.sync_thread``. The two commits alternate, ``--reps`` times, so that both see the
same machine; the table gives the medians of process CPU seconds (all threads: steadier than
wall time on shared cores) and of wall seconds per iteration, and the ratio baseline / HEAD.

    python bench/bench_speed.py --baseline 4992f6d                      # 128², 20k, both phases
    python bench/bench_speed.py --baseline 4992f6d --res 128,256 --surfels 20000,50000

The baseline runs from a temporary ``git worktree`` (this script's own copy times it, so it
can be older than the script); so does ``--head REV`` (default: the working tree), which keeps
edits made while the bench runs out of its timings.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: What one timing process runs (argv: res, surfels, phase, warmup, iters).
PROBE = r"""
import json, sys, time
from dataclasses import replace
root, res, n, phase, warmup, iters = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], int(sys.argv[5]), int(sys.argv[6])
sys.path.insert(0, root)
sys.path.insert(0, root + "/bench")
import drjit as dr, mi_claygs
assert mi_claygs.__file__.startswith(root), mi_claygs.__file__
mi_claygs.set_variant("llvm_ad_rgb")
import argparse, common
from mi_claygs.clay.registry import attach_clay
from mi_claygs.data.loaders import load_dataset
from mi_claygs.train import Trainer, preset
path = common.build_named_scene(argparse.ArgumentParser(), "chrome-dimpled", res=res, views=16, spp=16)
c = preset("default")
c.data.res, c.model.surfels, c.run.checkpoint_every = 1, n, 0
c.schedule.iters, c.schedule.clay_iters = 10 ** 6, (10 ** 6 if phase == "clay" else 0)
c.densify = replace(c.densify, densify_from=10 ** 9)
tr = Trainer(c, attach_clay(load_dataset(path), "rendered"), progress=False)
for _ in range(warmup):
    tr.step()
dr.sync_thread()
cpu, wall = [], []
for _ in range(iters):
    c0, w0 = time.process_time(), time.perf_counter()
    tr.step()
    dr.sync_thread()
    cpu.append(time.process_time() - c0)
    wall.append(time.perf_counter() - w0)
print("RESULT", json.dumps({"cpu": cpu, "wall": wall, "surfels": tr.surfel_count}))
"""


def measure(tree: Path, res: int, surfels: int, phase: str, warmup: int, iters: int) -> dict:
    """One process's per-iteration CPU and wall seconds at ``tree``."""
    r = subprocess.run([sys.executable, "-c", PROBE, str(tree), str(res), str(surfels), phase,
                        str(warmup), str(iters)], cwd=tree, capture_output=True, text=True,
                       env={**__import__("os").environ, "PYTHONPATH": str(tree)})
    line = next((x for x in r.stdout.splitlines() if x.startswith("RESULT ")), None)
    if r.returncode != 0 or line is None:
        raise SystemExit(f"bench_speed: the timing run at {tree} failed:\n{r.stderr[-2000:]}")
    return json.loads(line[7:])


def main(argv: list[str] | None = None) -> int:
    from common import write_results

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", required=True, help="the commit to compare against (e.g. 4992f6d)")
    p.add_argument("--head", default=None, help="the commit to time against it (default: the working tree)")
    p.add_argument("--res", default="128", help="image sizes, comma-separated")
    p.add_argument("--surfels", default="20000", help="initial surfel counts, comma-separated")
    p.add_argument("--phases", default="clay,rgb", help="clay (both branches), rgb (reflective only)")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--iters", type=int, default=5)
    p.add_argument("--reps", type=int, default=2, help="alternations of the two commits")
    p.add_argument("--name", default="speed", help="results file stem in bench/results")
    args = p.parse_args(argv)
    try:
        sizes = [int(x) for x in args.res.split(",")]
        counts = [int(x) for x in args.surfels.split(",")]
    except ValueError:
        p.error("--res and --surfels take comma-separated integers, e.g. --res 128,256")
    phases = [x for x in args.phases.split(",") if x]
    if not phases or set(phases) - {"clay", "rgb"}:
        p.error("--phases takes clay and/or rgb")
    head = subprocess.run(["git", "rev-parse", "--short", args.head or "HEAD"], cwd=ROOT,
                          capture_output=True, text=True).stdout.strip()
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base, tip = Path(tmp) / "baseline", ROOT
        trees = [(base, args.baseline, "--baseline")]
        if args.head:
            tip = Path(tmp) / "head"
            trees.append((tip, args.head, "--head"))
        for tree, rev, flag in trees:
            r = subprocess.run(["git", "worktree", "add", "--detach", "-f", str(tree), rev],
                               cwd=ROOT, capture_output=True, text=True)
            if r.returncode != 0:
                p.error(f"{flag} {rev}: git worktree add failed: {r.stderr.strip()}")
            (tree / "bench" / "common.py").write_text((ROOT / "bench" / "common.py").read_text())
            # One copy of the generated scenes for every tree: both time the same data.
            (ROOT / "bench" / "results").mkdir(exist_ok=True)
            if not (tree / "bench" / "results").exists():
                (tree / "bench" / "results").symlink_to(ROOT / "bench" / "results")
        try:
            for res in sizes:
                for n in counts:
                    for phase in phases:
                        got: dict[str, list] = {"head": [], "base": []}
                        for _ in range(args.reps):
                            for key, tree in (("base", base), ("head", tip)):
                                got[key].append(measure(tree, res, n, phase, args.warmup, args.iters))
                        row = {"res": res, "surfels": n, "phase": phase}
                        for key in ("base", "head"):
                            row[key + " cpu"] = statistics.median(x for g in got[key] for x in g["cpu"])
                            row[key + " wall"] = statistics.median(x for g in got[key] for x in g["wall"])
                        row["cpu ratio"] = row["base cpu"] / row["head cpu"]
                        row["wall ratio"] = row["base wall"] / row["head wall"]
                        rows.append(row)
                        print(row, flush=True)
        finally:
            for tree, _, _ in trees:
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                               capture_output=True)
    lines = [f"# Iteration speed: HEAD ({head}) against {args.baseline}", "",
             "| image | surfels | phase | baseline CPU s | HEAD CPU s | CPU ratio | baseline wall s | "
             "HEAD wall s | wall ratio |", "|---" * 9 + "|"]
    for r in rows:
        lines.append(f"| {r['res']}² | {r['surfels']} | {r['phase']} | {r['base cpu']:.3f} | {r['head cpu']:.3f} "
                     f"| **{r['cpu ratio']:.2f}×** | {r['base wall']:.3f} | {r['head wall']:.3f} | {r['wall ratio']:.2f}× |")
    lines += ["", f"Medians over {args.reps} alternations × {args.iters} iterations after {args.warmup} "
              "warm-up iterations; CPU = process CPU seconds per iteration (all threads)."]
    write_results(args.name, "\n".join(lines) + "\n", {"args": vars(args), "head": head, "rows": rows},
                  time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
