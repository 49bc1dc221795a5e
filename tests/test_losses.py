"""Training losses: SSIM vs scikit-image and a float64 twin, gradients vs finite differences."""

from __future__ import annotations

from dataclasses import replace


import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from scipy.ndimage import correlate1d, gaussian_filter
from skimage.metrics import structural_similarity

from mi_claygs.data.cameras import Camera
from mi_claygs.train import losses, regularizers


def _images(h: int, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth image in [0, 1] and a noisy copy ``[H, W, 3]`` float32."""
    rng = np.random.default_rng(seed)
    a = gaussian_filter(rng.random((h, w, 3)), (1.5, 1.5, 0))
    a = (a - a.min()) / (a.max() - a.min())
    b = np.clip(a + 0.08 * rng.standard_normal(a.shape), 0, 1)
    return a.astype(np.float32), b.astype(np.float32)


def _ssim_map_np(x: np.ndarray, y: np.ndarray, window: int = 11, sigma: float = 1.5,
                 data_range: float = 1.0) -> np.ndarray:
    """Obviously-correct float64 twin: zero-padded Gaussian statistics, per channel."""
    g = losses.gaussian_window(window, sigma)
    x = x.astype(np.float64)
    y = y.astype(np.float64)

    def f(a: np.ndarray) -> np.ndarray:
        a = correlate1d(a, g, axis=1, mode="constant", cval=0.0)
        return correlate1d(a, g, axis=0, mode="constant", cval=0.0)

    mx, my = f(x), f(y)
    vx, vy, cxy = f(x * x) - mx * mx, f(y * y) - my * my, f(x * y) - mx * my
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    return ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))


def _grad(fn, x_np: np.ndarray) -> tuple[float, np.ndarray]:
    x = mi.TensorXf(x_np)
    dr.enable_grad(x)
    loss = fn(x)
    dr.backward(loss)
    return float(loss[0]), np.array(dr.grad(x))


# --------------------------------------------------------------------------
#  SSIM values
# --------------------------------------------------------------------------

def test_ssim_matches_scikit_image_interior(variant):
    a, b = _images(48, 40)
    sk = structural_similarity(a.astype(np.float64), b.astype(np.float64), gaussian_weights=True,
                               sigma=1.5, use_sample_covariance=False, data_range=1.0,
                               channel_axis=-1)
    ours = float(losses.ssim(mi.TensorXf(a), mi.TensorXf(b), crop=5)[0])
    # Same statistics on the interior: float32 round-off only (measured ~4e-7).
    assert abs(ours - sk) < 1e-5
    # The full-image mean differs by the zero-padded border (documented).
    full = float(losses.ssim(mi.TensorXf(a), mi.TensorXf(b))[0])
    assert abs(full - sk) > 1e-3


def test_ssim_map_matches_float64_twin(variant):
    a, b = _images(24, 31, seed=1)
    ours = np.array(losses.ssim_map(mi.TensorXf(a), mi.TensorXf(b)))
    assert ours.shape == a.shape
    np.testing.assert_allclose(ours, _ssim_map_np(a, b), atol=2e-5)
    same = float(losses.ssim(mi.TensorXf(a), mi.TensorXf(a))[0])
    assert abs(same - 1.0) < 1e-5


def test_ssim_data_range_and_window(variant):
    a, b = _images(20, 20, seed=2)
    ours = np.array(losses.ssim_map(mi.TensorXf(4 * a), mi.TensorXf(4 * b), window=7, sigma=1.0,
                                    data_range=4.0))
    # float32 cancellation in E[x^2] - E[x]^2 grows with the range: ~3e-5 here.
    np.testing.assert_allclose(ours, _ssim_map_np(4 * a, 4 * b, 7, 1.0, 4.0), atol=1e-4)


def test_blur_fast_path_matches_plain_ad(variant):
    """The custom-op blur (gathers in both directions) vs AD through the gathers."""
    a, _ = _images(17, 13, seed=3)
    rng = np.random.default_rng(3)
    out_grad = rng.standard_normal(a.shape).astype(np.float32)
    results = []
    for fast in (True, False):
        x = mi.TensorXf(a)
        dr.enable_grad(x)
        y = losses.blur(x, fast=fast)
        dr.backward(dr.sum(y.array * mi.Float(out_grad.ravel())))
        results.append((np.array(y), np.array(dr.grad(x))))
        # forward mode too
        x = mi.TensorXf(a)
        dr.enable_grad(x)
        y = losses.blur(x, fast=fast)
        dr.set_grad(x, mi.TensorXf(out_grad))
        results.append((np.array(dr.forward_to(y)),))
    np.testing.assert_allclose(results[0][0], results[2][0], atol=1e-6)
    np.testing.assert_allclose(results[0][1], results[2][1], atol=1e-6)
    np.testing.assert_allclose(results[1][0], results[3][0], atol=1e-6)
    ref = correlate1d(correlate1d(a.astype(np.float64), losses.gaussian_window(), axis=1,
                                  mode="constant"), losses.gaussian_window(), axis=0,
                      mode="constant")
    np.testing.assert_allclose(results[0][0], ref, atol=1e-6)


def test_ssim_fast_path_matches_plain_ad_with_a_fixed_or_a_moving_reference(variant):
    """The fast SSIM blurs the statistics that carry gradients through the custom op and a
    fixed reference's plainly: its gradients (of the image, and of a reference that moves too)
    equal AD through the gathers."""
    a, b = _images(19, 14, seed=5)
    grads = {}
    for fast in (True, False):
        for ref_moves in (False, True):
            x, y = mi.TensorXf(a), mi.TensorXf(b)
            dr.enable_grad(x)
            if ref_moves:
                dr.enable_grad(y)
            dr.backward(losses.ssim(x, y, fast=fast))
            grads[fast, ref_moves] = (np.array(dr.grad(x)), np.array(dr.grad(y)) if ref_moves else None)
    for ref_moves in (False, True):
        fast, plain = grads[True, ref_moves], grads[False, ref_moves]
        assert np.abs(plain[0]).max() > 1e-4
        np.testing.assert_allclose(fast[0], plain[0], atol=1e-6)
        if ref_moves:
            np.testing.assert_allclose(fast[1], plain[1], atol=1e-6)


# --------------------------------------------------------------------------
#  L1, D-SSIM + L1 and their gradients
# --------------------------------------------------------------------------

def test_l1_with_and_without_mask(variant):
    a, b = _images(8, 9, seed=4)
    m = (np.arange(72).reshape(8, 9) % 3 == 0).astype(np.float32)
    full = float(losses.l1(mi.TensorXf(a), mi.TensorXf(b))[0])
    masked = float(losses.l1(mi.TensorXf(a), mi.TensorXf(b), mi.TensorXf(m))[0])
    assert full == pytest.approx(np.abs(a - b).mean(), rel=1e-5)
    want = (np.abs(a - b) * m[..., None]).sum() / (3 * m.sum())
    assert masked == pytest.approx(want, rel=1e-5)


def test_dssim_l1_value_and_gradient_vs_finite_differences(variant):
    a, b = _images(16, 14, seed=5)
    lam = losses.LAMBDA_DSSIM_CLAY
    ref = mi.TensorXf(b)

    def loss_np(x: np.ndarray) -> float:  # float64 twin
        return (1 - lam) * np.abs(x - b).mean() + lam * (1 - _ssim_map_np(x, b).mean())

    value, grad = _grad(lambda x: losses.dssim_l1(x, ref, lam), a)
    assert value == pytest.approx(loss_np(a), abs=1e-6)
    eps = 1e-4
    a64 = a.astype(np.float64)
    for (i, j, c) in [(0, 0, 0), (3, 7, 1), (8, 8, 2), (15, 13, 0), (10, 2, 1)]:
        e = np.zeros_like(a64)
        e[i, j, c] = eps
        fd = (loss_np(a64 + e) - loss_np(a64 - e)) / (2 * eps)
        assert grad[i, j, c] == pytest.approx(fd, rel=2e-3, abs=1e-7), (i, j, c)


def test_ssim_gradient_vs_finite_differences_of_drjit(variant):
    """Central differences of the Dr.Jit loss itself (float32, larger step)."""
    a, b = _images(12, 12, seed=6)
    ref = mi.TensorXf(b)
    _, grad = _grad(lambda x: 1.0 - losses.ssim(x, ref), a)
    eps = 2e-2
    for (i, j, c) in [(2, 3, 0), (6, 6, 1), (11, 0, 2)]:
        e = np.zeros_like(a)
        e[i, j, c] = eps
        lp = float(1.0 - losses.ssim(mi.TensorXf(a + e), ref)[0])
        lm = float(1.0 - losses.ssim(mi.TensorXf(a - e), ref)[0])
        assert grad[i, j, c] == pytest.approx((lp - lm) / (2 * eps), rel=3e-2, abs=2e-5)


def test_loss_errors_name_the_problem(variant):
    a = mi.TensorXf(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match=r"ssim\(\): img has shape \(4, 4, 3\) but ref"):
        losses.ssim(a, mi.TensorXf(np.zeros((4, 5, 3), np.float32)))
    with pytest.raises(ValueError, match="lambda_dssim=1.5 must be in"):
        losses.dssim_l1(a, a, 1.5)
    with pytest.raises(ValueError, match="window=4 must be a positive odd"):
        losses.ssim(a, a, window=4)
    with pytest.raises(ValueError, match=r"l1\(\): mask has shape"):
        losses.l1(a, a, mi.TensorXf(np.zeros((3, 4), np.float32)))


# --------------------------------------------------------------------------
#  Normals from depth, normal consistency
# --------------------------------------------------------------------------

def _camera(n: int = 12) -> Camera:
    return Camera.look_at([0.3, -3.0, 0.5], [0, 0, 0], [0, 0, 1], fov_deg=30, width=n, height=n)


def _plane_depth(cam: Camera, normal: np.ndarray, offset: float) -> np.ndarray:
    """Ray distance to the plane <n, x> = offset for every pixel ``[H, W]``."""
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    d = cam.ray_directions(np.stack([u.ravel(), v.ravel()], 1))
    t = (offset - cam.center @ normal) / (d @ normal)
    return t.reshape(cam.height, cam.width)


def test_pixel_rays_on_the_device_equal_the_cameras_numpy_rays(variant):
    """The depth normals' rays, computed inside the loss's kernels, are the float32 roundings of
    the camera's own double-precision ``ray_directions`` and ``pixel_ray_norms`` (the
    obviously-correct twin), pixel for pixel, on a non-square view with an off-centre
    principal point; and ``depth_to_points`` puts a ray distance where the NumPy rays do."""
    cam = Camera.look_at([0.7, -2.5, 1.1], [0.1, 0.2, 0], [0, 0, 1], fov_deg=40, width=23, height=17)
    cam.K[0, 2] += 1.7
    cam.K[1, 2] -= 0.6
    u, v = np.meshgrid(np.arange(23) + 0.5, np.arange(17) + 0.5)
    ref = cam.ray_directions(np.stack([u.ravel(), v.ravel()], 1))
    dirs, norms = regularizers._pixel_rays(cam)
    got = np.stack([np.array(dirs.x), np.array(dirs.y), np.array(dirs.z)], 1)
    np.testing.assert_array_equal(got, ref.astype(np.float32))
    np.testing.assert_allclose(np.array(norms), cam.pixel_ray_norms().ravel(), rtol=1e-15)
    depth = np.random.default_rng(1).uniform(1.0, 3.0, (17, 23)).astype(np.float32)
    p = regularizers.depth_to_points(mi.TensorXf(depth), cam, near_clip=0.01)
    want = cam.center + ref * (depth.ravel() + 0.01 * cam.pixel_ray_norms().ravel())[:, None]
    np.testing.assert_allclose(np.stack([np.array(p.x), np.array(p.y), np.array(p.z)], 1), want,
                               atol=1e-5)


@pytest.mark.parametrize("step", [1, 2, 3])
def test_depth_to_normal_of_a_plane_faces_the_camera(variant, step):
    """At every stencil reach k the plane's own normal, facing the camera, inside a border of k
    pixels that gets the zero vector."""
    cam = _camera(10)
    n = np.array([0.2, -1.0, 0.3])
    n /= np.linalg.norm(n)
    k = step
    for kind, near in (("ray_distance", 0.0), ("planar", 0.0), ("ray_distance", 0.05)):
        depth = _plane_depth(cam, n, -0.2)
        if kind == "planar":
            from mi_claygs.data.cameras import ray_distance_to_planar_depth
            depth = ray_distance_to_planar_depth(depth, cam)
        depth = depth - near * cam.pixel_ray_norms()
        out = np.array(regularizers.depth_to_normal(mi.TensorXf(depth.astype(np.float32)), cam,
                                              kind=kind, near_clip=near, step=k))
        assert out.shape == (10, 10, 3)
        inner = out[k:-k, k:-k].reshape(-1, 3)
        np.testing.assert_allclose(inner, np.broadcast_to(n, inner.shape), atol=2e-3)
        assert np.all(out[:k] == 0) and np.all(out[:, -k:] == 0) and np.all(out[-k:] == 0)
        assert cam.center @ inner.mean(0) - (-0.2) > 0  # the camera is on the normal's side


def test_depth_to_normal_masks_background(variant):
    cam = _camera(8)
    depth = _plane_depth(cam, np.array([0.0, -1.0, 0.0]), 0.0).astype(np.float32)
    depth[4, 4] = 0.0
    out = np.array(regularizers.depth_to_normal(mi.TensorXf(depth), cam))
    for i, j in [(3, 4), (5, 4), (4, 3), (4, 5)]:
        assert np.all(out[i, j] == 0)
    assert np.linalg.norm(out[2, 2]) == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("step", [1, 2])
def test_normal_consistency_value_and_gradient(variant, step):
    """The value against a NumPy twin, the depth gradient against central differences, and 0
    for rendered normals equal to the depth normals, at stencil reaches 1 (2DGS) and 2."""
    cam = _camera(12)
    rng = np.random.default_rng(8)
    n = np.array([0.1, -1.0, 0.2])
    depth = (_plane_depth(cam, n / np.linalg.norm(n), 0.0)
             + 0.02 * rng.standard_normal((12, 12))).astype(np.float64)
    rn = rng.standard_normal((12, 12, 3))
    rn = (0.8 * rn / np.linalg.norm(rn, axis=2, keepdims=True)).astype(np.float32)
    alpha = rng.uniform(0.2, 1.0, (12, 12)).astype(np.float32)

    def loss(d: mi.TensorXf) -> mi.Float:
        return regularizers.normal_consistency(mi.TensorXf(rn), regularizers.depth_to_normal(d, cam, step=step),
                                         mi.TensorXf(alpha), step=step)

    value, grad = _grad(loss, depth.astype(np.float32))
    dn = np.array(regularizers.depth_to_normal(mi.TensorXf(depth.astype(np.float32)), cam, step=step))
    v = np.linalg.norm(dn, axis=2) > 0.5
    # The depth normals against a NumPy twin: cross products of the back-projected points k apart.
    pts = np.array(regularizers.depth_to_points(mi.TensorXf(depth.astype(np.float32)), cam)).T.reshape(12, 12, 3)
    k = step
    twin = np.cross(pts[2 * k:, k:-k] - pts[:-2 * k, k:-k], pts[k:-k, 2 * k:] - pts[k:-k, :-2 * k])
    twin /= np.linalg.norm(twin, axis=2, keepdims=True)
    np.testing.assert_allclose(dn[k:-k, k:-k], twin, atol=1e-4)
    a = _stencil_min(alpha, step)
    want = (a * v * (1 - (rn * dn).sum(2))).sum() / (a * v).sum()
    assert value == pytest.approx(want, rel=1e-5)
    eps = 1e-3
    for (i, j) in [(3, 4), (6, 6), (10, 1), (1, 10)]:
        e = np.zeros_like(depth)
        e[i, j] = eps
        lp = float(loss(mi.TensorXf((depth + e).astype(np.float32)))[0])
        lm = float(loss(mi.TensorXf((depth - e).astype(np.float32)))[0])
        fd = (lp - lm) / (2 * eps)
        assert grad[i, j] == pytest.approx(fd, rel=2e-2, abs=1e-3), (i, j)
    # Rendered normals = depth normals * alpha-free: zero loss.
    same = regularizers.normal_consistency(mi.TensorXf(dn), mi.TensorXf(dn), mi.TensorXf(alpha), step=step)
    assert float(same[0]) == pytest.approx(0.0, abs=1e-6)


def _stencil_min(alpha: np.ndarray, k: int = 1) -> np.ndarray:
    """The pixel's alpha or its 4 neighbours' k pixels away, whichever is least (0 within k of
    the border)."""
    a = np.zeros_like(alpha)
    a[k:-k, k:-k] = np.minimum.reduce([alpha[k:-k, k:-k], alpha[:-2 * k, k:-k], alpha[2 * k:, k:-k],
                                       alpha[k:-k, :-2 * k], alpha[k:-k, 2 * k:]])
    return a


def test_normal_consistency_is_continuous_where_a_depth_switches_on(variant):
    """A pixel whose alpha is at the depth AOV's threshold (1e-4) turns its neighbours' depth
    normals on or off; the loss must barely change (the weights are the stencil's least
    alpha), not jump by the neighbours' full weight."""
    cam = _camera(12)
    n = np.array([0.3, -1.0, 0.1])
    depth = _plane_depth(cam, n / np.linalg.norm(n), 0.0).astype(np.float32)
    rng = np.random.default_rng(3)
    rn = rng.standard_normal((12, 12, 3))
    rn = (rn / np.linalg.norm(rn, axis=2, keepdims=True)).astype(np.float32)
    alpha = np.full((12, 12), 0.9, np.float32)
    alpha[6, 6] = 1e-4
    on = depth.copy()
    off = depth.copy()
    off[6, 6] = 0.0     # the AOV's "no surface" below the threshold

    def loss(d):
        return float(regularizers.normal_consistency(mi.TensorXf(rn), regularizers.depth_to_normal(mi.TensorXf(d), cam),
                                               mi.TensorXf(alpha))[0])
    assert abs(loss(on) - loss(off)) < 1e-4


