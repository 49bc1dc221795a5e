"""The pictures and tables a run writes: labelled comparison grids, curves.png (matplotlib and
OpenCV), history.csv with the checkpoints' test metrics, summary.png, and the output phase's
progress. Sizes and panels, not pixels."""

from __future__ import annotations

import csv
import re
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gradcheck import synthetic_dataset
from mi_claygs import figures
from mi_claygs.imageio import read_image
from mi_claygs.train import apply_overrides, preset
from mi_claygs.train.plots import TEST_NORMAL, TEST_PSNR, history_columns, plot_curves, write_history_csv


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, variant):
    """8 + 2 views of the default scene at 24 x 24, with exact clay and true normals."""
    return synthetic_dataset(tmp_path_factory.mktemp("pictures") / "scene", views=8, test_views=2,
                             size=24, spp=4, max_depth=2)


def small_config(out: Path, **overrides):
    c = preset("fast")
    c.data.res = 1
    c.model.surfels = 800
    c.model.env_height = 8
    c.render.max_hits = 24
    c.schedule.iters, c.schedule.clay_iters = 8, 4
    c.densify = replace(c.densify, densify_from=100, densify_until=100)
    c.run.out, c.run.checkpoint_every, c.run.mesh_resolution = str(out), 4, 48
    return apply_overrides(c, overrides, source="test")


@pytest.fixture(scope="module")
def run(dataset, tmp_path_factory):
    """A trained 8-iteration run with the checkpoint metrics, and its written outputs."""
    from mi_claygs.train.monitor import CheckpointMetrics
    from mi_claygs.train.outputs import write_outputs
    from mi_claygs.train.trainer import Trainer

    out = tmp_path_factory.mktemp("run")
    tr = Trainer(small_config(out), dataset, progress=False)
    tr.train(callback=CheckpointMetrics(tr))
    metrics = write_outputs(tr, out, wall_seconds=3.0)
    return tr, out, metrics


# --------------------------------------------------------------------- figures

def test_ticks_are_round_and_cover_the_range():
    assert figures.nice_ticks(0, 0.25, 5) == [0.0, 0.05, 0.1, 0.15, 0.2, 0.25]
    assert figures.nice_ticks(0, 30, 5) == [0.0, 10.0, 20.0, 30.0]
    assert figures.nice_ticks(13.7, 18.2, 5) == [14.0, 15.0, 16.0, 17.0, 18.0]
    assert figures.tick_label(0.05, 0.05) == "0.05" and figures.tick_label(20.0, 10.0) == "20"
    from mi_claygs.train.plots import log_ticks

    assert log_ticks(2e-4, 0.5) == [1e-3, 1e-2, 1e-1]
    assert log_ticks(0.25, 0.63) == [0.3, 0.4, 0.5, 0.6]   # within a decade: round values


def test_a_panel_upscales_small_pictures_and_keeps_its_colour_bar_beside_them():
    img = np.zeros((24, 24, 3), np.float32)
    p = figures.Panel("error", img, figures.Bar(0, 30, "deg")).render(192)
    assert p.shape[0] == figures.TITLE_HEIGHT + 192   # 24 px -> 8x
    bar = figures.colour_bar(0, 30, 192, unit="deg")
    assert p.shape[1] == 192 + figures.GAP + bar.shape[1]
    assert figures.upscale_to(np.zeros((300, 400, 3)), 192).shape == (300, 400, 3)
    with pytest.raises(ValueError, match="name='jet' is not one of"):
        figures.colormap(np.zeros((2, 2)), 0, 1, name="jet")


# ---------------------------------------------------------------- compare grid

