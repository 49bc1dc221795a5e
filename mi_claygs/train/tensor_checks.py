"""Shape checks of image tensors shared by the losses and the regularisers."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


def shape3(img: mi.TensorXf, fn: str, name: str = "img") -> tuple[int, int, int]:
    shape = tuple(img.shape)
    if len(shape) == 2:
        return shape[0], shape[1], 1
    if len(shape) != 3:
        raise ValueError(f"{fn}(): {name} has shape {shape}; expected an image [H, W, C] "
                         f"(or [H, W]) mi.TensorXf")
    return shape  # type: ignore[return-value]


def same_shape(img: mi.TensorXf, ref: mi.TensorXf, fn: str) -> tuple[int, int, int]:
    if tuple(img.shape) != tuple(ref.shape):
        raise ValueError(f"{fn}(): img has shape {tuple(img.shape)} but ref has "
                         f"{tuple(ref.shape)}; render and reference must match (resize the "
                         f"reference or the film)")
    return shape3(img, fn)


def pixel_weights(mask: mi.TensorXf, h: int, w: int, fn: str, what: str = "mask") -> mi.Float:
    """Flat ``[H*W]`` weights from a mask of shape ``[H, W]`` or ``[H, W, 1]``."""
    shape = tuple(mask.shape)
    if shape not in ((h, w), (h, w, 1)):
        raise ValueError(f"{fn}(): {what} has shape {shape}; expected ({h}, {w}) or "
                         f"({h}, {w}, 1) to match the image")
    return mask.array


def per_pixel(values: mi.Float, c: int) -> mi.Float:
    """Index of the pixel of each element of a flat ``[H*W*C]`` array."""
    idx = dr.arange(mi.UInt32, dr.width(values))
    return idx // c if c > 1 else idx
