"""Curvature of the surface under the surfels, and the split of surfels too large for it."""

from __future__ import annotations

import numpy as np
import pytest

from mi_claygs.train.flatness import max_curvature, sagitta


def on_sphere(n: int, radius: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return radius * d, d


def test_curvature_of_sphere_cylinder_and_plane():
    p, n = on_sphere(4000, 2.0)
    np.testing.assert_allclose(max_curvature(p, n), 0.5, rtol=1e-6)
    # Surfels are double-sided: flipping half the normals changes nothing.
    flip = np.where(np.arange(len(n)) % 2 == 0, 1.0, -1.0)[:, None]
    np.testing.assert_allclose(max_curvature(p, n * flip), 0.5, rtol=1e-6)
    # A cylinder has principal curvatures 1 / R and 0: the largest, not their mean.
    rng = np.random.default_rng(1)
    th, z = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(-2, 2, 6000)
    p = np.stack([0.5 * np.cos(th), 0.5 * np.sin(th), z], 1)
    n = np.stack([np.cos(th), np.sin(th), 0 * z], 1)
    inner = np.abs(z) < 1.5   # away from the open ends
    np.testing.assert_allclose(max_curvature(p, n)[inner], 2.0, rtol=1e-6)
    p = np.stack([rng.uniform(-1, 1, 2000), rng.uniform(-1, 1, 2000), np.zeros(2000)], 1)
    assert np.abs(max_curvature(p, np.tile([0, 0, 1.0], (2000, 1)))).max() < 1e-9


def test_curvature_noise_and_neighbours():
    """Normal noise biases the estimate up a little; another sheet's surfels are ignored;
    surfels with too few neighbours get 0."""
    p, n = on_sphere(6000, 1.0)
    rng = np.random.default_rng(2)
    noisy = n + rng.normal(size=n.shape) * np.deg2rad(5) / np.sqrt(2)
    c = max_curvature(p, noisy)
    assert 1.0 < np.median(c) < 1.3
    # A second, flat sheet just behind a plane: its surfels are near but face another way.
    q = np.stack([rng.uniform(-1, 1, 3000), rng.uniform(-1, 1, 3000), np.zeros(3000)], 1)
    sheet = np.stack([rng.uniform(-1, 1, 3000), np.full(3000, 0.02), rng.uniform(-1, 1, 3000)], 1)
    pts = np.concatenate([q, sheet])
    nrm = np.concatenate([np.tile([0, 0, 1.0], (3000, 1)), np.tile([0, 1.0, 0], (3000, 1))])
    assert np.median(max_curvature(pts, nrm)[:3000]) < 1e-9
    # Neighbours only among the valid ones; too few of them: 0, not a number made up.
    valid = np.zeros(len(p), bool)
    valid[:3] = True
    assert np.all(max_curvature(p, n, valid=valid) == 0)


def test_sagitta_is_the_rim_standoff():
    """A disc of radius r tangent to a sphere of radius R: its rim stands off R - sqrt(R^2 - r^2)."""
    R, s = 1.0, np.array([[0.05, 0.02]])
    r = 2 * 0.05
    exact = R - np.sqrt(R * R - r * r)
    np.testing.assert_allclose(sagitta(np.array([1 / R]), s), exact, rtol=0.01)


@pytest.mark.parametrize("tolerance", [0.0, 0.002])
def test_densify_splits_surfels_too_large_for_the_curvature(variant, tolerance):
    """On a unit sphere, 2 c s^2 > tolerance splits the surfel (in the room the budget leaves),
    whatever its gradient; off (0) it does nothing."""
    import mitsuba as mi

    from mi_claygs.scene import surfel_scene
    from mi_claygs.surfels import SurfelSet
    from mi_claygs.train.config import DensifyConfig
    from mi_claygs.train.strategy import DensifyStrategy, gather_arrays

    p, n = on_sphere(800, 1.0)
    big = np.arange(800) < 400
    scales = np.where(big, 0.05, 0.02)[:, None].repeat(2, 1)   # 2 c s^2: 0.005 and 0.0008
    s = SurfelSet.create(p, scales=scales, normals=n, opacities=0.6, seed=0)
    scene = surfel_scene(s, integrator={"type": "claygs_clay"})
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=1e-3)
    opt["surfels.centers"] = params["surfels.centers"]
    cfg = DensifyConfig(densify_from=1, densify_until=10, densify_every=1, grad_threshold=1.0,
                        opacity_reset_every=0, flat_tolerance=tolerance, max_surfels=1000)
    strat = DensifyStrategy(cfg, scene_radius=1.0)
    np.testing.assert_allclose(strat.standoff(gather_arrays(params)),
                               2 * np.where(big, 0.05, 0.02) ** 2, rtol=1e-5)
    state = strat.initialize_state(800)
    done = strat.step_post_update(1, state, params, opt, np.random.default_rng(0))
    count = len(np.array(params["surfels.centers"]))
    if tolerance == 0:
        assert (done["split"], done["flat"], count) == (0, 0, 800)
        return
    # 400 are too large, but the budget has room for 200 more surfels: 200 splits, the rest next time.
    assert (done["split"], done["flat"], count) == (200, 200, 1000)
    sizes = np.exp(np.array(params["surfels.log_scales"])).max(1)
    assert np.sum(np.isclose(sizes, 0.05 / 1.6, rtol=1e-4)) == 400     # 200 split into 2 each
    assert np.sum(np.isclose(sizes, 0.05, rtol=1e-4)) == 200
    assert np.sum(np.isclose(sizes, 0.02, rtol=1e-4)) == 400           # the small ones untouched


def test_flat_tolerance_must_not_be_negative():
    from mi_claygs.train.presets import preset

    c = preset("fast")
    c.densify.flat_tolerance = -0.001
    with pytest.raises(ValueError, match="--flat-tolerance"):
        c.validate()
