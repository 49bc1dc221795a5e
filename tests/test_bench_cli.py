"""The benchmark scripts' command-line parsing (their runs are too long for the tests), and the
depth-normal bench's measurement, which is short."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from common import METHODS, settings_line, split_methods, starts  # noqa: E402


def test_every_method_name_round_trips_alone_and_together():
    names = list(METHODS)
    assert any("," in n for n in names), "the test needs a method name holding a comma"
    for n in names:
        assert split_methods(n) == ([n], [])
    assert split_methods(",".join(names)) == (names, [])
    assert split_methods(" , ".join(reversed(names))) == (list(reversed(names)), [])


def test_the_guidance_table_scores_each_start_its_methods_use():
    """The clay-guided run starts from the carved hull, the RGS baseline from the hull itself:
    the table's untrained rows are one per start, each with the overrides that give it."""
    both = starts({"iters": 10, "clay_iters": 5, "surfels": 100}, ["clay-guided", "RGS baseline",
                                                                     "RGS baseline, carved start"])
    assert both == {"on the visual hull carved by the clay (0.12)": {},
                    "on the visual hull": {"init_carve": 0.0}}
    assert list(starts({"iters": 10, "clay_iters": 5, "surfels": 100, "init": "mesh"},
                       ["clay-guided", "RGS baseline"])) == ["on the true surface"]


def test_the_guidance_table_says_what_its_runs_ran_with():
    import argparse

    args = argparse.Namespace(res=64, views=32, spp=32, surfels=6000, init="hull", iters=600,
                              clay_iters=200, seed=1)
    line = settings_line(args, {"lambda_normal": "0.5", "lr_clay": "5e-4"})
    for part in ("64²", "32 training views", "32 spp", "6000 initial surfels (hull)",
                 "600 iterations", "clay phase 200", "seed 1", "lambda_normal=0.5", "lr_clay=5e-4"):
        assert part in line, (part, line)
    assert "2400" not in line


@pytest.mark.parametrize("text, methods, unknown", [
    ("bogus", [], ["bogus"]),
    ("bogus,RGS baseline", ["RGS baseline"], ["bogus"]),
    ("RGS baseline,bogus,clay-guided", ["RGS baseline", "clay-guided"], ["bogus"]),
    # a name with a comma, broken off by an unknown part: the start is reported, the rest read
    ("clay-guided (shaded clay,bogus,RGS baseline", ["RGS baseline"],
     ["clay-guided (shaded clay", "bogus"]),
    ("clay-guided (shaded clay,RGS baseline", ["RGS baseline"], ["clay-guided (shaded clay"]),
    ("clay-guided (shaded clay", [], ["clay-guided (shaded clay"]),
    ("clay-guided,,RGS baseline", ["clay-guided", "RGS baseline"], []),
    # the space after a name's own comma may be left out
    ("clay-guided (shaded clay,shadows)", ["clay-guided (shaded clay, shadows)"], []),
])
def test_unknown_parts_are_named_alone(text, methods, unknown):
    assert split_methods(text) == (methods, unknown)


def test_the_step_bench_reads_its_method_labels_and_names_an_unknown_one(capsys):
    import bench_step

    labels = [label for label, _ in bench_step.METHODS]
    assert any("," in label for label in labels)
    two = ["shaded clay (SH light, forward)", "shaded clay (SH light, forward, surfel albedo)"]
    assert split_methods(",".join(two), labels) == (two, [])
    # --steps 0 is refused too, later: without the method check the test fails at once
    # (on the other message) instead of running the bench.
    with pytest.raises(SystemExit):
        bench_step.main(["--methods", "shaded clay (SH light, forward),bogus", "--steps", "0"])
    err = capsys.readouterr().err
    assert "--methods: unknown 'bogus'; choose from RGS baseline, clay colour" in err


def test_the_depth_normal_bench_names_an_unknown_scene(capsys):
    import bench_depth_normals

    with pytest.raises(SystemExit):
        bench_depth_normals.main(["--scenes", "gold-knot,teapot"])
    assert "unknown ['teapot']" in capsys.readouterr().err


