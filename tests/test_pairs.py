"""Paired training data (mi_claygs.clay.pairs, `python -m mi_claygs.pairs`): the protocol's
random choices, the split by mesh, the same pairs from a 2-worker Dask cluster as from one
process, resuming after a kill, and the command's one-line errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mi_claygs.clay import pair_sources
from mi_claygs.clay.pairs import PairsConfig, generate, sample_spec
from mi_claygs.imageio import read_image
from mi_claygs.synth.materials import PRESETS

ROOT = Path(__file__).resolve().parents[1]


def _config(count: int, **kw) -> PairsConfig:
    return PairsConfig(count=count, meshes=tuple(pair_sources.resolve_meshes(["procedural"])),
                       envs=tuple(pair_sources.resolve_envs(["studio"])),
                       **{"res": 24, "spp": 2, "clay_spp": 2, "max_depth": 3, **kw})


def test_sample_choices_follow_the_protocol():
    cfg = _config(2000)
    specs = [sample_spec(cfg, i) for i in range(cfg.count)]
    assert specs[17] == sample_spec(cfg, 17)                  # a function of (seed, i) only
    assert sample_spec(_config(5, seed=1), 3) != specs[3]
    rough = np.array([s["material"]["roughness"] for s in specs])
    assert rough.min() >= 0.03 and rough.max() <= 0.3 and abs(rough.mean() - 0.165) < 0.01
    removed = np.mean([s["background"] == "removed" for s in specs])
    assert abs(removed - 0.3) < 0.04
    metallic = [s["material"]["metallic"] for s in specs]
    own = [PRESETS[s["material"]["preset"]].metallic for s in specs]
    assert all(m in (1.0, o) for m, o in zip(metallic, own))
    # metal presets are metal anyway: P(metallic = 1) = 0.7 + 0.3 * P(metal preset)
    p_metal = np.mean([o == 1.0 for o in own])
    assert abs(np.mean(np.array(metallic) == 1.0) - (0.7 + 0.3 * p_metal)) < 0.04
    assert {s["mesh"] for s in specs} == {"dimpled", "knot", "sphere", "torus"}


def test_split_is_by_mesh():
    cfg = _config(200, test_fraction=0.25)
    test = cfg.test_meshes()
    assert len(test) == 1 and test == _config(3, test_fraction=0.25).test_meshes()
    specs = [sample_spec(cfg, i) for i in range(cfg.count)]
    assert {s["mesh"] for s in specs if s["mesh"] in test} and \
        {s["mesh"] for s in specs if s["mesh"] not in test}


def _files(out: Path) -> dict[str, np.ndarray]:
    return {f"{d}/{p.name}": read_image(p) for d in ("photo", "clay", "mask")
            for p in sorted((out / d).glob("*.png"))}


def test_two_dask_workers_render_what_one_process_renders(tmp_path):
    cfg = _config(4)
    a = generate(tmp_path / "dask", cfg, scheduler="dask", workers=2, progress=False)
    b = generate(tmp_path / "local", cfg, scheduler="local", progress=False)
    assert a["rendered"] == b["rendered"] == 4 and a["train"] + a["test"] == 4
    fa, fb = _files(tmp_path / "dask"), _files(tmp_path / "local")
    assert sorted(fa) == sorted(fb) and len(fa) == 12
    for k in fa:
        assert np.array_equal(fa[k], fb[k]), k
    ma = (tmp_path / "dask" / "manifest.jsonl").read_text()
    assert ma == (tmp_path / "local" / "manifest.jsonl").read_text()
    rows = [json.loads(line) for line in ma.splitlines()]
    assert [r["id"] for r in rows] == ["000000", "000001", "000002", "000003"]
    for r in rows:   # what fine-tuning scripts read, relative to the manifest
        assert (tmp_path / "dask" / r["image"]).is_file() and r["image"].startswith("clay/")
        assert r["conditioning_image"].startswith("photo/") and r["text"]
        assert len(r["camera"]["transform_matrix"]) == 4 and r["mesh"] and r["env"] == "studio"
    photo = read_image(tmp_path / "dask" / "photo" / "000000.png")
    mask = read_image(tmp_path / "dask" / "mask" / "000000.png")
    assert photo.shape == (24, 24, 3) and 0.02 < mask.mean() < 0.98


def test_a_killed_run_resumes_without_rerendering(tmp_path):
    out = tmp_path / "pairs"
    cmd = [sys.executable, "-m", "mi_claygs.pairs", "--out", str(out), "--count", "6",
           "--res", "24", "--spp", "2", "--clay-spp", "2", "--meshes", "procedural",
           "--envs", "studio", "--scheduler", "local", "-q"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None and \
            len(list((out / "records").glob("*.json"))) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = sorted(p.name for p in (out / "records").glob("*.json"))
    assert 1 <= len(done) < 6, done
    stamps = {n: os.stat(out / "records" / n).st_mtime_ns for n in done}
    (out / "photo" / "999999.tmp123.png").write_bytes(b"half")   # what a kill can leave
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert len(list((out / "records").glob("*.json"))) == 6
    assert {n: os.stat(out / "records" / n).st_mtime_ns for n in done} == stamps
    assert not list((out / "photo").glob("*.tmp*"))
    assert len((out / "manifest.jsonl").read_text().splitlines()) == 6
    # another configuration in the same folder: refused with the fix
    bad = subprocess.run(cmd[:-1] + ["--seed", "3", "-q"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "another configuration" in bad.stderr and "--force" in bad.stderr


def test_bad_sources_are_one_line_errors(tmp_path):
    from mi_claygs.pairs import main

    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "p"), "--count", "2", "--meshes", str(tmp_path / "none")])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "p"), "--count", "2", "--scheduler", "nowhere"])
    assert e.value.code == 2
    folder = tmp_path / "meshes"
    folder.mkdir()
    import trimesh

    trimesh.creation.box().export(folder / "box.ply")
    assert [i.name for i in pair_sources.resolve_meshes([str(folder)])] == ["meshes_box"]


def test_a_mesh_that_does_not_load_is_replaced_by_the_next(tmp_path):
    import trimesh

    folder = tmp_path / "meshes"
    folder.mkdir()
    trimesh.creation.box().export(folder / "a_box.ply")
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(50, 3))).export(folder / "b_points.ply")
    cfg = PairsConfig(count=6, meshes=tuple(pair_sources.resolve_meshes([str(folder)])),
                      envs=tuple(pair_sources.resolve_envs(["studio"])), res=16, spp=1,
                      clay_spp=1, max_depth=2, test_fraction=0.0)
    drawn = [sample_spec(cfg, i)["mesh"] for i in range(cfg.count)]
    assert "meshes_b_points" in drawn and "meshes_a_box" in drawn
    generate(tmp_path / "out", cfg, scheduler="local", progress=False)
    rows = [json.loads(x) for x in (tmp_path / "out" / "manifest.jsonl").read_text().splitlines()]
    assert len(rows) == 6 and {r["mesh"] for r in rows} == {"meshes_a_box"}
    assert [r.get("meshes_skipped") for r in rows] == \
        [["meshes_b_points"] if d == "meshes_b_points" else None for d in drawn]
