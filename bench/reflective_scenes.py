"""The scenes of ``bench_reflective.py``: its settings, the materials (the project's shading
model as a Python BSDF for the path-traced references) and the objects, environment and views."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


#: Base colours (linear RGB): a copper-like metal and an orange-red plastic.
METAL_COLOR = (0.95, 0.64, 0.54)
PLASTIC_COLOR = (0.75, 0.22, 0.08)
#: Dielectric F0 of our model (and of ``principled`` with specular = 0.5).
F0_DIELECTRIC = 0.04
MATERIALS = ("metal", "metal-model", "plastic", "plastic-principled")
#: Materials of each object (the torus: the two main ones).
OBJECT_MATERIALS = {"sphere": MATERIALS, "torus": ("metal", "plastic")}
#: Indirect colour the ind_sh fit starts from.
IND_START = 0.02
#: Blender-like orientation of an equirectangular map in a Z-up world (DESIGN.md).
ENV_ROTATIONS = (((0, 0, 1), 90.0), ((1, 0, 0), 90.0))


# --------------------------------------------------------------------- config

@dataclass(frozen=True)
class BenchConfig:
    """What to run.

    Attributes:
        res: square image size of the test views.
        roughness: perceptual roughnesses r (GGX alpha = r²).
        ref_spp: samples per pixel of the path-traced references.
        claygs_spp: samples per pixel of ``claygs`` (pixel jitter only: it
            antialiases like the reference's box filter).
        max_depth: ``path`` integrator depth (2 = direct light only).
        env_width: width of the studio map (height = width / 2).
        env_scale: radiance scale of the map (0.25: highlights ~2-3, walls ~0.05).
        sphere_surfels, torus_surfels: surfel counts.
        scale_factor: :meth:`SurfelSet.on_mesh` disc size factor (2.5: the
            default 1.5 leaves see-through holes in about 2% of the pixels).
        opacity: surfel opacity.
        fit: run the ``surfels/sh-fit`` mode on the torus.
        fit_views: training views of the ``ind_sh`` fit.
        fit_res, fit_spp: resolution and reference spp of the training views.
        fit_steps: Adam steps (one pass over all training views each).
        fit_lr: Adam learning rate on ``ind_sh``.
        ind_degree: SH degree of ``ind_sh``.
        seed: surfel placement seed.
        out: stem of the result files in ``bench/results``.
    """

    res: int = 96
    roughness: tuple[float, ...] = (0.05, 0.1, 0.25, 0.5)
    ref_spp: int = 2048
    claygs_spp: int = 16
    max_depth: int = 8
    env_width: int = 256
    env_scale: float = 0.25
    sphere_surfels: int = 50000
    torus_surfels: int = 60000
    scale_factor: float = 2.5
    opacity: float = 0.95
    fit: bool = True
    fit_views: int = 3
    fit_res: int = 48
    fit_spp: int = 256
    fit_steps: int = 40
    fit_lr: float = 0.1
    ind_degree: int = 1
    seed: int = 0
    out: str = "reflective"


# ------------------------------------------------------------ model reference

def model_bsdf(base_color: tuple[float, float, float], metallic: float, roughness: float, *,
               energy_conserving: bool = True, schlick_g: bool = True) -> Any:
    """A Mitsuba BSDF that is exactly ``claygs``'s shading model (for path tracing).

    ``f = D G F / (4 cos_i cos_o) + (1 - M) Λ/π · (1 - S(cos_i, r) if energy_conserving)``
    with GGX ``D`` (alpha = r²), Schlick ``F`` (F0 = 0.04 (1 - M) + Λ M), Mitsuba's
    exact separable Smith ``G`` and ``S = F0 A + B`` from the integrator's own DFG
    table (the definition of its diffuse weight, not an approximation under test).
    Samples GGX visible normals or the cosine lobe (probability M + (1 - M)/2 of
    the former) and returns MIS-ready pdfs. Not reciprocal (the 1 - S weight looks
    at the viewer side only), which a path tracer from the camera does not need.
    """
    import drjit as dr
    import mitsuba as mi

    from mi_claygs.shading.ggx import DFG, smith_G

    dfg = DFG()
    f0 = [F0_DIELECTRIC * (1.0 - metallic) + c * metallic for c in base_color]

    class ModelBSDF(mi.BSDF):
        def __init__(self, props: mi.Properties) -> None:
            super().__init__(props)
            self.base = mi.Color3f(*base_color)
            self.f0 = mi.Color3f(*f0)
            self.alpha = max(roughness * roughness, 1e-3)   # like principled's clamp
            self.p_spec = metallic + 0.5 * (1.0 - metallic)
            glossy = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
            diffuse = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            self.m_components = [glossy, diffuse]
            self.m_flags = glossy | diffuse

        def _distr(self) -> mi.MicrofacetDistribution:
            return mi.MicrofacetDistribution(mi.MicrofacetType.GGX, self.alpha, True)

        def _eval_pdf(self, si: mi.SurfaceInteraction3f, wo: mi.Vector3f, active: mi.Bool):
            ci, co = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
            active = mi.Bool(active) & (ci > 0) & (co > 0)
            h = dr.normalize(si.wi + wo)
            distr = self._distr()
            w = dr.power(dr.clip(1.0 - dr.dot(si.wi, h), 0.0, 1.0), 5)
            if schlick_g:
                G = smith_G(ci, co, roughness)
            else:
                G = distr.G(si.wi, wo, h)
            spec = (self.f0 + (1.0 - self.f0) * w) * distr.eval(h) * G / (4.0 * ci)
            kd = mi.Color3f(1.0 - metallic)
            if energy_conserving:
                A, B = dfg.eval(dr.clip(ci, 1e-4, 1.0), mi.Float(roughness))
                kd = kd * (1.0 - (self.f0 * A + B))
            value = dr.select(active, spec + self.base * kd * dr.inv_pi * co, 0.0)
            pdf_spec = distr.pdf(si.wi, h) / (4.0 * dr.abs(dr.dot(wo, h)))
            pdf = self.p_spec * pdf_spec + (1.0 - self.p_spec) * co * dr.inv_pi
            return value, dr.select(active, pdf, 0.0)

        def eval(self, ctx, si, wo, active=True):
            return self._eval_pdf(si, wo, active)[0]

        def pdf(self, ctx, si, wo, active=True):
            return self._eval_pdf(si, wo, active)[1]

        def eval_pdf(self, ctx, si, wo, active=True):
            return self._eval_pdf(si, wo, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            use_spec = sample1 < self.p_spec
            m, _ = self._distr().sample(si.wi, sample2)
            wo = dr.select(use_spec, mi.reflect(si.wi, m), mi.warp.square_to_cosine_hemisphere(sample2))
            value, pdf = self._eval_pdf(si, wo, active)
            bs = mi.BSDFSample3f()
            bs.wo, bs.pdf, bs.eta = wo, pdf, mi.Float(1.0)
            bs.sampled_component = dr.select(use_spec, mi.UInt32(0), mi.UInt32(1))
            bs.sampled_type = dr.select(use_spec, mi.UInt32(+mi.BSDFFlags.GlossyReflection),
                                        mi.UInt32(+mi.BSDFFlags.DiffuseReflection))
            return bs, dr.select(pdf > 0, value / dr.maximum(pdf, 1e-20), 0.0)

        def traverse(self, cb) -> None:
            pass

        def to_string(self) -> str:
            return f"ModelBSDF[base={base_color}, metallic={metallic}, roughness={roughness}]"

    return ModelBSDF(mi.Properties())


def reference_bsdf(material: str, roughness: float) -> Any:
    """The path tracer's BSDF for ``material`` (see the module docstring)."""
    if material == "metal":
        return {"type": "principled", "base_color": {"type": "rgb", "value": list(METAL_COLOR)},
                "metallic": 1.0, "roughness": roughness}
    if material == "metal-model":
        return model_bsdf(METAL_COLOR, 1.0, roughness)
    if material == "plastic":
        return model_bsdf(PLASTIC_COLOR, 0.0, roughness, energy_conserving=True)
    if material == "plastic-principled":
        return {"type": "principled", "base_color": {"type": "rgb", "value": list(PLASTIC_COLOR)},
                "metallic": 0.0, "specular": 0.5, "roughness": roughness}
    raise ValueError(f"reference_bsdf(): unknown material {material!r}; use one of {MATERIALS}")


def surfel_material(material: str) -> tuple[tuple[float, float, float], float, bool]:
    """(albedo, metallic, energy_conserving) of ``claygs`` for ``material``."""
    if material.startswith("metal"):
        return METAL_COLOR, 1.0, True
    return PLASTIC_COLOR, 0.0, material == "plastic"


# ---------------------------------------------------------------------- scenes

@dataclass
class ObjectSetup:
    """One object: its reference shape dict, trimesh mesh, surfels and test camera."""

    name: str
    shape: dict                        # reference shape dict (without bsdf)
    mesh: Any                          # trimesh.Trimesh (surfels are sampled on it)
    camera: tuple[float, float, float]
    surfels: Any = None                # SurfelSet
    fit_cameras: list = field(default_factory=list)


def environment(cfg: BenchConfig) -> dict:
    """The one ``envmap`` dict both renderers use."""
    import mitsuba as mi

    from mi_claygs.synth.environments import studio_map

    to_world = mi.ScalarTransform4f()
    for axis, angle in ENV_ROTATIONS:
        to_world = to_world.rotate(list(axis), angle)
    return {"type": "envmap", "bitmap": mi.Bitmap(studio_map(cfg.env_width)), "scale": cfg.env_scale,
            "to_world": to_world}


def objects(cfg: BenchConfig, tmp: Path) -> list[ObjectSetup]:
    import trimesh

    from mi_claygs.surfels import SurfelSet

    sphere = trimesh.creation.icosphere(subdivisions=6)
    torus = trimesh.creation.torus(major_radius=0.7, minor_radius=0.3, major_sections=192, minor_sections=96)
    ply = tmp / "torus.ply"
    ply.write_bytes(trimesh.exchange.ply.export_ply(torus, vertex_normal=True))
    out = [ObjectSetup("sphere", {"type": "sphere"}, sphere, (0.0, -3.5, 0.5)),
           ObjectSetup("torus", {"type": "ply", "filename": str(ply)}, torus, (0.0, -2.6, 1.6))]
    counts = {"sphere": cfg.sphere_surfels, "torus": cfg.torus_surfels}
    for o in out:
        o.surfels = SurfelSet.on_mesh(o.mesh, counts[o.name], seed=cfg.seed, opacities=cfg.opacity,
                                      scale_factor=cfg.scale_factor, ind_degree=cfg.ind_degree)
    # Training views of the ind_sh fit: same distance and height, azimuths 25-50
    # degrees to either side of the test view (never the test view itself).
    torus_setup = out[1]
    x, y, z = torus_setup.camera
    dist, az0 = float(np.hypot(x, y)), float(np.degrees(np.arctan2(y, x)))
    for k in range(cfg.fit_views):
        a = np.radians(az0 + (-1) ** k * (25.0 + 25.0 * k / max(cfg.fit_views - 1, 1)))
        torus_setup.fit_cameras.append((dist * np.cos(a), dist * np.sin(a), z))
    return out


def sensor(camera, res: int) -> dict:
    from mi_claygs.scene import perspective_sensor

    return perspective_sensor(camera, fov=40, width=res)


def render_reference(cfg: BenchConfig, o: ObjectSetup, env: dict, material: str, roughness: float,
                     camera, res: int, spp: int, seed: int) -> np.ndarray:
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "env": env, "sensor": sensor(camera, res),
                          "integrator": {"type": "path", "max_depth": cfg.max_depth, "hide_emitters": True},
                          "object": {**o.shape, "bsdf": reference_bsdf(material, roughness)}})
    return np.array(mi.render(scene, spp=spp, seed=seed), np.float32)[..., :3]


