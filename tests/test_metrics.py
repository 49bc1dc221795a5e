"""Evaluation metrics and the ``python -m mi_claygs.evaluate`` CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from mi_claygs import metrics
from mi_claygs.data.cameras import Camera
from mi_claygs.data.nerf import write_transforms
from mi_claygs.geometry.raycast import raycast_points
from mi_claygs.evaluate import (METRICS_FILE, EvaluationError, evaluate, main,
                                normal_render_path, rgb_render_path)
from mi_claygs.imageio import read_image, write_exr, write_png


def ring_cameras(n: int, res: int, *, radius: float = 3.0, fov: float = 45.0) -> list[Camera]:
    """``n`` cameras on a tilted ring plus the poles, looking at the origin."""
    cams = []
    for k in range(n):
        a = 2 * math.pi * k / n
        z = 0.6 * math.cos(3 * a)
        p = np.array([math.cos(a), math.sin(a), z])
        cams.append(Camera.look_at(radius * p / np.linalg.norm(p), [0, 0, 0], [0, 0, 1],
                                   fov_deg=fov, width=res, height=res))
    for s in (1, -1):
        cams.append(Camera.look_at([0, 0, s * radius], [0, 0, 0], [0, 1, 0], fov_deg=fov,
                                   width=res, height=res))
    return cams


# --------------------------------------------------------------------------
#  Image metrics
# --------------------------------------------------------------------------

def test_psnr_known_values():
    ref = np.full((8, 8, 3), 0.5)
    assert metrics.psnr(ref + 0.1, ref) == pytest.approx(20.0)
    assert metrics.psnr(ref + 0.1, ref, data_range=2.0) == pytest.approx(20 + 20 * math.log10(2))
    img = ref.copy()
    img[:4] += 0.01  # masked out
    mask = np.zeros((8, 8), bool)
    mask[4:] = True
    img[4:] += 0.1
    assert metrics.psnr(img, ref, mask) == pytest.approx(20.0)
    assert metrics.psnr(ref, ref) == math.inf


def test_ssim_known_values():
    a = np.full((16, 16, 3), 0.5)
    b = np.full((16, 16, 3), 0.6)
    c1 = 0.01 ** 2
    # Flat images: the structure term is C2 / C2 = 1, the luminance term is exact.
    assert metrics.ssim(a, b) == pytest.approx((2 * 0.5 * 0.6 + c1) / (0.25 + 0.36 + c1))
    noise = np.random.default_rng(0).random((32, 32, 3))
    assert metrics.ssim(noise, noise) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="smaller than the 11x11"):
        metrics.ssim(a[:8, :8], b[:8, :8])


def test_normal_mae_of_known_rotations():
    rng = np.random.default_rng(1)
    n = rng.standard_normal((20, 20, 3))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    for deg in (0.0, 5.0, 30.0):
        # Rotate each normal by `deg` about an axis perpendicular to it.
        perp = np.cross(n, rng.standard_normal(3))
        perp /= np.linalg.norm(perp, axis=2, keepdims=True)
        rot = n * math.cos(math.radians(deg)) + perp * math.sin(math.radians(deg))
        assert metrics.normal_mae_deg(3.0 * rot, n, None) == pytest.approx(deg, abs=1e-4)
    mask = np.zeros((20, 20), bool)
    mask[:10] = True
    pred = n.copy()
    pred[10:] = -pred[10:]  # 180 degrees, outside the mask
    assert metrics.normal_mae_deg(pred, n, mask) == pytest.approx(0.0, abs=1e-4)
    assert metrics.normal_mae_deg(pred, n, None) == pytest.approx(90.0, abs=1e-3)
    with pytest.raises(ValueError, match="mask has 10 entries"):
        metrics.normal_mae_deg(pred, n, np.ones(10))


# --------------------------------------------------------------------------
#  Point sets
# --------------------------------------------------------------------------

def test_plain_chamfer_and_voxel_downsample():
    g = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0)), -1).reshape(-1, 2)
    a = np.c_[g, np.zeros(len(g))]
    b = a + [0, 0, 0.3]
    r = metrics.chamfer(a, b)
    assert float(r) == pytest.approx(0.3) and r.accuracy == pytest.approx(0.3)
    assert float(metrics.chamfer(a, a)) == 0.0
    far = np.vstack([b, [[0, 0, 100.0]]])
    assert metrics.chamfer(a, far, max_dist=20).completeness == pytest.approx(0.3)
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.5, 0.2, 0.2]])
    down = metrics.voxel_downsample(pts, 1.0)
    np.testing.assert_allclose(sorted(down.tolist()), [[0.2, 0.2, 0.2], [1.5, 0.2, 0.2]])
    with pytest.raises(ValueError, match="point set is empty"):
        metrics.chamfer(a, np.zeros((0, 3)))


def test_chamfer_nero_self_zero_and_known_offset(variant):
    cams = ring_cameras(6, 160)
    unit = trimesh.creation.icosphere(5, radius=1.0)
    assert float(metrics.chamfer_nero(unit, unit, cams)) == 0.0
    r = metrics.chamfer_nero(unit, trimesh.creation.icosphere(5, radius=1.02), cams)
    # Known offset 0.02; measured 0.0205 (sub-voxel NN spacing adds a little).
    assert r.chamfer == pytest.approx(0.02, rel=0.1)
    assert r.accuracy == pytest.approx(0.02, rel=0.1)
    # Visible points only: a box hidden inside the sphere changes nothing.
    inner = trimesh.util.concatenate([unit, trimesh.creation.box([0.5, 0.5, 0.5])])
    assert float(metrics.chamfer_nero(inner, unit, cams)) == 0.0


def test_raycast_points_lie_on_the_surface(variant):
    cams = ring_cameras(2, 32)
    pts = raycast_points(trimesh.creation.icosphere(4, radius=1.0), cams)
    assert len(pts) == 4 and all(len(p) > 100 for p in pts)
    r = np.linalg.norm(np.concatenate(pts), axis=1)
    assert np.abs(r - 1).max() < 2e-3  # the icosphere's facets
    # Every point is on the side facing its camera.
    for p, cam in zip(pts, cams):
        assert np.all(np.sum(p * (cam.center - p), axis=1) > 0)


def _silhouettes(cams, radius):
    out = []
    for cam in cams:
        u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
        d = cam.ray_directions(np.stack([u.ravel(), v.ravel()], 1))
        o = cam.center
        b = d @ o
        out.append((b * b - (o @ o - radius ** 2) > 0).reshape(cam.height, cam.width))
    return out


def test_chamfer_dtu_units_offset_and_culling():
    cams = ring_cameras(6, 64)
    masks = _silhouettes(cams, 1.0)
    pred = trimesh.creation.icosphere(4, radius=1.0)
    # Evaluation frame: millimetres, scale 100 and an offset (DTU's scale_mat).
    world = np.diag([100.0, 100.0, 100.0, 1.0])
    world[:3, 3] = [10, -5, 300]
    gt_mesh = trimesh.creation.icosphere(5, radius=102.0)
    gt = metrics.sample_surface(gt_mesh, 1.0) + world[:3, 3]
    r = metrics.chamfer_dtu(pred, gt, masks=masks, cameras=cams, world_from_data=world,
                            density=1.0)
    assert r.chamfer == pytest.approx(2.0, rel=0.1)
    # A floater that camera 0 sees next to the object (outside its mask) is culled.
    spot = cams[0].center + 3.0 * cams[0].ray_directions(np.array([[6.0, 6.0]]))[0]
    floater = trimesh.creation.icosphere(2, radius=0.05)
    floater.apply_translation(spot)
    with_floater = trimesh.util.concatenate([pred, floater])
    r2 = metrics.chamfer_dtu(with_floater, gt, masks=masks, cameras=cams,
                             world_from_data=world, density=1.0)
    assert r2.accuracy == pytest.approx(r.accuracy, rel=1e-3)
    keep = metrics.mask_cull_fn(masks, cams, dilation_px=0)
    assert keep(np.array([[0.0, 0, 0], spot])).tolist() == [True, False]
    # Slow twin of the culling through Camera.project.
    pts = np.random.default_rng(2).uniform(-2, 2, (800, 3))
    want = np.ones(len(pts), bool)
    for m, cam in zip(masks, cams):
        uv, z = cam.project(pts)
        for k in range(len(pts)):
            if z[k] > 0 and 0 <= uv[k, 0] < cam.width and 0 <= uv[k, 1] < cam.height:
                want[k] &= bool(m[int(uv[k, 1]), int(uv[k, 0])])
    np.testing.assert_array_equal(keep(pts), want)
    with pytest.raises(ValueError, match="pass masks= and cameras="):
        metrics.chamfer_dtu(pred, gt)


# --------------------------------------------------------------------------
#  Evaluate CLI
# --------------------------------------------------------------------------

def _tiny_dataset(root, out):
    """A NeRF-layout dataset of a unit sphere (4 views per split) and an output folder."""
    cams = ring_cameras(2, 24)
    frames = {"train": [], "test": []}
    gt_rgbs, gt_normals = [], []
    for split in ("train", "test"):
        for i, cam in enumerate(cams):
            m = _silhouettes([cam], 1.0)[0].astype(np.float32)
            rgb = np.stack([np.linspace(0, 1, 24)[None, :].repeat(24, 0)] * 3, -1) * 0.5 + 0.25
            rgba = np.concatenate([rgb, m[..., None]], -1)
            write_png(root / split / f"r_{i}.png", rgba)
            extra = {}
            if split == "test":
                # Analytic unit-sphere normals at the hit points.
                u, v = np.meshgrid(np.arange(24) + 0.5, np.arange(24) + 0.5)
                d = cam.ray_directions(np.stack([u.ravel(), v.ravel()], 1))
                o = cam.center
                b = d @ o
                disc = np.maximum(b * b - (o @ o - 1), 0)
                p = o + d * (-b - np.sqrt(disc))[:, None]
                n = (p * (m.reshape(-1, 1) > 0)).reshape(24, 24, 3).astype(np.float32)
                write_exr(root / split / f"r_{i}_normal.exr", n)
                extra = {"normal_path": f"./{split}/r_{i}_normal.exr"}
                gt_normals.append(n)
                gt_rgbs.append(read_image(root / split / f"r_{i}.png", channels=4))
            frames[split].append((f"./{split}/r_{i}", cam, extra))
    for split, fr in frames.items():
        write_transforms(root / f"transforms_{split}.json", fr)
    trimesh.creation.icosphere(4).export(root / "mesh_gt.ply")
    out.mkdir()
    trimesh.creation.icosphere(4, radius=1.01).export(out / "mesh.ply")
    return gt_rgbs, gt_normals


def test_evaluate_cli_on_a_tiny_output_folder(variant, tmp_path, capsys):
    root, out = tmp_path / "data", tmp_path / "out"
    gt_rgbs, gt_normals = _tiny_dataset(root, out)
    (out / METRICS_FILE).write_text(json.dumps({"train_seconds": 12.5, "psnr": 99}))
    # Only a mesh: image metrics are null, Chamfer computed.
    assert main([str(out), str(root)]) == 0
    m = json.loads((out / METRICS_FILE).read_text())
    assert m["psnr"] is None and m["ssim"] is None and m["normal_mae_deg"] is None
    assert m["train_seconds"] == 12.5
    # The NeRO protocol on the four 24 px test views (sparse rays, so above the 0.01 offset).
    direct = metrics.chamfer_nero(trimesh.load(out / "mesh.ply"), trimesh.load(root / "mesh_gt.ply"),
                                  ring_cameras(2, 24))
    assert m["chamfer"] == pytest.approx(direct.chamfer) and m["chamfer_protocol"] == "nero"
    assert 0.01 <= m["chamfer"] < 0.03
    # Renders: RGB = GT composited on white with a known offset; normals = GT.
    for i, (rgba, n) in enumerate(zip(gt_rgbs, gt_normals)):
        a = rgba[..., 3:]
        gt = rgba[..., :3] * a + (1 - a)
        write_png(rgb_render_path(out, i), np.clip(gt - 0.1, 0, 1))
        write_exr(normal_render_path(out, i), n)
    assert main([str(out), str(root)]) == 0
    printed = capsys.readouterr().out
    assert "psnr" in printed and "chamfer" in printed
    m = json.loads((out / METRICS_FILE).read_text())
    want = []
    for i, rgba in enumerate(gt_rgbs):
        gt = rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:])
        want.append(metrics.psnr(read_image(rgb_render_path(out, i), channels=3), gt))
    assert m["psnr"] == pytest.approx(np.mean(want), rel=1e-6)
    assert m["psnr"] == pytest.approx(20.0, abs=0.2)  # offset 0.1 on every pixel
    assert 0.5 < m["ssim"] < 1.0
    assert m["normal_mae_deg"] == pytest.approx(0.0, abs=0.1)


def test_evaluate_errors(variant, tmp_path, capsys):
    root, out = tmp_path / "data", tmp_path / "out"
    _tiny_dataset(root, out)
    write_png(rgb_render_path(out, 0), np.zeros((24, 24, 3)))
    with pytest.raises(EvaluationError, match=r"has 1 of 4 rgb renders; missing \['test_1_rgb"):
        evaluate(out, root)
    (out / "mesh.ply").unlink()
    assert main([str(out), str(root)]) == 2
    assert "no mesh at" in capsys.readouterr().err
    with pytest.raises(EvaluationError, match="does not exist"):
        evaluate(tmp_path / "nowhere", root)
