"""The scheduler's other job: `optimize DATASET DATASET --scheduler dask --workers 2` runs one
reconstruction per dataset on a 2-worker local Dask cluster and writes a summary table."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import pytest

from mi_claygs import scheduler
from mi_claygs.batch import split_argv

TINY = ["--preset", "fast", "--res", "1", "--iters", "3", "--clay-iters", "2", "--surfels", "400",
        "--env-height", "8", "--max-hits", "16", "--densify-from", "100", "--densify-until", "100",
        "--mesh-resolution", "32"]


def test_split_argv_keeps_every_other_option():
    argv = ["a", "b", "--out", "x", "--scheduler", "dask", "--workers=2", "-q", "--iters", "3"]
    assert split_argv(argv, ["a", "b"]) == ["--iters", "3"]


def test_bad_scheduler_is_named():
    with pytest.raises(scheduler.SchedulerError, match="tcp://HOST:8786"):
        scheduler.check_spec("somewhere", 1)
    with pytest.raises(scheduler.SchedulerError, match="--workers 0"):
        scheduler.check_spec("dask", 0)


def test_many_datasets_on_two_dask_workers(llvm, tmp_path, capsys):
    from mi_claygs.optimize import main
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    data = []
    for k, mesh in enumerate(("sphere", "dimpled")):
        d = tmp_path / mesh
        render_dataset(replace(default_scene_config(), mesh=mesh, views=8, test_views=1, width=24,
                               height=24, spp=4, clay_spp=4, max_depth=2, seed=k), d, progress=False)
        data.append(str(d))
    root = tmp_path / "runs"
    rc = main([*data, "--out", str(root), "--scheduler", "dask", "--workers", "2", *TINY])
    out = capsys.readouterr().out
    assert rc == 0, out
    rows = list(csv.DictReader(open(root / "summary.csv")))
    assert [r["dataset"] for r in rows] == [str((tmp_path / m).resolve()) for m in ("sphere", "dimpled")]
    assert all(r["status"] == "done" and r["psnr"] for r in rows)
    assert all(float(r["hull_chamfer"]) > 0 and float(r["hull_smooth_normal_mae_deg"]) > 0 for r in rows)   # the floor
    for m in ("sphere", "dimpled"):
        assert json.loads((root / m / "metrics.json").read_text())["psnr"] > 0
    assert "sphere" in out and "dimpled" in out and "summary.csv" in out
    # a second time without --force: each run refuses, the summary says so, the status is 1
    assert main([*data, "--out", str(root), *TINY, "-q"]) == 1
    rows = list(csv.DictReader(open(root / "summary.csv")))
    assert all("already holds results" in r["status"] for r in rows)


def test_an_existing_cluster_by_its_address(tmp_path):
    """--scheduler ADDRESS: the same jobs on a cluster started elsewhere (here: in this test)."""
    distributed = pytest.importorskip("distributed")
    from mi_claygs.clay import pair_sources
    from mi_claygs.clay.pairs import PairsConfig, generate

    cfg = PairsConfig(count=2, meshes=tuple(pair_sources.resolve_meshes(["procedural"])),
                      envs=tuple(pair_sources.resolve_envs(["studio"])), res=16, spp=1, clay_spp=1,
                      max_depth=2)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=40) as cluster:
        res = generate(tmp_path / "p", cfg, scheduler=cluster.scheduler_address, progress=False)
    assert res["rendered"] == 2
    assert len((tmp_path / "p" / "manifest.jsonl").read_text().splitlines()) == 2
    with pytest.raises(scheduler.SchedulerError, match="cannot reach a Dask scheduler"):
        with scheduler.client("tcp://127.0.0.1:9", 1, connect_timeout=2):
            pass
