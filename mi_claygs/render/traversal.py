"""Ray-surfel traversal and front-to-back compositing: the one place that marches rays.

Every integrator of the package renders through :func:`march`. A camera ray is
traced against the ``surfels`` proxy; at each proxy hit the exact 2DGS
intersection is recomputed (:func:`eval_hit`), the integrator's per-hit
*features* f_i are blended with weights w_i = alpha_i T_i, and the ray is
re-launched just past the hit::

    B = sum_i w_i f_i,   w_i = alpha_i prod_{j<i} (1 - alpha_j),
    alpha_i = min(sigmoid(o_i) G^_i(u, v), alpha_max),
    G^ = (G - G_k) / (1 - G_k) for u^2 + v^2 < kappa^2, else 0,  G = exp(-(u^2 + v^2)/2).

Re-launching
    A fixed re-launch offset loses hits on nearly coplanar surfels. We skip the
    surfel hit last *by identity*: the ray restarts a tiny distance (a few ulp of
    the coordinates) past the hit, and if it meets the same surfel again the
    distance grows fourfold until it is past. Two surfels closer than that
    distance along the ray composite as one: exact duplicates, exactly
    coplanar surfels (hence :meth:`SurfelSet.on_mesh` uses interpolated
    normals, and densification must jitter clones), or, rarely, a ray through
    the line where two surfel planes cross.

Differentiation (PRB style, no AD through the loop)
    The backward pass re-traces the same hits front to back, knowing the final
    blend B from the primal pass. With the running partial blend B_<=i and the
    adjoint dB of B, the derivatives are local to each hit::

        dL/df_i = w_i dB,
        dL/dalpha_i = T_i <dB, f_i> - <dB, B - B_<=i> / (1 - alpha_i),

    and are pushed into the surfel parameters with ``dr.backward_from``. The
    forward-mode twin accumulates dB = sum_i w_i df_i + f_i dw_i with
    dw_i = T_i dalpha_i - w_i sum_{j<i} dalpha_j / (1 - alpha_j).

Median depth (2DGS): the depth of the last hit while the transmittance
before it is above 0.5; its derivative flows to that hit's depth only.

Hits outside the cut-off
    The proxy is larger than the cut-off disk (a triangle or a quad around
    it), so some proxy hits land outside it: they add nothing, and they count
    neither towards ``max_hits`` nor as the median depth's hit. What a march
    computes therefore does not depend on the proxy's shape (but for rounding:
    the proxies' hit distances round differently, so the re-launch points,
    and which of two surfels a few ulp apart along a ray merge, can differ).

Replaying the hits (``MarchOptions.record``)
    A primal march can record, per ray, the surfels it composited (those met
    inside their cut-off), in order. The backward pass then replays them from
    the record instead of tracing the rays again: the same hits in the same
    order, less the proxy hits outside the cut-off (they add exactly nothing),
    so the same gradients without a single proxy ray cast.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Sequence

import drjit as dr
import mitsuba as mi

from .hits import FeatureFn, FeatureGroup, Hit, adjoint_surrogate, eval_groups, eval_hit

__all__ = ["NO_SURFEL", "RECORD_LIMIT", "FeatureFn", "FeatureGroup", "Hit", "MarchOptions",
           "MarchResult", "eval_hit", "march", "march_groups"]

#: Sentinel for "no surfel hit yet".
NO_SURFEL = 0xFFFFFFFF

#: The most entries (rays x ``max_hits``, 4 bytes each) a march's hit record may take (512 MB:
#: an 800 x 800 view at one sample per pixel and 128 hits fits); a larger render is not
#: recorded and its adjoint traces the rays again.
RECORD_LIMIT = 1 << 27


@dataclass(frozen=True)
class MarchOptions:
    """Knobs of :func:`march`.

    Attributes:
        max_hits: hit budget per ray; compositing stops after this many surfels.
        min_transmittance: stop once the transmittance falls below this.
        alpha_max: upper clamp of alpha_i (keeps 1/(1 - alpha) bounded).
        eps_rel: first re-launch distance past a hit, relative to the magnitude
            of the coordinates and the distance (about half an ulp of float32:
            most re-launches then need one growth step, but hits closer than
            that along the ray are the only ones merged).
        max_retries: growth steps of the re-launch distance before a ray gives up.
        median: also compute the 2DGS median depth.
        detach: surfel parameters to treat as constants in the intersection
            (alpha, depth): any of ``"p"`` (centres), ``"t"`` (rotations),
            ``"s"`` (scales), ``"o"`` (opacities); with ``"n"`` the shading normal is
            detached too.
            The optimiser uses it to keep one loss from moving the geometry.
        coherent: tell Embree that neighbouring lanes trace neighbouring rays on every query
            (camera rays generated in pixel blocks, :func:`~mi_claygs.render.base.block_order`:
            its packet traversal then shares the BVH nodes); otherwise only the first query of
            each ray is marked coherent.
        record: a primal march records the hits that its backward pass will replay
            instead of tracing the rays again (same gradients; ``max_hits`` UInt32 per
            ray while the primal result is kept; not beyond :data:`RECORD_LIMIT`).
    """

    max_hits: int = 256
    min_transmittance: float = 1e-3
    alpha_max: float = 0.99
    eps_rel: float = 3e-8
    max_retries: int = 12
    median: bool = False
    detach: frozenset = frozenset()
    record: bool = False
    coherent: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "detach", frozenset(self.detach))
        if not self.detach <= {"p", "t", "s", "n", "o"}:
            raise ValueError(f"MarchOptions: detach={sorted(self.detach)} may only hold 'p', 't', 's', "
                             "'n', 'o'")
        if self.max_hits < 1:
            raise ValueError(f"MarchOptions: max_hits={self.max_hits} must be >= 1")
        if not 0.0 <= self.min_transmittance < 1.0:
            raise ValueError(f"MarchOptions: min_transmittance={self.min_transmittance} must be in [0, 1)")
        if not 0.0 < self.alpha_max < 1.0:
            raise ValueError(f"MarchOptions: alpha_max={self.alpha_max} must be in (0, 1)")
        if not self.eps_rel > 0:
            raise ValueError(f"MarchOptions: eps_rel={self.eps_rel} must be > 0")


@dataclass
class MarchResult:
    """Output of :func:`march`.

    Attributes:
        blend: the blended features B (list of Float, one per channel).
        transmittance: final transmittance T (so alpha = 1 - T).
        hits: number of surfels composited per lane.
        median_t: median depth (0 where no hit), if requested.
        median_k: index (0-based, in hit order) of the median hit, if requested.
        record: the recorded surfel ids (``MarchOptions.record``): slot k of ray j at
            ``k * rays + j``; None if not recorded.
        recorded: hits recorded per ray.
        median_slot: the median hit's slot in the record.
    """

    blend: list
    transmittance: mi.Float
    hits: mi.UInt32
    median_t: mi.Float | None = None
    median_k: mi.UInt32 | None = None
    record: mi.UInt32 | None = None
    recorded: mi.UInt32 | None = None
    median_slot: mi.UInt32 | None = None


def march(mode: dr.ADMode, scene: mi.Scene, shape: Any, ray: mi.Ray3f, active: mi.Bool,
          features: FeatureFn, n_features: int, *, options: MarchOptions = MarchOptions(),
          primal: MarchResult | None = None, grad_blend: Sequence[mi.Float] | None = None,
          grad_median: mi.Float | None = None) -> MarchResult | list:
    """Marches rays through the surfels, blending ``features`` front to back.

    Args:
        mode: ``Primal`` (returns a :class:`MarchResult`), ``Backward``
            (accumulates parameter gradients from ``grad_blend`` /
            ``grad_median``; returns nothing useful) or ``Forward`` (returns
            ``(dB, d_median)``: the blend's and median depth's derivatives from
            the parameters' gradients).
        scene: the scene; hits on shapes other than ``shape`` end the ray.
        shape: the ``surfels`` shape.
        ray: rays (unit directions). Only origin and direction are used.
        active: lanes to trace.
        features: per-hit feature function, returning ``n_features`` Floats;
            it must be differentiable in the surfel parameters.
        n_features: number of channels ``features`` returns.
        options: see :class:`MarchOptions`.
        primal: the primal pass's result (required in Backward mode, and in
            Forward mode with the median depth).
        grad_blend: adjoint of the blend, one Float per channel (Backward).
        grad_median: adjoint of the median depth (Backward, optional).
    """
    group = FeatureGroup(features, n_features, options.detach)
    return _march(mode, scene, shape, ray, active, [group], options, primal,
                  None if grad_blend is None else [grad_blend], [grad_median])


def march_groups(mode: dr.ADMode, scene: mi.Scene, shape: Any, ray: mi.Ray3f, active: mi.Bool,
                 groups: Sequence[FeatureGroup], *, options: MarchOptions = MarchOptions(),
                 primal: Sequence[MarchResult] | None = None,
                 grad_blend: Sequence[Sequence[mi.Float]] | None = None,
                 grad_median: Sequence[mi.Float | None] | None = None) -> list[MarchResult] | None:
    """:func:`march` for several feature groups along the same rays: one traversal, each group
    blended with the same weights; in Backward mode each group's adjoint (``grad_blend[k]``,
    ``grad_median[k]``) reaches the surfels through its own ``detach`` set. Equals one
    :func:`march` per group (``options.detach`` is ignored). Primal mode returns one
    :class:`MarchResult` per group (they share transmittance, hits and median depth); Backward
    mode takes them as ``primal``. Forward mode is not supported."""
    if mode == dr.ADMode.Forward:
        raise NotImplementedError("march_groups(): forward mode is not supported; use march() per group")
    whole = None
    if primal is not None:
        whole = replace(primal[0], blend=[b for r in primal for b in r.blend])
    out = _march(mode, scene, shape, ray, active, list(groups), options, whole,
                 grad_blend and [list(g) for g in grad_blend],
                 list(grad_median) if grad_median is not None else [None] * len(groups))
    if mode != dr.ADMode.Primal:
        return None
    results, start = [], 0
    for g in groups:
        results.append(replace(out, blend=out.blend[start:start + g.count]))
        start += g.count
    return results


def _march(mode: dr.ADMode, scene: mi.Scene, shape: Any, ray: mi.Ray3f, active: mi.Bool,
           groups: list[FeatureGroup], options: MarchOptions, primal: MarchResult | None,
           grad_blend: list | None, grad_median: list) -> MarchResult | list:
    """The traversal of :func:`march` and :func:`march_groups` (the feature groups' channels
    concatenated in ``primal.blend``; ``grad_blend`` and ``grad_median`` per group)."""
    n_features = sum(g.count for g in groups)
    is_primal = mode == dr.ADMode.Primal
    is_backward = mode == dr.ADMode.Backward
    if is_backward and (primal is None or grad_blend is None):
        raise ValueError("march(): Backward mode needs the primal result and grad_blend")
    if mode == dr.ADMode.Forward and options.median and primal is None:
        raise ValueError("march(): Forward mode with the median depth needs the primal result")
    o = mi.Point3f(dr.detach(ray.o))
    d = mi.Vector3f(dr.detach(ray.d))
    # The scene to intersect: the surfels' own BVH where they have one (Surfels.set_own_bvh).
    trace_scene, target, by_instance = (shape.tracing(scene) if hasattr(shape, "tracing")
                                        else (scene, mi.ShapePtr(shape), False))
    shift = getattr(shape, "proxy_shift", 1)   # proxy primitives per surfel: 1 << shift
    scale = dr.max(dr.abs(o)) + 1.0
    median = options.median
    coherent = mi.Bool(options.coherent)
    zeros = lambda: [mi.Float(0.0) for _ in range(n_features)]  # noqa: E731
    # Each group's channels in the concatenated blend.
    spans, start = [], 0
    for g in groups:
        spans.append(range(start, start + g.count))
        start += g.count

    if not is_primal and median:
        k_med = primal.median_k
    if is_backward:
        B_final = [mi.Float(b) for b in primal.blend]
        dB = [mi.Float(g) for gb in grad_blend for g in gb]
        d_med = [mi.Float(g) if (median and g is not None) else None for g in grad_median]
        if primal.record is not None:
            _replay(shape, o, d, active, groups, spans, options, primal, B_final, dB, d_med)
            return MarchResult(blend=B_final, transmittance=primal.transmittance, hits=primal.hits)
    n_rays = max(dr.width(o), dr.width(active))
    record = is_primal and options.record and n_rays * options.max_hits <= RECORD_LIMIT
    if record:
        rec = dr.empty(mi.UInt32, n_rays * options.max_hits)
        lane = dr.arange(mi.UInt32, n_rays)

    # ------------------------------ loop state ------------------------------
    state = (
        mi.Bool(active),            # Lanes still marching
        mi.Float(0.0),              # t_launch: distance of the current ray segment's origin
        mi.Float(0.0),              # t_last: distance of the last composited hit
        mi.UInt32(NO_SURFEL),       # last_id: surfel composited last (skipped on re-hit)
        mi.Float(0.0),              # eps: current re-launch distance past t_last
        mi.UInt32(0),               # retries: re-launch growth steps so far
        mi.Float(1.0),              # T: transmittance before the next hit
        mi.UInt32(0),               # hits: surfels composited
        zeros(),                    # B: blend so far (primal) / partial blend (backward)
        zeros(),                    # dB: tangent of the blend (forward)
        mi.Float(0.0),              # S: sum_{j<i} dalpha_j / (1 - alpha_j) (forward)
        mi.Float(0.0),              # median_t
        mi.UInt32(0),               # median_k
        mi.UInt32(0),               # kept: hits recorded (record)
        mi.UInt32(0),               # med_slot: the median hit's slot in the record
    )

    def cond(active, *_):
        return active

    def body(active, t_launch, t_last, last_id, eps, retries, T, hits, B, dBf, S, med_t, med_k,
             kept, med_slot):
        seg = mi.Ray3f(dr.fma(d, t_launch, o), d)
        pi = trace_scene.ray_intersect_preliminary(seg, coherent=coherent | (t_launch == 0.0), active=active)
        active = active & pi.is_valid() & ((pi.instance if by_instance else pi.shape) == target)
        sid = pi.prim_index >> shift

        # Met the surfel composited last again: step further past it.
        again = active & (sid == last_id)
        eps[again] = eps * 4.0
        retries[again] = retries + 1
        t_launch[again] = t_last + eps
        active &= ~(again & (retries > options.max_retries))

        new = active & ~again
        with dr.resume_grad(when=not is_primal):
            hits_g, f = eval_groups(shape, sid, o, d, options.alpha_max, new, groups)
            hit = hits_g[0]
            a = hit.alpha
        a_d = dr.detach(a)
        w = T * a_d

        # Only hits inside the cut-off count (towards the budget, as the median): what lies
        # outside adds nothing, so the result does not depend on the proxy's shape.
        inside = new & hit.valid
        take = None
        if median and is_primal:
            take = inside & (T > 0.5)
            med_t[take] = dr.detach(hit.t)
            med_k[take] = hits
        if record:   # what can contribute: met inside the cut-off, or the median candidate
            keep = inside
            dr.scatter(rec, sid, dr.fma(kept, n_rays, lane), keep)
            if take is not None:
                med_slot[take] = kept
            kept[keep] = kept + 1

        if is_primal:
            for c in range(n_features):
                B[c][new] = dr.fma(w, dr.detach(f[c]), B[c])
        elif is_backward:
            with dr.resume_grad():
                f_d = [dr.detach(fc) for fc in f]
                for c in range(n_features):
                    B[c][new] = dr.fma(w, f_d[c], B[c])
                surrogate = adjoint_surrogate(spans, hits_g, f, f_d, T, a_d, B, B_final, dB, d_med,
                                              (inside & (hits == k_med)) if median else None, new)
                dr.backward_from(surrogate, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        else:  # forward
            with dr.resume_grad():
                extra = [hit.t] if median else []
                # Keep interior gradients: a target (e.g. the depth t) may
                # also lie inside the graph of another (alpha).
                tangents = dr.forward_to(a, *f, *extra, flags=dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput)
            da, df = tangents[0], list(tangents[1:1 + n_features])
            if median:
                med_t[inside & (hits == k_med)] = tangents[-1]  # holds the median's tangent
            dw = T * da - w * S
            for c in range(n_features):
                dBf[c][new] = dBf[c] + w * df[c] + dr.detach(f[c]) * dw
            S[new] = S + da / (1.0 - a_d)

        T[new] = T * (1.0 - a_d)
        t_hit = t_launch + pi.t
        t_last[new] = t_hit
        last_id[new] = sid
        eps[new] = options.eps_rel * (scale + t_hit)
        t_launch[new] = t_hit + eps
        retries[new] = 0
        hits[inside] = hits + 1
        active &= (T > options.min_transmittance) & (hits < options.max_hits)
        return (active, t_launch, t_last, last_id, eps, retries, T, hits, B, dBf, S, med_t, med_k,
                kept, med_slot)

    out = dr.while_loop(state, cond, body, labels=("active", "t_launch", "t_last", "last_id", "eps", "retries", "T",
                         "hits", "B", "dB", "S", "median_t", "median_k", "kept", "med_slot"),
                        label=f"mi_claygs.march ({mode.name})")
    (_, _, _, _, _, _, T, hits, B, dBf, _, med_t, med_k, kept, med_slot) = out
    if record:   # the record's scatter and the results in one kernel (else the loop runs twice)
        dr.eval(B, T, hits, kept, rec, *((med_t, med_k, med_slot) if median else ()))
    if mode == dr.ADMode.Forward:
        return dBf, (med_t if median else None)
    return MarchResult(blend=B, transmittance=T, hits=hits,
                       median_t=med_t if median else None,
                       median_k=med_k if median else None,
                       record=rec if record else None, recorded=kept if record else None,
                       median_slot=med_slot if record and median else None)


def _replay(shape: Any, o: mi.Point3f, d: mi.Vector3f, active: mi.Bool, groups: list,
            spans: list, options: MarchOptions, primal: MarchResult, B_final: list, dB: list,
            d_med: list) -> None:
    """The backward pass of :func:`_march` over the hits its primal pass recorded: no ray is
    traced; each recorded hit is evaluated and back-propagated as the re-trace would."""
    n_rays = dr.width(primal.recorded)
    lane = dr.arange(mi.UInt32, n_rays)
    rec, recorded, med_slot = primal.record, mi.UInt32(primal.recorded), primal.median_slot
    state = (mi.Bool(active) & (recorded > 0), mi.UInt32(0), mi.Float(1.0),
             [mi.Float(0.0) for _ in B_final])

    def body(active, k, T, B):
        sid = dr.gather(mi.UInt32, rec, dr.fma(k, n_rays, lane), active)
        with dr.resume_grad():
            hits_g, f = eval_groups(shape, sid, o, d, options.alpha_max, active, groups)
        a_d = dr.detach(hits_g[0].alpha)
        w = T * a_d
        with dr.resume_grad():
            f_d = [dr.detach(fc) for fc in f]
            for c in range(len(B)):
                B[c][active] = dr.fma(w, f_d[c], B[c])
            surrogate = adjoint_surrogate(spans, hits_g, f, f_d, T, a_d, B, B_final, dB, d_med,
                                          (k == med_slot) if med_slot is not None else None, active)
            dr.backward_from(surrogate, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        T[active] = T * (1.0 - a_d)
        k[active] = k + 1
        active &= k < recorded
        return active, k, T, B

    dr.while_loop(state, lambda active, *_: active, body, labels=("active", "k", "T", "B"),
                  label="mi_claygs.march (Backward, replay)")
