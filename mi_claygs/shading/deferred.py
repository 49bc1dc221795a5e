"""What the deferred shadings of a blended G-buffer share: the surface a pixel's blend decodes
to, and the shading they give back.

A camera ray's traversal blends per-hit channels B = sum_i w_i f_i (see
:mod:`mi_claygs.render.traversal`); the shadings read the channels they need by key from the
blend through its feature layout (:class:`mi_claygs.render.features.Features`), so one blend
can feed more than one shading. Every layout they read holds the channels ``one`` (alpha) and
``normal`` (the blended unit normals, facing the camera).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import drjit as dr
import mitsuba as mi


class FeatureLayout(Protocol):
    """Where each feature's channels lie in a blend (:class:`mi_claygs.render.features.Features`
    is one): all the shading needs of the traversal's output."""

    def slice(self, blend: list, key: str) -> list: ...


class BlendedSurface(NamedTuple):
    """The surface of one pixel, decoded from its blend (one lane per pixel sample).

    Attributes:
        alpha: accumulated opacity, sum_i w_i.
        inv: 1 / max(alpha, 1e-4), which turns a blended attribute into its mean.
        n: the blended normal (not renormalised: the ``normal`` AOV).
        v: unit direction towards the camera (not differentiated).
        covered: the ray met enough surfel to have a surface (alpha and |n| not ~0).
        n_s: N_smooth = normalize((1 - lam) sg(n) + lam n) where covered, else ``v``.
    """

    alpha: mi.Float
    inv: mi.Float
    n: mi.Vector3f
    v: mi.Vector3f
    covered: mi.Bool
    n_s: mi.Vector3f


def blended_surface(features: FeatureLayout, blend: list, direction: mi.Vector3f,
                    lam: Any) -> BlendedSurface:
    """Decodes the surface of a blend whose layout ``features`` holds ``one`` and ``normal``.

    Args:
        features: the blend's feature layout.
        blend: the blended channels (differentiable: the shading's gradients flow back to it).
        direction: the camera rays' directions (detached here).
        lam: lambda of N_smooth (a Float, or a Python float).
    """
    (alpha,) = features.slice(blend, "one")
    inv = dr.rcp(dr.maximum(alpha, 1e-4))
    n = mi.Vector3f(*features.slice(blend, "normal"))
    v = -mi.Vector3f(dr.detach(direction))
    covered = (alpha > 1e-4) & (dr.squared_norm(dr.detach(n)) > 1e-12)
    n_s = (1.0 - lam) * dr.detach(n) + lam * n
    n_s = dr.select(covered, n_s, v) * dr.rsqrt(dr.maximum(dr.squared_norm(n_s), 1e-20))
    n_s = dr.select(covered, n_s, v)
    return BlendedSurface(alpha, inv, n, v, covered, n_s)


class Shading(NamedTuple):
    """What a deferred shading gives per lane: the parts of the radiance and the material it
    shaded (the integrator's AOVs), all *not* premultiplied by alpha.

    Attributes:
        albedo: the base colour (RGB).
        metallic, roughness: the material's (0 and 1 for clay).
        diffuse, specular: the two parts of the outgoing radiance (RGB).
        visibility: chi, the visibility of the environment along the secondary ray (1: none
            traced).
        indirect: L_ind, the indirect light where chi = 0 (RGB).
    """

    albedo: mi.Color3f
    metallic: mi.Float
    roughness: mi.Float
    diffuse: mi.Color3f
    specular: mi.Color3f
    visibility: mi.Float
    indirect: mi.Color3f