def test_skipping_depth_edges_lowers_the_depth_normal_error_of_a_knot(tmp_path, variant):
    """The depth-normal bench's measurement on a small knot of its own, of its true depth and of
    surfels on it: across the strands' crossings the kept depth normals are far better than all
    of them."""
    from dataclasses import replace

    import bench_depth_normals
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.train.init import initial_surfels

    cfg = replace(default_scene_config(), mesh="knot", views=1, test_views=3, width=48, height=48,
                  spp=1, clay_spp=1)
    data = render_dataset(cfg, tmp_path / "knot", progress=False)
    stats, picture = bench_depth_normals.measure(data)
    keep, skip = stats["keep"], stats["skip"]
    assert keep["weight_kept"] == 1.0 and 0.6 < skip["weight_kept"] < 0.97
    assert skip["mean_deg"] < 0.7 * keep["mean_deg"] and skip["over_30deg"] < 0.5 * keep["over_30deg"]
    assert picture.shape == (4 * 48, 3 * 4 * 48)
    # --run: surfels on the true surface, whose expected depth blends the steps over a pixel.
    run = tmp_path / "run"
    run.mkdir()
    initial_surfels(load_dataset(data), method="mesh", count=8000, opacity=0.99, ind_degree=1,
                    seed=0).save_ply(run / "surfels.ply")
    stats, _ = bench_depth_normals.measure(data, run)
    keep, skip = stats["keep"], stats["skip"]
    assert skip["weight_kept"] < 0.97 and skip["over_30deg"] < 0.5 * keep["over_30deg"], stats


def test_the_concavity_bench_measures_descent_into_a_dent():
    """bench_concavity's descent on a sphere with one dent (the truth) under the undented
    sphere (the hull): surfels left on the hull descend 0, surfels on the truth 1, and an
    inward drift shared by every surfel does not count as descent."""
    import numpy as np
    import trimesh
    from common import Reference
    from bench_concavity import descent_by_band

    hull = trimesh.creation.icosphere(subdivisions=5)
    v = hull.vertices.copy()
    depth = 0.12 * np.clip((v[:, 2] - 0.7) / 0.3, 0, 1) ** 2   # a dent at the north pole
    truth = trimesh.Trimesh(v * (1 - depth)[:, None], hull.faces.copy())
    assert hull.volume > 0 and truth.volume > 0
    ref = Reference.from_meshes(truth, hull, 1.0, samples=100_000)
    on_hull = trimesh.sample.sample_surface(hull, 20_000, seed=1)[0]
    on_truth = trimesh.sample.sample_surface(truth, 20_000, seed=2)[0]
    ones = np.ones(20_000)
    for points, expected in ((on_hull, 0.0), (on_truth, 1.0), (on_hull * 0.97, 0.0)):
        rows = descent_by_band(ref, points, ones)
        assert rows[0]["descent"] is None and rows[0]["surfels"] > 10_000
        deep = rows[-1]
        assert deep["surfels"] > 100 and deep["mean_gap"] > 0.06, deep
        assert abs(deep["descent"] - expected) < 0.15, (expected, deep)
    assert descent_by_band(ref, on_hull, np.zeros(20_000))[-1]["descent"] is None   # none opaque


def test_the_concavity_bench_says_where_a_mesh_is_wrong():
    """bench_concavity's mesh bands on the dented sphere: the hull's error lies in the dent's
    deep band (as far from the truth as its gap), the truth's own is ~0 everywhere, and the
    bands' shares add up to the whole."""
    import numpy as np
    import trimesh
    from common import Reference
    from bench_concavity import mesh_error_by_band

    hull = trimesh.creation.icosphere(subdivisions=5)
    v = hull.vertices.copy()
    depth = 0.12 * np.clip((v[:, 2] - 0.7) / 0.3, 0, 1) ** 2
    truth = trimesh.Trimesh(v * (1 - depth)[:, None], hull.faces.copy())
    ref = Reference.from_meshes(truth, hull, 1.0, samples=100_000)
    rows = mesh_error_by_band(ref, trimesh.sample.sample_surface(hull, 20_000, seed=1)[0])
    assert abs(sum(r["error_share"] for r in rows) - 1) < 1e-9
    assert abs(sum(r["area_fraction"] for r in rows) - 1) < 1e-9
    deep = rows[-1]
    assert 0.004 < deep["area_fraction"] < 0.05 and deep["mean_error"] > 0.06
    assert abs(deep["mean_signed"] - deep["mean_error"]) < 1e-3   # the hull lies outside
    assert rows[0]["mean_error"] < 0.003
    assert sum(r["error_share"] for r in rows[1:]) > 0.8   # the dent holds the hull's error
    rows = mesh_error_by_band(ref, trimesh.sample.sample_surface(truth, 20_000, seed=2)[0])
    assert all(r["mean_error"] is None or r["mean_error"] < 0.003 for r in rows)


