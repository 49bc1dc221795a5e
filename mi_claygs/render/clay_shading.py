"""The shaded clay of ``claygs``: its light, per-hit channels, shading and shadows.

A white Lambertian clay of reflectance rho under the irradiance E (the environment's, or the
clay's own learnable degree-2 SH of E/pi, ``clay_light="sh"``)::

    deferred:  L = alpha rho E(N_s)/pi                       (once per pixel, blended normal)
    forward:   L = rho sum_i w_i E(N_s,i)/pi                 (each hit at its own normal)

Forward shading blends the nine degree-2 SH basis values Y_k(N_s,i) of each hit (times rho_i
with ``clay_albedo="surfels"``, less the hit's radiance transfer P with ``clay_transfer``, see
:mod:`mi_claygs.render.transfer`) and applies the light's coefficients c_k after the blend:
E/pi = sum_k c_k Y_k. The ``environment`` light then enters as its degree-2 SH projection.
``clay_shadows`` shades each sample with the opacity ``occ`` and blended normal n_h met by one
cosine-distributed shadow ray: rho [E(N_s) (1 - occ) + occ rho E(n_h)] / pi.

:class:`ClayShading` reads the channels it added to a blend's layout; it does not march.
"""

from __future__ import annotations

from typing import Any, Callable

import drjit as dr
import mitsuba as mi
import numpy as np

from ..shading.deferred import BlendedSurface, Shading
from ..shading.prefilter import texel_directions, texel_solid_angles
from ..shading.sh import C0 as SH_C0
from ..shading.sh import sh_basis, sh_combine_rgb, sh_eval_rgb
from ..shape import bounding_radius
from .clay_options import ClayShadingOptions
from .features import Features, gather_rows
from .transfer import COEFFS, clay_transfer
from .traversal import Hit, MarchOptions

#: Shape of the ``sh`` clay light: degree-2 SH (9 coefficients) x RGB.
CLAY_LIGHT_SHAPE = (9, 3)

#: Resolution (height; the width is twice it) of the lat-long quadrature that projects the
#: environment's irradiance onto degree-2 SH for forward-shaded clay.
PROJECTION_HEIGHT = 32


def shadow_ray(x: mi.Point3f, n: mi.Vector3f, sample: mi.Point2f) -> mi.Ray3f:
    """The ``clay_shadows`` ray from ``x``: cosine-distributed about the (smooth) normal ``n``,
    whose value alone counts (detached: only its gradient depends on lambda)."""
    n = dr.detach(n)
    w = mi.Frame3f(n).to_world(mi.warp.square_to_cosine_hemisphere(sample))
    return mi.Ray3f(x, w)


