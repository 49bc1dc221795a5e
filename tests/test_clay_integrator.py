"""The ``surfels`` shape and the ``claygs_clay`` integrator through Mitsuba's API."""

from __future__ import annotations

from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_claygs.scene import perspective_sensor, surfel_scene
from mi_claygs.surfels import SurfelSet

from gradcheck import central_differences, messages

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def overlapping_surfels(n: int = 8, seed: int = 1) -> SurfelSet:
    rng = np.random.default_rng(seed)
    return SurfelSet.create(rng.uniform(-0.3, 0.3, (n, 3)), scales=rng.uniform(0.2, 0.4, (n, 2)),
                            opacities=rng.uniform(0.4, 0.9, n), clay=rng.uniform(0.2, 0.9, (n, 3)),
                            albedo=rng.uniform(0.2, 0.9, (n, 3)), seed=seed)


GRAD_PARAMS = ("centers", "quaternions", "log_scales", "opacity_logits", "clay", "albedo")


def test_gradients_match_central_differences(variant):
    """Test 2: AD (PRB adjoint) vs central finite differences, worst relative error < 2e-2."""
    scene = surfel_scene(overlapping_surfels(),
                         integrator={"type": "claygs_clay", "aovs": "alpha,normal,albedo"},
                         sensors=[perspective_sensor((0.3, -3.0, 1.0), width=24)])
    params = mi.traverse(scene)
    image = mi.render(scene, spp=1, seed=0)
    weights = np.random.default_rng(5).normal(size=image.shape)
    G = mi.TensorXf(weights.astype(np.float32))

    def loss() -> float:
        img = np.array(mi.render(scene, spp=1, seed=0), dtype=np.float64)
        return float((img * weights).sum())

    keys = [f"surfels.{k}" for k in GRAD_PARAMS]
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    scene.integrator().render_backward(scene, params, G, sensor=0, seed=0, spp=1)
    ad = {k: np.array(dr.grad(params[k])).ravel() for k in keys}
    for k in keys:
        dr.disable_grad(params[k])

    h = 1e-4
    rng = np.random.default_rng(0)
    report = []
    for k in keys:
        size = int(np.array(params[k]).size)
        picks = rng.choice(size, size=min(8, size), replace=False)
        fd = central_differences(params, k, picks, h, loss)
        err = np.abs(fd - ad[k][picks]).max() / np.abs(fd).max()
        report.append((k, err, np.abs(fd).max()))
    print("\nworst relative error |AD - FD| / max|FD| per parameter:")
    for k, err, mag in report:
        print(f"  {k:24s} {err:.2e}   (max |dL/dx| = {mag:.3g})")
    for k, err, mag in report:
        assert mag > 1e-3, f"{k}: the test scene does not exercise this parameter"
        assert err < 2e-2, f"{k}: relative error {err:.3g}"


def test_forward_and_backward_modes_agree(variant):
    scene = surfel_scene(overlapping_surfels(6, seed=3),
                         integrator={"type": "claygs_clay", "aovs": "alpha,depth,normal,median_depth,distortion"},
                         sensors=[perspective_sensor((0.3, -3.0, 1.0), width=16)])
    params = mi.traverse(scene)
    integ = scene.integrator()
    img = mi.render(scene, spp=1, seed=0)
    G = np.random.default_rng(2).normal(size=img.shape).astype(np.float32)
    direction = np.random.default_rng(4).normal(size=params["surfels.centers"].shape).astype(np.float32)
    dr.enable_grad(params["surfels.centers"])
    integ.render_backward(scene, params, mi.TensorXf(G), seed=0, spp=1)
    back = float((np.array(dr.grad(params["surfels.centers"])) * direction).sum())
    dr.set_grad(params["surfels.centers"], mi.TensorXf(direction))
    fwd_img = np.array(integ.render_forward(scene, params, seed=0, spp=1))
    dr.disable_grad(params["surfels.centers"])
    fwd = float((fwd_img * G).sum())
    assert abs(fwd - back) <= 1e-3 * max(1.0, abs(back)), (fwd, back)