def test_the_concavity_bench_says_how_tight_a_hull_is():
    """bench_concavity's hull table on the dented sphere: the loose share is the dent's area
    where it is deeper than 0.01 (about 11% of the sphere), the median lies on the truth, the
    top percentile near the dent's depth; a hull that is the truth, or lies inside it, has no room."""
    import numpy as np
    import trimesh
    from common import Reference
    from bench_concavity import hull_tightness

    hull = trimesh.creation.icosphere(subdivisions=5)
    v = hull.vertices.copy()
    depth = 0.12 * np.clip((v[:, 2] - 0.7) / 0.3, 0, 1) ** 2
    truth = trimesh.Trimesh(v * (1 - depth)[:, None], hull.faces.copy())
    t = hull_tightness(Reference.from_meshes(truth, hull, 1.0, samples=100_000), 20_000)
    assert 0.08 < t["loose_fraction"] < 0.13, t
    assert abs(t["percentiles"]["50"]) < 0.003 and 0.06 < t["percentiles"]["99"] < 0.125, t
    assert 0.004 < t["mean_unsigned"] < 0.02, t
    t = hull_tightness(Reference.from_meshes(hull, hull, 1.0, samples=100_000), 20_000)
    assert t["loose_fraction"] == 0 and t["mean_unsigned"] < 0.003, t
    # A "hull" inside the truth is wrong but leaves nothing to carve: only outside counts.
    t = hull_tightness(Reference.from_meshes(hull, truth, 1.0, samples=100_000), 20_000)
    assert t["loose_fraction"] == 0 and t["mean_unsigned"] > 0.004, t


@pytest.mark.parametrize("bench, args, flag", [("bench_concavity", [], "run folder"),
                                               ("bench_clay_albedo", ["--run"], "--run"),
                                               ("bench_depth_normals", ["--run"], "--run")])
def test_benches_name_a_run_folder_without_surfels(tmp_path, capsys, bench, args, flag):
    """Every bench that reads a trained run refuses a folder without surfels.ply, before any
    work, with one message: the flag, where it looked, and what to give."""
    import importlib

    with pytest.raises(SystemExit):
        importlib.import_module(bench).main([*args, str(tmp_path)])
    err = capsys.readouterr().err
    assert f"{flag} {tmp_path}: no surfels.ply there" in err and "give the folder of a finished run" in err


def test_the_drift_bench_splits_a_term_by_pixel_region(tmp_path, variant):
    """bench_drift's regions partition every pixel, and the clay term's pushes restricted to the
    silhouette band, the interior and the exterior add up to the whole term's, with the band
    carrying a share of its own (surfels on the true surface of a small sphere)."""
    from dataclasses import replace

    import numpy as np
    from bench_drift import REGIONS, region_masks, term_pushes

    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.synth.scene import default_scene_config, render_dataset
    from mi_claygs.train.presets import preset
    from mi_claygs.train.config_io import apply_overrides
    from mi_claygs.train.trainer import Trainer

    yy, xx = np.mgrid[:16, :16]
    disc = np.clip(6.0 - np.hypot(yy - 7.5, xx - 7.5), 0.0, 1.0)
    masks = region_masks(disc)
    assert sum(masks[r].astype(int) for r in REGIONS).max() == 1   # a partition
    assert masks["silhouette"].any() and masks["interior"].any() and masks["exterior"].any()
    assert not masks["interior"][disc < 0.98].any() and not masks["exterior"][disc > 0.02].any()

    cfg = replace(default_scene_config(), mesh="sphere", views=3, test_views=1, width=24, height=24,
                  spp=4, clay_spp=4, max_depth=2)
    data = attach_clay(load_dataset(render_dataset(cfg, tmp_path / "s", progress=False)), "rendered")
    c = preset("fast")
    c.model.surfels, c.model.init, c.model.env_height = 800, "mesh", 8
    c.render.max_hits = 24
    c.run.out, c.run.checkpoint_every = str(tmp_path / "o"), 0
    c = apply_overrides(c, {"clay_branch": "shaded", "clay_shading": "forward"}, source="test")
    tr = Trainer(c, data, progress=False)
    n = len(np.array(tr.opt["surfels.centers"]))
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    out = term_pushes(tr, 0, normals, np.ones(n, bool), regions=True)
    whole, parts = out["clay"]["push"], [out[f"clay@{r}"]["push"] for r in REGIONS]
    assert abs(sum(parts) - whole) <= 1e-3 * max(abs(p) for p in parts), (whole, parts)
    assert abs(parts[0]) > 1e-3 * max(abs(p) for p in parts), parts


