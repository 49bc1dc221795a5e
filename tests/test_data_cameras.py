"""Camera conventions: OpenGL/Blender ↔ Mitsuba ↔ OpenCV/COLMAP round trips."""

from __future__ import annotations

import numpy as np
import pytest

from mi_claygs.data.cameras import (Camera, CameraError, intrinsics_from_fov,
                                    planar_depth_to_ray_distance,
                                    ray_distance_to_planar_depth, qvec_to_rotmat,
                                    rotmat_to_qvec)


@pytest.fixture(scope="module")
def llvm():
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    return mi


def random_camera(rng: np.random.Generator, width: int = 48, height: int = 32,
                  off_centre: bool = True) -> Camera:
    origin = rng.normal(size=3)
    origin *= 4.0 / np.linalg.norm(origin)
    cam = Camera.look_at(origin, rng.normal(size=3) * 0.1, [0, 0, 1], fov_deg=50.0,
                         width=width, height=height)
    if off_centre:
        K = cam.K.copy()
        K[0, 2] += 3.25
        K[1, 2] -= 2.5
        K[1, 1] *= 1.002  # slight anisotropy, as in DTU
        cam = Camera(width, height, K, cam.c2w)
    return cam


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        r = qvec_to_rotmat(q)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rotmat_to_qvec(r), q, atol=1e-9)


def test_convention_round_trips():
    rng = np.random.default_rng(1)
    cam = random_camera(rng)
    # OpenGL: the camera looks along -z of its frame, y is image-up.
    gl = cam.c2w_opengl
    np.testing.assert_allclose(-gl[:3, 2], cam.c2w[:3, 2])
    np.testing.assert_allclose(gl[:3, 1], -cam.c2w[:3, 1])
    back = Camera.from_opengl(gl, cam.width, cam.height, K=cam.K)
    np.testing.assert_allclose(back.c2w, cam.c2w, atol=1e-12)
    q, t = cam.qvec_tvec
    back = Camera.from_colmap(q, t, cam.K, cam.width, cam.height)
    np.testing.assert_allclose(back.c2w, cam.c2w, atol=1e-9)
    back = Camera.from_w2c(cam.w2c[:3], cam.K, cam.width, cam.height)
    np.testing.assert_allclose(back.c2w, cam.c2w, atol=1e-12)
    sq = random_camera(rng, off_centre=False)
    back = Camera.from_mitsuba(sq.to_world_mitsuba, sq.fov_x_deg, sq.width, sq.height)
    np.testing.assert_allclose(back.c2w, sq.c2w, atol=1e-12)
    np.testing.assert_allclose(back.K, sq.K, atol=1e-9)


def test_project_unproject():
    rng = np.random.default_rng(2)
    cam = random_camera(rng)
    uv = rng.uniform([0, 0], [cam.width, cam.height], size=(50, 2))
    d = cam.ray_directions(uv)
    pts = cam.center + d * rng.uniform(1, 5, size=(50, 1))
    uv2, z = cam.project(pts)
    np.testing.assert_allclose(uv2, uv, atol=1e-9)
    assert np.all(z > 0)


def test_fov_axes_non_square():
    K = intrinsics_from_fov(60.0, 80, 40, axis="x")
    assert K[0, 0] == pytest.approx(40 / np.tan(np.radians(30)))
    K = intrinsics_from_fov(60.0, 40, 80, axis="larger")
    assert K[1, 1] == pytest.approx(40 / np.tan(np.radians(30)))
    with pytest.raises(CameraError, match="axis='diag'"):
        intrinsics_from_fov(60.0, 40, 80, axis="diag")


