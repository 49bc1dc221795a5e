"""The adjoint's replay of recorded hits (``MarchOptions.record``) against the re-trace it
replaces: the same gradients, without tracing the rays again."""

from __future__ import annotations

from dataclasses import replace

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_claygs.render import traversal
from mi_claygs.render.traversal import FeatureGroup, MarchOptions, march, march_groups
from mi_claygs.shape import find_surfels

from test_traversal import clay_features, random_surfels, ray_grid, scene_of, to_ray

KEYS = ("centers", "quaternions", "log_scales", "opacity_logits", "clay")


def _gradients(scene, shape, ray, groups, options, seeds, med_seeds):
    """Primal then backward march of ``groups``: (the primal results, each key's gradient)."""
    for k in KEYS:
        dr.enable_grad(getattr(shape, k))
    with dr.suspend_grad():
        primal = march_groups(dr.ADMode.Primal, scene, shape, ray, mi.Bool(True), groups, options=options)
        dr.eval(primal)
    march_groups(dr.ADMode.Backward, scene, shape, ray, mi.Bool(True), groups, options=options,
                 primal=primal, grad_blend=seeds, grad_median=med_seeds)
    out = {k: np.array(dr.grad(getattr(shape, k))).ravel() for k in KEYS}
    for k in KEYS:
        dr.disable_grad(getattr(shape, k))
    return primal, out


@pytest.mark.parametrize("median", [False, True])
def test_replayed_adjoint_equals_the_re_trace(variant, median):
    """Two feature groups (one with its geometry detached), the median depth's adjoint, 40
    overlapping surfels whose proxies' corners the rays also meet (hits outside the cut-off, which
    the record leaves out): every parameter's gradient equals the re-trace's to float rounding."""
    scene = scene_of(random_surfels(40, seed=11, spread=0.35))
    shape = find_surfels(scene)
    o, d = ray_grid((0.15, -0.3, 3.0), 20, half=0.6)
    ray = to_ray(o, d)
    groups = [FeatureGroup(clay_features, 8), FeatureGroup(clay_features, 8, frozenset({"p", "t", "s"}))]
    rng = np.random.default_rng(5)
    seeds = [[mi.Float(rng.normal(size=len(o)).astype(np.float32)) for _ in range(8)] for _ in groups]
    med_seeds = [mi.Float(rng.normal(size=len(o)).astype(np.float32)) if median else None, None]
    options = MarchOptions(median=median, min_transmittance=1e-3)
    traced, g_trace = _gradients(scene, shape, ray, groups, options, seeds, med_seeds)
    replayed, g_replay = _gradients(scene, shape, ray, groups, replace(options, record=True), seeds,
                                    med_seeds)
    assert traced[0].record is None and replayed[0].record is not None
    hits, kept = np.array(replayed[0].hits), np.array(replayed[0].recorded)
    assert (kept == hits).all() and kept.max() > 5   # the record holds the composited hits only
    for a, b in zip(traced[0].blend + traced[1].blend, replayed[0].blend + replayed[1].blend):
        np.testing.assert_array_equal(np.array(a), np.array(b))   # recording changes no value
    for k in KEYS:
        scale = float(np.abs(g_trace[k]).max())
        assert scale > 0, k
        np.testing.assert_allclose(g_replay[k], g_trace[k], rtol=1e-4, atol=1e-6 * scale, err_msg=k)


def test_too_large_a_record_falls_back_to_the_re_trace(variant, monkeypatch):
    """Beyond RECORD_LIMIT entries nothing is recorded and the adjoint traces the rays again."""
    scene = scene_of(random_surfels(12, seed=3))
    shape = find_surfels(scene)
    o, d = ray_grid((0.0, 0.2, 3.0), 8)
    ray = to_ray(o, d)
    options = MarchOptions(max_hits=16, record=True)
    groups = [FeatureGroup(clay_features, 8)]
    seeds = [[mi.Float(1.0) for _ in range(8)]]
    _, expected = _gradients(scene, shape, ray, groups, options, seeds, [None])
    monkeypatch.setattr(traversal, "RECORD_LIMIT", len(o) * 16 - 1)
    primal, got = _gradients(scene, shape, ray, groups, options, seeds, [None])
    assert primal[0].record is None
    for k in KEYS:
        np.testing.assert_allclose(got[k], expected[k], rtol=1e-4, atol=1e-7, err_msg=k)


