"""The ``claygs`` integrator: the reflective branch (Reflective Gaussian Splatting on Mitsuba).

Per camera ray the shared traversal blends the G-buffer B = [albedo, metallic,
roughness, normal, alpha, depth] (and, in ``sh`` indirect mode, the surfels'
indirect SH colours at their own reflected directions). Shading is deferred
per pixel with the split-sum approximation under the scene's environment::

    N_s  = normalize((1 - lam) sg(N) + lam N)            (N_smooth; lam = smooth_normal)
    w_r  = reflect(-v, N_s),   F0 = 0.04 (1 - M) + Lambda M
    S    = F0 A(n.v, R) + B(n.v, R)                      (pre-integrated GGX, DFG table)
    spec = S (L_pre(w_r, R) chi + L_ind (1 - chi))
    diff = (1 - M) Lambda E(N_s) (1 - S if energy_conserving)
    L    = alpha (diff + spec)                           (premultiplied over black)

chi is the visibility of the environment along w_r from the surface point
(ray traced against the surfels, or a mesh), L_ind the indirect light.

With ``clay_reflectance`` rho > 0 it renders shaded clay instead, L = alpha rho E(N_s)/pi
(deferred), or L = rho sum_i w_i E(N_s,i)/pi, each hit shaded at its own normal (forward:
the blend holds the hits' SH basis values Y_k(N_s,i); E/pi = sum_k c_k Y_k is applied after).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import drjit as dr
import mitsuba as mi

from ..shading.sh import C0 as SH_C0
from ..shading.sh import sh_basis, sh_combine_rgb, sh_eval_rgb
from ..shape import bounding_radius, find_surfels
from ..variants import per_variant
from .base import backward_outputs, integrator_base, leaves, read_march_options
from .clay_options import property_name, read_clay_options
from .features import (Features, add_distortion_feature, distortion, gather_rows,
                       read_depth_planes, sh_colour)
from .transfer import COEFFS, clay_transfer, shadow_features
from .traversal import MarchOptions, MarchResult, march

#: Shape of the ``sh`` clay light: degree-2 SH (9 coefficients) x RGB.
CLAY_LIGHT_SHAPE = (9, 3)


_DOC = r"""
Reflective surfels (:monosp:`claygs`)
-------------------------------------

Split-sum GGX shading of ``surfels`` under the scene's ``envmap`` (or
``constant``) emitter, with ray-traced visibility and indirect light.

