"""Geometry regularisers of the surfels (2DGS): normals from depth, the normal consistency
and where depth edges break it (Dr.Jit, variant-agnostic, differentiable in the renders).

Depths are ``mi.TensorXf`` ``[H, W]`` or ``[H, W, 1]`` ray distances (or planar depths) of one
view's :class:`~mi_claygs.data.cameras.Camera`; every loss returns a ``mi.Float`` of size 1.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import drjit as dr
import mitsuba as mi
import numpy as np

from .tensor_checks import pixel_weights, same_shape

if TYPE_CHECKING:
    from ..data.cameras import Camera


# --------------------------------------------------------------------------
#  Normals from depth, normal consistency (2DGS)
# --------------------------------------------------------------------------

def _pixel_rays(camera: Camera) -> tuple[mi.Vector3f, mi.Float64]:
    """Unit world directions through the pixel centres (row-major, ``H*W`` wide) and the norms
    (double) of their camera-space rays ``((u-cx)/fx, (v-cy)/fy, 1)``: what
    :meth:`~mi_claygs.data.cameras.Camera.ray_directions` and ``pixel_ray_norms`` give, computed
    in double precision on the device, inside the loss's kernels (in NumPy, every call of every
    iteration cost about 15 ms at 256², as much as the rest of the depth normals)."""
    w, h = camera.width, camera.height
    K, R = camera.K, camera.c2w[:3, :3]
    pix = dr.arange(mi.UInt32, w * h)
    x = (mi.Float64(pix % w) + 0.5 - float(K[0, 2])) / float(K[0, 0])
    y = (mi.Float64(pix // w) + 0.5 - float(K[1, 2])) / float(K[1, 1])
    d = [float(R[r, 0]) * x + float(R[r, 1]) * y + float(R[r, 2]) for r in range(3)]
    length = dr.sqrt(dr.square(d[0]) + dr.square(d[1]) + dr.square(d[2]))
    dirs = mi.Vector3f(*(mi.Float(c / length) for c in d))
    return dirs, dr.sqrt(1.0 + dr.square(x) + dr.square(y))


def depth_to_points(depth: mi.TensorXf, camera: Camera, *, kind: str = "ray_distance",
                    near_clip: float = 0.0) -> mi.Vector3f:
    """Back-projects a depth map to world points (differentiable in ``depth``).

    Args:
        depth: ``[H, W]`` or ``[H, W, 1]``.
        camera: the view's :class:`mi_claygs.data.cameras.Camera`.
        kind: ``'ray_distance'`` (distance along the pixel ray) or ``'planar'``
            (camera z), see :mod:`mi_claygs.data.cameras`.
        near_clip: distance of the plane ray distances start from. Mitsuba's
            ``perspective`` sensor starts rays on its near plane, so depth AOVs
            (``aov``, ``claygs_clay``) rendered through ``camera.sensor()`` need
            the sensor's ``near_clip`` (default 0.01) here; 0 = from the camera
            centre. Ignored for ``'planar'``.

    Returns:
        World points, a ``mi.Vector3f`` of width ``H*W`` (row-major pixels).
    """
    h, w = camera.height, camera.width
    if tuple(depth.shape) not in ((h, w), (h, w, 1)):
        raise ValueError(f"depth_to_points(): depth has shape {tuple(depth.shape)} but the "
                         f"camera is {w}x{h}; pass the depth map of this view")
    if kind not in ("ray_distance", "planar"):
        raise ValueError(f"depth_to_points(): kind={kind!r}; use 'ray_distance' or 'planar'")
    d, norms = _pixel_rays(camera)
    t = depth.array
    if kind == "planar":
        t = t * mi.Float(norms)
    elif near_clip:
        t = t + mi.Float(float(near_clip) * norms)
    o = camera.center
    return mi.Vector3f(float(o[0]), float(o[1]), float(o[2])) + d * t


def _check_step(step: int, fn: str) -> None:
    if not (isinstance(step, (int, np.integer)) and step >= 1):
        raise ValueError(f"{fn}(): step={step!r}; give the stencil's reach in pixels, an integer "
                         f">= 1 (1: 2DGS's central differences)")


def depth_to_normal(depth: mi.TensorXf, camera: Camera, *, kind: str = "ray_distance",
                    near_clip: float = 0.0, step: int = 1) -> mi.TensorXf:
    """World-space normals from a depth map by central differences (2DGS's ``depth_to_normal``).

    ``n = normalize((P[y+k,x] - P[y-k,x]) x (P[y,x+k] - P[y,x-k]))`` of the
    back-projected points P, k = ``step`` (2DGS: 1); with OpenCV image axes (x right, y down)
    this faces the camera, like the ``claygs_clay`` normal AOV. Pixels within k of the image
    border, or with a stencil neighbour of depth <= 0 (no surface), get the zero vector.

    Args:
        depth: ``[H, W]`` or ``[H, W, 1]`` (differentiable).
        camera: the view's :class:`~mi_claygs.data.cameras.Camera`.
        kind: see :func:`depth_to_points`.
        near_clip: see :func:`depth_to_points`.
        step: the stencil's reach k in pixels. A wider stencil gives the depth's normal at a
            coarser scale, whose gradient moves depth k pixels away (``--normal-scales``).

    Returns:
        ``[H, W, 3]`` unit normals (zero where undefined).
    """
    _check_step(step, "depth_to_normal")
    h, w = camera.height, camera.width
    p = depth_to_points(depth, camera, kind=kind, near_clip=near_clip)
    idx, valid = _depth_stencil(depth, w, step)
    k = step

    def at(off: int) -> mi.Vector3f:
        return dr.gather(mi.Vector3f, p, mi.UInt32(idx + off), valid)

    nrm = dr.cross(at(k * w) - at(-k * w), at(k) - at(-k))  # down x right: towards the camera
    length = dr.norm(nrm)
    valid &= length > 1e-20
    nrm = dr.select(valid, nrm / dr.maximum(length, 1e-20), 0.0)
    return _interleave3(nrm, h, w)


def _depth_stencil(depth: mi.TensorXf, w: int, step: int = 1) -> tuple[mi.Int32, mi.Bool]:
    """(flat pixel index, whether the pixel is at least ``step`` pixels off the border and its
    four neighbours ``step`` pixels away have a surface: depth > 0) of a ``[H, W]`` /
    ``[H, W, 1]`` depth map ``w`` pixels wide."""
    d_sg = dr.detach(depth.array)
    n = dr.width(d_sg)
    idx = mi.Int32(dr.arange(mi.UInt32, n))
    x, y = idx % w, idx // w
    k = step
    valid = (x >= k) & (x < w - k) & (y >= k) & (y < n // w - k)
    for off in (-k, k, -k * w, k * w):
        valid &= dr.gather(mi.Float, d_sg, mi.UInt32(idx + off), valid) > 0.0
    return idx, valid


#: :func:`depth_edge_weight`: along an axis, a pixel's weight starts to fall where the larger of
#: its two one-sided depth steps exceeds this many times the smaller plus one pixel footprint,
#: and reaches 0 one footprint further.
DEPTH_EDGE_RATIO = 2.0


def depth_edge_weight(depth: mi.TensorXf, camera: Camera, *, kind: str = "ray_distance",
                      near_clip: float = 0.0, ratio: float = DEPTH_EDGE_RATIO,
                      step: int = 1) -> mi.TensorXf:
    """Detached ``[H, W]`` weights in [0, 1] that switch off depth normals taken across edges.

    :func:`depth_to_normal` differences the two neighbours on each axis. Where one of them lies
    on another surface (a strand in front of the one behind, the rim of a fold), that normal is
    meaningless: on a 64² gold knot's *true* depth, 14% of the depth normals are more than 30°
    off the true normals, and pulling rendered normals towards them bends the surfels. Per axis,
    with ``a``, ``b`` the distances from the camera of the pixel's point minus each neighbour's
    (larger and smaller step) and ``f`` one pixel's footprint at the pixel's distance
    (distance / focal length):

    ``e = |a| - ratio |b| - f``,  ``w_axis = clamp(1 - e / f, 0, 1)``

    so a smooth surface (equal steps, or steps under a footprint) keeps weight 1, a jump gets 0,
    and the weight falls linearly in between (the loss stays continuous in the depth). The
    weight is ``w_x w_y``; the border and pixels without a full stencil get 0. On the true depth
    of the 64² benchmark scenes' test views this takes 18% / 4% / 2% of the weight of the gold
    knot's / ceramic torus's / chrome sphere's depth normals, and lowers their weighted mean
    error against the true normals 13.4° → 5.8°, 3.3° → 2.1° and 2.1° → 1.9°.

    The footprint is the on-axis one (off-axis it is about cos² of the angle smaller, 7% at the
    edge of a 30° field of view). A plane seen at more than about 80° from its normal has
    growing steps and falls out too. A step that the expected depth blends over two or more
    pixels has two near-equal steps at its middle pixels and is *not* detected; the median
    depth (``--normal-depth median``) keeps steps sharp.

    Args:
        depth: ``[H, W]`` or ``[H, W, 1]`` (not differentiated).
        camera: the view's :class:`~mi_claygs.data.cameras.Camera`.
        kind: see :func:`depth_to_points`.
        near_clip: see :func:`depth_to_points`.
        ratio: see above (> 1).
        step: the stencil's reach k, as :func:`depth_to_normal`'s: the steps are taken to the
            neighbours k pixels away and the footprint is k pixels'.

    Returns:
        ``[H, W]`` weights for :func:`normal_consistency`'s ``weight``.
    """
    _check_step(step, "depth_edge_weight")
    if not ratio > 1:
        raise ValueError(f"depth_edge_weight(): ratio={ratio}; it must be > 1 (the default is "
                         f"{DEPTH_EDGE_RATIO})")
    h, w = camera.height, camera.width
    depth = dr.detach(depth)
    p = depth_to_points(depth, camera, kind=kind, near_clip=near_clip)
    o = camera.center
    r = dr.norm(p - mi.Vector3f(float(o[0]), float(o[1]), float(o[2])))
    idx, valid = _depth_stencil(depth, w, step)
    valid &= depth.array > 0.0      # its own surface too: the steps are measured from it
    weight = mi.Float(1.0)
    for off, focal in ((step, float(camera.K[0, 0])), (step * w, float(camera.K[1, 1]))):
        s1 = dr.abs(dr.gather(mi.Float, r, mi.UInt32(idx + off), valid) - r)
        s2 = dr.abs(r - dr.gather(mi.Float, r, mi.UInt32(idx - off), valid))
        foot = dr.maximum(step * r / focal, 1e-12)
        e = dr.maximum(s1, s2) - ratio * dr.minimum(s1, s2) - foot
        weight *= dr.clip(1.0 - e / foot, 0.0, 1.0)
    return mi.TensorXf(dr.select(valid, weight, 0.0), (h, w))


def _interleave3(v: mi.Vector3f, h: int, w: int) -> mi.TensorXf:
    """``[H*W]`` vector → ``[H, W, 3]`` tensor (gathers, so AD needs no scatter)."""
    j = dr.arange(mi.UInt32, 3 * h * w)
    pix, comp = j // 3, j % 3
    out = dr.select(comp == 0, dr.gather(mi.Float, v.x, pix),
                    dr.select(comp == 1, dr.gather(mi.Float, v.y, pix),
                              dr.gather(mi.Float, v.z, pix)))
    return mi.TensorXf(out, (h, w, 3))


def normal_consistency(rendered_normal: mi.TensorXf, depth_normal: mi.TensorXf,
                       alpha: mi.TensorXf, weight: mi.TensorXf | None = None, *,
                       step: int = 1) -> mi.Float:
    """2DGS's normal consistency ``1 - <n_rendered, n_depth>``, alpha-weighted.

    ``L = sum_p a_p v_p (1 - <N_p, n_p>) / sum_p a_p v_p`` with ``v`` = 1 where
    ``depth_normal`` is defined (non-zero) and ``a_p = sg(min alpha)`` over the pixel and
    the four neighbours its depth normal differences (detached, as 2DGS weights by the
    pixel's alpha). The minimum makes the loss continuous: a depth normal switches on
    when a neighbour's alpha crosses the depth AOV's threshold, and at that moment its
    weight is that small alpha, not the pixel's own (with the pixel's alpha alone,
    finite differences of the loss jump at silhouettes). ``rendered_normal`` is used as
    rendered: alpha-blended and *not* renormalised, so a partly transparent pixel also
    pays for its missing opacity, as in 2DGS.

    Args:
        rendered_normal: ``[H, W, 3]`` alpha-blended surfel normals.
        depth_normal: ``[H, W, 3]`` from :func:`depth_to_normal` of the rendered depth.
        alpha: ``[H, W]`` or ``[H, W, 1]`` accumulated opacity.
        weight: optional ``[H, W]`` or ``[H, W, 1]`` per-pixel factor (detached), e.g.
            :func:`depth_edge_weight` to leave out depth normals taken across edges.
        step: the stencil reach that ``depth_normal`` was taken with
            (:func:`depth_to_normal`'s ``step``): the alpha minimum runs over the four
            neighbours that far away.

    Returns:
        ``mi.Float`` of size 1 (0 when no pixel is covered).
    """
    _check_step(step, "normal_consistency")
    h, w, c = same_shape(rendered_normal, depth_normal, "normal_consistency")
    if c != 3:
        raise ValueError(f"normal_consistency(): normals have {c} channels; expected 3")
    a = dr.detach(pixel_weights(alpha, h, w, "normal_consistency"))
    pix = dr.arange(mi.UInt32, h * w)
    x, y = pix % w, pix // w
    k = step
    inner = (x >= k) & (x < w - k) & (y >= k) & (y < h - k)
    a_min = mi.Float(a)
    for off in (-k, k, -k * w, k * w):
        a_min = dr.minimum(a_min, dr.gather(mi.Float, a, mi.UInt32(mi.Int32(pix) + off), inner))

    def comp(t: mi.TensorXf, i: int) -> mi.Float:
        return dr.gather(mi.Float, t.array, pix * 3 + i)
    dot = sum(comp(rendered_normal, i) * comp(depth_normal, i) for i in range(3))
    nd2 = sum(dr.square(comp(depth_normal, i)) for i in range(3))
    wgt = dr.select(inner & (dr.detach(nd2) > 0.25), a_min, 0.0)
    if weight is not None:
        wgt *= dr.detach(pixel_weights(weight, h, w, "normal_consistency", what="weight"))
    return dr.sum(wgt * (1.0 - dot)) / dr.maximum(dr.sum(wgt), 1e-12)


__all__ = ["depth_to_points", "depth_to_normal", "depth_edge_weight", "normal_consistency",
           "DEPTH_EDGE_RATIO"]
