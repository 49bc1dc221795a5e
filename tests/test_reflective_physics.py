"""``claygs`` against physics: a path-traced metal sphere, and a small inverse problem.

The full comparison (sphere and torus, metal and plastic, four roughnesses,
visibility and indirect modes) is ``bench/bench_reflective.py``; these are its
fast guards.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_claygs.imageio import linear_to_srgb
from mi_claygs.metrics import psnr
from mi_claygs.scene import perspective_sensor, surfel_scene
from mi_claygs.surfels import SurfelSet

from gradcheck import lobe_env

#: Disc size of SurfelSet.on_mesh: at the default 1.5, ~2% of the pixels see
#: through holes between randomly placed surfels (to the back of the sphere).
SCALE_FACTOR = 2.5


def studio_env(width: int = 128, scale: float = 0.25) -> dict:
    """The project's studio map in a Z-up world (Blender orientation, DESIGN.md)."""
    from mi_claygs.synth.environments import studio_map

    to_world = mi.ScalarTransform4f().rotate([0, 0, 1], 90).rotate([1, 0, 0], 90)
    return {"type": "envmap", "bitmap": mi.Bitmap(studio_map(width)), "scale": scale, "to_world": to_world}


def covered_pixels(scene: mi.Scene, sub: int = 4) -> np.ndarray:
    """[H, W] bool: every one of ``sub``² stratified sub-pixel rays hits a shape."""
    sensor = scene.sensors()[0]
    w, h = sensor.film().size()
    ys, xs = np.mgrid[0:h, 0:w]
    oy, ox = np.mgrid[0:sub, 0:sub]
    fx = (xs[..., None, None] + (ox + 0.5) / sub).ravel() / w
    fy = (ys[..., None, None] + (oy + 0.5) / sub).ravel() / h
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(fx, fy), mi.Point2f(0.5))
    return np.array(scene.ray_test(ray)).reshape(h, w, sub * sub).all(-1)


def test_metal_sphere_matches_the_path_tracer(variant):
    """A rough metal sphere: claygs on surfels vs Mitsuba's ``path`` on the exact sphere.

    Reference: ``principled`` with metallic 1 -- GGX with alpha = r², Schlick
    Fresnel with F0 = base colour: our specular model up to the masking term
    (exact Smith vs Schlick-GGX). What remains is the split-sum error (measured
    28-33 dB on the benchmark's sphere, see bench/README.md) and the surfels'
    normals. Same ``envmap`` dict for both; PSNR of sRGB(clip(L, 0, 1)) over the
    fully covered pixels.
    """
    import trimesh

    color, rough, res = [0.95, 0.64, 0.54], 0.25, 32
    env = studio_env()
    sensor = perspective_sensor((0, -3.5, 0.5), fov=40, width=res)
    bsdf = {"type": "principled", "base_color": {"type": "rgb", "value": color},
            "metallic": 1.0, "roughness": rough}
    ref_scene = mi.load_dict({"type": "scene", "env": env, "sensor": sensor,
                              "integrator": {"type": "path", "max_depth": 4, "hide_emitters": True},
                              "sphere": {"type": "sphere", "bsdf": bsdf}})
    ref = np.array(mi.render(ref_scene, spp=1024, seed=0))[..., :3]
    ref2 = np.array(mi.render(ref_scene, spp=1024, seed=1))[..., :3]
    mask = covered_pixels(ref_scene)

    s = SurfelSet.on_mesh(trimesh.creation.icosphere(subdivisions=5), 20000, opacities=0.95,
                          scale_factor=SCALE_FACTOR, albedo=color, metallic=1.0, roughness=rough)
    sensor16 = perspective_sensor((0, -3.5, 0.5), fov=40, width=res, spp=16)
    scene = surfel_scene(s, integrator={"type": "claygs", "visibility": "off", "indirect": "off"},
                         sensors=[sensor16], extra={"env": env})
    img = np.array(mi.render(scene, seed=0))[..., :3]

    got = psnr(linear_to_srgb(img), linear_to_srgb(ref), mask)
    floor = psnr(linear_to_srgb(ref2), linear_to_srgb(ref), mask)
    ratio = img[mask].mean() / ref[mask].mean()
    print(f"\nmetal sphere r={rough}, {res}²: claygs vs path {got:.2f} dB over {int(mask.sum())} pixels "
          f"(reference noise: {floor:.1f} dB between two seeds); mean brightness ratio {ratio:.3f}")
    assert mask.sum() > 300
    assert floor > got + 5.0   # the reference is not what limits the score
    assert got >= 29.0, got   # measured 30.7 dB (llvm, 2 cores)
    # Exact Smith masking is brighter than Schlick-GGX (k = alpha/2): claygs is ~5% darker here.
    assert 0.9 < ratio < 1.0


