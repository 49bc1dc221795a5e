"""Mesh extraction: TSDF fusion of analytic / Mitsuba-rendered depth, marching cubes, cleaning."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from mi_claygs.data.cameras import Camera, ray_distance_to_planar_depth
from mi_claygs.geometry import (FusionError, clean_mesh, extract_mesh, fuse_tsdf,
                                largest_component, marching_cubes, remove_degenerate_faces)
from mi_claygs.geometry import tsdf as tsdf_mod


def fibonacci_cameras(n: int, res: int, *, radius: float = 3.0, fov: float = 45.0,
                      tilt: float = 0.0) -> list[Camera]:
    """``n`` cameras on a sphere around the origin, looking at it."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5 ** 0.5) * i + tilt
    pts = radius * np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)
    return [Camera.look_at(p, [0, 0, 0], [0, 0, 1] if abs(p[2]) < 0.95 * radius else [0, 1, 0],
                           fov_deg=fov, width=res, height=res) for p in pts]


def pixel_rays(cam: Camera) -> np.ndarray:
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    return cam.ray_directions(np.stack([u.ravel(), v.ravel()], 1))


def sphere_depth(cam: Camera, r: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact ray distance to the sphere |x| = r (0 on a miss) and its coverage mask."""
    d = pixel_rays(cam)
    o = cam.center
    b = d @ o
    disc = b * b - (o @ o - r * r)
    t = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), 0.0)
    shape = (cam.height, cam.width)
    return t.reshape(shape), (disc > 0).reshape(shape).astype(np.float32)


@pytest.fixture(scope="module")
def sphere_views():
    cams = fibonacci_cameras(20, 48)
    depths, alphas = zip(*[sphere_depth(c) for c in cams])
    return list(depths), list(alphas), cams


VOXEL = 2.4 / 96


def test_sphere_within_one_and_a_half_voxels(sphere_views):
    depths, alphas, cams = sphere_views
    mesh = extract_mesh(depths, alphas, cams, voxel_size=VOXEL)
    r = np.linalg.norm(mesh.vertices, axis=1)
    # Measured: max 1.06 voxels, mean 0.30 (48 px views: one pixel is ~2 voxels).
    assert np.abs(r - 1).max() < 1.5 * VOXEL
    assert np.abs(r - 1).mean() < 0.5 * VOXEL
    assert mesh.is_watertight and mesh.euler_number == 2
    # Faces wind outwards.
    assert np.mean(np.sum(mesh.face_normals * mesh.triangles_center, axis=1) > 0) > 0.999


def test_block_culling_matches_dense_twin(sphere_views):
    depths, alphas, cams = sphere_views
    fast = fuse_tsdf(depths, alphas, cams, voxel_size=VOXEL)
    slow = fuse_tsdf(depths, alphas, cams, voxel_size=VOXEL, cull_blocks=False)
    assert fast.shape == slow.shape
    band = np.abs(slow.tsdf) < 1 - 1e-5
    assert band.sum() > 10_000
    np.testing.assert_array_equal(fast.tsdf[band], slow.tsdf[band])
    np.testing.assert_array_equal(fast.weight[band], slow.weight[band])
    # Every cube with a zero crossing in the dense grid has the same corners in the fast one.
    m_fast, m_slow = clean_mesh(marching_cubes(fast)), clean_mesh(marching_cubes(slow))
    np.testing.assert_allclose(np.sort(m_fast.vertices, axis=0), np.sort(m_slow.vertices, axis=0))


def test_planar_depth_gives_the_same_volume(sphere_views):
    depths, alphas, cams = sphere_views
    planar = [ray_distance_to_planar_depth(d, c) for d, c in zip(depths, cams)]
    kw = dict(bbox=([-1.2] * 3, [1.2] * 3), voxel_size=0.05)
    a = fuse_tsdf(depths, alphas, cams, **kw)
    b = fuse_tsdf(planar, alphas, cams, depth_kind="planar", **kw)
    np.testing.assert_allclose(a.tsdf, b.tsdf, atol=1e-4)
    # Depth from a near plane at 0.2 plus near_clip=0.2 is the same depth again.
    near = [np.where(d > 0, d - 0.2 * c.pixel_ray_norms(), 0) for d, c in zip(depths, cams)]
    c = fuse_tsdf(near, alphas, cams, near_clip=0.2, **kw)
    np.testing.assert_allclose(a.tsdf, c.tsdf, atol=1e-4)


def test_automatic_grid_defaults(sphere_views):
    depths, alphas, cams = sphere_views
    pts = np.random.default_rng(0).uniform(-1, 1, (100, 3))
    lo, hi, vs, tr = tsdf_mod.auto_grid(pts, bbox=([-1.0] * 3, [1.0] * 3))
    assert vs == pytest.approx(np.sqrt(12) / 512) and tr == pytest.approx(4 * vs)
    lo, hi, vs, tr = tsdf_mod.auto_grid(pts, bbox=([-1.0] * 3, [1.0] * 3), max_voxels=64 ** 3)
    assert np.prod(tsdf_mod.grid_shape(lo, hi, vs)) <= 64 ** 3
    assert 2.0 / 64 < vs <= 1.01 * 2.0 / 64  # the smallest 1 %-step voxel that fits
    vol = fuse_tsdf(depths, alphas, cams, max_voxels=48 ** 3)
    # The box holds the back-projected depth (the unit sphere) plus padding.
    assert np.all(vol.origin < -1.0) and np.all(vol.origin + vol.voxel_size *
                                                (np.array(vol.shape) - 1) > 1.0)
    assert 0.9 * 48 ** 3 <= np.prod(vol.shape) <= 48 ** 3


def _torus_views(tmp_path, n: int = 24, res: int = 64):
    import mitsuba as mi

    gt = trimesh.creation.torus(major_radius=0.7, minor_radius=0.3, major_sections=96,
                                minor_sections=32)
    path = tmp_path / "torus.ply"
    gt.export(path)
    scene = mi.load_dict({"type": "scene", "torus": {"type": "ply", "filename": str(path)}})
    integrator = mi.load_dict({"type": "aov", "aovs": "dd.y:depth"})
    # Tilted orbit so the hole is seen from many sides; pixel-centre samples.
    cams = fibonacci_cameras(n, res, radius=2.6, fov=50.0)
    depths = []
    for cam in cams:
        sensor = cam.sensor(sampler={"type": "stratified", "sample_count": 1, "jitter": False})
        img = np.array(mi.render(scene, sensor=sensor, integrator=integrator, spp=1))
        depths.append(img[:, :, 0])
    return gt, depths, cams


def test_torus_from_mitsuba_depth(variant, tmp_path):
    """Non-convex: the hole must stay open; depth AOVs start on the near plane (0.01)."""
    gt, depths, cams = _torus_views(tmp_path)
    voxel = 2.2 / 96
    mesh = extract_mesh(depths, None, cams, voxel_size=voxel, near_clip=0.01)
    assert mesh.euler_number == 0  # genus 1
    pa, _ = trimesh.sample.sample_surface(mesh, 20000, seed=0)
    pb, _ = trimesh.sample.sample_surface(gt, 20000, seed=1)
    d_ab = cKDTree(pb).query(pa)[0].mean()
    d_ba = cKDTree(pa).query(pb)[0].mean()
    # Measured ~0.3 voxels each way (the sampling floor alone is ~0.15 voxels).
    assert 0.5 * (d_ab + d_ba) < 0.6 * voxel
    # Forgetting the near plane moves the surface 0.01 towards the cameras: outwards.
    shifted = extract_mesh(depths, None, cams, voxel_size=voxel)
    assert shifted.volume > mesh.volume * 1.02


def test_clean_mesh_keeps_largest_component_and_drops_degenerate_faces():
    big = trimesh.creation.icosphere(3)
    small = trimesh.creation.icosphere(1, radius=0.1)
    small.apply_translation([3, 0, 0])
    mesh = trimesh.util.concatenate([big, small])
    n = len(mesh.vertices)
    # Degenerate faces: a repeated index, and a duplicate of vertex 1 (merged -> repeated).
    verts = np.vstack([mesh.vertices, mesh.vertices[1:2]])
    faces = np.vstack([mesh.faces, [[0, 0, 1]], [[0, 1, n]]])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    out = clean_mesh(mesh)
    assert len(out.faces) == len(big.faces)
    assert len(out.vertices) == len(big.vertices) < n
    assert out.is_watertight
    assert len(remove_degenerate_faces(mesh).faces) == len(big.faces) + len(small.faces)
    assert len(largest_component(trimesh.util.concatenate([big, small])).faces) == len(big.faces)


def test_fusion_errors_name_the_problem(sphere_views):
    depths, alphas, cams = sphere_views
    with pytest.raises(FusionError, match="got 2 depth maps, 20 alpha maps and 20 cameras"):
        fuse_tsdf(depths[:2], alphas, cams)
    with pytest.raises(FusionError, match=r"depth map 0 has shape \(10, 10\)"):
        fuse_tsdf([np.zeros((10, 10))], None, cams[:1])
    with pytest.raises(FusionError, match="depth_kind='z'"):
        fuse_tsdf(depths, alphas, cams, depth_kind="z")
    with pytest.raises(FusionError, match="no foreground depth pixel"):
        fuse_tsdf([np.zeros((48, 48))], None, cams[:1])
    with pytest.raises(FusionError, match="is empty"):
        fuse_tsdf(depths, alphas, cams, bbox=([0, 0, 0], [0, 1, 1]))
    empty = tsdf_mod.TSDFVolume(np.ones((4, 4, 4), np.float32), np.ones((4, 4, 4), np.float32),
                                np.zeros(3), 0.1, 0.4)
    with pytest.raises(FusionError, match="no surface in the fused volume"):
        marching_cubes(empty)


def test_taubin_smoothing_keeps_the_volume_and_rounds_off_noise():
    """Taubin steps smooth a noisy sphere and keep its volume; trimesh's filter given Taubin's
    own (negative) mu makes every step a shrinking one."""
    import trimesh

    from mi_claygs.geometry.clean import taubin_smooth

    sphere = trimesh.creation.icosphere(subdivisions=4)
    rng = np.random.default_rng(0)
    noisy = sphere.copy()
    noisy.vertices = noisy.vertices * (1 + 0.01 * rng.standard_normal((len(noisy.vertices), 1)))

    def normal_error(m):
        radial = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
        return float(np.degrees(np.arccos(np.clip((m.vertex_normals * radial).sum(1), -1, 1))).mean())

    smooth = taubin_smooth(noisy, 40)
    assert abs(smooth.volume / sphere.volume - 1) < 0.01
    assert normal_error(smooth) < 0.5 * normal_error(noisy)
    shrunk = noisy.copy()
    trimesh.smoothing.filter_taubin(shrunk, lamb=0.5, nu=-0.53, iterations=40)   # Taubin's sign
    assert shrunk.volume / sphere.volume < 0.9
    assert taubin_smooth(noisy, 0).vertices.tolist() == noisy.vertices.tolist()
    with pytest.raises(ValueError, match="iterations"):
        taubin_smooth(noisy, -1)
