"""The ``claygs`` integrator: the reflective branch (Reflective Gaussian Splatting on Mitsuba).

Per camera ray the shared traversal (:func:`~mi_claygs.render.traversal.march`) blends the
G-buffer B = [albedo, metallic, roughness, normal, alpha, depth] (and, in ``sh`` indirect mode,
the surfels' indirect SH colours at their own reflected directions); one secondary ray per
sample from the surface point at the median depth gives the visibility chi of the environment
(and the traced indirect light). Shading is deferred per pixel, at the smooth normal
N_s = normalize((1 - lam) sg(N) + lam N) (lam = ``smooth_normal``), premultiplied over black:
the split-sum GGX under the scene's environment (:mod:`mi_claygs.shading.splitsum`) or, with
``clay_reflectance`` > 0, shaded clay (:mod:`mi_claygs.render.clay_shading`, its options
:mod:`mi_claygs.render.clay_options`). This module reads the properties, traces the rays (their
layouts: :mod:`mi_claygs.render.gbuffer`) and assembles the outputs.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

import drjit as dr
import mitsuba as mi

from ..shading.deferred import blended_surface
from ..geometry.raycast import as_mitsuba_mesh
from ..shading.envlight import EnvironmentLight, check_texels
from ..shading.ggx import DFG
from ..shading.splitsum import shade_split_sum
from ..shape import bounding_radius, find_surfels
from ..variants import per_variant
from .base import backward_outputs, integrator_base, leaves, read_march_options
from .clay_options import property_name, read_clay_options
from .clay_shading import CLAY_LIGHT_SHAPE, ClayShading, shadow_ray
from .features import distortion, read_depth_planes
from .reflective_doc import REFLECTIVE_DOC
from .gbuffer import gbuffer_features, reflected_features, reflected_ray, surface_point
from .transfer import shadow_features
from .traversal import MarchOptions, MarchResult, march
from ..properties import prop


#: Extra AOV name -> film channel names.
AOV_CHANNELS: dict[str, tuple[str, ...]] = {
    "diffuse": ("diffuse.R", "diffuse.G", "diffuse.B"),
    "specular": ("specular.R", "specular.G", "specular.B"),
    "visibility": ("visibility",),
    "indirect": ("indirect.R", "indirect.G", "indirect.B"),
    "albedo": ("albedo.R", "albedo.G", "albedo.B"),
    "metallic": ("metallic",),
    "roughness": ("roughness",),
    "normal": ("normal.X", "normal.Y", "normal.Z"),
    "alpha": ("alpha",),
    "depth": ("depth",),
    "median_depth": ("median_depth",),
    "distortion": ("distortion",),
}

#: Where a reflected ray's hard visibility is decided (chi = 0): 1/2 less a margin for rounding.
HARD_VISIBILITY_STOP = 0.5 * (1.0 - 1e-3)

_CHOICES = {"indirect": ("sh", "traced", "off"), "visibility": ("surfels", "mesh", "off")}


def _choice(props: mi.Properties, name: str, default: str) -> str:
    value = prop(props, "claygs", name, str, default)
    if value not in _CHOICES[name]:
        raise ValueError(f"claygs: {name}={value!r} is not one of {', '.join(_CHOICES[name])}")
    return value


@per_variant
def reflective_integrator_class() -> type:
    """The ``claygs`` integrator class for the active variant."""

    class ReflectiveIntegrator(integrator_base()):
        __doc__ = REFLECTIVE_DOC

        def __init__(self, props: mi.Properties) -> None:
            super().__init__(props)
            names = [a.strip() for a in prop(props, "claygs", "aovs", str, "").split(",") if a.strip()]
            for a in names:
                if a not in AOV_CHANNELS:
                    raise ValueError(f"claygs: unknown AOV {a!r}; known AOVs: {', '.join(AOV_CHANNELS)}")
            self.names = names
            self.channels = [c for n in names for c in AOV_CHANNELS[n]]
            self.indirect = _choice(props, "indirect", "sh")
            self.visibility = _choice(props, "visibility", "surfels")
            self.visibility_soft = prop(props, "claygs", "visibility_soft", bool, False)
            self.smooth_normal = prop(props, "claygs", "smooth_normal", float, 1.0)
            if not 0.0 <= self.smooth_normal <= 1.0:
                raise ValueError(f"claygs: smooth_normal={self.smooth_normal} must lie in [0, 1]")
            clay = read_clay_options(props)
            # The clay options, also as attributes named as the properties (clay_shading, ...).
            for option in fields(clay):
                setattr(self, property_name(option.name), getattr(clay, option.name))
            self.clay = ClayShading(clay)
            self._transfer: Any = None   # clay_transfer's P, for _transfer_count surfels
            self._transfer_count = -1
            self.energy_conserving = prop(props, "claygs", "energy_conserving", bool, True)
            self.env_levels = prop(props, "claygs", "env_levels", int, 8)
            if self.env_levels < 2:
                raise ValueError(f"claygs: env_levels={self.env_levels} must be >= 2")
            self.ray_offset = prop(props, "claygs", "ray_offset", float, None)
            if self.ray_offset is not None and not self.ray_offset >= 0:
                raise ValueError(f"claygs: ray_offset={self.ray_offset} must be >= 0")
            # The median depth places the reflected rays' origins: the expected depth is
            # pulled inside the object where the front surface is not fully opaque.
            self.options = read_march_options(props, "claygs", median=True)
            self.secondary_options = MarchOptions(
                max_hits=min(self.options.max_hits, 64), min_transmittance=self.options.min_transmittance,
                alpha_max=self.options.alpha_max)
            planes = read_depth_planes(props, "claygs")
            # lam of N_smooth as seen by the per-hit features of forward-shaded clay (set per render).
            self._lam: Any = None
            self.gbuffer = gbuffer_features(
                self.indirect, planes if "distortion" in names else None,
                material=not clay.enabled, clay=self.clay, lam=lambda: self._lam,
                transfer=lambda: self._transfer)
            # Features of the one secondary ray per sample: the shadow ray of the shaded clay
            # (clay_shadows) or the reflected ray (visibility, traced indirect light).
            self.secondary = shadow_features() if self.clay_shadows else reflected_features(self.indirect)
            self.dfg = DFG()
            #: Check the environment's texels for NaN/inf before each render (a host sync): the
            #: optimiser turns it off inside its iterations, whose loss is checked instead.
            self.validate_texels = True
            self._light: Any = None
            self._light_key: Any = None
            self._mesh_scene: Any = None
            if "visibility_mesh" in props:
                self.set_visibility_mesh(prop(props, "claygs", "visibility_mesh", str))
            elif self.visibility == "mesh":
                raise ValueError('claygs: visibility="mesh" needs a visibility_mesh (a mesh file), '
                                 "or call set_visibility_mesh() before rendering")

        # ----------------------------------------------------------- set-up

        def aov_names(self) -> list[str]:
            return list(self.channels)

        def traverse(self, cb: Any) -> None:
            if self.clay_light == "sh":
                cb.put("clay_light_sh", self.clay.light_sh, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys: list[str] = []) -> None:
            if self.clay_light == "sh":
                shape = tuple(getattr(self.clay.light_sh, "shape", ()))
                if shape != CLAY_LIGHT_SHAPE:
                    raise ValueError(f"claygs: clay_light_sh has shape {shape}; expected {CLAY_LIGHT_SHAPE} "
                                     f"(degree-2 SH coefficients x RGB)")

        def clay_irradiance(self, light: Any, n: Any) -> Any:
            """E/pi at unit normals ``n``: the shaded clay's light (see ``clay_light``)."""
            return self.clay.irradiance(light, n)

        def update_clay_transfer(self, scene: mi.Scene, seed: int = 0) -> None:
            """Recomputes the shadowing and bounce of ``clay_transfer`` for the surfels' current
            geometry (``sample`` does so by itself when the surfel count changed)."""
            shape = find_surfels(scene)
            self._transfer = self.clay.transfer(scene, shape, options=self.secondary_options, seed=seed)
            self._transfer_count = shape.surfel_count()

        def clay_transfer_state(self) -> Any:
            """The current ``clay_transfer`` P (flat [N, 2, 9] Float) or ``None`` before the first
            refresh: what a checkpoint saves to continue bit for bit."""
            return self._transfer

        def set_clay_transfer_state(self, transfer: Any, count: int) -> None:
            """Restores a saved ``clay_transfer`` P, computed for ``count`` surfels (recomputing it
            would not continue bit for bit: it belongs to the geometry of its last refresh)."""
            self._transfer, self._transfer_count = mi.Float(transfer), int(count)

        def set_visibility_mesh(self, mesh: Any) -> None:
            """Uses ``mesh`` (a Mitsuba mesh, a trimesh mesh or a file) for ``visibility="mesh"``."""
            self._mesh_scene = mi.load_dict({"type": "scene", "mesh": as_mitsuba_mesh(
                mesh, "claygs: visibility_mesh", name="visibility_mesh")})

        def environment(self, scene: mi.Scene) -> Any:
            """The prefiltered environment of ``scene`` (rebuilt from its current texels)."""
            emitter = scene.environment()
            if emitter is None:
                raise ValueError('claygs: the scene has no environment emitter; add <emitter type="envmap"> '
                                 '(with an HDR file) or <emitter type="constant">')
            params = mi.traverse(emitter)
            key = (id(emitter), tuple(params["data"].shape) if "data" in params else None)
            if self._light is None or self._light_key != key:
                with dr.suspend_grad():   # set-up only: the texels are loaded below
                    self._light = EnvironmentLight.from_emitter(emitter, levels=self.env_levels)
                self._light_key = key
            if "data" in params:
                data = params["data"]
                if self.validate_texels:
                    check_texels(data)
                self._light.update(data)
            return self._light

        def _reflected_options(self) -> MarchOptions:
            """The reflected rays' traversal options: hard visibility (chi = [T > 1/2], no traced
            light) is decided once T is below 1/2 (less a margin for rounding): the ray stops."""
            o = self.secondary_options
            if self.visibility == "surfels" and not self.visibility_soft and self.indirect != "traced":
                return replace(o, min_transmittance=max(o.min_transmittance, HARD_VISIBILITY_STOP))
            return o

        def _offset(self, shape: Any) -> float:
            """Origin offset of the secondary rays: ``ray_offset``, or 1% of the bounding radius."""
            return self.ray_offset if self.ray_offset is not None else 0.01 * bounding_radius(shape)

        # -------------------------------------------------------- rendering

        def _shade(self, light: Any, blend: list, refl: list | None, ray: mi.Ray3f,
                   median: Any = None):
            """Shading of the blended G-buffer (differentiable in ``blend``, ``refl``, the light
            and ``median``, the median depth that the ``median_depth`` AOV reports)."""
            f = self.gbuffer
            surface = blended_surface(f, blend, ray.d, self._lam)
            alpha, inv, covered = surface.alpha, surface.inv, surface.covered
            if self.clay_reflectance > 0.0:
                s = self.clay.shade(light, f, blend, surface, self.secondary, refl)
            else:
                s = shade_split_sum(light, self.dfg, f, blend, surface, self.secondary, refl,
                                    indirect=self.indirect, visibility=self.visibility,
                                    visibility_soft=self.visibility_soft,
                                    energy_conserving=self.energy_conserving)
            L = dr.select(covered, (s.diffuse + s.specular) * alpha, 0.0)
            diff = dr.select(covered, s.diffuse, 0.0)
            spec = dr.select(covered, s.specular, 0.0)
            (bt,) = f.slice(blend, "t")
            out = {"diffuse": diff * alpha, "specular": spec * alpha, "visibility": s.visibility,
                   "indirect": s.indirect, "albedo": s.albedo * alpha, "metallic": s.metallic * alpha,
                   "roughness": s.roughness * alpha, "normal": surface.n, "alpha": alpha,
                   "depth": dr.select(alpha > 1e-4, bt * inv, 0.0), "median_depth": median}
            if "distortion" in self.names:
                out["distortion"] = distortion(f, blend)
            aovs: list = []
            for name in self.names:
                value = out[name]
                aovs.extend([value] if len(AOV_CHANNELS[name]) == 1 else [value[0], value[1], value[2]])
            return L, aovs

        # The split of ``sample`` that :mod:`mi_claygs.render.fused` shares one march with.

        def primary(self, scene: mi.Scene) -> tuple[Any, Any, MarchOptions]:
            """Per-render set-up; (the surfels shape, the camera rays' features, their options)."""
            shape = find_surfels(scene)
            # An opaque value: the optimiser changes lambda every iteration without recompiling.
            self._lam = dr.opaque(mi.Float, self.smooth_normal)
            if self.clay_transfer and self._transfer_count != shape.surfel_count():
                self.update_clay_transfer(scene)
            return shape, self.gbuffer, self.options

        def finish_primal(self, scene: mi.Scene, shape: Any, sampler: mi.Sampler, ray: mi.Ray3f,
                          active: mi.Bool, res: MarchResult):
            """The secondary rays and the shading of the camera rays' march ``res``: (L, valid,
            aovs, state)."""
            g, r = self.gbuffer, self.secondary
            offset = dr.opaque(mi.Float, self._offset(shape))   # changes with the bbox: no recompiles
            refl = None
            if self.clay_shadows:   # not differentiated: the backward pass reuses it
                sample = sampler.next_2d(active)
                x, n, sactive = surface_point(g, res, ray, offset)
                refl = march(dr.ADMode.Primal, scene, shape, shadow_ray(x, n, sample), active & sactive,
                             r, r.count, options=self.secondary_options)
            elif self.visibility != "off" or self.indirect == "traced":
                rray, ractive = reflected_ray(g, res, ray, offset)
                if self.visibility == "mesh":
                    hit = self._mesh_scene.ray_test(rray, active & ractive)
                    occ = dr.select(hit, 1.0, 0.0)
                    refl = MarchResult(blend=[occ], transmittance=1.0 - occ, hits=mi.UInt32(0))
                    if self.indirect == "traced":
                        ind = march(dr.ADMode.Primal, scene, shape, rray, active & ractive, r, r.count,
                                    options=self.secondary_options)
                        refl = MarchResult(blend=[occ] + ind.blend[1:], transmittance=1.0 - occ,
                                           hits=ind.hits)
                else:
                    refl = march(dr.ADMode.Primal, scene, shape, rray, active & ractive, r, r.count,
                                 options=self._reflected_options())
            L, aovs = self._shade(self.environment(scene), res.blend,
                                  refl.blend if refl is not None else None, ray, res.median_t)
            return L, res.transmittance < 1.0, aovs, (res, refl)

        def adjoint_seeds(self, scene: mi.Scene, ray: mi.Ray3f, state: Any, δL: Any, δaovs: Any):
            """The adjoints of the camera rays' blend and median depth, and the reflected rays'."""
            res, refl = state
            with dr.resume_grad():
                *blend, med = leaves(list(res.blend) + [res.median_t])
                rblend = leaves(list(refl.blend)) if refl is not None else None
                L, aovs = self._shade(self.environment(scene), blend, rblend, ray, med)
                backward_outputs(δL, L, δaovs, aovs)
                grad_refl = [dr.grad(b) for b in rblend] if rblend is not None else None
                # Only the AOV reaches the median depth's adjoint: the reflected rays leave
                # from it, but their origins are not differentiated.
                grad_med = dr.grad(med) if "median_depth" in self.names else None
                return [dr.grad(b) for b in blend], grad_med, grad_refl

        def finish_adjoint(self, scene: mi.Scene, shape: Any, ray: mi.Ray3f, active: mi.Bool,
                           state: Any, grad_refl: Any) -> None:
            """The reflected rays' adjoint, where their blend is differentiated."""
            res, refl = state
            if refl is None or self.clay_shadows or not (
                    self.indirect == "traced" or (self.visibility == "surfels" and self.visibility_soft)):
                return
            offset = dr.opaque(mi.Float, self._offset(shape))
            rray, ractive = reflected_ray(self.gbuffer, res, ray, offset)
            if self.visibility != "surfels":
                grad_refl = [mi.Float(0.0)] + grad_refl[1:]   # mesh / no visibility: no occlusion grads
            march(dr.ADMode.Backward, scene, shape, rray, active & ractive, self.secondary,
                  self.secondary.count, options=self.secondary_options, primal=refl, grad_blend=grad_refl)

        def sample(self, mode: dr.ADMode, scene: mi.Scene, sampler: mi.Sampler, ray: mi.Ray3f,
                   δL: Any = None, δaovs: Any = None, state_in: Any = None,
                   active: mi.Bool = True, **kwargs: Any):
            shape, g, options = self.primary(scene)
            active = mi.Bool(active)
            if mode == dr.ADMode.Primal:
                res = march(mode, scene, shape, ray, active, g, g.count, options=options)
                return self.finish_primal(scene, shape, sampler, ray, active, res)
            if mode != dr.ADMode.Backward:
                raise NotImplementedError("claygs: forward-mode derivatives are not implemented; "
                                          "use mi.render + dr.backward (reverse mode)")
            grad_blend, grad_med, grad_refl = self.adjoint_seeds(scene, ray, state_in, δL, δaovs)
            march(mode, scene, shape, ray, active, g, g.count, options=options,
                  primal=state_in[0], grad_blend=grad_blend, grad_median=grad_med)
            self.finish_adjoint(scene, shape, ray, active, state_in, grad_refl)
            return mi.Color3f(0.0), state_in[0].transmittance < 1.0, [mi.Float(0.0)] * len(self.channels), None

        def to_string(self) -> str:
            clay = (f", clay_reflectance={self.clay_reflectance}, clay_light={self.clay_light}, "
                    f"clay_shading={self.clay_shading}" if self.clay_reflectance > 0 else "")
            return (f"ReflectiveIntegrator[indirect={self.indirect}, visibility={self.visibility}, "
                    f"smooth_normal={self.smooth_normal}{clay}, aovs={','.join(self.names)}]")

    return ReflectiveIntegrator
