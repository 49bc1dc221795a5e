"""Split-sum GGX shading of a blended principled G-buffer (the reflective branch, RGS).

Per pixel, from the blended albedo Lambda, metallic M, roughness R and the surface's
N_s (:func:`mi_claygs.shading.deferred.blended_surface`)::

    w_r  = reflect(-v, N_s),   F0 = 0.04 (1 - M) + Lambda M
    S    = F0 A(n.v, R) + B(n.v, R)                      (pre-integrated GGX, DFG table)
    spec = S (L_pre(w_r, R) chi + L_ind (1 - chi))
    diff = (1 - M) Lambda E(N_s) (1 - S if energy_conserving)

chi is the visibility of the environment along w_r (the opacity of the surfels, or of a mesh,
that the secondary ray met), L_ind the indirect light: the blended per-surfel indirect colours
(``indirect="sh"``) or those met along the reflected ray (``"traced"``).
"""

from __future__ import annotations

from typing import Any

import drjit as dr
import mitsuba as mi

from .deferred import BlendedSurface, FeatureLayout, Shading
from .ggx import DFG



def reflect(d: mi.Vector3f, n: mi.Vector3f) -> mi.Vector3f:
    """Mirror direction of the incoming direction ``d`` about the normal ``n``."""
    return d - 2.0 * dr.dot(d, n) * n


def shade_split_sum(light: Any, dfg: DFG, gbuffer: FeatureLayout, blend: list, surface: BlendedSurface,
                    secondary: FeatureLayout, refl: list | None, *, indirect: str, visibility: str,
                    visibility_soft: bool, energy_conserving: bool) -> Shading:
    """Shades a blend (differentiable in ``blend``, ``refl`` and the light).

    Args:
        light: the prefiltered environment (:class:`~mi_claygs.shading.envlight.EnvironmentLight`).
        dfg: the pre-integrated GGX table.
        gbuffer: layout of ``blend``, with ``albedo``, ``metallic``, ``roughness`` (and ``ind``
            for ``indirect="sh"``).
        blend: the camera rays' blended channels.
        surface: the surface decoded from ``blend``.
        secondary: layout of ``refl``, with ``one`` (and ``ind`` when traced).
        refl: the reflected rays' blend (``None`` when nothing is traced).
        indirect: ``"sh"`` (L_ind from the blend's ``ind``), ``"traced"`` (from the reflected
            ray's ``ind``, normalised by its opacity) or ``"off"``.
        visibility: ``"surfels"`` or ``"mesh"`` (chi from the reflected ray's opacity ``one``),
            or ``"off"`` (chi = 1).
        visibility_soft: chi = 1 - opacity (differentiable) instead of a step at 0.5.
        energy_conserving: weight the diffuse term by 1 - S.
    """
    inv, n_s, v = surface.inv, surface.n_s, surface.v
    albedo = mi.Color3f(*gbuffer.slice(blend, "albedo")) * inv
    (metallic,) = gbuffer.slice(blend, "metallic")
    (rough,) = gbuffer.slice(blend, "roughness")
    metallic = dr.clip(metallic * inv, 0.0, 1.0)
    rough = dr.clip(rough * inv, 0.0, 1.0)
    n_dot_v = dr.clip(dr.dot(n_s, v), 1e-4, 1.0)
    wr = reflect(-v, n_s)
    f0 = 0.04 * (1.0 - metallic) + albedo * metallic
    A, B = dfg.eval(n_dot_v, rough)
    S = f0 * A + B
    l_dir = light.specular(wr, rough)
    if visibility == "off":
        chi = mi.Float(1.0)
    else:
        (occ,) = secondary.slice(refl, "one")
        T = 1.0 - occ
        chi = T if visibility_soft else dr.select(T > 0.5, 1.0, 0.0)
    if indirect == "sh":
        l_ind = mi.Color3f(*gbuffer.slice(blend, "ind")) * inv
    elif indirect == "traced":
        (occ,) = secondary.slice(refl, "one")
        l_ind = mi.Color3f(*secondary.slice(refl, "ind")) * dr.rcp(dr.maximum(occ, 1e-4))
    else:
        l_ind = mi.Color3f(0.0)
    spec = S * (l_dir * chi + l_ind * (1.0 - chi))
    kd = (1.0 - metallic) * (1.0 - S if energy_conserving else 1.0)
    diff = albedo * kd * light.irradiance(n_s)
    return Shading(albedo, metallic, rough, diff, spec, chi, l_ind)