class ClayShading:
    """The shaded clay of one set of :class:`ClayShadingOptions`.

    Holds the clay's own learnable light (:attr:`light_sh`, [9, 3], with ``light="sh"``) and the
    quadrature that projects the environment onto degree-2 SH (built on first use).

    Args:
        options: valid options (see :meth:`ClayShadingOptions.validate`).
    """

    def __init__(self, options: ClayShadingOptions) -> None:
        self.options = options
        self.light_sh: mi.TensorXf | None = None
        if options.light == "sh":
            coeffs = [0.0] * (CLAY_LIGHT_SHAPE[0] * 3)
            coeffs[0:3] = [options.light_init / SH_C0] * 3
            self.light_sh = mi.TensorXf(mi.Float(coeffs), CLAY_LIGHT_SHAPE)
        self._quadrature: Any = None

    # ------------------------------------------------------------ light

    def light_coefficients(self, light: Any, width: int = 1) -> list:
        """The clay's light E/pi as 27 degree-2 SH coefficients (coefficient-major RGB):
        :attr:`light_sh` itself, or the irradiance of ``light`` (the environment) projected
        onto the basis."""
        if self.options.light == "sh":
            # Gathered at the lanes' width: the reverse pass is then one kernel of scatter-adds.
            # From a width-1 gather, each coefficient's gradient is a separate reduction that
            # re-runs the whole shading (measured: the clay render's backward 7.5x slower).
            base = dr.zeros(mi.UInt32, width)
            return [dr.gather(mi.Float, self.light_sh.array, base + k)
                    for k in range(CLAY_LIGHT_SHAPE[0] * 3)]
        if self._quadrature is None:   # built once: renders only evaluate it
            h = PROJECTION_HEIGHT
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

    def irradiance(self, light: Any, n: mi.Vector3f) -> mi.Color3f:
        """E/pi at unit normals ``n`` (``light``, the environment, may be ``None`` with the
        ``sh`` light)."""
        if self.options.light == "environment":
            return light.irradiance(n)
        rgb = sh_eval_rgb(self.light_coefficients(light, dr.width(n)), 2, n.x, n.y, n.z)
        return dr.maximum(mi.Color3f(*rgb), 0.0)

    # ---------------------------------------------------- per-hit channels

    def add_features(self, f: Features, lam: Callable[[], Any] | None,
                     transfer: Callable[[], mi.Float | None] | None) -> None:
        """Adds the per-hit channels of forward shading to the layout ``f``: ``clay_basis``
        (and ``clay_albedo`` with ``albedo="surfels"``). Deferred shading adds none.

        Args:
            f: the camera rays' layout.
            lam: gives lambda of N_smooth for the render under way (forward shading).
            transfer: gives the current transfer P ([N, 2, 9] flat; with ``transfer``).
        """
        if self.options.shading == "forward":
            f.add("clay_basis", CLAY_LIGHT_SHAPE[0], lambda h: self.hit_basis(h, lam(), transfer()))
        if self.options.albedo == "surfels":
            f.add("clay_albedo", 1, self.hit_albedo)

    def hit_basis(self, h: Hit, lam: Any, transfer: mi.Float | None) -> list:
        """Y_k(N_s,i) of one hit, N_s,i = (1 - lam) sg(n_i) + lam n_i (unit: both terms are n_i),
        less the transfer P of the side it meets (``transfer``), times the hit's reflectance
        rho_i with ``albedo="surfels"``."""
        n = h.shading_normal
        n = (1.0 - lam) * dr.detach(n) + lam * n
        basis = sh_basis(2, n.x, n.y, n.z)
        if self.options.transfer:
            base = (h.index * 2 + dr.select(h.front, 0, 1)) * COEFFS
            basis = [b - dr.gather(mi.Float, transfer, base + k, h.valid)
                     for k, b in enumerate(basis)]
        if self.options.albedo == "surfels":
            (rho,) = self.hit_albedo(h)
            basis = [b * rho for b in basis]
        return basis

    def hit_albedo(self, h: Hit) -> list:
        """rho_i of one hit with ``albedo="surfels"``: the mean of its clay colour."""
        r, g, b = gather_rows(h.shape.clay, h.index, 3, h.valid)
        return [(r + g + b) * (1.0 / 3.0)]

    def transfer(self, scene: mi.Scene, shape: Any, *, options: MarchOptions, seed: int = 0) -> mi.Float:
        """The transfer P of every surfel side for the surfels' current geometry, flat
        [N, 2, 9] (:func:`~mi_claygs.render.transfer.clay_transfer` with these options; the
        rays leave ``transfer_offset``, or 3% of the bounding radius, from the centres).

        Args:
            scene, shape: the scene and its ``surfels`` shape.
            options: traversal options of the transfer rays.
            seed: seed of the rays' rotations.
        """
        o = self.options
        offset = o.transfer_offset if o.transfer_offset is not None else 0.03 * bounding_radius(shape)
        return clay_transfer(scene, shape, rays=o.transfer_rays, offset=offset,
                             reflectance=o.reflectance, options=options, seed=seed)

    # ------------------------------------------------------------ shading

    def shade(self, light: Any, gbuffer: Features, blend: list, surface: BlendedSurface,
              secondary: Features, refl: list | None) -> Shading:
        """Shades a blend (differentiable in ``blend`` and the light; the shadow ray's
        ``refl`` is not differentiated).

        Args:
            light: the prefiltered environment (``None`` will do with the ``sh`` light).
            gbuffer: layout of ``blend``, with :meth:`add_features`'s channels.
            blend: the camera rays' blended channels.
            surface: the surface decoded from ``blend``.
            secondary: layout of ``refl``, with ``one`` and ``normal``
                (:func:`~mi_claygs.render.transfer.shadow_features`), with ``shadows``.
            refl: the shadow rays' blend, with ``shadows``.
        """
        o = self.options
        albedo = mi.Color3f(o.reflectance)
        if o.shading == "forward":
            # sum_i w_i E(N_s,i) = sum_k c_k sum_i w_i Y_k(N_s,i): the light after the blend.
            basis = gbuffer.slice(blend, "clay_basis")
            coeffs = self.light_coefficients(light, dr.width(surface.alpha))
            rgb = dr.maximum(mi.Color3f(*sh_combine_rgb(coeffs, basis)), 0.0) * surface.inv
            if o.albedo == "surfels":   # rho_i is inside the blended basis
                (rho,) = gbuffer.slice(blend, "clay_albedo")
                albedo = mi.Color3f(rho * surface.inv)
                diff = rgb
            else:
                diff = albedo * rgb
        else:
            diff = albedo * self.irradiance(light, surface.n_s)
        chi = mi.Float(1.0)
        if o.shadows:   # this sample's shadow ray
            (occ,) = secondary.slice(refl, "one")
            occ = dr.detach(dr.clip(occ, 0.0, 1.0))
            n_h = dr.detach(mi.Vector3f(*secondary.slice(refl, "normal")))
            n_h = n_h * dr.rsqrt(dr.maximum(dr.squared_norm(n_h), 1e-20))
            bounce = albedo * self.irradiance(light, n_h)
            chi = 1.0 - occ
            diff = diff * chi + albedo * dr.select(occ > 1e-4, bounce, 0.0) * occ
        return Shading(albedo, mi.Float(0.0), mi.Float(1.0), diff, mi.Color3f(0.0), chi,
                       mi.Color3f(0.0))
