"""One ray-surfel hit: the exact 2DGS intersection and what a march does with it.

:func:`eval_hit` recomputes the exact intersection of a ray with the surfel that the proxy
reported; :func:`eval_groups` evaluates every feature group's per-hit features there (one
intersection per distinct detach set); :func:`adjoint_surrogate` is the PRB-style adjoint of
one composited hit (see :mod:`mi_claygs.render.traversal` for the formulas). The march
(:func:`~mi_claygs.render.traversal.march`) and its replay of recorded hits share them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import drjit as dr
import mitsuba as mi

from ..shape import frame


class Hit:
    """The exact intersection of a ray with one surfel (Dr.Jit arrays, one per lane).

    Attributes:
        index: surfel index (UInt32).
        t: distance along the (unit) ray direction from the ray origin.
        p: intersection point.
        d: ray direction.
        normal: unit surfel normal flipped to face the ray origin (geometry).
        shading_normal: the same normal, differentiable in the rotation even
            when the intersection's rotation is detached (unless ``"n"`` is).
        u, v: local coordinates in units of the scales.
        gauss: G^ with the smooth cut-off.
        alpha: min(opacity G^, alpha_max).
        front: the ray meets the side the surfel's stored normal points to.
        valid: the ray meets the plane inside the cut-off.
    """

    __slots__ = ("index", "t", "p", "d", "normal", "shading_normal", "u", "v", "gauss", "alpha",
                 "valid", "front", "shape")

    def __init__(self, **kw: Any) -> None:
        for k, v in kw.items():
            setattr(self, k, v)


def eval_hit(shape: Any, index: mi.UInt32, o: mi.Point3f, d: mi.Vector3f,
             alpha_max: float, active: mi.Bool, detach: frozenset = frozenset()) -> Hit:
    """Exact 2DGS ray-surfel intersection, differentiable in the surfel parameters.

    Args:
        shape: the ``surfels`` shape.
        index: surfel index per lane.
        o, d: ray origin and unit direction per lane.
        alpha_max: alpha clamp.
        active: lanes to evaluate.
        detach: see :class:`~mi_claygs.render.traversal.MarchOptions`.
    """
    p = dr.gather(mi.Point3f, shape.centers.array, index, active)
    q = dr.gather(mi.Vector4f, shape.quaternions.array, index, active)
    s = dr.exp(dr.gather(mi.Vector2f, shape.log_scales.array, index, active))
    if detach:
        p = dr.detach(p) if "p" in detach else p
        s = dr.detach(s) if "s" in detach else s
        q_shading = dr.detach(q) if "n" in detach else q
        q = dr.detach(q) if "t" in detach else q
    tu, tv, n = frame(q)
    logit = dr.gather(mi.Float, shape.opacity_logits.array, index, active)
    opacity = dr.rcp(1.0 + dr.exp(-(dr.detach(logit) if "o" in detach else logit)))

    denom = dr.dot(d, n)
    ok = active & (dr.abs(denom) > 1e-9)
    t = dr.dot(p - o, n) / dr.select(ok, denom, 1.0)
    x = dr.fma(d, t, o)
    dx = x - p
    u = dr.dot(dx, tu) / s.x
    v = dr.dot(dx, tv) / s.y
    r2 = dr.fma(u, u, v * v)
    kappa2 = shape.kappa * shape.kappa
    g_k = dr.exp(-0.5 * kappa2)
    g = (dr.exp(-0.5 * r2) - g_k) / (1.0 - g_k)
    ok &= r2 < kappa2
    g = dr.select(ok, g, 0.0)
    alpha = dr.minimum(opacity * g, alpha_max)
    normal = dr.select(denom > 0, -n, n)
    shading_normal = normal
    if detach and ("t" in detach) != ("n" in detach):
        n_s = frame(q_shading)[2]
        shading_normal = dr.select(denom > 0, -n_s, n_s)
    return Hit(index=index, t=t, p=x, d=d, normal=normal, shading_normal=shading_normal, u=u, v=v,
               gauss=g, alpha=alpha, valid=ok, front=~(denom > 0), shape=shape)


FeatureFn = Callable[[Hit], Sequence[Any]]  # per-hit Floats


@dataclass(frozen=True)
class FeatureGroup:
    """One integrator's share of a march that blends several integrators' features at once
    (:func:`~mi_claygs.render.traversal.march_groups`): its per-hit features, their count, and
    the surfel parameters its gradients treat as constants (``detach``, as
    :attr:`~mi_claygs.render.traversal.MarchOptions.detach`)."""

    features: FeatureFn
    count: int
    detach: frozenset = frozenset()


def eval_groups(shape: Any, sid: mi.UInt32, o: mi.Point3f, d: mi.Vector3f, alpha_max: float,
                active: mi.Bool, groups: Sequence[FeatureGroup]) -> tuple[list, list]:
    """Every group's intersection and features at surfel ``sid``: (one :class:`Hit` per group,
    the groups' feature channels concatenated). Groups with equal detach sets share one
    intersection."""
    by_detach: dict = {}
    hits_g, f = [], []
    for g in groups:
        if g.detach not in by_detach:
            by_detach[g.detach] = eval_hit(shape, sid, o, d, alpha_max, active, g.detach)
        hits_g.append(by_detach[g.detach])
        fg = list(g.features(hits_g[-1]))
        if len(fg) != g.count:
            raise ValueError(f"march(): features returned {len(fg)} channels, expected {g.count}")
        f += fg
    return hits_g, f


def adjoint_surrogate(spans: Sequence[range], hits_g: list, f: list, f_d: list, T: mi.Float,
                      a_d: mi.Float, B: list, B_final: list, dB: list, d_med: list,
                      at_median: mi.Bool, new: mi.Bool) -> mi.Float:
    """The adjoint of one composited hit as a surrogate whose gradient (``dr.backward_from``)
    is that hit's share of the parameter gradients: dL/df_i = w_i dB and dL/dalpha_i =
    T_i <dB, f_i> - <dB, B - B_<=i> / (1 - alpha_i) per group (``spans``: its channels; its
    alpha carries its own detach set), plus the median depth's adjoint ``d_med[k]`` where
    ``at_median``. ``B`` is the partial blend B_<=i, ``f_d`` the detached features."""
    w = T * a_d
    surrogate = mi.Float(0.0)
    for k, span in enumerate(spans):
        dot_f = sum(dB[c] * f_d[c] for c in span)
        resid = sum(dB[c] * (B_final[c] - B[c]) for c in span)
        g_alpha = T * dot_f - resid / (1.0 - a_d)
        part = g_alpha * hits_g[k].alpha
        for c in span:
            part += (w * dB[c]) * f[c]
        if d_med[k] is not None:
            part += dr.select(at_median, d_med[k], 0.0) * hits_g[k].t
        surrogate = part if k == 0 else surrogate + part
    return dr.select(new & dr.isfinite(surrogate), surrogate, 0.0)