def test_compare_grid_has_its_panels_and_a_readable_size(run):
    """Three rows (RGB, normals, clay) of labelled panels, each view upscaled from 24 px to
    192 px, colour bars beside the two error maps; the angular error's mean is the metric's."""
    from mi_claygs.metrics import normal_mae_deg
    from mi_claygs.train.report import PANEL_SIDE, compare_panels, evaluation_views, render_result

    tr, out, _ = run
    r = render_result(tr, *evaluation_views(tr)[0])
    rows = compare_panels(r)
    titles = [[None if p is None else p.title for p in row] for row in rows]
    assert titles[0][0] == "ground truth" and titles[0][1].startswith("render, PSNR ")
    assert titles[0][2] == "|error| (sRGB)" and rows[0][2].bar == figures.Bar(0, 0.25)
    assert titles[1][:2] == ["predicted normals", "true normals"]
    mean = normal_mae_deg(r.normal, r.true_normal, r.mask > 0.5)
    assert titles[1][2] == f"angular error, mean {mean:.2f} deg" and rows[1][2].bar.unit == "deg"
    assert titles[2] == ["clay target", "clay render", None]
    pic = read_image(out / "renders" / "test_0_compare.png", channels=3)
    panel_h = figures.TITLE_HEIGHT + PANEL_SIDE
    assert pic.shape[0] == figures.TITLE_HEIGHT + figures.GAP + 3 * panel_h + 4 * figures.GAP
    bar_w = figures.colour_bar(0, 0.25, PANEL_SIDE).shape[1]
    assert pic.shape[1] >= 3 * PANEL_SIDE + bar_w + 4 * figures.GAP
    assert (out / "renders" / "test_1_compare.png").is_file()


def test_compare_grid_says_what_a_dataset_lacks(run):
    from mi_claygs.train.report import compare_panels, evaluation_views, render_result

    tr, _, _ = run
    r = replace(render_result(tr, *evaluation_views(tr)[0]), true_normal=None, clay_target=None)
    rows = compare_panels(r)
    assert rows[1][1].note == "the dataset has\nno normal maps" and rows[1][2] is None
    assert rows[2][0].note == "no clay image\nfor this view"


# ------------------------------------------------------ history, curves, summary

def test_history_csv_holds_every_iteration_and_the_checkpoints_test_metrics(run):
    tr, out, metrics = run
    rows = list(csv.DictReader(open(out / "history.csv")))
    assert len(rows) == 8 and [int(r["it"]) for r in rows] == list(range(1, 9))
    assert list(rows[0]) == history_columns(tr.history)
    assert {"rgb", "clay", "mask", "normal", "loss", "psnr", "surfels", "phase"} <= set(rows[0])
    # Evaluated at the checkpoint (iteration 4), not at the last (metrics.json has it).
    assert [r["it"] for r in rows if r[TEST_PSNR]] == ["4"]
    assert float(rows[3][TEST_PSNR]) > 5 and float(rows[3][TEST_NORMAL]) < 90
    assert float(rows[0]["rgb"]) == pytest.approx(tr.history[0]["rgb"], rel=1e-5)
    assert json.loads((out / "metrics.json").read_text())["iterations"] == 8


def test_the_checkpoint_metrics_do_not_change_the_training(dataset, tmp_path):
    """The same run with and without the callback: the same losses, up to the run-to-run noise
    of the adjoint's atomic additions (measured: 1.3e-7 relative between two plain runs)."""
    from mi_claygs.train.monitor import CheckpointMetrics
    from mi_claygs.train.trainer import Trainer

    plain = Trainer(small_config(tmp_path / "a", checkpoint_every=2), dataset, progress=False)
    plain.train()
    watched = Trainer(small_config(tmp_path / "b", checkpoint_every=2), dataset, progress=False)
    watched.train(callback=CheckpointMetrics(watched))
    np.testing.assert_allclose([r["loss"] for r in watched.history], [r["loss"] for r in plain.history],
                               rtol=1e-3)
    assert all(TEST_PSNR not in r for r in plain.history)
    assert [r["it"] for r in watched.history if TEST_PSNR in r] == [2.0, 4.0, 6.0]


