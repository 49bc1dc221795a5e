"""Synthetic datasets: layout, reload with identical cameras, GT mesh vs masks, clay."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from mi_claygs.data import load_dataset
from mi_claygs.data.cameras import Camera
from mi_claygs.imageio import read_image

W, H = 40, 32  # non-square on purpose


@pytest.fixture(scope="module")
def llvm():
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    return mi


@pytest.fixture(scope="module")
def small(llvm, tmp_path_factory):
    from mi_claygs.synth import default_scene_config, render_dataset

    cfg = replace(default_scene_config(), mesh="knot", views=5, test_views=2, width=W, height=H,
                  spp=8, clay_spp=8, seed=3)
    out = tmp_path_factory.mktemp("synth") / "knot"
    render_dataset(cfg, out, progress=False)
    return cfg, out


def test_layout(small):
    cfg, out = small
    for f in ("transforms_train.json", "transforms_test.json", "mesh_gt.ply", "scene.json",
              "env_studio.exr", "train/r_4.png", "test/r_1.png", "test/r_1_normal.exr",
              "test/r_1_depth.exr", "clay/train/r_0.png", "clay/test/r_1.png"):
        assert (out / f).is_file(), f
    img = read_image(out / "train" / "r_0.png")
    assert img.shape == (H, W, 4) and 0 < img[..., 3].mean() < 1
    meta = json.loads((out / "transforms_train.json").read_text())
    assert meta["camera_angle_x"] == pytest.approx(np.radians(cfg.rig.fov_deg))
    rec = json.loads((out / "scene.json").read_text())
    assert rec["config"]["mesh"] == "knot" and rec["renderer"]["integrator"] == "path"


def test_reload_identical_cameras(small):
    cfg, out = small
    ds = load_dataset(out)
    assert ds.format == "nerf" and len(ds.train) == 5 and len(ds.test) == 2
    rng = np.random.default_rng(cfg.seed)
    want = {"train": cfg.rig.cameras(5, (W, H), rng), "test": cfg.rig.cameras(2, (W, H), rng)}
    for split in ("train", "test"):
        for view, cam in zip(ds.views(split), want[split]):
            np.testing.assert_allclose(view.camera.c2w, cam.c2w, atol=1e-9)
            np.testing.assert_allclose(view.camera.K, cam.K, atol=1e-9)
    assert ds.has_clay is False  # attached by a clay source, not by the loader


def test_gt_mesh_projects_into_masks(small):
    import trimesh

    _, out = small
    ds = load_dataset(out)
    verts = np.asarray(trimesh.load(out / "mesh_gt.ply", process=False).vertices)
    for view in ds.views():
        uv, z = view.camera.project(verts)
        assert np.all(z > 0)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        assert inside.all(), view.key  # the rig frames the whole object
        # Every vertex lies inside the silhouette; allow one pixel for coverage noise
        # at the border (pixels with partial coverage that no sample hit).
        m = view.mask() > 0
        grown = m.copy()
        grown[1:] |= m[:-1]
        grown[:-1] |= m[1:]
        grown[:, 1:] |= m[:, :-1]
        grown[:, :-1] |= m[:, 1:]
        i, j = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        assert grown[j, i].mean() >= 0.999, (view.key, grown[j, i].mean())
        if view.split == "test":  # visible vertices (depth test) land on the mask itself
            dist = np.linalg.norm(verts - view.camera.center, axis=1)
            visible = np.abs(view.depth(kind="ray_distance")[j, i] - dist) < 0.03
            assert visible.sum() > 200
            assert m[j[visible], i[visible]].mean() >= 0.99, view.key


def test_test_views_depth_and_normals_match_mesh(small):
    """Depth is ray distance: back-projected depth lands on the GT mesh; normals are unit."""
    import trimesh

    _, out = small
    ds = load_dataset(out)
    mesh = trimesh.load(out / "mesh_gt.ply", process=False)
    for view in ds.test:
        m = view.mask() > 0.999
        dist = view.depth(kind="ray_distance")
        n = view.normals()
        jj, ii = np.nonzero(m)
        d = view.camera.ray_directions(np.stack([ii + 0.5, jj + 0.5], 1))
        pts = view.camera.center + d * dist[jj, ii, None]
        from scipy.spatial import cKDTree

        surface = trimesh.sample.sample_surface(mesh, 200_000, seed=0)[0]
        gap, _ = cKDTree(surface).query(pts)
        assert np.median(gap) < 0.01
        np.testing.assert_allclose(np.linalg.norm(n[m], axis=1), 1.0, atol=1e-3)
        assert np.mean(np.sum(n[jj, ii] * -d, axis=1) > 0) > 0.97  # normals face the camera
        planar = view.depth(kind="planar")
        assert np.all(planar[m] <= dist[m] + 1e-6)


def test_deterministic_and_refuses_overwrite(llvm, tmp_path):
    from mi_claygs.synth import DatasetExistsError, default_scene_config, render_dataset

    cfg = replace(default_scene_config(), mesh="sphere", views=1, test_views=0, width=16,
                  height=16, spp=4, clay_spp=4, seed=11)
    a = render_dataset(cfg, tmp_path / "a", progress=False)
    b = render_dataset(cfg, tmp_path / "b", progress=False)
    assert (a / "train/r_0.png").read_bytes() == (b / "train/r_0.png").read_bytes()
    assert (a / "clay/train/r_0.png").read_bytes() == (b / "clay/train/r_0.png").read_bytes()
    with pytest.raises(DatasetExistsError, match=r"already exists.*--force"):
        render_dataset(cfg, a, progress=False)
    render_dataset(replace(cfg, seed=12), a, force=True, progress=False)
    assert (a / "train/r_0.png").read_bytes() != (b / "train/r_0.png").read_bytes()
    assert not list(tmp_path.glob(".*tmp*")) and not list(tmp_path.glob(".*old*"))


def test_cli_errors_name_the_fix(tmp_path, capsys):
    from mi_claygs.synth.__main__ import main

    assert main(["--out", str(tmp_path / "x"), "--mesh", "nope", "--quiet"]) == 2
    assert "apt-get download libcgal-demo" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "x"), "--env", "nope", "--quiet"]) == 2
    assert "apt-get download blender-data" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "x"), "--material", "tin", "--quiet"]) == 2
    assert "not a preset" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_procedural_meshes_are_closed_and_normalised():
    from mi_claygs.synth import PROCEDURAL_MESHES, load_mesh

    for name in PROCEDURAL_MESHES:
        mesh, info = load_mesh(name)
        r = np.linalg.norm(mesh.vertices, axis=1)
        assert r.max() == pytest.approx(1.0) and mesh.is_watertight, name
    mesh, _ = load_mesh("dimpled")
    hull = mesh.convex_hull
    assert hull.volume > 1.03 * mesh.volume  # it has real concavities


def test_clay_is_view_independent(llvm):
    """A surface point has the same clay value in two nearby views; a mirror does not."""
    import mitsuba as mi

    from mi_claygs.synth.environments import resolve_environment
    from mi_claygs.synth.materials import PRESETS, clay_bsdf_dict
    from mi_claygs.synth.meshes import load_mesh, write_ply
    from mi_claygs.synth.scene import render_rgba, scene_dict
    import tempfile
    from pathlib import Path

    tmp = Path(tempfile.mkdtemp())
    mesh, _ = load_mesh("sphere")
    ply = write_ply(tmp / "m.ply", mesh)
    env = resolve_environment("studio", out_dir=tmp)
    cams = [Camera.look_at([4 * np.cos(a), 4 * np.sin(a), 1.0], [0, 0, 0], [0, 0, 1],
                           fov_deg=35, width=48, height=48) for a in (0.0, np.radians(8))]

    def diff(bsdf, spp, seeds=(0, 1), pair=(0, 1)):
        scene = mi.load_dict(scene_dict(ply, bsdf, env, 4))
        ca, cb = cams[pair[0]], cams[pair[1]]
        ia = render_rgba(scene, ca.sensor(), spp, seed=seeds[0])[0]
        ib = render_rgba(scene, cb.sensor(), spp, seed=seeds[1])[0]
        # Pixels of view A on the (analytic unit) sphere, away from the silhouette.
        jj, ii = np.mgrid[0:48, 0:48]
        d = ca.ray_directions(np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], 1))
        b = d @ ca.center
        disc = b * b - (ca.center @ ca.center - 1.0)
        ok = disc > 0.15
        x = ca.center + d[ok] * (-b[ok] - np.sqrt(disc[ok]))[:, None]
        to_b = cb.center - x
        keep = (to_b * x).sum(1) / np.linalg.norm(to_b, axis=1) > 0.4  # facing view B
        uvb, _ = cb.project(x[keep])
        a_val = ia[:, :, :3].reshape(-1, 3)[ok][keep]
        b_val = ib[np.floor(uvb[:, 1]).astype(int), np.floor(uvb[:, 0]).astype(int), :3]
        return np.abs(a_val - b_val).mean() / a_val.mean(), len(a_val)

    clay_err, n = diff(clay_bsdf_dict(), 128)
    noise, _ = diff(clay_bsdf_dict(), 128, pair=(0, 0))      # same view, other seed
    mirror_err, _ = diff(PRESETS["chrome"].bsdf_dict(), 32)
    assert n > 300
    assert clay_err < 1.5 * noise + 0.01, (clay_err, noise)  # MC noise + pixel footprint only
    assert mirror_err > 3 * clay_err, (mirror_err, clay_err)