.. pluginparameters::

 * - aovs
   - |string|
   - Extra AOVs, comma separated (Default: none): ``diffuse``, ``specular``
     (RGB), ``visibility`` (chi), ``indirect`` (L_ind, RGB), and the
     G-buffer ``albedo``, ``metallic``, ``roughness``, ``normal`` (blended),
     ``alpha``, ``depth`` (expected), ``median_depth`` (2DGS's median depth,
     0 without hits; differentiable, as in ``claygs_clay``) and ``distortion``
     (the 2DGS depth distortion, as ``claygs_clay`` computes it).
 * - indirect
   - |string|
   - ``sh`` (per-surfel indirect SH ``ind_sh`` evaluated at each surfel's
     reflected direction, alpha-blended along the camera ray: the paper),
     ``traced`` (the ``ind_sh`` colours of the surfels met along the
     reflected ray, evaluated towards the surface point, composited), or
     ``off`` (L_ind = 0). (Default: ``sh``)
 * - visibility
   - |string|
   - ``surfels`` (transmittance of the surfels along the reflected ray),
     ``mesh`` (a mesh set with ``visibility_mesh`` or
     :meth:`set_visibility_mesh`), or ``off`` (chi = 1). (Default: ``surfels``)
 * - visibility_soft
   - |bool|
   - chi = transmittance (differentiable) instead of transmittance > 0.5.
     (Default: false)
 * - visibility_mesh
   - |string|
   - Mesh file (any trimesh format) for ``visibility="mesh"``.
 * - ray_offset
   - |float|
   - Offset of the reflected rays' origin along the normal, in world units
     (Default: 1% of the surfels' bounding-sphere radius).
 * - smooth_normal
   - |float|
   - lam of N_smooth = (1 - lam) sg(N) + lam N used in the environment
     lookup, in [0, 1]. (Default: 1)
 * - clay_reflectance
   - |float|
   - If > 0, render *shaded clay* instead of the principled surface: a
     Lambertian surface of this reflectance lit by the environment's
     irradiance at the (smooth) normal, N_s. Unlike the ``claygs_clay``
     colour, it depends on the normals, so clay images constrain them.
     (Default: 0, off)
 * - clay_light
   - |string|
   - The light of the shaded clay: ``environment`` (the scene's environment,
     shared with the reflective branch: right when the clay images were
     rendered under the same light) or ``sh`` (its own irradiance, a
     learnable degree-2 SH ``clay_light_sh`` of E/pi, [9, 3], traversed by
     ``mi.traverse(integrator)``: for clay images from a translation model,
     whose light is not the scene's). (Default: ``environment``)
 * - clay_shading
   - |string|
   - Where the shaded clay is shaded: ``deferred`` (once per pixel, at the
     blended normal N_s) or ``forward`` (at each surfel's own normal, then
     blended: rho sum_i w_i E(N_s,i) / pi, as a clay image of a pixel that
     straddles two surfaces holds the blend of their shadings). Forward
     shading blends the nine degree-2 SH basis values of each normal and
     applies the light's SH after the blend, so its cost is nine channels
     per hit; the ``environment`` light is then its degree-2 SH projection
     (irradiance is nearly band-limited to it), and the clamp at 0 acts on
     the blend. (Default: ``deferred``)
 * - clay_albedo
   - |string|
   - The reflectance of the forward-shaded clay: ``constant``
     (``clay_reflectance`` for every hit) or ``surfels`` (each hit's own clay
     colour, the mean of its three channels, learnable: rho_i E(N_s,i) / pi
     per hit). A clay image is the radiosity of a white Lambertian surface,
     view-independent like a surfel's clay colour, and it holds self-shadowing
     and inter-reflection that the unshadowed shading cannot; the per-surfel
     reflectance can hold them instead of bent normals. The ``albedo`` AOV is
     then the blended rho_i (premultiplied by alpha), for a prior that keeps it
     near ``clay_reflectance``. Needs ``clay_shading="forward"``. (Default:
     ``constant``)
 * - clay_transfer
   - |bool|
   - Shadow the forward-shaded clay and add one bounce of clay light, from a
     per-surfel radiance transfer: for both sides of every surfel,
     ``clay_transfer_rays`` stratified cosine-distributed rays through the
     surfels give P_k = mean occ [(pi/A_l) Y_k(w) - rho Y_k(n_h)], and the hit
     is shaded with sum_k c_k [Y_k(N_s) - P_k] (see
     :mod:`mi_claygs.render.transfer`). Computed when the surfel count changes
     or on :meth:`update_clay_transfer`; not differentiated. Noise-free, unlike
     ``clay_shadows``. Needs ``clay_shading="forward"``. (Default: false)
 * - clay_transfer_rays
   - |int|
   - Rays per surfel side of ``clay_transfer``. (Default: 32)
 * - clay_transfer_offset
   - |float|
   - Offset of the ``clay_transfer`` rays' origin from the surfel's centre
     along its normal, in world units. Larger than ``ray_offset``: trained
     surfels lie in stacks a little deeper than 1% of the radius, and rays
     from that close shadow each surfel with its own layer (measured on a
     trained torus of bounding radius 1.6: the residual of the best-fitting
     clay light 0.054 from 0.9% of it, 0.034 from 2.5% and from 6%,
     unshadowed 0.031). Must be positive. (Default: 3% of the surfels'
     bounding-sphere radius)
 * - clay_light_init
   - |float|
   - The uniform radiance the ``sh`` clay light starts as; ignored with
     ``environment``. (Default: 1)
 * - clay_shadows
   - |bool|
   - Shadow the shaded clay and fill the shadow with one bounce of clay
     light, as a path-traced clay image of a non-convex object has them.
     Each sample traces one cosine-distributed ray about N_s through the
     surfels; with their opacity ``occ`` and blended normal ``n_h`` along it,
     the clay is rho [E(N_s) (1 - occ) + occ rho E(n_h)] / pi: the
     irradiance times this sample's visibility, plus the light the clay it
     hits reflects (itself unshadowed). ``occ`` and ``n_h`` are not
     differentiated. (Default: false)
 * - energy_conserving
   - |bool|
   - Weight the diffuse term by 1 - S so that a white, non-metallic object in
     a white furnace reflects exactly 1; false gives the paper's plain sum.
     (Default: true)
 * - env_levels
   - |int|
   - Number of prefiltered levels of the environment. (Default: 8)
 * - max_hits, min_transmittance, alpha_max
   - |int|, |float|, |float|
   - Traversal options, as for ``claygs_clay``.
 * - near, far
   - |float|
   - Planes of the ``distortion`` AOV's depth mapping, as for ``claygs_clay``.
     (Default: 0.2, 100)

.. code-block:: xml

    <integrator type="claygs">
        <string name="indirect" value="sh"/>
        <string name="visibility" value="surfels"/>
    </integrator>
"""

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

_CHOICES = {"indirect": ("sh", "traced", "off"), "visibility": ("surfels", "mesh", "off")}

#: Resolution (height; the width is twice it) of the lat-long quadrature that projects the
#: environment's irradiance onto degree-2 SH for forward-shaded clay.
_PROJECTION_HEIGHT = 32


def _choice(props: mi.Properties, name: str, default: str) -> str:
    value = str(props.get(name, default))
    if value not in _CHOICES[name]:
        raise ValueError(f"claygs: {name}={value!r} is not one of {', '.join(_CHOICES[name])}")
    return value


def reflect(d: mi.Vector3f, n: mi.Vector3f) -> mi.Vector3f:
    """Mirror direction of the incoming direction ``d`` about the normal ``n``."""
    return d - 2.0 * dr.dot(d, n) * n


def gbuffer_features(indirect: str, planes: tuple[float, float] | None = None, *,
                     material: bool = True, clay_basis: Any = None,
                     clay_albedo: Any = None) -> Features:
    """Per-hit G-buffer channels (plus indirect SH colours in ``sh`` mode, and the depth
    distortion's channels when ``planes`` = (near, far) is given).

    ``material=False`` leaves out albedo, metallic and roughness (the shaded clay has none).
    ``clay_basis``, a function of the hit giving nine Floats, adds them as the channels
    ``clay_basis`` (forward-shaded clay: the degree-2 SH basis at the hit's normal);
    ``clay_albedo``, a function of the hit giving one Float, adds it as ``clay_albedo``."""
    f = Features()
    if material:
        f.add("albedo", 3, lambda h: gather_rows(h.shape.albedo, h.index, 3, h.valid))
        f.add("metallic", 1, lambda h: gather_rows(h.shape.metallic, h.index, 1, h.valid))
        f.add("roughness", 1, lambda h: gather_rows(h.shape.roughness, h.index, 1, h.valid))
    if clay_basis is not None:
        f.add("clay_basis", CLAY_LIGHT_SHAPE[0], clay_basis)
    if clay_albedo is not None:
        f.add("clay_albedo", 1, clay_albedo)
    f.add("normal", 3, lambda h: [h.shading_normal.x, h.shading_normal.y, h.shading_normal.z])
    f.add("one", 1, lambda h: [mi.Float(1.0)])
    f.add("t", 1, lambda h: [h.t])
    if indirect == "sh":
        f.add("ind", 3, lambda h: sh_colour(h.shape.ind_sh, h, reflect(h.d, h.shading_normal)))
    if planes is not None:
        add_distortion_feature(f, *planes)
    return f


def reflected_features(indirect: str) -> Features:
    """Channels blended along the reflected rays: opacity and, when traced, L_ind."""
    f = Features()
    f.add("one", 1, lambda h: [mi.Float(1.0)])
    if indirect == "traced":
        f.add("ind", 3, lambda h: sh_colour(h.shape.ind_sh, h, h.d))
    return f


@per_variant
def reflective_integrator_class() -> type:
    """The ``claygs`` integrator class for the active variant."""
    from ..shading.envlight import EnvironmentLight, check_texels
    from ..shading.ggx import DFG

    class ReflectiveIntegrator(integrator_base()):
        __doc__ = _DOC

        def __init__(self, props: mi.Properties) -> None:
            super().__init__(props)
            names = [a.strip() for a in str(props.get("aovs", "")).split(",") if a.strip()]
            for a in names:
                if a not in AOV_CHANNELS:
                    raise ValueError(f"claygs: unknown AOV {a!r}; known AOVs: {', '.join(AOV_CHANNELS)}")
            self.names = names
            self.channels = [c for n in names for c in AOV_CHANNELS[n]]
            self.indirect = _choice(props, "indirect", "sh")
            self.visibility = _choice(props, "visibility", "surfels")
            self.visibility_soft = bool(props.get("visibility_soft", False))
            self.smooth_normal = float(props.get("smooth_normal", 1.0))
            if not 0.0 <= self.smooth_normal <= 1.0:
                raise ValueError(f"claygs: smooth_normal={self.smooth_normal} must lie in [0, 1]")
            clay = read_clay_options(props)
            # The clay options, also as attributes named as the properties (clay_shading, ...).
            for option in fields(clay):
                setattr(self, property_name(option.name), getattr(clay, option.name))
            if self.clay_light == "sh":
                coeffs = [0.0] * (CLAY_LIGHT_SHAPE[0] * 3)
                coeffs[0:3] = [self.clay_light_init / SH_C0] * 3
                self.clay_light_sh = mi.TensorXf(mi.Float(coeffs), CLAY_LIGHT_SHAPE)
            self._transfer: Any = None
            self._transfer_count = -1
            self._quadrature: Any = None   # forward shading's projection of the environment
            self.energy_conserving = bool(props.get("energy_conserving", True))
            self.env_levels = int(props.get("env_levels", 8))
            if self.env_levels < 2:
                raise ValueError(f"claygs: env_levels={self.env_levels} must be >= 2")
            self.ray_offset = float(props["ray_offset"]) if "ray_offset" in props else None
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
                material=self.clay_reflectance == 0.0,
                clay_basis=self._hit_clay_basis if self.clay_shading == "forward" else None,
                clay_albedo=self._hit_clay_albedo if self.clay_albedo == "surfels" else None)
            # Features of the one secondary ray per sample: the shadow ray of the shaded clay
            # (clay_shadows) or the reflected ray (visibility, traced indirect light).
            self.secondary = shadow_features() if self.clay_shadows else reflected_features(self.indirect)
            self.dfg = DFG()
            self._light: Any = None
            self._light_key: Any = None
            self._mesh_scene: Any = None
            if "visibility_mesh" in props:
                self.set_visibility_mesh(str(props["visibility_mesh"]))
            elif self.visibility == "mesh":
                raise ValueError('claygs: visibility="mesh" needs a visibility_mesh (a mesh file), '
                                 "or call set_visibility_mesh() before rendering")

        # ----------------------------------------------------------- set-up

        def aov_names(self) -> list[str]:
            return list(self.channels)

        def traverse(self, cb: Any) -> None:
            if self.clay_light == "sh":
                cb.put("clay_light_sh", self.clay_light_sh, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys: list[str] = []) -> None:
            if self.clay_light == "sh":
                shape = tuple(getattr(self.clay_light_sh, "shape", ()))
                if shape != CLAY_LIGHT_SHAPE:
                    raise ValueError(f"claygs: clay_light_sh has shape {shape}; expected {CLAY_LIGHT_SHAPE} "
                                     f"(degree-2 SH coefficients x RGB)")

        def clay_irradiance(self, light: Any, n: Any) -> Any:
            """E/pi at unit normals ``n``: the shaded clay's light (see ``clay_light``)."""
            if self.clay_light == "environment":
                return light.irradiance(n)
            rgb = sh_eval_rgb(self.clay_light_coefficients(light, dr.width(n)), 2, n.x, n.y, n.z)
            return dr.maximum(mi.Color3f(*rgb), 0.0)

        def _hit_clay_basis(self, h: Any) -> list:
            """Y_k(N_s,i) of one hit, N_s,i = (1 - lam) sg(n_i) + lam n_i (unit: both terms are
            n_i), less the transfer P of the side it meets (``clay_transfer``), times the hit's
            reflectance rho_i with ``clay_albedo="surfels"``."""
            n = h.shading_normal
            n = (1.0 - self._lam) * dr.detach(n) + self._lam * n
            basis = sh_basis(2, n.x, n.y, n.z)
            if self.clay_transfer:
                base = (h.index * 2 + dr.select(h.front, 0, 1)) * COEFFS
                basis = [b - dr.gather(mi.Float, self._transfer, base + k, h.valid)
                         for k, b in enumerate(basis)]
            if self.clay_albedo == "surfels":
                (rho,) = self._hit_clay_albedo(h)
                basis = [b * rho for b in basis]
            return basis

        def _hit_clay_albedo(self, h: Any) -> list:
            """rho_i of one hit with ``clay_albedo="surfels"``: the mean of its clay colour."""
            r, g, b = gather_rows(h.shape.clay, h.index, 3, h.valid)
            return [(r + g + b) * (1.0 / 3.0)]

        def update_clay_transfer(self, scene: mi.Scene, seed: int = 0) -> None:
            """Recomputes the shadowing and bounce of ``clay_transfer`` for the surfels' current
            geometry (``sample`` does so by itself when the surfel count changed)."""
            shape = find_surfels(scene)
            self._transfer = clay_transfer(scene, shape, rays=self.clay_transfer_rays,
                                           offset=self._transfer_offset(shape),
                                           reflectance=self.clay_reflectance,
                                           options=self.secondary_options, seed=seed)
            self._transfer_count = shape.surfel_count()

        def clay_light_coefficients(self, light: Any, width: int = 1) -> list:
            """The shaded clay's light E/pi as 27 degree-2 SH coefficients (coefficient-major RGB):
            ``clay_light_sh`` itself, or the environment's irradiance projected onto the basis."""
            if self.clay_light == "sh":
                # Gathered at the lanes' width: the reverse pass is then one kernel of scatter-adds.
                # From a width-1 gather, each coefficient's gradient is a separate reduction that
                # re-runs the whole shading (measured: the clay render's backward 7.5x slower).
                base = dr.zeros(mi.UInt32, width)
                return [dr.gather(mi.Float, self.clay_light_sh.array, base + k)
                        for k in range(CLAY_LIGHT_SHAPE[0] * 3)]
            if self._quadrature is None:   # built once: renders only evaluate it
                import numpy as np

                from ..shading.envlight import texel_directions, texel_solid_angles

                h = _PROJECTION_HEIGHT
                dirs = texel_directions(h, 2 * h).reshape(-1, 3).astype(np.float32)
                # Any quadrature of the sphere serves (the directions need not be the map's frame).
                dw = np.broadcast_to(texel_solid_angles(h, 2 * h)[:, None], (h, 2 * h))
                w = mi.Vector3f(*(mi.Float(dirs[:, i]) for i in range(3)))
                self._quadrature = (w, mi.Float(dw.reshape(-1).astype(np.float32)),
                                    sh_basis(2, w.x, w.y, w.z))
                dr.eval(self._quadrature)
            w, dw, basis = self._quadrature
            e = light.irradiance(w)
            return [dr.sum(e[c] * b * dw) for b in basis for c in range(3)]

        def set_visibility_mesh(self, mesh: Any) -> None:
            """Uses ``mesh`` (a Mitsuba mesh, a trimesh mesh or a file) for ``visibility="mesh"``."""
            if isinstance(mesh, (str, bytes)) or hasattr(mesh, "__fspath__"):
                import os

                import trimesh

                path = str(mi.file_resolver().resolve(os.fspath(mesh)))
                if not os.path.isfile(path):
                    raise FileNotFoundError(f"claygs: visibility_mesh {str(mesh)!r} does not exist")
                mesh = trimesh.load(path, force="mesh")
            if not isinstance(mesh, mi.Mesh):
                import numpy as np

                v = np.asarray(mesh.vertices, np.float32)
                f = np.asarray(mesh.faces, np.uint32)
                m = mi.Mesh("visibility_mesh", len(v), len(f))
                params = mi.traverse(m)
                params["vertex_positions"] = dr.ravel(mi.Point3f(v[:, 0], v[:, 1], v[:, 2]))
                params["faces"] = dr.ravel(mi.Vector3u(f[:, 0], f[:, 1], f[:, 2]))
                params.update()
                mesh = m
            self._mesh_scene = mi.load_dict({"type": "scene", "mesh": mesh})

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
                check_texels(data)
                self._light.update(data)
            return self._light

        def _offset(self, shape: Any) -> float:
            """Origin offset of the secondary rays: ``ray_offset``, or 1% of the bounding radius."""
            return self.ray_offset if self.ray_offset is not None else 0.01 * bounding_radius(shape)

        def _transfer_offset(self, shape: Any) -> float:
            """Origin offset of the transfer rays: ``clay_transfer_offset``, or 3% of the radius."""
            if self.clay_transfer_offset is not None:
                return self.clay_transfer_offset
            return 0.03 * bounding_radius(shape)

        # -------------------------------------------------------- rendering

        def _surface_point(self, res: MarchResult, ray: mi.Ray3f,
                           offset: float) -> tuple[mi.Point3f, mi.Vector3f, mi.Bool]:
            """(just above the surface point at the median depth, the blended unit normal there,
            whether the ray hit enough surfel to have one)."""
            f = self.gbuffer
            (alpha,) = f.slice(res.blend, "one")
            n = dr.normalize(mi.Vector3f(*f.slice(res.blend, "normal")))
            d = mi.Vector3f(dr.detach(ray.d))
            x = dr.fma(d, res.median_t, mi.Point3f(dr.detach(ray.o))) + n * offset
            return x, n, alpha > 1e-3

        def _reflected_rays(self, res: MarchResult, ray: mi.Ray3f, offset: float) -> tuple[mi.Ray3f, mi.Bool]:
            """Rays along w_r from just above the surface point at the median depth."""
            x, n, hit = self._surface_point(res, ray, offset)
            wr = dr.normalize(reflect(mi.Vector3f(dr.detach(ray.d)), n))
            return mi.Ray3f(x, wr), hit

        def _shadow_rays(self, res: MarchResult, ray: mi.Ray3f, offset: float,
                         sample: mi.Point2f) -> tuple[mi.Ray3f, mi.Bool]:
            """The shaded clay's shadow rays: cosine-distributed about the (smooth) normal."""
            x, n, hit = self._surface_point(res, ray, offset)
            n = dr.detach(n)   # the value of N_s, whatever lam (only its gradient differs)
            w = mi.Frame3f(n).to_world(mi.warp.square_to_cosine_hemisphere(sample))
            return mi.Ray3f(x, w), hit

        def _shade(self, light: Any, blend: list, refl: list | None, ray: mi.Ray3f,
                   median: Any = None):
            """Shading of the blended G-buffer (differentiable in ``blend``, ``refl``, the light
            and ``median``, the median depth that the ``median_depth`` AOV reports)."""
            f = self.gbuffer
            (alpha,) = f.slice(blend, "one")
            inv = dr.rcp(dr.maximum(alpha, 1e-4))
            n = mi.Vector3f(*f.slice(blend, "normal"))
            v = -mi.Vector3f(dr.detach(ray.d))
            covered = (alpha > 1e-4) & (dr.squared_norm(dr.detach(n)) > 1e-12)
            lam = self._lam
            n_s = (1.0 - lam) * dr.detach(n) + lam * n
            n_s = dr.select(covered, n_s, v) * dr.rsqrt(dr.maximum(dr.squared_norm(n_s), 1e-20))
            n_s = dr.select(covered, n_s, v)
            if self.clay_reflectance > 0.0:
                # Shaded clay: white Lambertian under the irradiance at N_s; no material.
                albedo, metallic, rough = mi.Color3f(self.clay_reflectance), mi.Float(0.0), mi.Float(1.0)
                if self.clay_shading == "forward":
                    # sum_i w_i E(N_s,i) = sum_k c_k sum_i w_i Y_k(N_s,i): the light after the blend.
                    basis = f.slice(blend, "clay_basis")
                    coeffs = self.clay_light_coefficients(light, dr.width(alpha))
                    rgb = dr.maximum(mi.Color3f(*sh_combine_rgb(coeffs, basis)), 0.0) * inv
                    if self.clay_albedo == "surfels":   # rho_i is inside the blended basis
                        (rho,) = f.slice(blend, "clay_albedo")
                        albedo = mi.Color3f(rho * inv)
                        diff = rgb
                    else:
                        diff = albedo * rgb
                else:
                    diff = albedo * self.clay_irradiance(light, n_s)
                spec, chi, l_ind = mi.Color3f(0.0), mi.Float(1.0), mi.Color3f(0.0)
                if self.clay_shadows:   # this sample's shadow ray (see clay_shadows)
                    (occ,) = self.secondary.slice(refl, "one")
                    occ = dr.detach(dr.clip(occ, 0.0, 1.0))
                    n_h = dr.detach(mi.Vector3f(*self.secondary.slice(refl, "normal")))
                    n_h = n_h * dr.rsqrt(dr.maximum(dr.squared_norm(n_h), 1e-20))
                    bounce = albedo * self.clay_irradiance(light, n_h)
                    chi = 1.0 - occ
                    diff = diff * chi + albedo * dr.select(occ > 1e-4, bounce, 0.0) * occ
            else:
                albedo = mi.Color3f(*f.slice(blend, "albedo")) * inv
                (metallic,) = f.slice(blend, "metallic")
                (rough,) = f.slice(blend, "roughness")
                metallic = dr.clip(metallic * inv, 0.0, 1.0)
                rough = dr.clip(rough * inv, 0.0, 1.0)
                diff, spec, chi, l_ind = self._principled(light, f, blend, refl, inv, albedo,
                                                          metallic, rough, n_s, v)
            L = dr.select(covered, (diff + spec) * alpha, 0.0)
            diff = dr.select(covered, diff, 0.0)
            spec = dr.select(covered, spec, 0.0)
            (bt,) = f.slice(blend, "t")
            out = {"diffuse": diff * alpha, "specular": spec * alpha, "visibility": chi,
                   "indirect": l_ind, "albedo": albedo * alpha, "metallic": metallic * alpha,
                   "roughness": rough * alpha, "normal": n, "alpha": alpha,
                   "depth": dr.select(alpha > 1e-4, bt * inv, 0.0), "median_depth": median}
            if "distortion" in self.names:
                out["distortion"] = distortion(f, blend)
            aovs: list = []
            for name in self.names:
                value = out[name]
                aovs.extend([value] if len(AOV_CHANNELS[name]) == 1 else [value[0], value[1], value[2]])
            return L, aovs

        def _principled(self, light: Any, f: Any, blend: list, refl: list | None, inv: Any,
                        albedo: Any, metallic: Any, rough: Any, n_s: Any, v: Any):
            """Split-sum GGX: (diffuse, specular, visibility chi, indirect light) per lane."""
            n_dot_v = dr.clip(dr.dot(n_s, v), 1e-4, 1.0)
            wr = reflect(-v, n_s)
            f0 = 0.04 * (1.0 - metallic) + albedo * metallic
            A, B = self.dfg.eval(n_dot_v, rough)
            S = f0 * A + B
            l_dir = light.specular(wr, rough)
            if self.visibility == "off":
                chi = mi.Float(1.0)
            else:
                (occ,) = self.secondary.slice(refl, "one")
                T = 1.0 - occ
                chi = T if self.visibility_soft else dr.select(T > 0.5, 1.0, 0.0)
            if self.indirect == "sh":
                l_ind = mi.Color3f(*f.slice(blend, "ind")) * inv
            elif self.indirect == "traced":
                (occ,) = self.secondary.slice(refl, "one")
                l_ind = mi.Color3f(*self.secondary.slice(refl, "ind")) * dr.rcp(dr.maximum(occ, 1e-4))
            else:
                l_ind = mi.Color3f(0.0)
            spec = S * (l_dir * chi + l_ind * (1.0 - chi))
            kd = (1.0 - metallic) * (1.0 - S if self.energy_conserving else 1.0)
            return albedo * kd * light.irradiance(n_s), spec, chi, l_ind

        def sample(self, mode: dr.ADMode, scene: mi.Scene, sampler: mi.Sampler, ray: mi.Ray3f,
                   δL: Any = None, δaovs: Any = None, state_in: Any = None,
                   active: mi.Bool = True, **kwargs: Any):
            shape = find_surfels(scene)
            active = mi.Bool(active)
            g, r = self.gbuffer, self.secondary
            offset = dr.opaque(mi.Float, self._offset(shape))   # changes with the bbox: no recompiles
            traced = self.visibility != "off" or self.indirect == "traced"
            # An opaque value: the optimiser changes lambda every iteration without recompiling.
            self._lam = dr.opaque(mi.Float, self.smooth_normal)
            if self.clay_transfer and self._transfer_count != shape.surfel_count():
                self.update_clay_transfer(scene)
            if mode == dr.ADMode.Primal:
                res = march(mode, scene, shape, ray, active, g, g.count, options=self.options)
                refl = None
                if self.clay_shadows:   # not differentiated: the backward pass reuses it
                    sray, sactive = self._shadow_rays(res, ray, offset, sampler.next_2d(active))
                    refl = march(mode, scene, shape, sray, active & sactive, r, r.count,
                                 options=self.secondary_options)
                elif traced:
                    rray, ractive = self._reflected_rays(res, ray, offset)
                    if self.visibility == "mesh":
                        hit = self._mesh_scene.ray_test(rray, active & ractive)
                        occ = dr.select(hit, 1.0, 0.0)
                        rres = MarchResult(blend=[occ], transmittance=1.0 - occ, hits=mi.UInt32(0))
                        if self.indirect == "traced":
                            ind = march(mode, scene, shape, rray, active & ractive, r, r.count,
                                        options=self.secondary_options)
                            rres = MarchResult(blend=[occ] + ind.blend[1:], transmittance=1.0 - occ,
                                               hits=ind.hits)
                    else:
                        rres = march(mode, scene, shape, rray, active & ractive, r, r.count,
                                     options=self.secondary_options)
                    refl = rres
                light = self.environment(scene)
                L, aovs = self._shade(light, res.blend, refl.blend if refl is not None else None, ray,
                                      res.median_t)
                return L, res.transmittance < 1.0, aovs, (res, refl)

            res, refl = state_in
            if mode != dr.ADMode.Backward:
                raise NotImplementedError("claygs: forward-mode derivatives are not implemented; "
                                          "use mi.render + dr.backward (reverse mode)")
            with dr.resume_grad():
                *blend, med = leaves(list(res.blend) + [res.median_t])
                rblend = leaves(list(refl.blend)) if refl is not None else None
                light = self.environment(scene)
                L, aovs = self._shade(light, blend, rblend, ray, med)
                backward_outputs(δL, L, δaovs, aovs)
                grad_blend = [dr.grad(b) for b in blend]
                grad_refl = [dr.grad(b) for b in rblend] if rblend is not None else None
                # Only the AOV reaches the median depth's adjoint: the reflected rays leave
                # from it, but their origins are not differentiated.
                grad_med = dr.grad(med) if "median_depth" in self.names else None
            march(mode, scene, shape, ray, active, g, g.count, options=self.options,
                  primal=res, grad_blend=grad_blend, grad_median=grad_med)
            needs_reflected = refl is not None and not self.clay_shadows and (
                self.indirect == "traced" or (self.visibility == "surfels" and self.visibility_soft))
            if needs_reflected:
                rray, ractive = self._reflected_rays(res, ray, offset)
                if self.visibility != "surfels":
                    grad_refl = [mi.Float(0.0)] + grad_refl[1:]   # mesh / no visibility: no occlusion grads
                march(mode, scene, shape, rray, active & ractive, r, r.count,
                      options=self.secondary_options, primal=refl, grad_blend=grad_refl)
            return mi.Color3f(0.0), res.transmittance < 1.0, [mi.Float(0.0)] * len(aovs), None

        def to_string(self) -> str:
            clay = (f", clay_reflectance={self.clay_reflectance}, clay_light={self.clay_light}, "
                    f"clay_shading={self.clay_shading}" if self.clay_reflectance > 0 else "")
            return (f"ReflectiveIntegrator[indirect={self.indirect}, visibility={self.visibility}, "
                    f"smooth_normal={self.smooth_normal}{clay}, aovs={','.join(self.names)}]")

    return ReflectiveIntegrator
