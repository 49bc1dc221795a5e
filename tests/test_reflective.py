"""The ``claygs`` reflective integrator: furnace, gradients, visibility, inverse, bad input."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_claygs.render.base import MIN_TRANSMITTANCE
from mi_claygs.scene import perspective_sensor, surfel_scene
from mi_claygs.surfels import SurfelSet

from gradcheck import central_differences, lobe_env, messages


def sphere_surfels(n: int = 20000, seed: int = 0, **kw) -> SurfelSet:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    kw.setdefault("opacities", 0.95)
    return SurfelSet.create(p, scales=1.5 * np.sqrt(4.0 / n), normals=p, seed=seed, **kw)


def smooth_env(h: int = 16, w: int = 32, seed: int = 0) -> np.ndarray:
    """A smooth random HDR map (sum of a few broad lobes) [h, w, 3]."""
    return lobe_env(h, w, seed=seed, ambient=0.2, strength=(0.2, 1.5), sharpness=4.0)


def envmap(data: np.ndarray) -> dict:
    return {"type": "envmap", "bitmap": mi.Bitmap(data)}


def render_aovs(scene) -> dict[str, np.ndarray]:
    img = np.array(mi.render(scene, spp=1, seed=0))
    names = ["R", "G", "B"] + scene.integrator().aov_names()
    return {n: img[..., i] for i, n in enumerate(names)}


def test_white_furnace(variant):
    """Constant radiance 1: albedo 1, metallic 0 -> 1 within 2%; metallic 1 -> the split-sum's A + B."""
    from mi_claygs.shading.ggx import DFG

    sensor = perspective_sensor((0, -3.5, 0.5), fov=40, width=32)
    base = dict(visibility="off", indirect="off", aovs="alpha,roughness")
    for metallic, rough in ((0.0, 0.5), (0.0, 0.1), (1.0, 0.3), (1.0, 0.8)):
        s = sphere_surfels(8000, albedo=1.0, metallic=metallic, roughness=rough)
        scene = surfel_scene(s, integrator={"type": "claygs", **base}, sensors=[sensor],
                             extra={"env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}})
        ch = render_aovs(scene)
        inside = ch["alpha"] > 0.99
        value = ch["R"][inside] / ch["alpha"][inside]
        if metallic == 0.0:
            assert np.abs(value - 1.0).max() < 0.02, (rough, value.min(), value.max())
            continue
        # Single-scattering GGX loses energy: a white metal reflects A + B < 1 of the furnace,
        # more at high roughness and grazing angles. Face-on (the disc's middle third):
        h, w = ch["alpha"].shape
        ys, xs = np.mgrid[0:h, 0:w]
        middle = inside & (np.hypot(xs - w / 2 + 0.5, ys - h / 2 + 0.5) < w / 8)
        face_on = 1.0 - ch["R"][middle] / ch["alpha"][middle]
        A, B = DFG().eval(mi.Float(0.95), mi.Float(rough))
        expect = 1.0 - float(A[0] + B[0])
        print(f"\nmetal furnace r={rough}: energy loss face-on {face_on.mean():.3f} "
              f"(1 - A - B at n.v = 0.95: {expect:.3f}); at grazing up to {1 - value.min():.3f}")
        assert np.abs(face_on - expect).max() < 0.02
        assert value.max() <= 1.0 + 1e-3


def render_gradient(scene, key: str, weights: np.ndarray | None = None) -> np.ndarray:
    """d <weights, render> / d params[key] (weights: ones by default), through a fresh AD leaf."""
    params = mi.traverse(scene)
    leaf = mi.TensorXf(np.array(params[key]))
    dr.enable_grad(leaf)
    params[key] = leaf
    params.update()
    img = mi.render(scene, spp=1, seed=0)
    w = np.ones(img.shape, np.float32) if weights is None else weights.astype(np.float32)
    scene.integrator().render_backward(scene, params, mi.TensorXf(w), seed=0, spp=1)
    return np.array(dr.grad(leaf)).ravel()


def ad_vs_fd(scene, keys, step, pick) -> list[tuple[str, float, float]]:
    """(key, worst |AD - FD| / max |FD|, max |FD|) of L = <weights, render> for each parameter.

    ``step(key)`` is the finite-difference step, ``pick(key, ad, size)`` the flat entries to test.
    Fresh AD leaves are assigned (as an optimiser does): enabling the gradient of Mitsuba's envmap
    texels in place and calling update() loses them in the first backward pass (measured).
    """
    params = mi.traverse(scene)
    img = mi.render(scene, spp=1, seed=0)
    weights = np.random.default_rng(5).normal(size=img.shape)
    leaves = {}
    for k in keys:
        leaves[k] = mi.TensorXf(np.array(params[k]))
        dr.enable_grad(leaves[k])
        params[k] = leaves[k]
    params.update()
    scene.integrator().render_backward(scene, params, mi.TensorXf(weights.astype(np.float32)), seed=0, spp=1)
    ad = {k: np.array(dr.grad(leaves[k])).ravel() for k in keys}
    for k in keys:
        params[k] = mi.TensorXf(np.array(leaves[k]))
    params.update()

    def loss() -> float:
        return float((np.array(mi.render(scene, spp=1, seed=0), np.float64) * weights).sum())

    report = []
    for k in keys:
        picks = pick(k, ad[k], int(np.array(params[k]).size))
        fd = central_differences(params, k, picks, step(k), loss)
        report.append((k, np.abs(fd - ad[k][picks]).max() / np.abs(fd).max(), np.abs(fd).max()))
    return report


def assert_ad_matches_fd(scene, keys, step, pick, *, min_grad: float = 1e-3, tol: float = 2e-2,
                         title: str | None = None) -> None:
    """:func:`ad_vs_fd` for ``keys``: each gradient is non-trivial (max |FD| > ``min_grad``) and
    AD is within ``tol`` of it, relative to max |FD|; with ``title``, the report is printed."""
    report = ad_vs_fd(scene, keys, step, pick)
    if title:
        print(f"\n{title}: worst relative error |AD - FD| / max|FD|:")
        for k, err, mag in report:
            print(f"  {k:24s} {err:.2e}   (max |dL/dx| = {mag:.3g})")
    for k, err, mag in report:
        assert mag > min_grad, k
        assert err < tol, (k, err)


def pick_entries(k: str, ad, size: int):
    """The entries to difference: all of a small integrator parameter, the six largest env texels
    (the halo columns get no gradient), six random ones of anything else."""
    if k.startswith("integrator"):
        return np.arange(size)
    if k == "env.data":
        return np.argsort(-np.abs(ad))[:6]
    return np.random.default_rng(0).choice(size, min(6, size), replace=False)


def test_gradients_match_central_differences(variant):
    """AD vs central differences: albedo, metallic, roughness, rotation (normal), env texels."""
    rng = np.random.default_rng(2)
    n = 10
    s = SurfelSet.create(rng.uniform(-0.25, 0.25, (n, 3)), scales=rng.uniform(0.25, 0.45, (n, 2)),
                         opacities=rng.uniform(0.5, 0.9, n), albedo=rng.uniform(0.2, 0.8, (n, 3)),
                         metallic=rng.uniform(0.2, 0.8, n), roughness=rng.uniform(0.25, 0.7, n), seed=2)
    scene = surfel_scene(s, integrator={"type": "claygs", "visibility": "off", "indirect": "sh"},
                         sensors=[perspective_sensor((0.3, -3.0, 0.8), width=20)],
                         extra={"env": envmap(smooth_env(8, 16))})
    keys = ["surfels.albedo", "surfels.metallic", "surfels.roughness", "surfels.quaternions", "env.data"]
    pick_rng = np.random.default_rng(0)

    def pick(k, ad, size):
        if k == "env.data":   # texels that matter (the two halo columns get no gradient)
            return np.argsort(-np.abs(ad))[:6]
        return pick_rng.choice(size, size=min(6, size), replace=False)

    # The image is linear in the texels: a large step is exact there.
    assert_ad_matches_fd(scene, keys, lambda k: 0.1 if k == "env.data" else 1e-4, pick, title="claygs")


def test_median_depth_aov_matches_the_clay_integrators_and_its_gradient(variant):
    """claygs's ``median_depth`` AOV: the value claygs_clay renders for the same rays, and
    AD against central differences through it alone (centres, rotations)."""
    rng = np.random.default_rng(4)
    n = 10
    s = SurfelSet.create(rng.uniform(-0.25, 0.25, (n, 3)), scales=rng.uniform(0.25, 0.45, (n, 2)),
                         opacities=rng.uniform(0.5, 0.9, n), seed=4)
    sensor = perspective_sensor((0.3, -3.0, 0.8), width=20)
    extra = {"env": envmap(smooth_env(8, 16))}
    refl = surfel_scene(s, integrator={"type": "claygs", "aovs": "alpha,median_depth"},
                        sensors=[sensor], extra=extra)
    clay = surfel_scene(s, integrator={"type": "claygs_clay", "aovs": "alpha,median_depth"},
                        sensors=[sensor])
    a = np.array(mi.render(refl, spp=1, seed=0))[..., -1]
    b = np.array(mi.render(clay, spp=1, seed=0))[..., -1]
    assert (b > 0).mean() > 0.3
    np.testing.assert_allclose(a, b, atol=1e-5)
    # Under a black sky the colour is 0: the gradient is the median depth's alone.
    only_depth = surfel_scene(s, integrator={"type": "claygs", "aovs": "median_depth",
                                             "visibility": "off", "indirect": "off"},
                              sensors=[sensor], extra={"env": {"type": "constant", "radiance": 0.0}})
    assert np.abs(np.array(mi.render(only_depth, spp=1, seed=0))[..., :3]).max() == 0
    # (Not the scales: a plane's hit distance does not depend on them.)
    assert_ad_matches_fd(only_depth, ["surfels.centers", "surfels.quaternions"],
                         lambda k: 1e-4, lambda k, ad, size: np.argsort(-np.abs(ad))[:6],
                         min_grad=1e-2, tol=1e-2, title="claygs median_depth")


def test_geometry_gradients_with_visibility_and_indirect_light(variant):
    """AD vs central differences for what the optimiser moves through the reflective branch:
    centres, scales, opacities, rotations and indirect SH, with surfel visibility and SH indirect."""
    rng = np.random.default_rng(2)
    n = 10
    s = SurfelSet.create(rng.uniform(-0.25, 0.25, (n, 3)), scales=rng.uniform(0.25, 0.45, (n, 2)),
                         opacities=rng.uniform(0.5, 0.9, n), albedo=rng.uniform(0.2, 0.8, (n, 3)),
                         metallic=rng.uniform(0.2, 0.8, n), roughness=rng.uniform(0.25, 0.7, n),
                         ind_degree=1, seed=2)
    s.ind_sh = np.random.default_rng(3).uniform(0.0, 0.5, s.ind_sh.shape)
    scene = surfel_scene(s, integrator={"type": "claygs", "visibility": "surfels", "indirect": "sh"},
                         sensors=[perspective_sensor((0.3, -3.0, 0.8), width=20)],
                         extra={"env": envmap(smooth_env(8, 16))})
    keys = ["surfels.centers", "surfels.log_scales", "surfels.opacity_logits", "surfels.quaternions",
            "surfels.ind_sh"]
    assert_ad_matches_fd(scene, keys, lambda k: 1e-2 if k == "surfels.ind_sh" else 1e-4,
                         lambda k, ad, size: np.argsort(-np.abs(ad))[:6],
                         min_grad=1e-2, tol=5e-2, title="claygs (visibility=surfels, indirect=sh)")


def test_visibility_sees_the_self_occlusion_of_a_torus(variant):
    import trimesh

    torus = trimesh.creation.torus(major_radius=0.7, minor_radius=0.3, major_sections=64, minor_sections=32)
    s = SurfelSet.on_mesh(torus, 30000, opacities=0.95, seed=1)
    sensor = perspective_sensor((0, -2.6, 1.6), fov=40, width=32)
    extra = {"env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}
    integ = {"type": "claygs", "visibility": "surfels", "indirect": "off", "aovs": "alpha,visibility"}
    ch = render_aovs(surfel_scene(s, integrator=integ, sensors=[sensor], extra=extra))
    vis = ch["visibility"][ch["alpha"] > 0.9]
    # The inner ring reflects the torus itself: some pixels are occluded, most are not.
    assert 0.02 < (vis < 0.5).mean() < 0.6
    # A sphere is convex: nothing occludes its reflections (no self-hits from the offset origin)
    # except at grazing angles, where the reflected ray skims the neighbouring discs.
    ch = render_aovs(surfel_scene(sphere_surfels(8000), integrator=integ, sensors=[sensor], extra=extra))
    h, w = ch["alpha"].shape
    ys, xs = np.mgrid[0:h, 0:w]
    rr = np.hypot(xs - w / 2 + 0.5, ys - h / 2 + 0.5)
    disc = ch["alpha"] > 0.99
    radius = rr[disc].max()
    for frac, need in ((0.6, 0.99), (1.01, 0.97)):
        vis = ch["visibility"][disc & (rr < frac * radius)]
        print(f"\nsphere visibility within {frac:.0%} of the disc radius: {(vis > 0.5).mean():.3f}")
        assert (vis > 0.5).mean() >= need


def test_visibility_against_a_mesh(variant, tmp_path):
    """visibility="mesh": the torus's own mesh (given as a trimesh, and as a file) occludes its
    inner ring's reflections as the surfels do; a sphere enclosing the camera occludes every one."""
    import trimesh

    torus = trimesh.creation.torus(major_radius=0.7, minor_radius=0.3, major_sections=64, minor_sections=32)
    s = SurfelSet.on_mesh(torus, 30000, opacities=0.95, seed=1)
    sensor = perspective_sensor((0, -2.6, 1.6), fov=40, width=32)
    extra = {"env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}

    def occluded(visibility, mesh=None):
        integ = {"type": "claygs", "visibility": visibility, "indirect": "off", "aovs": "alpha,visibility"}
        scene = surfel_scene(s, integrator=integ if mesh is None else {**integ, "visibility_mesh": str(mesh)},
                             sensors=[sensor], extra=extra)
        ch = render_aovs(scene)
        return ch["visibility"][ch["alpha"] > 0.9] < 0.5, scene

    surfels, _ = occluded("surfels")
    torus.export(tmp_path / "torus.ply")
    from_file, scene = occluded("mesh", tmp_path / "torus.ply")
    assert 0.02 < from_file.mean() < 0.6
    assert np.mean(from_file == surfels) > 0.9
    scene.integrator().set_visibility_mesh(torus)   # a trimesh
    ch = render_aovs(scene)
    assert np.array_equal(ch["visibility"][ch["alpha"] > 0.9] < 0.5, from_file)
    scene.integrator().set_visibility_mesh(trimesh.creation.icosphere(2, radius=10.0))
    ch = render_aovs(scene)
    assert np.all(ch["visibility"][ch["alpha"] > 0.9] == 0.0)


def test_bad_input(variant, tmp_path):
    s = sphere_surfels(200)
    sensor = perspective_sensor((0, -3.5, 0.5), width=8)
    scene = surfel_scene(s, integrator={"type": "claygs"}, sensors=[sensor])
    with pytest.raises(Exception) as info:
        mi.render(scene)
    assert any("no environment emitter" in m and "envmap" in m for m in messages(info.value))
    with pytest.raises(Exception, match="indirect='bounce' is not one of sh, traced, off"):
        mi.load_dict({"type": "claygs", "indirect": "bounce"})
    with pytest.raises(Exception, match="smooth_normal"):
        mi.load_dict({"type": "claygs", "smooth_normal": 2.0})
    with pytest.raises(Exception, match="visibility_mesh"):
        mi.load_dict({"type": "claygs", "visibility": "mesh"})
    bad = smooth_env(8, 16)
    bad[3, 4, 1] = np.nan
    scene = surfel_scene(s, integrator={"type": "claygs"}, sensors=[sensor], extra={"env": envmap(bad)})
    params = mi.traverse(scene)
    data = np.array(params["env.data"])
    data[2, 3, 0] = np.nan
    params["env.data"] = mi.TensorXf(data)
    params.update()
    with pytest.raises(Exception) as info:
        mi.render(scene)
    chain = messages(info.value)
    assert any("non-finite" in m and "column" in m for m in chain), chain


def test_traced_indirect_light_and_its_gradient(variant):
    """indirect="traced": where the environment is occluded, L_ind is the colour of the surfels met."""
    import trimesh

    torus = trimesh.creation.torus(major_radius=0.7, minor_radius=0.3, major_sections=48, minor_sections=24)
    s = SurfelSet.on_mesh(torus, 12000, opacities=0.95, seed=2, metallic=1.0, roughness=0.2, albedo=1.0)
    s.ind_sh[:, 0, :] = (np.array([0.9, 0.2, 0.1]) - 0.5) / 0.28209479177387814   # reddish surfels
    sensor = perspective_sensor((0, -2.6, 1.6), fov=40, width=24)
    extra = {"env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.2}}}
    integ = {"type": "claygs", "visibility": "surfels", "indirect": "traced",
             "aovs": "alpha,visibility,indirect"}
    scene = surfel_scene(s, integrator=integ, sensors=[sensor], extra=extra)
    ch = render_aovs(scene)
    occluded = (ch["alpha"] > 0.9) & (ch["visibility"] < 0.5)
    assert occluded.sum() >= 5
    red = np.stack([ch["indirect.R"], ch["indirect.G"], ch["indirect.B"]], -1)[occluded]
    assert np.allclose(red.mean(0), [0.9, 0.2, 0.1], atol=0.08)
    assert (ch["R"][occluded] > ch["G"][occluded]).all()      # the red inter-reflection shows
    # The traced indirect light is differentiable in the surfels' SH colours.
    assert np.abs(render_gradient(scene, "surfels.ind_sh")).max() > 0


def test_shaded_clay(variant):
    """clay_reflectance: Lambertian clay, rho x the irradiance at the normal (furnace: rho x L);
    its gradients reach the rotations (normals) and the environment, checked against FD."""
    sensor = perspective_sensor((0, -3.5, 0.5), fov=40, width=32)
    clay = {"type": "claygs", "visibility": "off", "indirect": "off", "aovs": "alpha",
            "clay_reflectance": 0.8}
    s = sphere_surfels(8000, albedo=0.3, metallic=1.0, roughness=0.1)   # the material is ignored
    scene = surfel_scene(s, integrator=clay, sensors=[sensor],
                         extra={"env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.7}}})
    ch = render_aovs(scene)
    inside = ch["alpha"] > 0.99
    np.testing.assert_allclose(ch["R"][inside] / ch["alpha"][inside], 0.8 * 0.7, rtol=1e-3)

    # The surfels of test_gradients_match_central_differences (with seed 4, two discs swap
    # order along some rays within the step, for the principled surface as well).
    rng = np.random.default_rng(2)
    n = 10
    s = SurfelSet.create(rng.uniform(-0.25, 0.25, (n, 3)), scales=rng.uniform(0.25, 0.45, (n, 2)),
                         opacities=rng.uniform(0.5, 0.9, n), seed=2)
    scene = surfel_scene(s, integrator=clay, sensors=[perspective_sensor((0.3, -3.0, 0.8), width=20)],
                         extra={"env": envmap(smooth_env(8, 16))})
    assert_ad_matches_fd(scene, ["surfels.quaternions", "env.data"],
                         lambda k: 0.1 if k == "env.data" else 1e-4, pick_entries)
    with pytest.raises(Exception, match="clay_reflectance"):
        mi.load_dict({"type": "claygs", "clay_reflectance": 1.5})


def test_forward_shaded_clay_against_a_numpy_twin(variant):
    """clay_shading="forward": each hit shaded at its own normal, then blended,
    rho sum_i w_i E(n_i) / pi, against a NumPy twin that sorts every ray's hits (10 overlapping
    translucent discs at random tilts). Exact for the SH light; under the environment, whose
    irradiance forward shading projects onto degree-2 SH, within the projection's error.
    The deferred clay (the blend's normal shaded once) is far from the same twin, so the test
    tells the two apart. Gradients match finite differences."""
    from reference import intersect_all
    from test_traversal import ray_grid, to_ray

    from mi_claygs.shading.sh import sh_eval_rgb

    rng = np.random.default_rng(2)
    m, rho = 10, 0.8
    s = SurfelSet.create(rng.uniform(-0.25, 0.25, (m, 3)), scales=rng.uniform(0.25, 0.45, (m, 2)),
                         opacities=rng.uniform(0.5, 0.9, m), seed=2)
    coeffs = np.random.default_rng(1).normal(0, 0.1, (9, 3)).astype(np.float32)
    coeffs[0] = 2.0                                   # positive everywhere: no clamp acts
    o, d = ray_grid((0.3, -0.4, 3.0), 24, half=0.6)
    t, alpha, nrm = intersect_all(s, o, d)
    base = {"type": "claygs", "visibility": "off", "indirect": "off", "aovs": "alpha",
            "clay_reflectance": rho}
    env = {"env": envmap(smooth_env(8, 16))}
    for light in ("sh", "environment"):
        got = {}
        for shading in ("forward", "deferred"):
            scene = surfel_scene(s, integrator={**base, "clay_light": light, "clay_shading": shading},
                                 extra=env)
            if light == "sh":
                params = mi.traverse(scene)
                params["integrator.clay_light_sh"] = mi.TensorXf(coeffs)
                params.update()
            integrator = scene.integrator()
            sampler = mi.load_dict({"type": "independent"})
            sampler.seed(0, len(o))
            L = integrator.sample(dr.ADMode.Primal, scene, sampler, to_ray(o, d), active=mi.Bool(True))[0]
            got[shading] = np.stack([np.array(L[c]) for c in range(3)], 1)
        flat = nrm.reshape(-1, 3)
        if light == "sh":
            E = np.stack(sh_eval_rgb(coeffs.ravel(), 2, flat[:, 0], flat[:, 1], flat[:, 2]), -1)
        else:   # the environment's own irradiance lookup at each hit's normal
            n32 = [mi.Float(flat[:, i].astype(np.float32)) for i in range(3)]
            E = np.array(integrator.environment(scene).irradiance(mi.Vector3f(*n32))).T
        E = E.reshape(nrm.shape)
        want, hits = np.zeros((len(o), 3)), np.zeros(len(o), int)
        for r in range(len(o)):
            T = 1.0
            for i in [i for i in np.argsort(t[r]) if t[r, i] > 0 and alpha[r, i] > 0]:
                want[r] += alpha[r, i] * T * rho * E[r, i]
                T *= 1.0 - alpha[r, i]
                hits[r] += 1
                if T <= MIN_TRANSMITTANCE:   # the integrators' early termination
                    break
        assert (hits >= 2).mean() > 0.9
        # Measured: 2e-7 (SH light); 0.0026 at most from the projection (environment).
        tol = 1e-5 if light == "sh" else 5e-3
        assert np.abs(got["forward"] - want).max() < tol, (light, np.abs(got["forward"] - want).max())
        # Measured: at most 0.06-0.08, on average 0.011 (values up to 0.5-0.7).
        assert np.abs(got["deferred"] - want).max() > 0.04 and np.abs(got["deferred"] - want).mean() > 5e-3

    # With clay_transfer too: its P is a constant of the shading, which FD does not move.
    for light, key, transfer in (("sh", "integrator.clay_light_sh", False), ("environment", "env.data", False),
                                 ("sh", "integrator.clay_light_sh", True)):
        scene = surfel_scene(s, integrator={**base, "clay_light": light, "clay_shading": "forward",
                                            "clay_transfer": transfer},
                             sensors=[perspective_sensor((0.3, -3.0, 0.8), width=20)], extra=env)
        if light == "sh":
            params = mi.traverse(scene)
            params["integrator.clay_light_sh"] = mi.TensorXf(coeffs)
            params.update()
        assert_ad_matches_fd(scene, ["surfels.quaternions", "surfels.centers", key],
                             lambda k: 1e-2 if k.startswith("integrator") else 0.1 if k == "env.data" else 1e-4,
                             pick_entries)
    # N_smooth per hit: lam scales only the normals' share of the rotations' gradient, so the
    # gradient is affine in lam (the normal's share vanishes at lam = 0).
    grads = {}
    for lam in (0.0, 0.5, 1.0):
        scene = surfel_scene(s, integrator={**base, "clay_light": "environment", "clay_shading": "forward",
                                            "smooth_normal": lam},
                             sensors=[perspective_sensor((0.3, -3.0, 0.8), width=20)], extra=env)
        weights = np.random.default_rng(5).normal(size=(20, 20, 4))   # R, G, B, alpha
        grads[lam] = render_gradient(scene, "surfels.quaternions", weights)
    share = grads[1.0] - grads[0.0]
    assert np.abs(share).max() > 0.02 * np.abs(grads[1.0]).max()   # measured: 0.04 (1.2 of 31)
    np.testing.assert_allclose(grads[0.5], grads[0.0] + 0.5 * share, atol=1e-4 * np.abs(grads[1.0]).max())
    with pytest.raises(Exception, match='clay_transfer shadows the forward-shaded clay; set clay_shading="forward"'):
        mi.load_dict({"type": "claygs", "clay_reflectance": 0.8, "clay_transfer": True})
    with pytest.raises(Exception, match="clay_transfer and clay_shadows both shadow the clay"):
        mi.load_dict({"type": "claygs", "clay_reflectance": 0.8, "clay_shading": "forward",
                      "clay_transfer": True, "clay_shadows": True})
    for bad in (-1.0, 0.0):
        with pytest.raises(Exception, match=f"clay_transfer_offset={bad} must be > 0 .*leave it out"):
            mi.load_dict({"type": "claygs", "clay_reflectance": 0.8, "clay_shading": "forward",
                          "clay_transfer": True, "clay_transfer_offset": bad})
    with pytest.raises(Exception, match='clay_shading="forward" shades the shaded clay; set clay_reflectance'):
        mi.load_dict({"type": "claygs", "clay_shading": "forward"})
    with pytest.raises(Exception, match="clay_shading='early' is not one of deferred, forward"):
        mi.load_dict({"type": "claygs", "clay_reflectance": 0.8, "clay_shading": "early"})


def test_forward_shaded_clay_with_surfel_albedo(variant):
    """clay_albedo="surfels": each hit of the forward-shaded clay has its own reflectance rho_i
    (the mean of its clay colour), sum_i w_i rho_i E(n_i) / pi, against the NumPy twin that sorts
    every ray's hits; the albedo AOV is sum_i w_i rho_i. With every rho_i = clay_reflectance it is
    the constant clay exactly. Gradients (clay colours, rotations, light) match finite differences."""
    from reference import intersect_all
    from test_traversal import ray_grid, to_ray

    from mi_claygs.shading.sh import sh_eval_rgb

    rng = np.random.default_rng(2)
    m, rho = 10, 0.8
    centers, scales = rng.uniform(-0.25, 0.25, (m, 3)), rng.uniform(0.25, 0.45, (m, 2))
    opacities = rng.uniform(0.5, 0.9, m)
    clay = np.random.default_rng(7).uniform(0.2, 1.0, (m, 3))
    s = SurfelSet.create(centers, scales=scales, opacities=opacities, clay=clay, seed=2)
    coeffs = np.random.default_rng(1).normal(0, 0.1, (9, 3)).astype(np.float32)
    coeffs[0] = 2.0                                   # positive everywhere: no clamp acts
    o, d = ray_grid((0.3, -0.4, 3.0), 24, half=0.6)
    t, alpha, nrm = intersect_all(s, o, d)
    base = {"type": "claygs", "visibility": "off", "indirect": "off", "aovs": "alpha,albedo",
            "clay_reflectance": rho, "clay_light": "sh", "clay_shading": "forward"}
    env = {"env": envmap(smooth_env(8, 16))}   # unused by the SH light, but a scene needs one

    def trace(surfels, albedo):
        scene = surfel_scene(surfels, integrator={**base, "clay_albedo": albedo}, extra=env)
        params = mi.traverse(scene)
        params["integrator.clay_light_sh"] = mi.TensorXf(coeffs)
        params.update()
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(0, len(o))
        L, _, aov = scene.integrator().sample(dr.ADMode.Primal, scene, sampler, to_ray(o, d),
                                              active=mi.Bool(True))[:3]
        return (np.stack([np.array(L[c]) for c in range(3)], 1),
                np.stack([np.array(a) for a in aov], 1))   # alpha, albedo R, G, B

    got, aov = trace(s, "surfels")
    flat = nrm.reshape(-1, 3)
    E = np.stack(sh_eval_rgb(coeffs.ravel(), 2, flat[:, 0], flat[:, 1], flat[:, 2]), -1).reshape(nrm.shape)
    rho_i = clay.mean(1)
    want, want_rho = np.zeros((len(o), 3)), np.zeros(len(o))
    for r in range(len(o)):
        T = 1.0
        for i in [i for i in np.argsort(t[r]) if t[r, i] > 0 and alpha[r, i] > 0]:
            want[r] += alpha[r, i] * T * rho_i[i] * E[r, i]
            want_rho[r] += alpha[r, i] * T * rho_i[i]
            T *= 1.0 - alpha[r, i]
            if T <= MIN_TRANSMITTANCE:
                break
    assert np.abs(got - want).max() < 1e-5, np.abs(got - want).max()
    for c in (1, 2, 3):
        assert np.abs(aov[:, c] - want_rho).max() < 1e-5
    # The constant clay is far from this twin, and equal to the surfel albedo at rho_i = rho.
    const, _ = trace(s, "constant")
    assert np.abs(const - want).max() > 0.05
    flat_clay = SurfelSet.create(centers, scales=scales, opacities=opacities, clay=rho, seed=2)
    same, same_aov = trace(flat_clay, "surfels")
    np.testing.assert_allclose(same, trace(flat_clay, "constant")[0], atol=1e-6)
    np.testing.assert_allclose(same_aov[:, 1], rho * same_aov[:, 0], atol=1e-6)

    scene = surfel_scene(s, integrator={**base, "clay_albedo": "surfels"},
                         sensors=[perspective_sensor((0.3, -3.0, 0.8), width=20)], extra=env)
    params = mi.traverse(scene)
    params["integrator.clay_light_sh"] = mi.TensorXf(coeffs)
    params.update()
    assert_ad_matches_fd(scene, ["surfels.clay", "surfels.quaternions", "integrator.clay_light_sh"],
                         lambda k: 1e-2 if k.startswith("integrator") else 1e-3 if k == "surfels.clay" else 1e-4,
                         pick_entries)
    with pytest.raises(Exception, match='clay_albedo="surfels" gives each hit .* set clay_shading="forward"'):
        mi.load_dict({"type": "claygs", "clay_reflectance": 0.8, "clay_albedo": "surfels"})
    with pytest.raises(Exception, match='clay_albedo="surfels" and clay_shadows do not combine'):
        mi.load_dict({"type": "claygs", "clay_reflectance": 0.8, "clay_shading": "forward",
                      "clay_albedo": "surfels", "clay_shadows": True})
    with pytest.raises(Exception, match="clay_albedo='learned' is not one of constant, surfels"):
        mi.load_dict({"type": "claygs", "clay_reflectance": 0.8, "clay_shading": "forward",
                      "clay_albedo": "learned"})


def _plane_points(u, v, normal, extent_u, extent_v, spacing=0.05) -> tuple[np.ndarray, np.ndarray]:
    """(centres, normals) of a grid covering [0, extent_u] u + [-extent_v/2, extent_v/2] v, each
    centre moved off the plane by up to 1 mm: coplanar discs meet a ray at one t, and the traversal
    blends only one hit per t."""
    a = np.arange(spacing / 2, extent_u, spacing)
    b = np.arange(-extent_v / 2 + spacing / 2, extent_v / 2, spacing)
    A, B = np.meshgrid(a, b, indexing="ij")
    n = np.asarray(normal, float)
    p = A.reshape(-1, 1) * np.asarray(u, float) + B.reshape(-1, 1) * np.asarray(v, float)
    p += np.random.default_rng(len(p)).uniform(-1e-3, 1e-3, (len(p), 1)) * n
    return p, np.tile(n, (len(p), 1))


def test_clay_transfer_rays_leave_the_surfels_own_layer(variant):
    """Two opaque layers of surfels 2% of the bounding radius apart, as trained surfels stack:
    from the default 3% offset the lower layer's transfer rays start above the upper layer and
    see the open sky (P = 0), from 1% (the shadow rays' offset) the upper layer shadows it."""
    from mi_claygs.shape import bounding_radius, find_surfels

    top = _plane_points((1, 0, 0), (0, 1, 0), (0, 0, 1), 2.0, 2.0)
    gap = 0.03
    centres = np.concatenate([top[0] - [1.0, 0.0, gap], top[0] - [1.0, 0.0, 0.0]])
    s = SurfelSet.create(centres, normals=np.concatenate([top[1], top[1]]), scales=0.04,
                         opacities=0.99, seed=0)
    lower = np.arange(len(centres)) < len(top[0])
    inner = (np.abs(centres[:, 0]) < 0.5) & (np.abs(centres[:, 1]) < 0.5)
    sky = {"env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}
    base = {"type": "claygs", "visibility": "off", "indirect": "off", "clay_reflectance": 0.8,
            "clay_shading": "forward", "clay_transfer": True}
    sensor = perspective_sensor((0, 0, 3), fov=40, width=8)
    p = {}
    for label, extra in (("default", {}), ("1%", None)):
        scene = surfel_scene(s, integrator={**base, **(extra or {})}, sensors=[sensor], extra=sky)
        r = bounding_radius(find_surfels(scene))
        assert 0.01 * r < gap < 0.03 * r   # the layers lie between the two offsets
        if extra is None:   # again, with the transfer's rays from 1% of the radius
            scene = surfel_scene(s, integrator={**base, "clay_transfer_offset": 0.01 * r},
                                 sensors=[sensor], extra=sky)
        integrator = scene.integrator()
        integrator.update_clay_transfer(scene)
        p[label] = np.array(integrator._transfer).reshape(-1, 2, 9)[:, 0]   # the +z sides
    # From 3%: nothing above either layer (measured: 0 exactly).
    assert np.abs(p["default"][inner]).max() < 1e-6
    # From 1%: the lower layer's sky is hidden, and its P_0 is the sky's Y_0 less the bounce,
    # (1 - rho) Y_0 = 0.056 when fully occluded (measured: mean 0.0563, least 0.0546).
    assert p["1%"][lower & inner, 0].mean() > 0.04
    assert np.abs(p["1%"][~lower & inner]).max() < 1e-6


def test_shaded_clay_shadows_against_a_numpy_twin(variant):
    """clay_shadows: a floor beside a wall under a constant sky L. At each floor point p, with f(p)
    the cosine-weighted fraction of the hemisphere the wall hides (NumPy, from the rectangle's
    geometry), the clay is rho L [(1 - f) + f rho]: the sky through the gaps, plus the lit wall's
    clay light (unshadowed, the model's one bounce). A convex sphere is left unchanged, and the
    gradients of the light match finite differences."""
    L, rho = 0.7, 0.5
    H, W = 2.0, 3.0                                   # the wall: x = 0, z in [0, H], |y| <= W/2
    floor = _plane_points((1, 0, 0), (0, 1, 0), (0, 0, 1), 2.0, W)
    wall = _plane_points((0, 0, 1), (0, 1, 0), (1, 0, 0), H, W)
    s = SurfelSet.create(np.concatenate([floor[0], wall[0]]), normals=np.concatenate([floor[1], wall[1]]),
                         scales=0.04, opacities=0.99, seed=0)
    sensor = perspective_sensor((1.8, 0.0, 1.4), target=(0.5, 0.0, 0.0), fov=30, width=24)
    sky = {"env": {"type": "constant", "radiance": {"type": "rgb", "value": L}}}
    base = {"type": "claygs", "visibility": "off", "indirect": "off", "aovs": "alpha,normal",
            "clay_reflectance": rho}
    imgs = {}
    for shadows in (False, True):
        scene = surfel_scene(s, integrator={**base, "clay_shadows": shadows}, sensors=[sensor], extra=sky)
        imgs[shadows] = np.array(mi.render(scene, spp=256, seed=1))
    img = imgs[True]
    # The floor point of each pixel centre (the camera ray meets z = 0).
    cam = scene.sensors()[0]
    j, i = np.meshgrid(np.arange(24) + 0.5, np.arange(24) + 0.5)
    ray, _ = cam.sample_ray(0.0, 0.0, mi.Point2f(j.ravel() / 24, i.ravel() / 24), mi.Point2f(0.5))
    o, d = np.array(ray.o).reshape(3, -1).T, np.array(ray.d).reshape(3, -1).T
    t = -o[:, 2] / d[:, 2]
    p = o + t[:, None] * d
    offset = 0.005 * np.sqrt(2.0 ** 2 + W ** 2 + H ** 2)   # the integrator's default ray offset
    nz = img[..., 6].ravel()   # normal.Z (channels R, G, B, alpha, normal.X..Z)
    on_floor = (img[..., 3].ravel() > 0.99) & (nz > 0.99) & (p[:, 0] > 0.1) & (p[:, 0] < 1.6) \
        & (np.abs(p[:, 1]) < 1.0)
    assert on_floor.sum() > 100
    # Cosine-distributed directions (the same for every point: a quasi-exact integral).
    rng = np.random.default_rng(0)
    n_dirs = 400_000
    u1, u2 = rng.random(n_dirs), rng.random(n_dirs)
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    w = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)], 1)
    w = w[w[:, 0] < 0]                                  # only these can reach the wall

    def twin(offset: float) -> np.ndarray:
        """The clay of the floor points, with rays leaving ``offset`` above them."""
        f = []
        for x, y in p[on_floor, :2]:
            tw = -x / w[:, 0]
            hit = (np.abs(y + tw * w[:, 1]) <= W / 2) & (offset + tw * w[:, 2] <= H)
            f.append(hit.sum() / n_dirs)
        f = np.array(f)
        return rho * L * ((1 - f) + f * rho)
    want = twin(offset)
    got = img[..., 0].ravel()[on_floor] / img[..., 3].ravel()[on_floor]
    # The wall darkens every tested point by 0.037-0.080; measured: mean error -0.0008, mean
    # |error| 0.004 (the noise of 256 shadow rays per pixel).
    assert np.abs(want - rho * L).min() > 0.03
    assert abs(np.mean(got - want)) < 0.002, np.mean(got - want)
    assert np.mean(np.abs(got - want)) < 0.008, np.mean(np.abs(got - want))
    off = imgs[False][..., 0].ravel()[on_floor] / imgs[False][..., 3].ravel()[on_floor]
    np.testing.assert_allclose(off, rho * L, rtol=1e-3)  # without shadows: the open sky

    # clay_transfer, the same model precomputed per surfel (at its centre, from 32 stratified
    # rays a side), against the same twin. Measured: mean error -0.0005, mean |error| 0.0019
    # (unshadowed, every point is off by more than 0.03).
    # Its rays leave from 3% of the bounding radius, three times the shadow rays' offset (the
    # twins of the two offsets differ by 0.0005 at most here: the offset is tested below).
    scene = surfel_scene(s, integrator={**base, "clay_shading": "forward", "clay_transfer": True},
                         sensors=[sensor], extra=sky)
    img_t = np.array(mi.render(scene, spp=1, seed=1))
    got_t = img_t[..., 0].ravel()[on_floor] / img_t[..., 3].ravel()[on_floor]
    want = twin(3 * offset)
    assert abs(np.mean(got_t - want)) < 0.002, np.mean(got_t - want)
    assert np.mean(np.abs(got_t - want)) < 0.008, np.mean(np.abs(got_t - want))

    # A convex sphere shadows nothing.
    sph = sphere_surfels(8000)
    sph_sensor = perspective_sensor((0, -3.5, 0.5), fov=40, width=32)
    out = {}
    for shadows in (False, True):
        scene = surfel_scene(sph, integrator={**base, "clay_shadows": shadows}, sensors=[sph_sensor], extra=sky)
        out[shadows] = np.array(mi.render(scene, spp=4, seed=0))
    inside = out[False][..., 3] > 0.99
    ratio = out[True][..., 0][inside] / out[False][..., 0][inside]
    assert np.median(ratio) == pytest.approx(1.0, abs=1e-6) and ratio.mean() > 0.99

    # The light's gradient (occlusion is geometry: FD does not move it).
    rng = np.random.default_rng(2)
    m = 10
    small = SurfelSet.create(rng.uniform(-0.25, 0.25, (m, 3)), scales=rng.uniform(0.25, 0.45, (m, 2)),
                             opacities=rng.uniform(0.5, 0.9, m), seed=2)
    scene = surfel_scene(small, integrator={**base, "aovs": "alpha", "clay_shadows": True},
                         sensors=[perspective_sensor((0.3, -3.0, 0.8), width=20)],
                         extra={"env": envmap(smooth_env(8, 16))})
    assert_ad_matches_fd(scene, ["env.data"], lambda k: 0.1, pick_entries)
    with pytest.raises(Exception, match="clay_shadows shadows the shaded clay; set clay_reflectance > 0"):
        mi.load_dict({"type": "claygs", "clay_shadows": True})


def test_shaded_clay_with_its_own_sh_light(variant):
    """clay_light="sh": the shaded clay ignores the scene's light and is rho x max(SH(N_s), 0)
    (NumPy twin at the rendered normals); the SH coefficients are traversed and their
    gradients (and the rotations') match finite differences."""
    from mi_claygs.shading.sh import sh_eval_rgb

    clay = {"type": "claygs", "visibility": "off", "indirect": "off", "aovs": "alpha,normal",
            "clay_reflectance": 0.8, "clay_light": "sh", "clay_light_init": 0.7}
    s = sphere_surfels(8000, albedo=0.3, metallic=1.0, roughness=0.1)
    scene = surfel_scene(s, integrator=clay, sensors=[perspective_sensor((0, -3.5, 0.5), fov=40, width=32)],
                         extra={"env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.2}}})
    ch = render_aovs(scene)
    inside = ch["alpha"] > 0.99
    np.testing.assert_allclose(ch["R"][inside] / ch["alpha"][inside], 0.8 * 0.7, rtol=1e-3)

    params = mi.traverse(scene)
    coeffs = np.random.default_rng(1).normal(0, 0.3, (9, 3)).astype(np.float32)
    coeffs[0] = 2.0
    params["integrator.clay_light_sh"] = mi.TensorXf(coeffs)
    params.update()
    ch = render_aovs(scene)
    n = np.stack([ch["normal.X"], ch["normal.Y"], ch["normal.Z"]], -1)[inside]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    want = 0.8 * np.maximum(np.stack(sh_eval_rgb(coeffs.ravel(), 2, n[:, 0], n[:, 1], n[:, 2]), -1), 0)
    got = np.stack([ch["R"], ch["G"], ch["B"]], -1)[inside] / ch["alpha"][inside][:, None]
    np.testing.assert_allclose(got, want, atol=2e-3)

    rng = np.random.default_rng(2)
    m = 10
    s = SurfelSet.create(rng.uniform(-0.25, 0.25, (m, 3)), scales=rng.uniform(0.25, 0.45, (m, 2)),
                         opacities=rng.uniform(0.5, 0.9, m), seed=2)
    scene = surfel_scene(s, integrator={**clay, "aovs": "alpha"},
                         sensors=[perspective_sensor((0.3, -3.0, 0.8), width=20)],
                         extra={"env": envmap(smooth_env(8, 16))})
    params = mi.traverse(scene)
    params["integrator.clay_light_sh"] = mi.TensorXf(coeffs)
    params.update()
    assert_ad_matches_fd(scene, ["surfels.quaternions", "integrator.clay_light_sh"],
                         lambda k: 1e-2 if k.startswith("integrator") else 1e-4, pick_entries)
    with pytest.raises(Exception, match='clay_light="sh" lights the shaded clay'):
        mi.load_dict({"type": "claygs", "clay_light": "sh"})
    with pytest.raises(Exception, match="clay_light='lamp' is not one of environment, sh"):
        mi.load_dict({"type": "claygs", "clay_reflectance": 0.8, "clay_light": "lamp"})
    params["integrator.clay_light_sh"] = mi.TensorXf(np.zeros((4, 3), np.float32))
    with pytest.raises(Exception, match=r"clay_light_sh has shape \(4, 3\); expected \(9, 3\)"):
        params.update()