def test_the_training_render_replays(variant):
    """The differentiable render of an integrator keeps the record in its primal state."""
    from mi_claygs.render.differentiable import render   # noqa: F401 (the path under test)

    scene = scene_of(random_surfels(12, seed=3))
    integ = mi.load_dict({"type": "claygs_clay"})
    sensor = mi.load_dict({"type": "perspective", "fov": 40, "to_world": mi.ScalarTransform4f().look_at(
        origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}})
    _, state = integ.render_primal(scene, sensor, 0, 1)
    assert state.record is not None and np.array(state.recorded).max() > 0
    res = march(dr.ADMode.Primal, scene, find_surfels(scene), to_ray(*ray_grid((0, 0, 3), 4)),
                mi.Bool(True), clay_features, 8)
    assert res.record is None   # a plain primal march records nothing


@pytest.mark.parametrize("record", [False, True])
def test_the_proxy_shape_changes_nothing(variant, record):
    """The same surfels traced through one triangle each and through quads (the default): the
    proxy hits outside the cut-off differ (a triangle's corners reach further), but they add
    nothing and count for nothing, so blends, transmittance, hit counts, the median depth and
    every gradient agree to float rounding."""
    from mi_claygs.scene import surfels_shape

    s = random_surfels(40, seed=3, spread=0.35)
    o, d = ray_grid((0.1, -0.25, 3.0), 20, half=1.0)
    ray = to_ray(o, d)
    groups = [FeatureGroup(clay_features, 8), FeatureGroup(clay_features, 8, frozenset({"p", "t", "s"}))]
    rng = np.random.default_rng(9)
    seeds = [[mi.Float(rng.normal(size=len(o)).astype(np.float32)) for _ in range(8)] for _ in groups]
    med_seeds = [mi.Float(rng.normal(size=len(o)).astype(np.float32)), None]
    options = MarchOptions(median=True, record=record, max_hits=6)   # the budget binds on some rays
    out = {}
    for proxy in ("triangle", "quad"):
        scene = mi.load_dict({"type": "scene", "surfels": surfels_shape(s, proxy=proxy)})
        shape = find_surfels(scene)
        assert shape.proxy == proxy and shape.face_count() == {"triangle": 40, "quad": 80}[proxy]
        out[proxy + " box"] = shape.surfel_bbox()   # the secondary rays' offsets scale with it
        out[proxy] = _gradients(scene, shape, ray, groups, options, seeds, med_seeds)
    (tri, g_tri), (quad, g_quad) = out["triangle"], out["quad"]
    for k in range(3):
        assert out["triangle box"].min[k] == pytest.approx(out["quad box"].min[k], abs=1e-6)
        assert out["triangle box"].max[k] == pytest.approx(out["quad box"].max[k], abs=1e-6)
    hits = np.array(tri[0].hits)
    assert (hits == 6).any() and (hits < 6).any() and (hits == 0).any()
    np.testing.assert_array_equal(hits, np.array(quad[0].hits))
    for a, b in zip(tri[0].blend + tri[1].blend + [tri[0].transmittance, tri[0].median_t],
                    quad[0].blend + quad[1].blend + [quad[0].transmittance, quad[0].median_t]):
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-5, atol=1e-6)
    for k in KEYS:
        scale = float(np.abs(g_quad[k]).max())
        assert scale > 0, k
        np.testing.assert_allclose(g_tri[k], g_quad[k], rtol=1e-4, atol=1e-5 * scale, err_msg=k)


def test_an_unknown_proxy_is_named(variant):
    with pytest.raises(Exception, match=r"proxy='disk' is not one of triangle, quad"):   # Mitsuba wraps it
        mi.load_dict({"type": "surfels", "count": 4, "proxy": "disk"})
    shape = mi.load_dict({"type": "surfels", "count": 4})
    with pytest.raises(ValueError, match=r"proxy='disk' is not one of triangle, quad"):
        shape.set_proxy("disk")