def test_depth_median_and_distortion_on_two_parallel_surfels(variant):
    s = SurfelSet.create(np.array([[0, 0, 0.0], [0, 0, 0.5]]), scales=2.0,
                         quaternions=np.tile([1.0, 0, 0, 0], (2, 1)), opacities=np.array([0.6, 0.3]))
    integ = {"type": "claygs_clay", "aovs": "alpha,depth,median_depth,distortion", "near": 0.5, "far": 10.0}
    scene = surfel_scene(s, integrator=integ, sensors=[perspective_sensor((0, 0, 4.0), up=(0, 1, 0), fov=2.0, width=3)])
    img = np.array(mi.render(scene))[1, 1]
    # Front surfel at 3.5 from the camera (alpha ~0.3), back at 4 (alpha ~0.6). Depths are
    # ray distances from the ray origin, which Mitsuba's perspective sensor puts on the
    # near plane (near_clip = 0.01).
    a1, a2 = 0.3, 0.6
    w1, w2 = a1, (1 - a1) * a2
    t1, t2 = 3.5 - 0.01, 4.0 - 0.01
    assert img[3] == pytest.approx(w1 + w2, abs=1e-3)
    assert img[4] == pytest.approx((w1 * t1 + w2 * t2) / (w1 + w2), abs=1e-3)
    assert img[5] == pytest.approx(t2, abs=1e-3)      # T before the back surfel is 0.7 > 0.5
    m = lambda t: 10.0 / 9.5 * (1 - 0.5 / t)  # noqa: E731
    assert img[6] == pytest.approx(w1 * w2 * (m(t1) - m(t2)) ** 2, rel=2e-2)
    # The reflective branch's distortion AOV is the same quantity (one implementation).
    refl = {**integ, "type": "claygs", "aovs": "alpha,depth,distortion"}
    scene = surfel_scene(s, integrator=refl, sensors=[perspective_sensor((0, 0, 4.0), up=(0, 1, 0), fov=2.0, width=3)],
                         extra={"env": {"type": "constant"}})
    assert np.array(mi.render(scene))[1, 1, 5] == pytest.approx(img[6], rel=1e-5)


def test_example_xml_scene_renders_clay_normal_depth(variant):
    """Test 5 (first half): the XML scene loads after register() and renders non-trivial AOVs."""
    scene = mi.load_file(str(SCENES / "clay_sphere.xml"))
    img = np.array(mi.render(scene))
    names = ["R", "G", "B"] + scene.integrator().aov_names()
    ch = {n: img[..., i] for i, n in enumerate(names)}
    alpha = ch["alpha"]
    covered = alpha > 0.9
    assert 0.2 < covered.mean() < 0.8          # the sphere fills part of the frame
    assert np.all(ch["R"][covered] > 0.5)      # clay 0.8 blended over black
    # Camera 4.27 from the centre: the front surface lies between 3.27 and 4.15.
    median = ch["median_depth"][covered]
    assert 3.2 < median.min() and np.mean(median > 4.2) < 0.01
    assert np.median(np.abs(ch["depth"][covered] - median)) < 0.05
    n = np.stack([ch["normal.X"], ch["normal.Y"], ch["normal.Z"]], -1)[covered]
    assert np.abs(np.linalg.norm(n, axis=-1) - 1).mean() < 0.1

    # aov_channel (what the trainer reads the geometry AOVs with) agrees with this layout.
    from mi_claygs.render.base import aov_channel

    for name in ("alpha", "depth", "normal.Z"):
        np.testing.assert_array_equal(img[..., aov_channel(scene.integrator(), name)], ch[name])
    with pytest.raises(ValueError, match="renders no 'metallic' channel .*add it to the integrator's aovs"):
        aov_channel(scene.integrator(), "metallic")


def test_sphere_normals_match_analytic_within_two_degrees(variant):
    """Test 5 (second half): surfels fitted on a sphere give its analytic normal (mean < 2 deg)."""
    rng = np.random.default_rng(0)
    p = rng.normal(size=(40000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    s = SurfelSet.create(p, scales=1.5 * np.sqrt(4.0 / 40000), normals=p, opacities=0.9, seed=0)
    origin = np.array([0.0, -4.0, 1.5])
    sensor = perspective_sensor(origin, fov=35, width=64)
    sensor["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}  # pixel centres
    scene = surfel_scene(s, integrator={"type": "claygs_clay", "aovs": "alpha,normal"},
                         sensors=[sensor])
    sensor = scene.sensors()[0]
    img = np.array(mi.render(scene, spp=1, seed=0))
    # The same pixel-centre rays, to intersect the analytic sphere.
    ys, xs = np.mgrid[0:64, 0:64]
    uv = np.stack([(xs.ravel() + 0.5) / 64, (ys.ravel() + 0.5) / 64], 1)
    ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(uv[:, 0], uv[:, 1]), mi.Point2f(0.5))
    d = np.stack([np.array(ray.d.x), np.array(ray.d.y), np.array(ray.d.z)], 1)
    b = d @ origin
    disc = b * b - (origin @ origin - 1.0)
    t = -b - np.sqrt(np.maximum(disc, 0))
    truth = origin + t[:, None] * d
    inside = (disc > 0.05).reshape(64, 64) & (img[..., 3] > 0.9)
    n = img[..., 4:7][inside]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip((n * truth.reshape(64, 64, 3)[inside]).sum(1), -1, 1)))
    print(f"\nsphere normals: mean {angle.mean():.2f} deg, max {angle.max():.2f} deg over {inside.sum()} px")
    assert inside.sum() > 500
    assert angle.mean() < 2.0


