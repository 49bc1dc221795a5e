"""``mi_claygs.render.fused.render_fused``: both branches from one march equal two renders."""

from __future__ import annotations

from dataclasses import replace

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from test_differentiable import small_scene

KEYS = ("surfels.centers", "surfels.quaternions", "surfels.log_scales", "surfels.opacity_logits",
        "surfels.albedo", "surfels.roughness", "surfels.clay")

CLAY_BRANCHES = {
    "colour": {"type": "claygs_clay", "aovs": "alpha,depth,normal"},
    "shaded": {"type": "claygs", "aovs": "alpha,depth,normal,median_depth", "indirect": "off",
               "visibility": "off", "clay_reflectance": 0.8, "clay_shading": "forward",
               "clay_albedo": "surfels"},
}


def _images_and_gradients(scene, integrators, fused: bool, weights):
    from mi_claygs.render.differentiable import render
    from mi_claygs.render.fused import render_fused

    params = mi.traverse(scene)
    leaves = {}
    for key in KEYS:
        if key in params:
            leaves[key] = type(params[key])(params[key])
            dr.enable_grad(leaves[key])
            params[key] = leaves[key]
    params.update()
    if fused:
        images = render_fused(scene, params, 0, integrators, 9, 1)
    else:
        images = [render(scene, params, 0, integ, 9, 1) for integ in integrators]
    loss = sum(dr.sum(img * mi.TensorXf(w), axis=None) for img, w in zip(images, weights))
    dr.backward(loss)
    out = [np.array(img) for img in images], {k: np.array(dr.grad(v)) for k, v in leaves.items()}
    for key, v in leaves.items():
        params[key] = type(v)(dr.detach(v))
    params.update()
    return out


@pytest.mark.parametrize("clay", sorted(CLAY_BRANCHES))
@pytest.mark.parametrize("detach", [frozenset(), frozenset({"p", "t", "s"})])
def test_fused_render_equals_two_renders(variant, clay, detach):
    """Images bit for bit; every surfel parameter's gradient to the rounding of the sum, with the
    reflective branch's geometry detached (the clay phase) or not."""
    from mi_claygs.render.fused import can_fuse

    refl = mi.load_dict({"type": "claygs", "aovs": "alpha,depth,normal,median_depth",
                         "visibility": "surfels", "indirect": "sh"})
    refl.options = replace(refl.options, detach=detach)
    clay_integ = mi.load_dict(CLAY_BRANCHES[clay])
    scene = small_scene({"type": "claygs_clay"})
    integrators = [refl, clay_integ]
    assert can_fuse(integrators)
    rng = np.random.default_rng(4)
    probe = _images_and_gradients(scene, integrators, False, [np.zeros((24, 24, 3 + len(i.aov_names())),
                                                                      np.float32) for i in integrators])
    weights = [rng.normal(size=img.shape).astype(np.float32) for img in probe[0]]
    (img_f, g_f), (img_s, g_s) = (_images_and_gradients(scene, integrators, f, weights) for f in (True, False))
    for a, b in zip(img_f, img_s):
        np.testing.assert_array_equal(a, b)
    assert set(g_f) == set(g_s) and any(np.abs(g).max() > 0 for g in g_s.values())
    for key in g_s:
        scale = max(float(np.abs(g_s[key]).max()), 1e-12)
        np.testing.assert_allclose(g_f[key], g_s[key], rtol=1e-4, atol=1e-5 * scale, err_msg=key)


def test_fusing_needs_equal_march_options(variant):
    from mi_claygs.render.fused import can_fuse, render_fused

    a = mi.load_dict({"type": "claygs_clay", "max_hits": 64})
    b = mi.load_dict({"type": "claygs_clay", "max_hits": 32})
    assert not can_fuse([a, b]) and not can_fuse([a])
    with pytest.raises(ValueError, match="cannot share a march"):
        render_fused(small_scene({"type": "claygs_clay"}), None, 0, [a, b])