@pytest.mark.parametrize("drawer", ["matplotlib", "opencv"])
def test_curves_have_four_panels_with_the_test_points(run, tmp_path, drawer):
    tr, _, metrics = run
    if drawer == "matplotlib":
        pytest.importorskip("matplotlib", reason="the plots extra: pip install 'mi-claygs[plots]'")
    path = plot_curves(tr.history, tmp_path / "c.png", final=metrics,
                       use_matplotlib=drawer == "matplotlib")
    pic = read_image(path, channels=3)
    from mi_claygs.train.plots import PANEL

    assert pic.shape[:2] == ((700, 1100) if drawer == "matplotlib" else (2 * PANEL[1], 2 * PANEL[0]))
    # The two upper panels are not blank (curves drawn), nor are the lower ones.
    for quarter in (pic[: pic.shape[0] // 2, : pic.shape[1] // 2], pic[pic.shape[0] // 2:, pic.shape[1] // 2:]):
        assert (quarter < 0.5).mean() > 0.002


def test_curves_without_history_or_test_views_still_draw(tmp_path):
    path = plot_curves([], tmp_path / "empty.png", use_matplotlib=False)
    assert read_image(path).shape[:2] == (600, 1120)
    rows = [{"it": float(i), "loss": 1.0 / i, "rgb": 0.5 / i, "psnr": 10 + i, "surfels": 100.0,
             "phase": float(i < 3)} for i in range(1, 6)]
    write_history_csv(rows, tmp_path / "h.csv")
    assert (tmp_path / "h.csv").read_text().splitlines()[0] == "it,loss,rgb,psnr,surfels,phase"
    assert read_image(plot_curves(rows, tmp_path / "c.png", use_matplotlib=False)).shape[:2] == (600, 1120)


def test_summary_shows_the_metrics_beside_two_turntable_rows(run):
    from mi_claygs.train.report import metric_lines

    _, out, metrics = run
    pic = read_image(out / "summary.png", channels=3)
    strip_w = 6 * 160 + 5 * 4
    assert pic.shape[1] >= 300 + 12 + strip_w
    assert pic.shape[0] >= 30 + 2 * (22 + 160)
    lines = dict(metric_lines(metrics))
    assert lines["PSNR"] == f"{metrics['psnr']:.2f} dB" and lines["Chamfer (NeRO)"] == f"{metrics['chamfer']:.4f}"
    assert lines["iterations"] == "8"


def test_the_output_phase_shows_its_stages(run, tmp_path, capsys):
    from mi_claygs.train.outputs import OUTPUT_STAGES, write_outputs

    tr, _, _ = run
    write_outputs(tr, tmp_path / "o", wall_seconds=1.0, progress=True)
    err = capsys.readouterr().err
    for stage in OUTPUT_STAGES:
        assert stage in err, stage
    assert "outputs: 100%" in err and f"{len(OUTPUT_STAGES) - 1 + 2}/{len(OUTPUT_STAGES) - 1 + 2}" in err


def test_the_readme_names_every_file_a_run_writes(run):
    """README's "What a run writes" table covers the folder write_outputs fills."""
    _, out, _ = run
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    table = readme[readme.index("## What a run writes"):readme.index("## Options")]
    names = {p.name for p in out.iterdir() if p.is_file()}
    assert {"summary.png", "history.csv", "curves.png", "mesh.ply", "metrics.json"} <= names
    for name in names:
        assert f"`{name}`" in table or (name == "clay_light.exr" and "`clay_light.exr`" in table), name
    kinds = {re.sub(r"test_\d+_", "", p.name) for p in (out / "renders").iterdir()}
    for kind in kinds:   # compare.png, rgb.png, normal.png, normal.exr, depth.exr, ...
        stem, ext = kind.rsplit(".", 1)
        assert stem in table and ext in table, kind


def test_optimize_quietly_writes_the_pictures_and_evaluates_at_checkpoints(dataset, tmp_path, capsys):
    """The command end to end: -q prints nothing, the run's folder holds the pictures, and
    history.csv has the test metrics at the checkpoint the callback evaluated."""
    from mi_claygs.optimize import main

    out = tmp_path / "o"
    rc = main([str(dataset.root), "--out", str(out), "--preset", "fast", "--res", "1", "--iters", "4",
               "--clay-iters", "2", "--surfels", "600", "--env-height", "8", "--max-hits", "24",
               "--densify-from", "100", "--densify-until", "100", "--checkpoint-every", "2",
               "--mesh-resolution", "48", "-q"])
    assert rc == 0
    captured = capsys.readouterr()
    assert captured.out == "", captured.out
    for name in ("summary.png", "curves.png", "history.csv", "config.toml", "checkpoint.npz",
                 "renders/test_0_compare.png"):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader(open(out / "history.csv")))
    assert [r["it"] for r in rows if r[TEST_PSNR]] == ["2"]
