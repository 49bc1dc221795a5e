"""The G-buffer of ``claygs``: the channels each hit contributes to the blends, and where the
secondary rays leave from.

The camera rays blend the layout of :func:`gbuffer_features` (the principled material, the
shaded clay's channels, or both: the shadings read theirs by key and ignore the rest); the one
secondary ray per sample blends :func:`reflected_features` (or the clay's shadow channels,
:func:`~mi_claygs.render.transfer.shadow_features`) and leaves from :func:`surface_point`.
"""

from __future__ import annotations

from typing import Any, Callable

import drjit as dr
import mitsuba as mi

from ..shading.splitsum import reflect
from .clay_shading import ClayShading
from .features import Features, add_distortion_feature, gather_rows, sh_colour
from .traversal import MarchResult


def gbuffer_features(indirect: str, planes: tuple[float, float] | None = None, *,
                     material: bool = True, clay: ClayShading | None = None,
                     lam: Callable[[], Any] | None = None,
                     transfer: Callable[[], mi.Float | None] | None = None) -> Features:
    """Per-hit G-buffer channels (plus indirect SH colours in ``sh`` mode, and the depth
    distortion's channels when ``planes`` = (near, far) is given).

    ``material=False`` leaves out albedo, metallic and roughness (the shaded clay has none);
    ``clay`` adds the channels its shading reads (:meth:`ClayShading.add_features`, given
    ``lam`` and ``transfer``)."""
    f = Features()
    if material:
        f.add("albedo", 3, lambda h: gather_rows(h.shape.albedo, h.index, 3, h.valid))
        f.add("metallic", 1, lambda h: gather_rows(h.shape.metallic, h.index, 1, h.valid))
        f.add("roughness", 1, lambda h: gather_rows(h.shape.roughness, h.index, 1, h.valid))
    if clay is not None:
        clay.add_features(f, lam, transfer)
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


def surface_point(gbuffer: Features, res: MarchResult, ray: mi.Ray3f,
                  offset: Any) -> tuple[mi.Point3f, mi.Vector3f, mi.Bool]:
    """Where a camera ray's secondary ray leaves from.

    Args:
        gbuffer: layout of ``res.blend`` (with ``one`` and ``normal``).
        res: the camera rays' march, with the median depth.
        ray: the camera rays.
        offset: distance above the surface along the normal.

    Returns:
        (just above the surface point at the median depth, the blended unit normal there,
        whether the ray hit enough surfel to have one).
    """
    (alpha,) = gbuffer.slice(res.blend, "one")
    n = dr.normalize(mi.Vector3f(*gbuffer.slice(res.blend, "normal")))
    d = mi.Vector3f(dr.detach(ray.d))
    x = dr.fma(d, res.median_t, mi.Point3f(dr.detach(ray.o))) + n * offset
    return x, n, alpha > 1e-3


def reflected_ray(gbuffer: Features, res: MarchResult, ray: mi.Ray3f,
                  offset: Any) -> tuple[mi.Ray3f, mi.Bool]:
    """Rays along w_r from just above the surface point at the median depth (and whether the
    camera ray has a surface, see :func:`surface_point`)."""
    x, n, hit = surface_point(gbuffer, res, ray, offset)
    wr = dr.normalize(reflect(mi.Vector3f(dr.detach(ray.d)), n))
    return mi.Ray3f(x, wr), hit
