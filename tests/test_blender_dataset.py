"""``mi-claygs-synth --renderer blender``: a Cycles-rendered dataset in our layout, read by the
ordinary NeRF loader with its normal and depth maps found by name; its cameras project the mesh
into the masks; its passes agree with Mitsuba's render of the same scene. And Shiny Blender's
``r_<i>_normal.png`` normals are read."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from mi_claygs.data import nerf
from mi_claygs.data.blender_maps import PngNormalView, decode_normal_png
from mi_claygs.metrics import normal_mae_deg

from test_blender_physics import blender_or_skip


@pytest.fixture(scope="module")
def polytope(tmp_path_factory):
    """An asymmetric convex polytope: every face turned to a camera is visible, and a
    mirrored or shifted camera would put part of it outside the masks."""
    import trimesh

    rng = np.random.default_rng(3)
    pts = rng.normal(size=(40, 3)) * [1.0, 0.6, 0.8] + [0.3, 0.0, 0.0]
    path = tmp_path_factory.mktemp("mesh") / "poly.ply"
    trimesh.convex.convex_hull(pts).export(path)
    return path


def _synth(args) -> int:
    from mi_claygs.synth.__main__ import main

    return main(args + ["-q"])


@pytest.fixture(scope="module")
def cycles_dataset(tmp_path_factory, polytope):
    blender_or_skip()
    out = tmp_path_factory.mktemp("cycles") / "poly"
    common = ["--mesh", str(polytope), "--material", "chrome", "--views", "3", "--test-views", "2",
              "--res", "64x48", "--spp", "16", "--clay-spp", "8", "--max-depth", "3"]
    assert _synth(common + ["--out", str(out), "--renderer", "blender"]) == 0
    ref = out.with_name("poly_mitsuba")
    assert _synth(common + ["--out", str(ref)]) == 0
    return out, ref


def test_layout_and_scene_record(cycles_dataset):
    out, ref = cycles_dataset
    for f in ("transforms_train.json", "transforms_test.json", "mesh_gt.ply", "scene.json",
              "train/r_2.png", "test/r_1.png", "clay/train/r_0.png", "clay/test/r_1.png",
              "test/r_0_normal.exr", "test/r_0_depth.exr"):
        assert (out / f).is_file(), f
    rec = json.loads((out / "scene.json").read_text())
    assert "blender" in rec["renderer"] and rec["config"] == json.loads((ref / "scene.json")
                                                                        .read_text())["config"]
    frames = json.loads((out / "transforms_test.json").read_text())["frames"]
    assert "normal_path" not in frames[0]  # found by name, as in the field's datasets
    assert not list(out.parent.glob(".poly*"))


def test_loader_finds_the_maps_and_cameras_project_into_the_masks(cycles_dataset):
    import trimesh

    out, _ = cycles_dataset
    ds = nerf.load(out)
    mesh = trimesh.load(out / "mesh_gt.ply", process=False)
    centres, faces = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    normals = mesh.face_normals[faces]
    for view in ds.train + ds.test:
        cam, mask = view.camera, view.mask()
        to_cam = cam.center - centres
        facing = (normals * to_cam).sum(1) > 0.2 * np.linalg.norm(to_cam, axis=1)
        uv, z = cam.project(centres[facing])
        assert (z > 0).all()
        i, j = np.floor(uv).astype(int).T
        inside = (i >= 0) & (i < cam.width) & (j >= 0) & (j < cam.height)
        assert inside.all(), view.key
        hit = mask[j, i] > 0  # the pixel sees the object (silhouette pixels are partly covered)
        assert hit.mean() >= 0.99, f"{view.key}: {hit.mean():.3f} of the visible points in the mask"
        mirrored = mask[j, cam.width - 1 - i] > 0   # what a mirrored camera would give
        assert mirrored.mean() < 0.97
    for view in ds.test:
        assert view.normals() is not None and view.depth_kind == "planar"
        d = view.depth(kind="ray_distance")
        assert d.shape == (48, 64) and (d > 0).sum() > 100


def test_cycles_passes_agree_with_mitsuba(cycles_dataset):
    out, ref = cycles_dataset
    cy, mi_ds = nerf.load(out), nerf.load(ref)
    for a, b in zip(cy.test, mi_ds.test):
        both = (a.mask() > 0.999) & (b.mask() > 0.999)
        assert normal_mae_deg(a.normals(), b.normals(), both) < 1.0
        da, db = a.depth(kind="ray_distance"), b.depth(kind="ray_distance")
        assert np.abs(da - db)[both & (da > 0) & (db > 0)].mean() < 0.01
        assert abs(a.mask().mean() - b.mask().mean()) < 0.01


def test_shiny_blender_normal_png_is_read(cycles_dataset, tmp_path):
    """Shiny Blender's r_<i>_normal.png (n = 2 rgb - 1, alpha the mask) is found and decoded."""
    from mi_claygs.imageio import write_png

    out, _ = cycles_dataset
    shiny = tmp_path / "shiny"
    shutil.copytree(out, shiny)
    for view in nerf.load(out).test:
        n = view.normals()
        (shiny / "test" / f"{view.name}_normal.exr").unlink()
        (shiny / "test" / f"{view.name}_depth.exr").unlink()
        alpha = (np.linalg.norm(n, axis=-1) > 0.5).astype(np.float32)[..., None]
        write_png(shiny / "test" / f"{view.name}_normal.png",
                  np.concatenate([0.5 * (n + 1.0), alpha], -1))
    for a, b in zip(nerf.load(shiny).test, nerf.load(out).test):
        assert isinstance(a, PngNormalView) and a.load_depth is None
        na, nb = a.normals(), b.normals()
        valid = np.linalg.norm(nb, axis=-1) > 0.5
        assert normal_mae_deg(na, nb, valid) < 0.5   # 8-bit quantisation only
        assert (np.linalg.norm(na, axis=-1)[~valid] == 0).all()


def test_decode_normal_png_known_values():
    rgba = np.array([[[1.0, 0.5, 0.5, 1.0], [0.5, 0.5, 0.0, 1.0], [0.2, 0.9, 0.4, 0.0]]])
    n = decode_normal_png(rgba)
    assert np.allclose(n[0, 0], [1, 0, 0]) and np.allclose(n[0, 1], [0, 0, -1])
    assert (n[0, 2] == 0).all()
