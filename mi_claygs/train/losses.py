"""Differentiable image and geometry losses (Dr.Jit, variant-agnostic).

Images are ``mi.TensorXf`` of shape ``[H, W, C]``; every loss returns a
``mi.Float`` of size 1 (``dr.backward(loss)`` works directly).

This is the **one SSIM used for training**. Evaluation uses scikit-image's
``structural_similarity`` (:func:`mi_claygs.metrics.ssim`); the two agree to
float32 round-off on the image interior (``tests/test_losses.py``).

Border convention (as 3DGS's ``ssim``): the local statistics are Gaussian
filtered with **zero padding** and the SSIM map keeps the image size; the loss
is the mean of the full map. scikit-image instead reflects at the border and
averages only the interior ``window // 2`` pixels from each edge, so the two
means differ by the border pixels' share (use ``crop=window // 2`` in
:func:`ssim` to reproduce scikit-image's mean).

Filtering is separable: the five moment images (x, y, x^2, y^2, xy) are
filtered by one horizontal pass (``window`` gathers of flat-array neighbours)
and one vertical pass, one kernel each. The backward pass is a custom operator
that applies the same (symmetric) filter to the adjoint with gathers rather
than the scatter-adds plain AD through ``dr.gather`` would produce; the
plain-AD path (:func:`blur` with ``fast=False``) is its tested twin. Measured on
2 cores (llvm), 128x128x3: forward 1.5 ms, forward + backward 9 ms (23 ms with
plain AD).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

if TYPE_CHECKING:
    from ..data.cameras import Camera

#: SSIM stabilisers of Wang et al. 2004: C1 = (K1 L)^2, C2 = (K2 L)^2.
SSIM_K1 = 0.01
SSIM_K2 = 0.03
#: Window and Gaussian width of the SSIM used by 3DGS / 2DGS and scikit-image's
#: ``gaussian_weights=True`` (radius ``int(3.5 * 1.5 + 0.5) = 5``).
SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
#: Paper: lambda_dssim for the RGB loss and for the clay loss.
LAMBDA_DSSIM_RGB = 0.2
LAMBDA_DSSIM_CLAY = 0.8


# --------------------------------------------------------------------------
#  Validation helpers
# --------------------------------------------------------------------------

def _shape3(img: mi.TensorXf, fn: str, name: str = "img") -> tuple[int, int, int]:
    shape = tuple(img.shape)
    if len(shape) == 2:
        return shape[0], shape[1], 1
    if len(shape) != 3:
        raise ValueError(f"{fn}(): {name} has shape {shape}; expected an image [H, W, C] "
                         f"(or [H, W]) mi.TensorXf")
    return shape  # type: ignore[return-value]


def _same_shape(img: mi.TensorXf, ref: mi.TensorXf, fn: str) -> tuple[int, int, int]:
    if tuple(img.shape) != tuple(ref.shape):
        raise ValueError(f"{fn}(): img has shape {tuple(img.shape)} but ref has "
                         f"{tuple(ref.shape)}; render and reference must match (resize the "
                         f"reference or the film)")
    return _shape3(img, fn)


def _pixel_weights(mask: mi.TensorXf, h: int, w: int, fn: str, what: str = "mask") -> mi.Float:
    """Flat ``[H*W]`` weights from a mask of shape ``[H, W]`` or ``[H, W, 1]``."""
    shape = tuple(mask.shape)
    if shape not in ((h, w), (h, w, 1)):
        raise ValueError(f"{fn}(): {what} has shape {shape}; expected ({h}, {w}) or "
                         f"({h}, {w}, 1) to match the image")
    return mask.array


def _per_pixel(values: mi.Float, c: int) -> mi.Float:
    """Index of the pixel of each element of a flat ``[H*W*C]`` array."""
    idx = dr.arange(mi.UInt32, dr.width(values))
    return idx // c if c > 1 else idx


# --------------------------------------------------------------------------
#  L1
# --------------------------------------------------------------------------

def l1(img: mi.TensorXf, ref: mi.TensorXf, mask: mi.TensorXf | None = None) -> mi.Float:
    """Mean absolute error over pixels and channels.

    Args:
        img: rendered image ``[H, W, C]``.
        ref: reference image ``[H, W, C]``.
        mask: optional per-pixel weights ``[H, W]`` or ``[H, W, 1]`` (e.g. a foreground
            mask); the result is then sum(m |img - ref|) / (C sum(m)).

    Returns:
        ``mi.Float`` of size 1.
    """
    h, w, c = _same_shape(img, ref, "l1")
    diff = dr.abs(img.array - ref.array)
    if mask is None:
        return dr.mean(diff)
    m = _pixel_weights(mask, h, w, "l1")
    mw = dr.gather(mi.Float, m, _per_pixel(diff, c))
    return dr.sum(diff * mw) / dr.maximum(dr.sum(m) * c, 1e-12)


# --------------------------------------------------------------------------
#  Separable Gaussian filter
# --------------------------------------------------------------------------

def gaussian_window(window: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> np.ndarray:
    """Normalised 1-D Gaussian taps ``[window]`` (float64).

    Raises:
        ValueError: ``window`` is not a positive odd integer or ``sigma <= 0``.
    """
    if int(window) != window or window < 1 or window % 2 == 0:
        raise ValueError(f"gaussian_window(): window={window} must be a positive odd integer "
                         f"(11 is the SSIM standard)")
    if not sigma > 0:
        raise ValueError(f"gaussian_window(): sigma={sigma} must be > 0 (1.5 is the SSIM "
                         f"standard)")
    r = window // 2
    x = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    return g / g.sum()


def _filter(arrays: Sequence[mi.Float], taps: np.ndarray, stride: int, coord: mi.UInt32,
            extent: int) -> list[mi.Float]:
    """``out[i] = sum_k taps[k] a[i + (k - r) stride]`` where ``0 <= coord + k - r < extent``.

    Plain gathers (AD through them gives scatter-adds). ``coord`` is the index of
    each element along the filtered axis, ``stride`` the flat distance between
    neighbours along it; outside the image the input counts as zero.
    """
    r = len(taps) // 2
    n = dr.width(arrays[0])
    idx = dr.arange(mi.UInt32, n)
    coord_i = mi.Int32(coord)
    out = [mi.Float(0.0) for _ in arrays]
    for k, wk in enumerate(taps):
        off = k - r
        if off == 0:
            for j, a in enumerate(arrays):
                out[j] = dr.fma(a, float(wk), out[j])
            continue
        active = (coord_i + off >= 0) & (coord_i + off < extent)
        src = mi.UInt32(mi.Int32(idx) + off * stride)
        for j, a in enumerate(arrays):
            out[j] = dr.fma(dr.gather(mi.Float, a, src, active), float(wk), out[j])
    return out


def _separable(arrays: Sequence[mi.Float], taps: np.ndarray, h: int, w: int,
               c: int) -> list[mi.Float]:
    """Horizontal then vertical pass of :func:`_filter` over flat ``[H*W*C]`` arrays."""
    idx = dr.arange(mi.UInt32, h * w * c)
    tmp = _filter(arrays, taps, c, (idx // c) % w, w)
    dr.eval(tmp)  # one kernel per pass; the vertical gathers read evaluated arrays
    return _filter(tmp, taps, w * c, idx // (w * c), h)


class _BlurOp(dr.CustomOp):
    """:func:`_separable` whose derivatives are :func:`_separable` again.

    A symmetric kernel with zero padding gives a symmetric filter matrix, so
    the adjoint (and the tangent) of the blur is the same blur: gathers, not the
    scatter-adds plain AD through ``dr.gather`` would produce.
    """

    def eval(self, arrays, taps, h, w, c):  # noqa: D102 (dr.CustomOp protocol)
        self.taps, self.h, self.w, self.c = taps, h, w, c
        return _separable(arrays, taps, h, w, c)

    def forward(self):  # noqa: D102
        self.set_grad_out(_separable(list(self.grad_in("arrays")), self.taps, self.h,
                                     self.w, self.c))

    def backward(self):  # noqa: D102
        self.set_grad_in("arrays", _separable(list(self.grad_out()), self.taps, self.h,
                                              self.w, self.c))

    def name(self):  # noqa: D102
        return "SeparableBlur"


def _blur_arrays(arrays: list[mi.Float], taps: np.ndarray, h: int, w: int, c: int, *,
                 fast: bool) -> list[mi.Float]:
    if fast and any(dr.grad_enabled(a) for a in arrays):
        return list(dr.custom(_BlurOp, list(arrays), taps, h, w, c))
    return _separable(arrays, taps, h, w, c)


def blur(img: mi.TensorXf, *, window: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA,
         fast: bool = True) -> mi.TensorXf:
    """Separable Gaussian blur of each channel with zero padding, same size.

    Args:
        img: ``[H, W, C]`` (or ``[H, W]``).
        window: odd number of taps.
        sigma: Gaussian standard deviation in pixels.
        fast: use the custom-operator backward (gathers); ``False`` differentiates
            through the gathers (scatter-adds) — the obviously-correct twin.

    Returns:
        ``mi.TensorXf`` of ``img``'s shape.
    """
    h, w, c = _shape3(img, "blur")
    (out,) = _blur_arrays([img.array], gaussian_window(window, sigma), h, w, c, fast=fast)
    return mi.TensorXf(out, tuple(img.shape))


# --------------------------------------------------------------------------
#  SSIM
# --------------------------------------------------------------------------

def ssim_map(img: mi.TensorXf, ref: mi.TensorXf, *, window: int = SSIM_WINDOW,
             sigma: float = SSIM_SIGMA, data_range: float = 1.0,
             fast: bool = True) -> mi.TensorXf:
    """Per-pixel, per-channel SSIM (Wang et al. 2004) with a Gaussian window.

    Statistics are zero-padded at the border (3DGS convention, see the module
    docstring) and use population (not sample) covariances, like scikit-image's
    ``use_sample_covariance=False``.

    Args:
        img: ``[H, W, C]``.
        ref: ``[H, W, C]``.
        window: odd Gaussian window size in pixels.
        sigma: Gaussian standard deviation in pixels.
        data_range: dynamic range L of the images (C1 = (0.01 L)^2, C2 = (0.03 L)^2).
        fast: see :func:`blur`.

    Returns:
        SSIM map ``[H, W, C]``.
    """
    h, w, c = _same_shape(img, ref, "ssim")
    if not data_range > 0:
        raise ValueError(f"ssim(): data_range={data_range} must be > 0 (1 for images in [0, 1])")
    taps = gaussian_window(window, sigma)
    x, y = img.array, ref.array
    mx, my, sxx, syy, sxy = _blur_arrays([x, y, x * x, y * y, x * y], taps, h, w, c, fast=fast)
    c1 = (SSIM_K1 * data_range) ** 2
    c2 = (SSIM_K2 * data_range) ** 2
    vx = sxx - mx * mx
    vy = syy - my * my
    cxy = sxy - mx * my
    num = (2.0 * mx * my + c1) * (2.0 * cxy + c2)
    den = (mx * mx + my * my + c1) * (vx + vy + c2)
    return mi.TensorXf(num / den, tuple(img.shape))


def ssim(img: mi.TensorXf, ref: mi.TensorXf, *, window: int = SSIM_WINDOW,
         sigma: float = SSIM_SIGMA, data_range: float = 1.0, crop: int = 0,
         fast: bool = True) -> mi.Float:
    """Mean SSIM over pixels and channels (the training SSIM).

    Args:
        img: rendered image ``[H, W, C]``.
        ref: reference image ``[H, W, C]``.
        window: odd Gaussian window size (default 11).
        sigma: Gaussian standard deviation (default 1.5).
        data_range: dynamic range of the images (1 for [0, 1]).
        crop: pixels dropped at each border before averaging; ``window // 2``
            reproduces scikit-image's mean (its border handling then no longer matters).
        fast: see :func:`blur`.

    Returns:
        ``mi.Float`` of size 1.
    """
    m = ssim_map(img, ref, window=window, sigma=sigma, data_range=data_range, fast=fast)
    if crop == 0:
        return dr.mean(m.array)
    h, w, _ = _shape3(img, "ssim")
    if not 0 <= crop < min(h, w) / 2:
        raise ValueError(f"ssim(): crop={crop} leaves no pixels of a {w}x{h} image; use "
                         f"0 <= crop < {math.ceil(min(h, w) / 2)}")
    return dr.mean(m[crop:h - crop, crop:w - crop].array)


def dssim_l1(img: mi.TensorXf, ref: mi.TensorXf, lambda_dssim: float) -> mi.Float:
    """``(1 - lambda) L1 + lambda (1 - SSIM)``, the 3DGS photometric loss.

    Args:
        img: rendered image ``[H, W, C]``.
        ref: reference image ``[H, W, C]``.
        lambda_dssim: weight of the D-SSIM term in [0, 1]; the paper uses
            :data:`LAMBDA_DSSIM_RGB` (0.2) for colour and :data:`LAMBDA_DSSIM_CLAY`
            (0.8) for clay images.

    Returns:
        ``mi.Float`` of size 1.
    """
    if not 0.0 <= lambda_dssim <= 1.0:
        raise ValueError(f"dssim_l1(): lambda_dssim={lambda_dssim} must be in [0, 1] "
                         f"(paper: 0.2 for RGB, 0.8 for clay)")
    loss_l1 = l1(img, ref)
    if lambda_dssim == 0.0:
        return loss_l1
    return (1.0 - lambda_dssim) * loss_l1 + lambda_dssim * (1.0 - ssim(img, ref))


# --------------------------------------------------------------------------
#  Normals from depth, normal consistency (2DGS)
# --------------------------------------------------------------------------

def _pixel_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Unit world directions ``[H*W, 3]`` through pixel centres and their ray norms ``[H*W]``."""
    u = np.arange(camera.width) + 0.5
    v = np.arange(camera.height) + 0.5
    uu, vv = np.meshgrid(u, v)
    uv = np.stack([uu.ravel(), vv.ravel()], 1)
    return camera.ray_directions(uv), camera.pixel_ray_norms().ravel()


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
    dirs, norms = _pixel_rays(camera)
    t = depth.array
    if kind == "planar":
        t = t * mi.Float(norms.astype(np.float32))
    elif near_clip:
        t = t + mi.Float((near_clip * norms).astype(np.float32))
    o = camera.center
    d = mi.Vector3f(*[mi.Float(dirs[:, i].astype(np.float32)) for i in range(3)])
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
    h, w, c = _same_shape(rendered_normal, depth_normal, "normal_consistency")
    if c != 3:
        raise ValueError(f"normal_consistency(): normals have {c} channels; expected 3")
    a = dr.detach(_pixel_weights(alpha, h, w, "normal_consistency"))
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
        wgt *= dr.detach(_pixel_weights(weight, h, w, "normal_consistency", what="weight"))
    return dr.sum(wgt * (1.0 - dot)) / dr.maximum(dr.sum(wgt), 1e-12)


__all__ = ["l1", "ssim", "ssim_map", "dssim_l1", "blur", "gaussian_window", "depth_to_points",
           "depth_to_normal", "depth_edge_weight", "normal_consistency", "DEPTH_EDGE_RATIO",
           "SSIM_WINDOW", "SSIM_SIGMA", "LAMBDA_DSSIM_RGB", "LAMBDA_DSSIM_CLAY"]