def _edge_weight_twin(depth: np.ndarray, cam: Camera, near: float = 0.0, ratio: float = 2.0) -> np.ndarray:
    """depth_edge_weight, pixel by pixel: the steps of each axis in distance from the camera
    (the ray distance plus the stretch of the ray from the centre to the near plane z = near,
    near * |K^-1 (u, v, 1)|)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.linalg.inv(cam.K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    r = depth + near * np.linalg.norm(rays, axis=0).reshape(h, w)
    out = np.zeros((h, w))
    for y in range(1, h - 1):
        for x in range(1, w - 1):
            if min(depth[y - 1, x], depth[y + 1, x], depth[y, x - 1], depth[y, x + 1]) <= 0 \
                    or depth[y, x] <= 0:     # (its own: no footprint, infinite steps)
                continue
            wgt = 1.0
            for (dy, dx), f in (((0, 1), cam.K[0, 0]), ((1, 0), cam.K[1, 1])):
                steps = sorted([abs(r[y + dy, x + dx] - r[y, x]), abs(r[y, x] - r[y - dy, x - dx])])
                foot = r[y, x] / f
                wgt *= min(max(1 - (steps[1] - ratio * steps[0] - foot) / foot, 0.0), 1.0)
            out[y, x] = wgt
    return out


def test_depth_edge_weight_keeps_smooth_surfaces_and_drops_steps(variant):
    """1 on a tilted plane, 0 on both sides of a depth step (a surface in front of another),
    the twin's values everywhere, including the linear ramp between (a small step)."""
    cam = _camera(16)
    plane = _plane_depth(cam, np.array([0.2, -1.0, 0.3]) / np.linalg.norm([0.2, -1.0, 0.3]), -0.2)
    w_plane = np.array(regularizers.depth_edge_weight(mi.TensorXf(plane.astype(np.float32)), cam))
    assert w_plane.shape == (16, 16)
    np.testing.assert_allclose(w_plane[1:-1, 1:-1], 1.0)
    assert np.all(w_plane[0] == 0) and np.all(w_plane[:, -1] == 0)

    step = plane.copy()
    step[:, 8:] += 0.5                      # columns 8.. lie on a surface behind
    w_step = np.array(regularizers.depth_edge_weight(mi.TensorXf(step.astype(np.float32)), cam))
    assert np.all(w_step[2:-2, 7:9] == 0)   # the two columns whose x-difference spans the step
    np.testing.assert_allclose(w_step[2:-2, 2:6], 1.0)
    np.testing.assert_allclose(w_step[2:-2, 10:14], 1.0)
    # Reach 2: the plane keeps 1 inside a 2-pixel border, and the four columns whose
    # differences span the step drop out.
    w2 = np.array(regularizers.depth_edge_weight(mi.TensorXf(plane.astype(np.float32)), cam, step=2))
    np.testing.assert_allclose(w2[2:-2, 2:-2], 1.0)
    assert np.all(w2[:2] == 0) and np.all(w2[:, -2:] == 0)
    step2 = plane.copy()
    step2[:, 8:] += 1.5                     # a step as many 2-pixel footprints as the first is 1-pixel ones
    w2 = np.array(regularizers.depth_edge_weight(mi.TensorXf(step2.astype(np.float32)), cam, step=2))
    assert np.all(w2[3:-3, 6:10] == 0)
    np.testing.assert_allclose(w2[3:-3, 2:5], 1.0)
    np.testing.assert_allclose(w2[3:-3, 11:14], 1.0)
    with pytest.raises(ValueError, match="step=0"):
        regularizers.depth_edge_weight(mi.TensorXf(plane.astype(np.float32)), cam, step=0)

    # A sphere with a hole, a step of about a footprint and a half (0.1 at this distance: the
    # ramp) and a larger one: every value against the twin.
    u, v = np.meshgrid(np.linspace(-1, 1, 16), np.linspace(-1, 1, 16))
    bumpy = (3.0 - 0.3 * np.sqrt(np.clip(1 - 0.5 * (u ** 2 + v ** 2), 0, 1))
             + np.where(u > 0.3, 0.15, 0.0) + np.where(v > 0.1, 0.5, 0.0)).astype(np.float32)
    bumpy[4, 11] = 0.0                       # no surface: its neighbours get 0
    got = np.array(regularizers.depth_edge_weight(mi.TensorXf(bumpy), cam))
    want = _edge_weight_twin(bumpy.astype(np.float64), cam)
    np.testing.assert_allclose(got, want, atol=2e-4)
    assert np.any((want > 0.05) & (want < 0.95))     # the ramp is exercised
    assert got[3, 11] == 0 and got[4, 10] == 0 and got[5, 11] == 0
    # Non-square pixels (each axis its own focal length) and depths from a near plane.
    K = cam.K.copy()
    K[1, 1] *= 1.7
    wide = replace(cam, K=K)
    for near in (0.0, 0.3):
        got = np.array(regularizers.depth_edge_weight(mi.TensorXf(bumpy), wide, near_clip=near))
        np.testing.assert_allclose(got, _edge_weight_twin(bumpy.astype(np.float64), wide, near), atol=2e-4)
    assert np.abs(got - _edge_weight_twin(bumpy.astype(np.float64), wide, 0.0)).max() > 0.05
    with pytest.raises(ValueError, match="ratio=1.0; it must be > 1"):
        regularizers.depth_edge_weight(mi.TensorXf(bumpy), cam, ratio=1.0)