def test_unknown_aov_and_bad_options(variant):
    with pytest.raises(Exception, match=r"unknown AOV 'depht'.*known AOVs: clay, alpha, depth"):
        mi.load_dict({"type": "claygs_clay", "aovs": "alpha,depht"})
    with pytest.raises(Exception, match="near < far"):
        mi.load_dict({"type": "claygs_clay", "near": 5.0, "far": 1.0})
    with pytest.raises(Exception, match="alpha_max"):
        mi.load_dict({"type": "claygs_clay", "alpha_max": 1.5})
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "claygs_clay"},
                          "sensor": perspective_sensor((0, -3, 0), width=8), "r": {"type": "rectangle"}})
    with pytest.raises(Exception) as info:
        mi.render(scene)
    assert any("exactly one <shape type=\"surfels\">, found 0; add one" in m for m in messages(info.value))


def test_shape_bad_input_is_named(variant, tmp_path):
    with pytest.raises(Exception, match=r"surfel file .*missing.ply.* does not exist"):
        mi.load_dict({"type": "surfels", "filename": str(tmp_path / "missing.ply")})
    import trimesh

    trimesh.creation.box().export(tmp_path / "mesh.ply")
    with pytest.raises(Exception, match=r"lacks the 2DGS attributes"):
        mi.load_dict({"type": "surfels", "filename": str(tmp_path / "mesh.ply")})
    with pytest.raises(Exception, match="kappa"):
        mi.load_dict({"type": "surfels", "count": 4, "kappa": -1.0})
    with pytest.raises(Exception, match="either 'filename'"):
        mi.load_dict({"type": "surfels", "filename": "a.ply", "mesh_filename": "b.ply"})
    with pytest.raises(Exception, match="sh_degree=5"):
        mi.load_dict({"type": "surfels", "count": 4, "sh_degree": 5})


def test_traverse_exposes_every_learnable_with_flags(variant):
    scene = surfel_scene(overlapping_surfels(5))
    params = mi.traverse(scene)
    expect = {"centers": (5, 3), "quaternions": (5, 4), "log_scales": (5, 2), "opacity_logits": (5,),
              "sh": (5, 1, 3), "albedo": (5, 3), "metallic": (5,), "roughness": (5,), "clay": (5, 3),
              "ind_sh": (5, 1, 3)}
    for name, shape in expect.items():
        assert tuple(params[f"surfels.{name}"].shape) == shape, name
        flags = params.flags(f"surfels.{name}")
        assert not flags & mi.ParamFlags.NonDifferentiable   # Differentiable is the value 0
        geometric = name in ("centers", "quaternions", "log_scales")
        assert bool(flags & mi.ParamFlags.Discontinuous) == geometric, name
    assert "surfels.vertex_positions" not in params   # the proxy is derived, not learnable


def test_resizing_through_traverse_and_size_mismatch(variant):
    scene = surfel_scene(overlapping_surfels(5), sensors=[perspective_sensor((0, -3, 0.5), width=16)])
    params = mi.traverse(scene)
    bigger = overlapping_surfels(9, seed=7)
    for name, arr in bigger.as_dict().items():
        params[f"surfels.{name}"] = mi.TensorXf(arr)
    params.update()
    shape = [s for s in scene.shapes()][0]
    assert shape.surfel_count() == 9 and shape.face_count() == 18 and shape.vertex_count() == 36
    alpha = np.array(mi.render(scene))[..., 3]
    assert alpha.max() > 0.3
    params["surfels.albedo"] = mi.TensorXf(np.zeros((4, 3), np.float32))
    with pytest.raises(Exception, match=r"'albedo' has shape \[4, 3\], expected \[9, 3\]"):
        params.update()