@pytest.mark.parametrize("size", [(48, 32), (32, 48)])
def test_mitsuba_sensor_rays_match_projection(llvm, size):
    """Rays Mitsuba shoots through pixel centres hit the points `project` maps there."""
    mi = llvm
    rng = np.random.default_rng(3)
    cam = random_camera(rng, *size)
    sensor = cam.sensor()
    uv = rng.uniform([0, 0], [cam.width, cam.height], size=(64, 2))
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(uv[:, 0] / cam.width, uv[:, 1] / cam.height),
                               mi.Point2f(0.5, 0.5))
    o = np.array(ray.o).T
    d = np.array(ray.d).T
    # Mitsuba starts rays on the near plane: origins lie on the rays from the centre.
    np.testing.assert_allclose(np.cross(o - cam.center, d), 0.0, atol=1e-5)
    assert np.abs(o - cam.center).max() < 0.02
    # fx != fy by 0.2 %: Mitsuba uses the mean focal, so allow ~0.1 % of the image size.
    uv2, z = cam.project(o + 3.0 * d)
    assert np.all(z > 0)
    np.testing.assert_allclose(uv2, uv, atol=2e-3 * max(size))
    exact = Camera(cam.width, cam.height, np.diag([cam.K[0, 0], cam.K[0, 0], 1.0]) +
                   np.array([[0, 0, cam.K[0, 2]], [0, 0, cam.K[1, 2]], [0, 0, 0]]), cam.c2w)
    ray, _ = exact.sensor().sample_ray(0.0, 0.5, mi.Point2f(uv[:, 0] / cam.width,
                                                            uv[:, 1] / cam.height),
                                       mi.Point2f(0.5, 0.5))
    uv3, _ = exact.project(np.array(ray.o).T + 3.0 * np.array(ray.d).T)
    np.testing.assert_allclose(uv3, uv, atol=1e-3)


def test_anisotropy_refused():
    cam = Camera(40, 40, np.diag([50.0, 60.0, 1.0]) + np.array([[0, 0, 20], [0, 0, 20],
                                                                [0, 0, 0]]), np.eye(4))
    with pytest.raises(CameraError, match="resample the images to square pixels"):
        cam.mitsuba_intrinsics()


def test_bad_pose_refused():
    with pytest.raises(CameraError, match="not a rotation"):
        Camera(4, 4, np.eye(3) * [2, 2, 1] + [[0, 0, 2], [0, 0, 2], [0, 0, 0]],
               np.diag([2.0, 2.0, 2.0, 1.0]))


def test_depth_conversion():
    cam = random_camera(np.random.default_rng(4))
    planar = np.full((cam.height, cam.width), 2.0)
    dist = planar_depth_to_ray_distance(planar, cam)
    assert dist.min() >= 2.0
    np.testing.assert_allclose(ray_distance_to_planar_depth(dist, cam), planar)
    # The pixel nearest the principal point has distance ~ planar depth.
    j, i = int(cam.K[1, 2]), int(cam.K[0, 2])
    assert dist[j, i] == pytest.approx(2.0, rel=1e-3)


def test_distance_from_center_of_a_mitsuba_depth_map(llvm):
    """Mitsuba's depth AOV starts at the near plane; distance_from_center adds it back."""
    mi = llvm
    cam = Camera.look_at([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0], fov_deg=50.0,
                         width=24, height=20)
    near = 0.5
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "aov", "aovs": "dd:depth"},
        "sensor": cam.sensor(near_clip=near, far_clip=100.0, pixel_format="rgb"),
        "wall": {"type": "rectangle",   # the plane z = 3, facing the camera
                 "to_world": mi.ScalarTransform4f().translate([0, 0, 3.0]).scale(20.0)},
    })
    depth = np.array(mi.render(scene, spp=16))[..., -1]
    expected = planar_depth_to_ray_distance(np.full(depth.shape, 3.0), cam)
    got = cam.distance_from_center(depth, near)
    np.testing.assert_allclose(got, expected, rtol=5e-3)   # pixel-area average, 16 spp
    assert np.abs(depth - expected).min() > 0.4     # the raw AOV misses the near-plane offset
    np.testing.assert_array_equal(cam.distance_from_center(np.zeros((20, 24)), near), 0.0)