# ----------------------------------------------------------------- inverse

def lobes_env(h: int = 8, w: int = 16, seed: int = 3) -> np.ndarray:
    """A coarse HDR map [h, w, 3]: dim ambient plus four broad coloured lobes."""
    return lobe_env(h, w, seed=seed, ambient=0.1, strength=(0.5, 3.0), sharpness=6.0,
                    theta_rows="mitsuba")


def test_inverse_recovers_metallic_and_roughness(variant):
    """Geometry fixed; metallic, roughness, albedo and the environment fitted jointly.

    Target: a uniform metal (metallic 0.9, roughness 0.3, albedo (0.9, 0.6, 0.3))
    under an 8x16 map, 4 views of 20x12 px (one ``batch`` film). Start: metallic
    0.5, roughness 0.6, albedo 0.5, a constant map of 0.5.

    Two things make the problem well posed (both measured):

    * *A light probe.* In the split sum an unknown map absorbs roughness: the map
      blurred by the GGX lobe, seen with r = 0, renders the same image (up to
      the DFG term), and the fit slides there (r -> 0.00). A chrome sphere of
      known material (metallic 1, roughness 0.05) beside the object pins the map,
      as a light probe does in practice. Its surfels keep their material.
    * *Shared material parameters.* The target is uniform, and 4 small views do
      not determine 5 material values per surfel: per-surfel parameters reached
      the same loss with a blended metallic 0.63 and roughness 0.47. So the
      object's surfels share one albedo, metallic and roughness (broadcast by a
      differentiable gather: the optimiser sees 5 numbers); the alpha-weighted
      mean over the surfels seen is then that value.

    The first 20 steps fit only the map and albedo (with the map still constant
    the DFG term alone pulls roughness to 0, a local minimum). Loss and
    gradient use the same rays (``render`` / ``render_backward`` with one seed):
    ``mi.render`` deliberately decorrelates the adjoint's rays, which at one
    sample per pixel biases a deterministic fit towards a different image.
    """
    import trimesh

    truth = {"albedo": (0.9, 0.6, 0.3), "metallic": 0.9, "roughness": 0.3}
    ico = trimesh.creation.icosphere(subdivisions=4)
    obj = SurfelSet.on_mesh(ico, 800, opacities=0.95, scale_factor=SCALE_FACTOR, seed=0, **truth)
    probe_mesh = ico.copy()
    probe_mesh.apply_scale(0.8)
    probe_mesh.apply_translation((-2.1, 0.0, 0.0))
    probe = SurfelSet.on_mesh(probe_mesh, 512, opacities=0.95, scale_factor=SCALE_FACTOR, seed=1,
                              albedo=0.95, metallic=1.0, roughness=0.05)
    a, b = obj.as_dict(), probe.as_dict()
    surfels = SurfelSet(**{k: np.concatenate([a[k], b[k]]) for k in a})
    n, n_obj = len(surfels), len(obj)

    w, h, centre = 20, 12, np.array([-1.05, 0.0, 0.0])
    views = [(-90, 0.15), (-55, 0.45), (-125, -0.1), (-90, -0.5)]   # (azimuth deg, elevation rad)
    subs = {}
    for i, (az, el) in enumerate(views):
        eye = centre + 4.8 * np.array([np.cos(np.radians(az)) * np.cos(el),
                                       np.sin(np.radians(az)) * np.cos(el), np.sin(el)])
        s = perspective_sensor(eye, centre, fov=42, width=w, height=h)
        subs[f"view{i}"] = {k: v for k, v in s.items() if k not in ("film", "sampler")}
    batch = {"type": "batch", **subs, "sampler": {"type": "independent", "sample_count": 1},
             "film": {"type": "hdrfilm", "width": w * len(views), "height": h,
                      "rfilter": {"type": "box"}, "pixel_format": "rgb"}}
    env = lobes_env()
    scene = surfel_scene(surfels, sensors=[batch], extra={"env": {"type": "envmap", "bitmap": mi.Bitmap(env)}},
                         integrator={"type": "claygs", "visibility": "off", "indirect": "off"})
    integ = scene.integrator()
    seed = 1
    with dr.suspend_grad():
        target = np.array(integ.render(scene, 0, seed=seed, spp=1))

    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.03)
    # Fresh AD leaves (opt[k] = ... registers a copy).
    opt["albedo"] = mi.Float([0.5, 0.5, 0.5])
    opt["metallic"] = mi.Float(0.5)
    opt["roughness"] = mi.Float(0.6)
    opt["env.data"] = mi.TensorXf(np.full(tuple(params["env.data"].shape), 0.5, np.float32))
    lr = {"albedo": 0.03, "metallic": 0.03, "roughness": 0.03, "env.data": 0.1}
    is_probe = mi.Bool(np.arange(n) >= n_obj)
    is_probe3 = mi.Bool(np.repeat(np.arange(n) >= n_obj, 3))
    probe_values = {k: mi.Float(np.asarray(getattr(surfels, k), np.float32).ravel())
                    for k in ("albedo", "metallic", "roughness")}

    def push() -> None:
        """Broadcast the shared values to the object's surfels, then params.update(opt)."""
        zero, rgb = dr.zeros(mi.UInt32, n), dr.arange(mi.UInt32, 3 * n) % 3
        for k in ("metallic", "roughness"):
            v = dr.select(is_probe, probe_values[k], dr.gather(mi.Float, opt[k], zero))
            params[f"surfels.{k}"] = mi.TensorXf(v, (n,))
        v = dr.select(is_probe3, probe_values["albedo"], dr.gather(mi.Float, opt["albedo"], rgb))
        params["surfels.albedo"] = mi.TensorXf(v, (n, 3))
        params.update(opt)   # env.data

    push()
    iters, warmup, losses = 150, 20, []
    for it in range(iters):
        decay = 0.3 ** (it / iters)
        opt.set_learning_rate({k: (0.0 if it < warmup and k in ("metallic", "roughness") else v) * decay
                               for k, v in lr.items()})
        with dr.suspend_grad():
            img = np.array(integ.render(scene, 0, seed=seed, spp=1))
        diff = img - target
        losses.append(float(np.mean(diff ** 2)))
        integ.render_backward(scene, params, mi.TensorXf((2.0 * diff / diff.size).astype(np.float32)),
                              0, seed=seed, spp=1)
        dr.sync_thread()   # DESIGN.md, "Races"
        opt.step()
        for k in ("albedo", "metallic", "roughness"):
            opt[k] = dr.clip(opt[k], 0.0, 1.0)
        opt["env.data"] = dr.maximum(opt["env.data"], 0.0)
        push()

    metallic = float(opt["metallic"][0])
    rough = float(opt["roughness"][0])
    albedo = np.array(opt["albedo"])
    drop = losses[0] / losses[-1]
    print(f"\ninverse: metallic {metallic:.3f} (truth 0.9), roughness {rough:.3f} (0.3), "
          f"albedo {np.round(albedo, 3).tolist()} ((0.9, 0.6, 0.3)); loss {losses[0]:.2e} -> "
          f"{losses[-1]:.2e} ({drop:.0f}x)")
    assert drop >= 10.0
    assert abs(rough - truth["roughness"]) < 0.08
    # Measured 0.76: the map's free irradiance takes part of the 10% diffuse share.
    assert abs(metallic - truth["metallic"]) < 0.2