def test_the_normal_regions_split_a_mask_into_silhouette_edges_detail_and_smooth():
    """``bench_normal_regions``: on a disk (the outer silhouette) holding a nearer square (an
    inner silhouette) and a tilted patch (detail), each region is where it should be, and the
    four are disjoint and cover the mask."""
    import numpy as np
    from bench_normal_regions import REGIONS, region_masks

    from mi_claygs.metrics import normal_angles_deg

    yy, xx = np.mgrid[:64, :64]
    mask = (xx - 32) ** 2 + (yy - 32) ** 2 < 28 ** 2
    depth = np.where(mask, 4.0, 0.0)
    square = (abs(xx - 24) < 6) & (abs(yy - 32) < 6)
    depth[square] = 3.0
    normals = np.zeros((64, 64, 3))
    normals[..., 2] = 1.0
    patch = (abs(xx - 42) < 4) & (abs(yy - 32) < 4)
    normals[patch] = [np.sin(0.6), 0.0, np.cos(0.6)]
    r = region_masks(mask, normals, depth, band=2.0, detail_deg=8.0, sigma=2.0)
    total = sum(r[k].astype(int) for k in REGIONS)
    assert (total == mask).all()   # disjoint, and they cover the mask exactly
    assert r["band"][32, 4 + 1] and not r["band"][32, 32]   # next to the disk's edge, not inside
    assert r["edges"][32, 18] and r["edges"][32, 17] and not r["edges"][32, 24]   # the square's border
    assert r["detail"][32, 38] and r["detail"][32, 46] and not r["detail"][10, 32]
    assert r["smooth"][45, 32] and r["smooth"][20, 32]
    # The angle helper it scores with: 90 degrees for orthogonal normals, NaN where one is missing.
    a = normal_angles_deg(np.array([[1.0, 0, 0], [0, 0, 0]]), np.array([[0, 1.0, 0], [0, 1.0, 0]]))
    assert a[0] == 90.0 and np.isnan(a[1])


def test_the_traversal_bench_times_our_step_as_the_optimiser_takes_it(variant):
    """bench_traversal times ours through the package's render (the adjoint replays the recorded
    hits) and through the proxy the optimiser would pick for the case's rays and surfels."""
    import bench_traversal
    from traversal_scenes import BenchConfig, make_surfels, ours_method, ours_proxy

    from mi_claygs.render.differentiable import render
    from mi_claygs.shape import cheaper_proxy, find_surfels

    cfg = BenchConfig(counts=(300,), resolutions=(8,))
    assert ours_proxy(cfg, 300, 8) == cheaper_proxy(64, 300) == "triangle"
    assert ours_proxy(BenchConfig(proxy="quad"), 300, 8) == "quad"
    method = ours_method(cfg, make_surfels(cfg, 300), 8)
    assert method.render is render
    assert find_surfels(method.scene).proxy == "triangle"
    calls = []

    def spy(*args, **kwargs):   # the package's render itself, counted
        calls.append(kwargs.get("seed"))
        return render(*args, **kwargs)

    method.render = spy
    step = bench_traversal.step_runner(method, cfg.lr)
    first, second = step(0), step(1)
    assert calls == [0, 1]   # the step renders through the method's own render
    assert all(first[k] >= 0 for k in ("render", "backward", "adam", "update"))
    assert second["loss"] > 0
