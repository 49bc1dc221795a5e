"""The shared traversal: exact 2DGS intersection, ordering, and the PRB adjoint."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_claygs.render.traversal import MarchOptions, eval_hit, march
from mi_claygs.scene import surfels_shape
from mi_claygs.shape import find_surfels
from mi_claygs.surfels import SurfelSet

from reference import composite, hit_order, intersect_all


def random_surfels(n: int, seed: int, spread: float = 0.3) -> SurfelSet:
    rng = np.random.default_rng(seed)
    return SurfelSet.create(rng.uniform(-spread, spread, (n, 3)), scales=rng.uniform(0.15, 0.35, (n, 2)),
                            opacities=rng.uniform(0.3, 0.9, n), clay=rng.uniform(0.1, 0.9, (n, 3)),
                            albedo=rng.uniform(0.1, 0.9, (n, 3)), seed=seed)


def ray_grid(origin, res: int, half: float = 0.45, target_z: float = 0.0):
    """Rays from ``origin`` through a res x res grid on the plane z = target_z."""
    xs = np.linspace(-half, half, res)
    gx, gy = np.meshgrid(xs, xs)
    tgt = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, target_z)], 1)
    o = np.broadcast_to(np.asarray(origin, np.float64), tgt.shape).copy()
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d


def to_ray(o: np.ndarray, d: np.ndarray) -> mi.Ray3f:
    return mi.Ray3f(mi.Point3f(*[mi.Float(o[:, i].astype(np.float32)) for i in range(3)]),
                    mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)]))


def clay_features(h):
    cl = [dr.gather(mi.Float, h.shape.clay.array, h.index * 3 + c, h.valid) for c in range(3)]
    return cl + [mi.Float(1.0), h.t, h.normal.x, h.normal.y, h.normal.z]


def scene_of(s: SurfelSet):
    return mi.load_dict({"type": "scene", "surfels": surfels_shape(s)})


def test_single_face_on_surfel_alpha_is_the_gaussian(variant):
    """Test 1: rendered alpha across the disc equals opacity * G^ within 1e-3."""
    s = SurfelSet.create(np.zeros((1, 3)), scales=np.array([[0.3, 0.2]]),
                         quaternions=np.array([[1.0, 0, 0, 0]]), opacities=0.9)
    scene = scene_of(s)
    o, d = ray_grid((0, 0, 5.0), 41, half=1.0)
    res = march(dr.ADMode.Primal, scene, find_surfels(scene), to_ray(o, d), mi.Bool(True),
                lambda h: [mi.Float(1.0)], 1)
    alpha = np.array(res.blend[0])
    x = o + d * ((0 - o[:, 2]) / d[:, 2])[:, None]       # plane z = 0
    r2 = (x[:, 0] / 0.3) ** 2 + (x[:, 1] / 0.2) ** 2
    gk = np.exp(-4.5)
    expect = np.where(r2 < 9, 0.9 * (np.exp(-0.5 * r2) - gk) / (1 - gk), 0.0)
    assert np.abs(alpha - expect).max() < 1e-3
    assert expect.max() > 0.85 and (expect == 0).sum() > 100  # the test covers the disc and beyond


def test_matches_brute_force_twin(variant):
    """The fast march equals per-ray sort-and-composite of all surfels."""
    s = random_surfels(40, seed=2)
    scene = scene_of(s)
    o, d = ray_grid((0.4, -0.3, 3.0), 24)
    res = march(dr.ADMode.Primal, scene, find_surfels(scene), to_ray(o, d), mi.Bool(True),
                clay_features, 8, options=MarchOptions(min_transmittance=1e-3))
    got = np.stack([np.array(b) for b in res.blend], 1)
    ref = composite(s, o, d)
    # Two surfels met within ~2e-7 of each other along a ray (a ray through
    # the line where their planes cross) composite as one: by design, see
    # the traversal's module doc. Such rays are rare; leave them out.
    t, alpha, _ = intersect_all(s, o, d)
    t = np.where(alpha > 0, t, np.inf)
    with np.errstate(invalid="ignore"):   # inf - inf past a ray's last hit: nan, not a tie
        gaps = np.diff(np.sort(t, axis=1), axis=1)
    tie = (np.isfinite(gaps) & (gaps < 5e-7)).any(axis=1)
    assert tie.mean() < 0.01
    got, o, d = got[~tie], o[~tie], d[~tie]
    ref = {k: v[~tie] for k, v in ref.items()}
    np.testing.assert_allclose(got[:, 0:3], ref["clay"], atol=2e-4)
    np.testing.assert_allclose(got[:, 3], ref["alpha"], atol=2e-4)
    np.testing.assert_allclose(got[:, 4], ref["tsum"], atol=1e-3)
    np.testing.assert_allclose(got[:, 5:8], ref["normal"], atol=2e-4)
    assert ref["count"].max() >= 5   # rays do cross several surfels


def test_stacked_near_coplanar_surfels_keep_order_and_every_hit(variant):
    """Test 3: eight stacked surfels, spacings down to 1e-4, slightly tilted."""
    gaps = np.array([0, 1e-2, 3e-3, 1e-3, 5e-4, 2e-4, 1e-4, 1e-4])
    z = np.cumsum(gaps)
    rng = np.random.default_rng(0)
    tilt = rng.normal(scale=3e-5, size=(8, 3))  # planes do not cross inside the view
    normals = np.array([0, 0, 1.0]) + tilt
    s = SurfelSet.create(np.stack([np.zeros(8), np.zeros(8), z], 1), scales=1.0, normals=normals,
                         opacities=0.3, clay=np.linspace(0.05, 0.95, 8)[:, None].repeat(3, 1), seed=1)
    scene = scene_of(s)
    o, d = ray_grid((0.05, 0.02, 4.0), 9, half=0.5)
    res = march(dr.ADMode.Primal, scene, find_surfels(scene), to_ray(o, d), mi.Bool(True),
                clay_features, 8)
    hits = np.array(res.hits)
    assert (hits == 8).all(), f"hits per ray: {hits}"
    ref = composite(s, o, d)
    got = np.stack([np.array(b) for b in res.blend[:3]], 1)
    np.testing.assert_allclose(got, ref["clay"], atol=1e-5)
    # The order matters: the reversed stack gives a clearly different colour.
    rev = SurfelSet(**{**s.as_dict(), "clay": s.clay[::-1].copy()})
    assert np.abs(composite(rev, o, d)["clay"] - ref["clay"]).max() > 0.05
    # A fixed re-launch offset of 1e-4 would have lost hits here.
    assert (np.diff(np.sort(z)) <= 1e-4 + 1e-12).sum() >= 2


def _twin_backward(shape, s, o, d, grad):
    """Plain-AD composite over the reference hit order; returns param grads."""
    order = hit_order(s, o, d)
    keys = ("centers", "quaternions", "log_scales", "opacity_logits", "clay")
    for k in keys:
        dr.enable_grad(getattr(shape, k))
    ray = to_ray(o, d)
    T = mi.Float(1.0)
    B = [mi.Float(0.0) for _ in range(8)]
    for k in range(order.shape[1]):
        col = order[:, k]
        if (col < 0).all():
            break
        valid = mi.Bool(col >= 0)
        idx = mi.UInt32(np.maximum(col, 0).astype(np.uint32))
        h = eval_hit(shape, idx, ray.o, ray.d, 0.99, valid)
        a = dr.select(valid, h.alpha, 0.0)
        f = clay_features(h)
        for c in range(8):
            B[c] += T * a * f[c]
        T = T * (1.0 - a)
    loss = sum(mi.Float(grad[:, c].astype(np.float32)) * B[c] for c in range(8))
    dr.backward(dr.sum(loss))
    out = {k: np.array(dr.grad(getattr(shape, k))).ravel() for k in keys}
    for k in keys:
        dr.disable_grad(getattr(shape, k))
    return out


def test_backward_matches_plain_ad_twin(variant):
    """The PRB adjoint equals AD through the textbook composite, under a random output gradient."""
    s = random_surfels(12, seed=4)
    scene = scene_of(s)
    shape = find_surfels(scene)
    o, d = ray_grid((0.2, -0.4, 3.0), 16)
    grad = np.random.default_rng(1).normal(size=(len(o), 8))
    twin = _twin_backward(shape, s, o, d, grad)

    keys = ("centers", "quaternions", "log_scales", "opacity_logits", "clay")
    for k in keys:
        dr.enable_grad(getattr(shape, k))
    ray = to_ray(o, d)
    opts = MarchOptions(min_transmittance=0.0)
    with dr.suspend_grad():
        primal = march(dr.ADMode.Primal, scene, shape, ray, mi.Bool(True), clay_features, 8, options=opts)
    march(dr.ADMode.Backward, scene, shape, ray, mi.Bool(True), clay_features, 8, options=opts,
          primal=primal, grad_blend=[mi.Float(grad[:, c].astype(np.float32)) for c in range(8)])
    for k in keys:
        got = np.array(dr.grad(getattr(shape, k))).ravel()
        dr.disable_grad(getattr(shape, k))
        scale = np.abs(twin[k]).max()
        assert scale > 0, k
        err = np.abs(got - twin[k]).max() / scale
        print(f"{k}: max |PRB - AD twin| / max |AD twin| = {err:.2e}")
        assert err < 1e-3, k


def test_forward_mode_matches_backward(variant):
    """<dB, grad> from forward mode equals <dparam, dL/dparam> from backward mode."""
    s = random_surfels(10, seed=7)
    scene = scene_of(s)
    shape = find_surfels(scene)
    o, d = ray_grid((0.1, 0.3, 3.0), 12)
    ray = to_ray(o, d)
    rng = np.random.default_rng(3)
    grad = [mi.Float(rng.normal(size=len(o)).astype(np.float32)) for _ in range(8)]
    direction = rng.normal(size=(10, 3)).astype(np.float32)
    with dr.suspend_grad():
        primal = march(dr.ADMode.Primal, scene, shape, ray, mi.Bool(True), clay_features, 8)
    dr.enable_grad(shape.centers)
    march(dr.ADMode.Backward, scene, shape, ray, mi.Bool(True), clay_features, 8,
          primal=primal, grad_blend=grad)
    back = float(np.sum(np.array(dr.grad(shape.centers)) * direction))
    dr.set_grad(shape.centers, mi.TensorXf(direction))
    dB, _ = march(dr.ADMode.Forward, scene, shape, ray, mi.Bool(True), clay_features, 8, primal=primal)
    fwd = float(sum(np.sum(np.array(a) * np.array(b)) for a, b in zip(dB, grad)))
    dr.disable_grad(shape.centers)
    assert abs(fwd - back) < 1e-3 * max(1.0, abs(back))


def test_hit_budget_and_early_termination(variant):
    s = SurfelSet.create(np.stack([np.zeros(20), np.zeros(20), np.linspace(0, 0.5, 20)], 1),
                         scales=1.0, normals=np.tile([0, 0, 1.0], (20, 1)), opacities=0.6)
    scene = scene_of(s)
    o, d = ray_grid((0, 0, 4.0), 3, half=0.05)
    shape = find_surfels(scene)
    one = lambda h: [mi.Float(1.0)]  # noqa: E731
    res = march(dr.ADMode.Primal, scene, shape, to_ray(o, d), mi.Bool(True), one, 1,
                options=MarchOptions(max_hits=5))
    assert (np.array(res.hits) == 5).all()
    res = march(dr.ADMode.Primal, scene, shape, to_ray(o, d), mi.Bool(True), one, 1,
                options=MarchOptions(min_transmittance=0.05))
    T = np.array(res.transmittance)
    assert (T < 0.05).all() and (T > 0.05 * 0.4 - 1e-6).all()   # stopped right after crossing


def test_opaque_mesh_ends_the_ray(variant):
    s = SurfelSet.create(np.array([[0, 0, 0.0]]), scales=1.0, quaternions=np.array([[1.0, 0, 0, 0]]),
                         opacities=0.5)
    scene = mi.load_dict({"type": "scene", "surfels": surfels_shape(s),
                          "wall": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, 1.0])}})
    o, d = ray_grid((0, 0, 4.0), 3, half=0.1)
    res = march(dr.ADMode.Primal, scene, find_surfels(scene), to_ray(o, d), mi.Bool(True),
                lambda h: [mi.Float(1.0)], 1)
    assert np.abs(np.array(res.blend[0])).max() == 0.0


def test_bad_march_options():
    with pytest.raises(ValueError, match="alpha_max"):
        MarchOptions(alpha_max=1.0)
    with pytest.raises(ValueError, match="max_hits"):
        MarchOptions(max_hits=0)


def test_detached_geometry_gets_no_gradient(variant):
    """MarchOptions.detach blocks the intersection's gradients, keeps opacity's and the shading normal's."""
    s = random_surfels(10, seed=9)
    scene = scene_of(s)
    shape = find_surfels(scene)
    o, d = ray_grid((0.2, -0.4, 3.0), 12)
    ray = to_ray(o, d)

    def feats(h):
        return [mi.Float(1.0), h.t, h.shading_normal.x, h.shading_normal.z]

    grad = [mi.Float(np.random.default_rng(c).normal(size=len(o)).astype(np.float32)) for c in range(4)]
    keys = ("centers", "quaternions", "log_scales", "opacity_logits")
    for detach, zero in ((frozenset(), ()), ({"p", "t", "s"}, ("centers", "log_scales")),
                         ({"p", "t", "s", "n"}, ("centers", "log_scales", "quaternions"))):
        opts = MarchOptions(detach=detach)
        for k in keys:
            dr.enable_grad(getattr(shape, k))
        with dr.suspend_grad():
            primal = march(dr.ADMode.Primal, scene, shape, ray, mi.Bool(True), feats, 4, options=opts)
        march(dr.ADMode.Backward, scene, shape, ray, mi.Bool(True), feats, 4, options=opts,
              primal=primal, grad_blend=grad)
        for k in keys:
            g = np.abs(np.array(dr.grad(getattr(shape, k)))).max()
            dr.disable_grad(getattr(shape, k))
            if k in zero:
                assert g == 0.0, (detach, k)
            else:
                assert g > 0.0, (detach, k)
