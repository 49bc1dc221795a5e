"""A trained run folder as SCENE: its mesh with the learned material (the opacity-weighted
median of the surfels'), its learned light (a plain Mitsuba envmap: to_world = identity, not
Blender's convention) and the dataset's test views as the ground truth. The run folder is
assembled from the library's own writers (a real optimiser run takes minutes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from test_blender_physics import blender_or_skip


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    import trimesh

    from mi_claygs.imageio import write_exr, write_png
    from mi_claygs.surfels import SurfelSet
    from mi_claygs.synth.__main__ import main as synth
    from mi_claygs.synth.environments import studio_map
    from mi_claygs.train.config_io import to_toml
    from mi_claygs.train.presets import preset

    root = tmp_path_factory.mktemp("run")
    data = root / "data"
    assert synth(["--out", str(data), "--mesh", "sphere", "--material", "gold", "--views", "1",
                  "--test-views", "2", "--res", "32", "--spp", "8", "--clay-spp", "4",
                  "--max-depth", "2", "-q"]) == 0
    out = root / "out"
    out.mkdir()
    text = to_toml(preset("fast"))
    assert 'dataset = ""' in text
    (out / "config.toml").write_text(text.replace('dataset = ""', f'dataset = "{data}"'))
    mesh = trimesh.creation.icosphere(4)
    mesh.export(out / "mesh.ply")
    n = 500
    rng = np.random.default_rng(0)
    metallic = np.where(np.arange(n) < 200, 0.9, 0.1)   # a minority, but the opaque one
    opacity = np.where(np.arange(n) < 200, 0.95, 0.05)
    SurfelSet.on_mesh(mesh, n, seed=1, albedo=np.tile([0.9, 0.7, 0.35], (n, 1)),
                      metallic=metallic, roughness=rng.uniform(0.2, 0.3, n),
                      opacities=opacity).save_ply(out / "surfels.ply")
    (out / "renders").mkdir()
    for i in range(2):  # the run's own renders (sRGB over white), shown beside Cycles'
        write_png(out / "renders" / f"test_{i}_rgb.png", np.full((32, 32, 3), 0.8))
    # A learned light: 8 x 16 texels (model.env_height's scale) in Mitsuba's default envmap
    # frame (Y up). Its rows sit at other polar angles in Cycles (envmap_for_cycles): without
    # resampling this test fails (27.9 dB against 30.1 expected from noise).
    write_exr(out / "env.exr", studio_map(16))
    return out


def test_run_folder_scene(run_folder, tmp_path):
    from mi_claygs.blender import sources

    scene = sources.load(run_folder, tmp_path)
    assert scene.kind == "run" and len(scene.cameras) == 2 and len(scene.reference) == 2
    p = scene.objects[0].material.principled
    assert p.metallic == pytest.approx(0.9) and 0.2 <= p.roughness <= 0.3
    assert np.allclose(scene.environment.matrix(), np.eye(4))
    assert scene.max_depth == sources.RUN_MAX_DEPTH
    assert len(scene.model_renders) == 2 and scene.subset([1]).model_renders[0].shape == (32, 32, 3)


def test_validate_a_run_folder(run_folder, tmp_path):
    blender_or_skip()
    from mi_claygs import validate

    out = tmp_path / "report"
    assert validate.main([str(run_folder), "--out", str(out), "--spp", "32", "--what",
                          "rgb,alpha", "--threads", "2", "-q"]) == 0
    report = json.loads((out / "report.json").read_text())
    rgb = report["summary"]["rgb"]
    # The learned light's frame (identity, not Blender's) reaches Cycles turned correctly.
    assert rgb["mitsuba_vs_blender"]["psnr"] > rgb["expected"]["psnr"] - 1.5, rgb
    assert {"blender_vs_ground_truth", "mitsuba_vs_ground_truth", "claygs_vs_ground_truth"} <= set(rgb)
    assert "Blender vs ground truth" in (out / "report.md").read_text()