def test_block_order_is_a_permutation_that_keeps_a_pixels_samples_together(variant):
    from mi_claygs.render.base import block_order

    for w, h, spp in ((8, 8, 1), (13, 7, 1), (10, 6, 4)):
        perm = np.array(block_order(w, h, spp, 4))
        assert sorted(perm.tolist()) == list(range(w * h * spp))
        pixel = perm // spp
        assert (pixel.reshape(-1, spp) == pixel.reshape(-1, spp)[:, :1]).all()   # samples together
        x, y = pixel % w, pixel // w
        first = slice(0, 16 * spp)   # the first block: the image's top-left 4 x 4 pixels
        assert x[first].max() < 4 and y[first].max() < 4


@pytest.mark.parametrize("plugin", ["claygs_clay", "claygs"])
def test_camera_rays_in_pixel_blocks_change_no_image_and_no_gradient(variant, plugin):
    """The integrators lay out their camera rays in 4 x 4 pixel blocks (Embree's packets then
    trace neighbouring rays): the same samples in other lanes, so the image and every gradient
    equal those of Mitsuba's row-major lanes to float rounding (the film's accumulation order)."""
    from mi_claygs.render.differentiable import render

    s = random_surfels(60, seed=4, spread=0.35)
    scene = mi.load_dict({"type": "scene", "surfels": surfels_shape_of(s),
                          "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}}})
    sensor = mi.load_dict({"type": "perspective", "fov": 40, "to_world": mi.ScalarTransform4f().look_at(
        origin=[0.2, 0.1, 3], target=[0, 0, 0], up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": 23, "height": 17, "rfilter": {"type": "gaussian"}}})
    params = mi.traverse(scene)
    out, lanes = {}, {}
    for block in (1, 4):
        integ = mi.load_dict({"type": plugin, "aovs": "alpha,normal"})
        integ.ray_block = block
        sampler, _ = integ.prepare(sensor, 3, 2, integ.aov_names())
        _, _, pos = integ.sample_rays(scene, sensor, sampler)
        lanes[block] = np.stack([np.floor(np.array(pos.x)), np.floor(np.array(pos.y))], 1)
        dr.enable_grad(params["surfels.centers"], params["surfels.opacity_logits"])
        img = render(scene, params, sensor, integ, seed=3, spp=2)
        dr.backward(dr.mean(img * img, axis=None))
        out[block] = (np.array(img), np.array(dr.grad(params["surfels.centers"])),
                      np.array(dr.grad(params["surfels.opacity_logits"])))
        dr.disable_grad(params["surfels.centers"], params["surfels.opacity_logits"])
    assert np.abs(out[4][0]).max() > 0.05
    # The lanes really are reordered (rows run along the image's top row first, blocks through its
    # top-left 4 x 4 pixels), and hold the same pixels.
    assert not np.array_equal(lanes[1], lanes[4])
    np.testing.assert_array_equal(np.unique(lanes[1], axis=0), np.unique(lanes[4], axis=0))
    for a, b in zip(out[1], out[4]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5 * max(float(np.abs(a).max()), 1e-12))


def surfels_shape_of(s):
    from mi_claygs.scene import surfels_shape

    return surfels_shape(s)


@pytest.mark.parametrize("proxy", ["quad", "triangle"])
def test_an_own_bvh_traces_the_same_hits(variant, proxy):
    """Surfels traced through a BVH of their own (``set_own_bvh``: an instanced shape group that
    Embree rebuilds faster) march exactly as through the scene's: the same blends, hits, median
    depth and gradients, also after their geometry moved and after their count changed; the
    scene's copy of the proxy then changes only with the count (so its BVH is not rebuilt)."""
    from mi_claygs.scene import surfels_shape

    o, d = ray_grid((0.1, -0.25, 3.0), 16, half=0.8)
    ray = to_ray(o, d)
    groups = [FeatureGroup(clay_features, 8)]
    rng = np.random.default_rng(2)
    seeds = [[mi.Float(rng.normal(size=len(o)).astype(np.float32)) for _ in range(8)]]
    options = MarchOptions(median=True, record=True)
    scenes = {}
    for own in (False, True):
        scenes[own] = mi.load_dict({"type": "scene", "surfels": surfels_shape(
            random_surfels(30, seed=8, spread=0.35), proxy=proxy)})
        find_surfels(scenes[own]).set_own_bvh(own)

    def compare():
        out = {own: _gradients(sc, find_surfels(sc), ray, groups, options, seeds, [None])
               for own, sc in scenes.items()}
        (a, ga), (b, gb) = out[False], out[True]
        assert np.array(a[0].hits).max() > 3
        for x, y in zip(a[0].blend + [a[0].transmittance, a[0].median_t, a[0].hits],
                        b[0].blend + [b[0].transmittance, b[0].median_t, b[0].hits]):
            np.testing.assert_array_equal(np.array(x), np.array(y))
        for k in KEYS:
            np.testing.assert_allclose(ga[k], gb[k], rtol=1e-5, atol=1e-7 * float(np.abs(ga[k]).max()))

    compare()
    own_shape = find_surfels(scenes[True])
    before = np.array(own_shape.vertex_positions_buffer())
    for own, sc in scenes.items():   # move the surfels: both BVHs follow
        params = mi.traverse(sc)
        params["surfels.centers"] = params["surfels.centers"] + mi.TensorXf(np.float32([[0.05, -0.03, 0.02]]))
        params.update()
    np.testing.assert_array_equal(np.array(own_shape.vertex_positions_buffer()), before)
    assert np.abs(np.array(find_surfels(scenes[False]).vertex_positions_buffer()) - before).max() > 0.01
    compare()
    bigger = random_surfels(45, seed=9, spread=0.35)
    for sc in scenes.values():   # a new count: the private scene is rebuilt, the scene's copy too
        find_surfels(sc).set_surfels(bigger)
        params = mi.traverse(sc)
        params.set_dirty("surfels.centers")   # the scene rebuilds its BVH
        params.update()
    assert own_shape.face_count() == {"quad": 90, "triangle": 45}[proxy]
    compare()


def test_an_own_bvh_needs_a_scene_of_surfels_alone(variant):
    from mi_claygs.scene import surfels_shape

    scene = mi.load_dict({"type": "scene", "surfels": surfels_shape(random_surfels(5, seed=1)),
                          "floor": {"type": "rectangle"}})
    shape = find_surfels(scene)
    shape.set_own_bvh(True)
    assert shape.own_bvh
    with pytest.raises(ValueError, match="set_own_bvh\\(False\\)"):
        march(dr.ADMode.Primal, scene, shape, to_ray(*ray_grid((0, 0, 3), 4)), mi.Bool(True), clay_features, 8)
    shape.set_own_bvh(False)
    res = march(dr.ADMode.Primal, scene, shape, to_ray(*ray_grid((0, 0, 3), 4)), mi.Bool(True), clay_features, 8)
    assert np.array(res.hits).max() > 0


def test_a_new_own_scene_needs_the_faces(variant):
    from mi_claygs.proxy import OwnScene

    with pytest.raises(RuntimeError, match="first update needs the faces"):
        OwnScene().update(mi.Float(np.zeros(12, np.float32)), None)


def test_own_bvh_is_a_plugin_property(variant, tmp_path):
    """``<boolean name="own_bvh" value="true"/>``: the shape traces through its own BVH from the
    start, and renders what the scene's BVH renders."""
    from mi_claygs.ply import write_surfel_ply

    path = write_surfel_ply(random_surfels(20, seed=5), tmp_path / "s.ply")
    out = {}
    for own in (False, True):
        scene = mi.load_dict({"type": "scene", "surfels": {"type": "surfels", "filename": str(path),
                                                           "own_bvh": own}})
        shape = find_surfels(scene)
        assert shape.own_bvh == own
        res = march(dr.ADMode.Primal, scene, shape, to_ray(*ray_grid((0, 0, 3), 12)), mi.Bool(True),
                    clay_features, 8)
        out[own] = np.array(res.blend[0])
    assert out[False].max() > 0.1
    np.testing.assert_array_equal(out[False], out[True])
