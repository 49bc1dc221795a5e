"""Densification: clone / split / prune, revised opacity, and Adam state carried through resizes."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_claygs.surfels import SurfelSet, quat_to_matrix
from mi_claygs.data.cameras import Camera
from mi_claygs.train import adam
from mi_claygs.train.strategy import (clone, fresh_moments, ndc_gradient, remove, revised_opacity_logits,
                                      split)


def arrays_of(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = SurfelSet.create(rng.uniform(-1, 1, (n, 3)), scales=rng.uniform(0.05, 0.1, (n, 2)),
                         opacities=rng.uniform(0.2, 0.9, n), seed=seed)
    return {"centers": s.centers.astype(np.float32), "quaternions": s.quaternions.astype(np.float32),
            "log_scales": s.log_scales.astype(np.float32),
            "opacity_logits": s.opacity_logits.astype(np.float32)}


def test_clone_split_remove(variant):
    a = arrays_of(6)
    rng = np.random.default_rng(1)
    mask = np.array([1, 0, 1, 0, 0, 0], bool)
    out, index = clone(a, mask, rng)
    assert len(out["centers"]) == 8 and list(index) == [0, 1, 2, 3, 4, 5, 0, 2]
    # Copies move in their own plane, by a fraction of their scale.
    d = out["centers"][6:] - a["centers"][[0, 2]]
    n = quat_to_matrix(a["quaternions"][[0, 2]])[:, :, 2]
    assert np.all(np.abs((d * n).sum(1)) < 1e-6)
    assert np.all(np.linalg.norm(d, axis=1) > 0)
    assert np.all(np.linalg.norm(d, axis=1) < np.exp(a["log_scales"][[0, 2]]).max(1))

    out, index = split(a, mask, rng)
    assert len(out["centers"]) == 8 and list(index) == [1, 3, 4, 5, 0, 0, 2, 2]
    np.testing.assert_allclose(out["log_scales"][4:], a["log_scales"][[0, 0, 2, 2]] - np.log(1.6),
                               rtol=1e-6)

    out, keep = remove(a, mask)
    assert list(keep) == [1, 3, 4, 5] and len(out["quaternions"]) == 4


def test_revised_opacity_pairs_composite_to_the_original(variant):
    logits = np.array([-3.0, -0.5, 0.0, 1.5, 4.0], np.float32)
    mask = np.array([1, 1, 0, 1, 1], bool)
    new = revised_opacity_logits(logits, mask)
    a = 1 / (1 + np.exp(-logits.astype(np.float64)))
    a2 = 1 / (1 + np.exp(-new.astype(np.float64)))
    np.testing.assert_allclose(1 - (1 - a2[mask]) ** 2, a[mask], rtol=1e-5)
    assert new[2] == logits[2]
    assert np.all(a2[mask] < a[mask])


def test_an_opacity_reset_keeps_the_opacity_learning_rate(variant):
    """The reset lowers the opacities to 0.01 and zeroes their moments; their own learning rate
    stays (Dr.Jit's ``opt.reset`` alone falls back to the optimiser's rate)."""
    from mi_claygs.scene import surfel_scene
    from mi_claygs.train.config import DensifyConfig
    from mi_claygs.train.strategy import DensifyStrategy

    s = SurfelSet.create(np.zeros((3, 3)) + np.arange(3)[:, None] * 0.3, scales=0.05, opacities=0.6, seed=0)
    params = mi.traverse(surfel_scene(s, integrator={"type": "claygs_clay"}))
    opt = mi.ad.Adam(lr=1e-3)
    opt["surfels.opacity_logits"] = params["surfels.opacity_logits"]
    opt.set_learning_rate({"surfels.opacity_logits": 0.05})
    strat = DensifyStrategy(DensifyConfig(densify_from=100, densify_until=200, opacity_reset_every=10),
                            scene_radius=1.0)
    done = strat.step_post_update(10, strat.initialize_state(3), params, opt, np.random.default_rng(0))
    assert done["reset"] == 1
    state = adam.moments(opt, "surfels.opacity_logits")
    assert state.lr == 0.05 and state.step.tolist() == [0]
    np.testing.assert_allclose(1 / (1 + np.exp(-np.array(params["surfels.opacity_logits"]))), 0.01, rtol=1e-4)


def test_densify_clones_small_and_splits_large_surfels(variant):
    """Hot surfels below split_size are cloned (revised opacity), larger ones split; the
    optimiser follows every resize."""
    from mi_claygs.scene import surfel_scene
    from mi_claygs.train.config import DensifyConfig
    from mi_claygs.train.strategy import DensifyStrategy

    s = SurfelSet.create(np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]], float),
                         scales=np.array([[0.05, 0.05], [0.05, 0.05], [0.01, 0.01], [0.01, 0.01]]),
                         opacities=0.6, seed=0)
    scene = surfel_scene(s, integrator={"type": "claygs_clay"})
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=1e-3)
    for k in ("surfels.centers", "surfels.opacity_logits"):
        opt[k] = params[k]
    dr.backward(dr.sum(opt["surfels.centers"] * mi.TensorXf(np.arange(12, dtype=np.float32).reshape(4, 3) + 1),
                       axis=None))
    opt.step()
    params.update(opt)
    m_before = adam.moments(opt, "surfels.centers").m.reshape(4, 3)
    cfg = DensifyConfig(densify_from=1, densify_until=10, densify_every=1, grad_threshold=1e-3,
                        split_size=0.02, opacity_reset_every=0)
    strat = DensifyStrategy(cfg, scene_radius=1.0)
    state = strat.initialize_state(4)
    strat.step_post_backward(state, np.full((4, 2), 1e-3))
    done = strat.step_post_update(1, state, params, opt, np.random.default_rng(0))
    assert (done["split"], done["cloned"], done["pruned"]) == (2, 2, 0)
    assert len(np.array(params["surfels.centers"])) == 4 - 2 + 2 * 2 + 2
    assert np.array(opt["surfels.opacity_logits"]).shape[0] == 8
    a = 1 / (1 + np.exp(-np.array(params["surfels.opacity_logits"]).ravel()))
    # Order: the two cloned surfels and their copies, then the split children.
    np.testing.assert_allclose(a[:4], 1 - np.sqrt(1 - 0.6), rtol=1e-4)   # revised
    np.testing.assert_allclose(a[4:], 0.6, rtol=1e-4)                    # splits keep a
    # Every densified surfel (both rows of a clone, each split child) restarts at zero moments.
    assert np.all(adam.moments(opt, "surfels.centers").m == 0) and np.abs(m_before).min() > 0


def test_fresh_moments_only_for_rows_whose_parent_is_shared():
    index = np.array([0, 3, 3, 5, -1, 2, 2, 2, 7])
    np.testing.assert_array_equal(fresh_moments(index), [0, -1, -1, 5, -1, -1, -1, -1, 7])
    np.testing.assert_array_equal(fresh_moments(np.arange(4)), np.arange(4))


def test_ndc_gradient_matches_finite_differences_on_screen_at_fixed_depth():
    """dL/d(x_ndc, y_ndc) of a world-space loss, against moving each point across the screen at
    its depth (the slow twin); the part of dL/dp along the viewing axis is left out, points behind
    the camera get zero, and the value does not change with the image resolution."""
    cam = Camera.look_at(np.array([0.3, -2.5, 0.8]), np.zeros(3), np.array([0, 0, 1.0]),
                         fov_deg=45.0, width=80, height=60)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.5, 0.5, (6, 3))
    target = rng.uniform(-0.5, 0.5, (6, 3))

    def loss(p: np.ndarray) -> float:
        return float(np.sum(np.sin(3 * p) * target) + np.sum((p - target) ** 2))

    grad = 3 * np.cos(3 * pts) * target + 2 * (pts - target)
    got = ndc_gradient(grad, pts, cam)

    def point_at(ndc: np.ndarray, z: float) -> np.ndarray:
        u = (ndc[0] + 1) * 0.5 * cam.width
        v = (ndc[1] + 1) * 0.5 * cam.height
        pc = np.array([(u - cam.K[0, 2]) / cam.K[0, 0] * z, (v - cam.K[1, 2]) / cam.K[1, 1] * z, z])
        return cam.c2w[:3, :3] @ pc + cam.c2w[:3, 3]

    uv, z = cam.project(pts)
    h = 1e-6
    for i in range(len(pts)):
        ndc = np.array([uv[i, 0] / cam.width * 2 - 1, uv[i, 1] / cam.height * 2 - 1])
        np.testing.assert_allclose(point_at(ndc, z[i]), pts[i], atol=1e-9)
        for a in range(2):
            e = np.zeros(2)
            e[a] = h
            p_plus, p_minus = pts.copy(), pts.copy()
            p_plus[i], p_minus[i] = point_at(ndc + e, z[i]), point_at(ndc - e, z[i])
            fd = (loss(p_plus) - loss(p_minus)) / (2 * h)
            np.testing.assert_allclose(got[i, a], fd, rtol=1e-5, atol=1e-8)

    along_view = cam.c2w[:3, 2][None].repeat(6, 0)      # dL/dp along the optical axis only
    np.testing.assert_allclose(ndc_gradient(along_view, pts, cam), 0, atol=1e-12)
    behind = cam.center + 2 * (cam.center - pts)
    np.testing.assert_array_equal(ndc_gradient(grad, behind, cam), 0)
    np.testing.assert_allclose(ndc_gradient(grad, pts, cam.resized(160, 120)), got, rtol=1e-12)
