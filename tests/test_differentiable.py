"""``mi_claygs.render.differentiable.render``: the adjoint pass traces the primal rays."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_claygs.scene import perspective_sensor, surfel_scene
from mi_claygs.surfels import SurfelSet

from gradcheck import central_differences


def small_scene(integrator: dict):
    """Many small surfels (a few pixels each): a ray's sub-pixel position decides what it meets."""
    rng = np.random.default_rng(3)
    n = 400
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    s = SurfelSet.create(p * 0.6, scales=0.05, normals=p, opacities=0.8,
                         albedo=rng.uniform(0.2, 0.9, (n, 3)), metallic=0.5, roughness=0.4, seed=3)
    sensor = perspective_sensor((0, -3.0, 0.4), fov=35, width=24)
    env = {"env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.7}}}
    return surfel_scene(s, integrator=integrator, sensors=[sensor], extra=env)


def gradient(scene, key: str, weights: np.ndarray, render_fn, seed: int) -> np.ndarray:
    params = mi.traverse(scene)
    leaf = mi.TensorXf(np.array(params[key]))
    dr.enable_grad(leaf)
    params[key] = leaf
    params.update()
    img = render_fn(scene, params, seed)
    dr.backward(dr.sum(img * mi.TensorXf(weights.astype(np.float32)), axis=None))
    g = np.array(dr.grad(leaf)).ravel()
    params[key] = mi.TensorXf(np.array(leaf))
    params.update()
    return g


@pytest.mark.parametrize("integrator", [{"type": "claygs_clay", "aovs": "alpha"},
                                        {"type": "claygs", "visibility": "off", "indirect": "off"}])
def test_gradient_is_that_of_the_rendered_image(variant, integrator):
    """With one jittered sample per pixel, dr.backward through ``render`` matches central
    differences of the same seed's image; ``mi.render`` (decorrelated adjoint rays) does not."""
    from mi_claygs.render.differentiable import render

    scene = small_scene(integrator)
    params = mi.traverse(scene)
    key = "surfels.centers"
    seed = 5
    img0 = np.array(render(scene, None, 0, None, seed, 1))
    weights = np.random.default_rng(1).normal(size=img0.shape)

    def loss() -> float:
        return float((np.array(render(scene, None, 0, None, seed, 1), np.float64) * weights).sum())

    same = gradient(scene, key, weights, lambda s, p, sd: render(s, p, 0, None, sd, 1), seed)
    picks = np.argsort(-np.abs(same))[:12]
    fd = central_differences(params, key, picks, 1e-4, loss)
    # A few entries sit within the step of a discontinuity (two surfels swapping order along
    # a ray, a hit at the cut-off): nine of the twelve must agree within 1%.
    errs = np.sort(np.abs(fd - same[picks]) / np.abs(fd).max())
    assert errs[8] < 0.01, (errs, fd, same[picks])

    # The same test fails for mi.render: its adjoint rays are jittered with another seed.
    decorrelated = gradient(scene, key, weights,
                            lambda s, p, sd: mi.render(s, p, spp=1, seed=sd), seed)
    errs_mi = np.sort(np.abs(fd - decorrelated[picks]) / np.abs(fd).max())
    print(f"\nmedian relative error over the 12 largest gradients: same rays {errs[6]:.1e}, "
          f"mi.render {errs_mi[6]:.1e}")
    assert errs_mi[6] > 0.05


def test_matches_render_backward_with_the_primal_seed(variant):
    """The operation passes the primal seed and spp to ``render_backward`` unchanged."""
    from mi_claygs.render.differentiable import render

    scene = small_scene({"type": "claygs_clay", "aovs": "alpha,depth"})
    weights = np.random.default_rng(2).normal(size=(24, 24, 5))
    via_op = gradient(scene, "surfels.opacity_logits", weights,
                      lambda s, p, sd: render(s, p, 0, None, sd, 2), 9)
    params = mi.traverse(scene)
    leaf = mi.TensorXf(np.array(params["surfels.opacity_logits"]))
    dr.enable_grad(leaf)
    params["surfels.opacity_logits"] = leaf
    params.update()
    scene.integrator().render_backward(scene, params, mi.TensorXf(weights.astype(np.float32)),
                                       seed=9, spp=2)
    np.testing.assert_allclose(via_op, np.array(dr.grad(leaf)).ravel(), rtol=1e-5, atol=1e-7)


def test_bad_arguments(variant):
    from mi_claygs.render.differentiable import render

    scene = small_scene({"type": "claygs_clay", "aovs": "alpha"})
    with pytest.raises(TypeError, match="SceneParameters"):
        render(scene, {"surfels.centers": 1.0})
    with pytest.raises(TypeError, match="sensor"):
        render(scene, None, sensor="front")


@pytest.mark.parametrize("integrator", [
    {"type": "claygs_clay", "aovs": "alpha,depth,median_depth"},
    {"type": "claygs", "aovs": "alpha,depth", "visibility": "surfels", "indirect": "sh"},
    {"type": "claygs", "visibility": "surfels", "visibility_soft": True, "indirect": "traced"}])
def test_cached_primal_state_gives_the_retraced_gradient(variant, integrator):
    """``render`` keeps the primal pass's state for the adjoint instead of re-tracing the
    primal rays (the fast path); its gradients equal those of the re-trace (the slow twin:
    the integrator's ``render_backward`` without a state) to the rounding of the gradient
    scatter (its order varies between threads from run to run), and the images are the same."""
    from mi_claygs.render.differentiable import render

    scene = small_scene(integrator)
    integ = scene.integrator()
    params = mi.traverse(scene)
    img0 = np.array(render(scene, None, 0, None, 7, 1))
    weights = mi.TensorXf(np.random.default_rng(2).normal(size=img0.shape).astype(np.float32))
    out = {}
    for how in ("cached", "retraced"):
        leaves = {}
        for key in ("surfels.centers", "surfels.opacity_logits", "surfels.albedo"):
            leaves[key] = mi.TensorXf(np.array(params[key]))
            dr.enable_grad(leaves[key])
            params[key] = leaves[key]
        params.update()
        if how == "cached":
            img = render(scene, params, 0, None, 7, 1)
            dr.backward(dr.sum(img * weights, axis=None))
        else:
            img = integ.render(scene, 0, 7, 1)
            integ.render_backward(scene, params, weights, 0, 7, 1)
        out[how] = [np.array(img)] + [np.array(dr.grad(v)) for v in leaves.values()]
        for key, v in leaves.items():
            params[key] = mi.TensorXf(np.array(v))
        params.update()
    assert any(np.abs(g).max() > 0 for g in out["cached"][1:]), "no gradient reached the surfels"
    np.testing.assert_array_equal(out["cached"][0], out["retraced"][0])
    for a, b in zip(out["cached"][1:], out["retraced"][1:]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6 * np.abs(b).max())
