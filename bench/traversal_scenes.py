"""The cases of ``bench_traversal.py``: its settings, the two tracers' scenes over the same surfels
(ours and Mitsuba's ``volprim_rf_basic``), and the hits each composites per ray."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


# --------------------------------------------------------------------- config

@dataclass(frozen=True)
class BenchConfig:
    """What to run.

    Attributes:
        counts: primitive counts N.
        resolutions: square image sizes (pixels per side).
        reps: timed repetitions per measurement (the median is reported).
        big_reps: repetitions for cases with N * res^2 >= ``big_work``.
        big_work: threshold on N * pixels above which ``big_reps`` applies.
        variant: Mitsuba variant (an ``*_ad_rgb`` one).
        thickness: third ellipsoid scale relative to the smaller in-plane scale.
        opacity: opacity of every primitive.
        clay: clay / radiance colour (grey) of every primitive.
        aovs: AOVs of ``claygs_clay`` ("" = the clay RGB only, like volprim).
        min_transmittance: early-termination threshold of ``claygs_clay``
            (None: its default, 1e-3; ``volprim_rf_basic`` stops at 1e-2).
        lr: Adam learning rate (small: the scene barely changes over the run).
        volprim_shape: ``ellipsoids`` or ``ellipsoidsmesh``.
        seed: seed of the surfel placement.
        out: stem of the result files in ``bench/results``.
        proxy: our surfels' proxy: ``"auto"`` picks it as the optimiser does for a training
            step (:func:`mi_claygs.shape.cheaper_proxy` of the rays and the surfels), or
            ``"quad"`` / ``"triangle"``.
    """

    counts: tuple[int, ...] = (1000, 10000, 50000)
    resolutions: tuple[int, ...] = (64, 128, 256)
    reps: int = 5
    big_reps: int = 3
    big_work: int = 50000 * 256 * 256
    variant: str = "llvm_ad_rgb"
    thickness: float = 0.2
    opacity: float = 0.9
    clay: float = 0.8
    aovs: str = ""
    min_transmittance: float | None = None
    lr: float = 1e-4
    volprim_shape: str = "ellipsoids"
    seed: int = 0
    out: str = "traversal"
    proxy: str = "auto"


def ours_proxy(cfg: BenchConfig, count: int, res: int) -> str:
    """The proxy our surfels are traced through in a case (``cfg.proxy``; ``auto`` resolved as
    the optimiser resolves it for a training step of ``res``² rays)."""
    from mi_claygs.proxy import cheaper_proxy

    return cheaper_proxy(res * res, count) if cfg.proxy == "auto" else cfg.proxy


# ---------------------------------------------------------------------- scenes

CAMERA_ORIGIN = (0.0, -3.6, 1.2)  # looks at the origin; the unit sphere fills ~45% of the frame


def make_surfels(cfg: BenchConfig, count: int):
    """``count`` surfels tangent to a unit icosphere (opacity, clay from ``cfg``)."""
    import trimesh

    from mi_claygs.surfels import SurfelSet

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    return SurfelSet.on_mesh(mesh, count, seed=cfg.seed, opacities=cfg.opacity, clay=cfg.clay)


def sensor_dict(res: int) -> dict:
    from mi_claygs.scene import perspective_sensor

    return perspective_sensor(CAMERA_ORIGIN, (0, 0, 0), (0, 0, 1), fov=40.0, width=res)


def ours_scene(cfg: BenchConfig, surfels: Any, res: int) -> Any:
    from mi_claygs.scene import surfel_scene

    integrator = {"type": "claygs_clay", "aovs": cfg.aovs}
    if cfg.min_transmittance is not None:
        integrator["min_transmittance"] = cfg.min_transmittance
    import mitsuba as mi

    from mi_claygs.proxy import own_bvh_pays
    from mi_claygs.shape import find_surfels

    scene = surfel_scene(surfels, integrator=integrator, sensors=[sensor_dict(res)])
    shape = find_surfels(scene)
    shape.set_own_bvh(own_bvh_pays())   # as the optimiser traces them
    shape.set_proxy(ours_proxy(cfg, len(surfels), res))
    params = mi.traverse(scene)
    params.set_dirty("surfels.centers")   # the scene's BVH over the chosen proxy
    params.update()
    return scene


def volprim_scene(cfg: BenchConfig, surfels: Any, res: int) -> Any:
    """The surfels as flat ellipsoids for ``volprim_rf_basic``."""
    import mitsuba as mi

    from mi_claygs.parameters import rgb_to_sh_dc

    n = len(surfels)
    s = surfels.scales.astype(np.float64)                                        # [N, 2]
    scales = np.concatenate([s, cfg.thickness * s.min(axis=1, keepdims=True)], axis=1)
    q = surfels.quaternions.astype(np.float64)                                   # [N, 4] (w, x, y, z)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    quats = np.concatenate([q[:, 1:], q[:, :1]], axis=1)                         # Mitsuba: (x, y, z, w)
    sh = rgb_to_sh_dc(surfels.clay)                                              # degree 0: c = SH_C0 * k + 0.5
    prims = {
        "type": cfg.volprim_shape,
        "centers": mi.TensorXf(surfels.centers.astype(np.float32)),
        "scales": mi.TensorXf(scales.astype(np.float32)),
        "quaternions": mi.TensorXf(quats.astype(np.float32)),
        "opacities": mi.TensorXf(surfels.opacities.reshape(n, 1).astype(np.float32)),
        "sh_coeffs": mi.TensorXf(sh.reshape(n, 3).astype(np.float32)),
    }
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "volprim_rf_basic", "srgb_primitives": False},
        "primitives": prims,
        "sensor": sensor_dict(res),
    })


@dataclass
class Method:
    """One integrator under test: its scene, the parameters it optimises, and the
    differentiable render its optimisation steps call (``render(scene, params, spp=, seed=)``):
    ours :func:`mi_claygs.render.differentiable.render`, as the optimiser calls it (its adjoint
    replays the hits of the primal pass), volprim ``mi.render`` (its adjoint re-traces the
    primal pass, as Mitsuba's RB integrators do)."""

    name: str
    scene: Any
    keys: list[str]
    count_hits: Callable[[Any], dict]
    render: Callable[..., Any]


def ours_method(cfg: BenchConfig, surfels: Any, res: int) -> Method:
    keys = [f"surfels.{k}" for k in ("centers", "quaternions", "log_scales", "opacity_logits", "clay")]
    from mi_claygs.render.differentiable import render

    return Method("claygs_clay", ours_scene(cfg, surfels, res), keys, count_hits_ours, render)


def volprim_method(cfg: BenchConfig, surfels: Any, res: int) -> Method:
    keys = [f"primitives.{k}" for k in ("data", "opacities", "sh_coeffs")]
    import mitsuba as mi

    return Method("volprim_rf_basic", volprim_scene(cfg, surfels, res), keys, count_hits_volprim,
                  mi.render)


# ------------------------------------------------------------------- hit counts

def camera_rays(scene: Any, seed: int = 0) -> Any:
    """The rays the scene's integrator would shoot for ``seed`` at 1 spp."""
    integ, sensor = scene.integrator(), scene.sensors()[0]
    sampler, _ = integ.prepare(sensor, seed, 1, integ.aov_names())
    ray, _, _ = integ.sample_rays(scene, sensor, sampler)
    return ray


def _hit_stats(hits: Any, disk: Any = None) -> dict:
    h = np.array(hits, dtype=np.float64)
    out = {"hits": float(h.mean()), "hit_fraction": float((h > 0).mean())}
    if disk is not None:
        out["disk_hits"] = float(np.array(disk, dtype=np.float64).mean())
    return out


def count_hits_ours(scene: Any) -> dict:
    """Hits per ray of ``claygs_clay``.

    ``hits`` counts the surfels the march composites (met inside their
    kappa-sigma disk: the proxy's hits outside it count for nothing);
    ``disk_hits`` the same, counted by the features (a check of the first).
    """
    import drjit as dr
    import mitsuba as mi

    from mi_claygs.render.traversal import march
    from mi_claygs.shape import find_surfels

    with dr.suspend_grad():
        ray = camera_rays(scene)
        n = dr.width(ray)
        lane = dr.arange(mi.UInt32, n)
        disk = dr.zeros(mi.UInt32, n)

        def features(h: Any) -> list:
            dr.scatter_add(disk, mi.UInt32(1), lane, active=h.valid)
            return [mi.Float(1.0)]

        res = march(dr.ADMode.Primal, scene, find_surfels(scene), ray, mi.Bool(True),
                    features, 1, options=scene.integrator().options)
        dr.eval(res.hits, disk)
        return _hit_stats(res.hits, disk)


def count_hits_volprim(scene: Any) -> dict:
    """Hits per ray of ``volprim_rf_basic``: a replica of its primal loop that counts iterations."""
    import drjit as dr
    import mitsuba as mi

    integ = scene.integrator()
    with dr.suspend_grad():
        ray = mi.Ray3f(dr.detach(camera_rays(scene)))

        def body(active, o, beta, depth):
            r = mi.Ray3f(ray)
            r.o = o
            si = scene.ray_intersect(r, coherent=(depth == 0), ray_flags=mi.RayFlags.All, active=active)
            active = active & si.is_valid() & si.shape.is_ellipsoids()
            transmission = integ.eval_transmission(si, r, active)
            beta[active] = beta * transmission
            o[active] = si.p + r.d * 1e-4
            depth[active] = depth + 1
            active &= (beta > 0.01) & (depth < integ.max_depth)
            return active, o, beta, depth

        state = (mi.Bool(True), mi.Point3f(ray.o), mi.Float(1.0), mi.UInt32(0))
        _, _, _, depth = dr.while_loop(state, lambda active, *_: active, body,
                                       label="bench: volprim hit count")
        return _hit_stats(depth)
