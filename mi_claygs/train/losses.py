"""Differentiable image losses and the training loss (Dr.Jit, variant-agnostic).

The geometry regularisers (normals from depth, normal consistency) are in
:mod:`mi_claygs.train.regularizers`.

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
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from ..data.cameras import NEAR_CLIP
from ..imageio import over_background, srgb_for_loss
from ..parameters import CLAY_REFLECTANCE
from . import regularizers as reg
from .tensor_checks import per_pixel, pixel_weights, same_shape, shape3

if TYPE_CHECKING:
    from .config import Config
    from .views import TrainView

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
    h, w, c = same_shape(img, ref, "l1")
    diff = dr.abs(img.array - ref.array)
    if mask is None:
        return dr.mean(diff)
    m = pixel_weights(mask, h, w, "l1")
    mw = dr.gather(mi.Float, m, per_pixel(diff, c))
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
    """:func:`_separable` of ``arrays``; with ``fast``, those that carry gradients go through
    :class:`_BlurOp` together and the others (a target's statistics) plain, so the adjoint
    blurs only what a gradient can reach."""
    grad = [dr.grad_enabled(a) for a in arrays]
    if not (fast and any(grad)):
        return _separable(arrays, taps, h, w, c)
    moving = iter(dr.custom(_BlurOp, [a for a, g in zip(arrays, grad) if g], taps, h, w, c))
    still = [a for a, g in zip(arrays, grad) if not g]
    fixed = iter(_separable(still, taps, h, w, c) if still else [])
    return [next(moving) if g else next(fixed) for g in grad]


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
    h, w, c = shape3(img, "blur")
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
    h, w, c = same_shape(img, ref, "ssim")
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
    h, w, _ = shape3(img, "ssim")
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
#  The training loss
# --------------------------------------------------------------------------

@dataclass
class Renders:
    """One view's renders for :func:`training_loss`.

    Attributes:
        rgb: the reflective branch's render [H, W, 3 + k] (linear RGB premultiplied by alpha,
            then the AOVs).
        clay: the clay branch's render, laid out alike, or ``None`` outside the clay phase.
        channels: AOV channel name -> index in either render (``alpha``, ``depth``,
            ``normal.X``, ...; the same in both).
    """

    rgb: Any
    clay: Any | None
    channels: dict[str, int]


def training_loss(config: Config, view: TrainView, renders: Renders, *, it: int,
                  background: Any | None = None) -> tuple[Any, dict[str, Any], Any, Any]:
    """The training loss of iteration ``it`` on ``view``: (loss, its terms, rgb, target).

    L = L_rgb + lambda_clay L_clay (the clay phase) + the clay reflectance's prior + the mask,
    normal-consistency and distortion regularisers. The regularisers act on the render whose
    geometry is not detached: the clay branch's in the clay phase, the reflective one's after.

    Args:
        config: the run's configuration (loss weights and choices).
        view: the training view (targets, mask, camera).
        renders: its renders (``renders.clay`` given exactly in the clay phase).
        it: the iteration (the regularisers' start iterations).
        background: the losses' background behind a masked view, [1, 1, 3] linear
            (``None``: black).

    Returns:
        The loss (``mi.Float`` of size 1), its terms by name, the sRGB render and target.
    """
    c, ch = config.loss, renders.channels
    bg = background if view.has_mask else None
    img, cimg = renders.rgb, renders.clay
    target = view.target("rgb", bg)
    rgb = srgb_for_loss(over_background(img, bg, ch["alpha"]), target)
    loss_rgb = dssim_l1(rgb, target, c.dssim_rgb)
    loss = loss_rgb
    terms = {"rgb": loss_rgb}
    geo = img  # the render whose geometry gradients are not detached
    if cimg is not None:
        ctarget = view.target("clay", bg)
        loss_clay = dssim_l1(srgb_for_loss(over_background(cimg, bg, ch["alpha"]), ctarget), ctarget,
                             c.dssim_clay)
        loss = loss + c.lambda_clay * loss_clay
        terms["clay"] = loss_clay
        geo = cimg
        if "albedo.R" in ch and c.lambda_clay_albedo > 0:   # clay_albedo="surfels"
            a = ch["albedo.R"]
            loss_alb = dr.mean(dr.abs(cimg[:, :, a:a + 1] - CLAY_REFLECTANCE * cimg[:, :, ch["alpha"]:ch["alpha"] + 1]),
                               axis=None)
            loss = loss + c.lambda_clay_albedo * loss_alb
            terms["clay_albedo"] = loss_alb
    alpha = geo[:, :, ch["alpha"]:ch["alpha"] + 1]
    if view.has_mask and c.lambda_mask > 0:
        loss_mask = dr.mean(dr.abs(alpha - view.mask), axis=None)
        loss = loss + c.lambda_mask * loss_mask
        terms["mask"] = loss_mask
    if c.lambda_normal > 0 and it >= c.normal_from:
        depth = geo[:, :, ch["median_depth" if c.normal_depth == "median" else "depth"]]
        n_rendered = geo[:, :, ch["normal.X"]:ch["normal.X"] + 3]
        if c.normal_detach == "rendered":
            n_rendered = dr.detach(n_rendered)
        scales = c.normal_scales_list()
        loss_n = 0.0
        for k in scales:   # the mean over the stencil reaches (one: 2DGS's term)
            n_depth = reg.depth_to_normal(depth, view.camera, near_clip=NEAR_CLIP, step=k)
            edges = (reg.depth_edge_weight(depth, view.camera, near_clip=NEAR_CLIP, step=k)
                     if c.normal_edges == "skip" else None)
            loss_n = loss_n + reg.normal_consistency(n_rendered, n_depth, geo[:, :, ch["alpha"]],
                                                     edges, step=k)
        if len(scales) > 1:
            loss_n = loss_n / len(scales)
        loss = loss + c.lambda_normal * loss_n
        terms["normal"] = loss_n
    if c.lambda_dist > 0 and it >= c.dist_from:
        loss_d = dr.mean(geo[:, :, ch["distortion"]], axis=None)
        loss = loss + c.lambda_dist * loss_d
        terms["dist"] = loss_d
    return loss, terms, rgb, target


__all__ = ["l1", "ssim", "ssim_map", "dssim_l1", "blur", "gaussian_window", "training_loss", "Renders",
           "SSIM_WINDOW", "SSIM_SIGMA", "LAMBDA_DSSIM_RGB", "LAMBDA_DSSIM_CLAY"]