def test_normal_consistency_weight_multiplies_the_pixel_weights(variant):
    """The optional weight scales each pixel's share (and its zeros leave pixels out), and it
    is detached: no gradient flows into it."""
    cam = _camera(12)
    rng = np.random.default_rng(5)
    n = np.array([0.1, -1.0, 0.2])
    depth = _plane_depth(cam, n / np.linalg.norm(n), 0.0).astype(np.float32)
    rn = rng.standard_normal((12, 12, 3)).astype(np.float32)
    alpha = rng.uniform(0.2, 1.0, (12, 12)).astype(np.float32)
    extra = rng.uniform(0.0, 1.0, (12, 12)).astype(np.float32)
    extra[:, :5] = 0.0
    dn = np.array(regularizers.depth_to_normal(mi.TensorXf(depth), cam))
    v = np.linalg.norm(dn, axis=2) > 0.5
    a = _stencil_min(alpha) * v * extra
    want = (a * (1 - (rn * dn).sum(2))).sum() / a.sum()
    x, r = mi.TensorXf(extra), mi.TensorXf(rn)
    dr.enable_grad(x, r)
    got = regularizers.normal_consistency(r, mi.TensorXf(dn), mi.TensorXf(alpha), x)
    assert float(got[0]) == pytest.approx(want, rel=1e-5)
    dr.backward(got)
    assert np.all(np.array(dr.grad(x)) == 0) and np.abs(np.array(dr.grad(r))).max() > 0


def test_srgb_for_loss_pulls_over_exposed_pixels_back(variant):
    """An over-exposed render gets a gradient unless the 8-bit target is saturated too."""
    from mi_claygs.imageio import srgb, srgb_for_loss

    x = mi.TensorXf(np.array([[[2.0], [2.0], [0.1]]], np.float32))
    target = mi.TensorXf(np.array([[[0.5], [1.0], [0.5]]], np.float32))
    dr.enable_grad(x)
    dr.backward(dr.sum(dr.abs(srgb_for_loss(x, target) - target), axis=None))
    g = np.array(dr.grad(x)).ravel()
    assert g[0] > 0            # too bright where the target is not: pulled down
    assert g[1] == 0           # saturated target: any brighter value is consistent
    assert g[2] < 0            # too dark: pushed up
    np.testing.assert_allclose(np.array(srgb_for_loss(x, target)).ravel()[[1, 2]],
                               np.array(srgb(x)).ravel()[[1, 2]], rtol=1e-6)
    assert np.array(srgb_for_loss(x, target)).ravel()[0] > 1.0