def coverage_and_occlusion(o: ObjectSetup, camera, res: int, sub: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel: the fraction of ``sub``² stratified rays hitting the exact surface,
    and whether the pixel-centre mirror ray (about the exact normal) hits it again."""
    import drjit as dr
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "sensor": sensor(camera, res), "object": o.shape})
    cam = scene.sensors()[0]
    ys, xs = np.mgrid[0:res, 0:res]
    oy, ox = np.mgrid[0:sub, 0:sub]
    fx = (xs[..., None, None] + (ox + 0.5) / sub).ravel() / res
    fy = (ys[..., None, None] + (oy + 0.5) / sub).ravel() / res
    ray, _ = cam.sample_ray(0.0, 0.5, mi.Point2f(fx, fy), mi.Point2f(0.5))
    hit = np.array(scene.ray_test(ray)).reshape(res, res, sub * sub)
    cover = hit.mean(-1)
    pos = mi.Point2f(((xs + 0.5) / res).ravel(), ((ys + 0.5) / res).ravel())
    ray, _ = cam.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    n = si.sh_frame.n
    d = ray.d - 2.0 * dr.dot(ray.d, n) * n
    refl = si.spawn_ray(d)
    occl = np.array(scene.ray_test(refl, si.is_valid())).reshape(res, res)
    return cover, occl
