"""Image I/O and colour encodings: the one place that reads and writes pixels.

Conventions:

* Arrays are ``float32`` ``[H, W, C]`` with channels in **RGB(A)** order
  (OpenCV's BGR order never leaves this module).
* 8/16-bit files (PNG, JPEG, TIFF) are returned as values in ``[0, 1]`` *in the
  encoding they are stored in* (sRGB for LDR photographs and renders); EXR files
  hold linear values and are returned unchanged.
* :func:`srgb_to_linear` / :func:`linear_to_srgb` (NumPy) and :func:`srgb` /
  :func:`srgb_for_loss` (Dr.Jit, differentiable) are the only sRGB transfer
  functions in the package.
* Writers are atomic: they write ``<name>.tmp<ext>`` and rename it over the target,
  so an interrupted run never leaves a half-written file under the final name.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

#: File extensions read as 8/16-bit display-referred images.
LDR_EXTENSIONS: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")
#: File extensions read as linear HDR images.
HDR_EXTENSIONS: tuple[str, ...] = (".exr", ".hdr")


class ImageReadError(OSError):
    """An image file is missing, unreadable or has an unexpected layout."""


# --------------------------------------------------------------------------
#  Colour encodings
# --------------------------------------------------------------------------

def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] → linear values (IEC 61966-2-1).

    Args:
        x: array of any shape; values outside [0, 1] are clipped first.

    Returns:
        ``float32`` array of the same shape.
    """
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear values → sRGB-encoded values in [0, 1] (clips to [0, 1] first).

    Args:
        x: array of any shape.

    Returns:
        ``float32`` array of the same shape.
    """
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055).astype(
        np.float32)


def quantize(x: np.ndarray, bits: int = 8) -> np.ndarray:
    """Values in [0, 1] → unsigned integers with ``bits`` bits (round to nearest)."""
    if bits not in (8, 16):
        raise ValueError(f"quantize(): bits={bits} must be 8 or 16")
    top = (1 << bits) - 1
    dtype = np.uint8 if bits == 8 else np.uint16
    return np.round(np.clip(x, 0.0, 1.0) * top).astype(dtype)


#: Target values at or above this (8-bit 255) are saturated: the true value may be brighter.
SATURATED = 254.5 / 255.0


def _encode_srgb(x: Any) -> Any:
    """The sRGB transfer curve of non-negative linear values (not clipped above 1)."""
    import drjit as dr

    return dr.select(x <= 0.0031308, 12.92 * x, 1.055 * dr.power(dr.maximum(x, 1e-8), 1.0 / 2.4) - 0.055)


def srgb(x: Any) -> Any:
    """Linear -> sRGB encoding clipped to [0, 1], differentiable (Dr.Jit arrays or tensors)."""
    import drjit as dr

    return _encode_srgb(dr.clip(x, 0.0, 1.0))


def srgb_for_loss(x: Any, target: Any) -> Any:
    """Linear -> sRGB for a loss against an 8-bit ``target``, clipped only where the target is.

    Clipping the render at 1 everywhere gives over-exposed pixels a zero gradient, so
    whatever made them too bright (environment texels, albedo) is never pulled back
    (measured with the clipped loss: after 1000 iterations 19% of the default scene's
    object pixels were over-exposed and carried 44% of its L1 error). Where the target
    itself is saturated it only bounds the true value from below, so there a brighter
    render costs nothing.
    """
    import drjit as dr

    enc = _encode_srgb(dr.maximum(x, 0.0))
    return dr.select(target >= SATURATED, dr.minimum(enc, 1.0), enc)


def over_background(image: Any, background: Any | None, alpha: int = 3) -> Any:
    """The linear RGB of a render [H, W, 3 + k] (alpha in channel ``alpha``) over ``background``."""
    if background is None:
        return image[:, :, 0:3]
    return image[:, :, 0:3] + (1.0 - image[:, :, alpha:alpha + 1]) * background


# --------------------------------------------------------------------------
#  Reading
# --------------------------------------------------------------------------

def read_image(path: str | os.PathLike, *, channels: int | None = None) -> np.ndarray:
    """Reads an image file into a ``float32 [H, W, C]`` RGB(A) array.

    Args:
        path: PNG/JPEG/TIFF (values scaled to [0, 1], encoding kept) or EXR (linear).
        channels: if given, the number of channels wanted: 1 (first channel, or
            luminance-free grey), 3 (drops alpha; grey is repeated) or 4 (adds an
            opaque alpha when the file has none).

    Returns:
        ``float32`` array ``[H, W, C]``.

    Raises:
        ImageReadError: the file is missing, not an image, or has an unsupported
            number of channels.
    """
    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"read_image(): no such file {str(path)!r}; check the dataset "
                             f"folder and the file names listed in its index.")
    ext = path.suffix.lower()
    if ext == ".exr":
        image = _read_exr(path)
    elif ext in LDR_EXTENSIONS or ext == ".hdr":
        image = _read_cv2(path)
    else:
        raise ImageReadError(f"read_image(): {str(path)!r} has unsupported extension {ext!r}; "
                             f"use one of {list(LDR_EXTENSIONS + HDR_EXTENSIONS)}.")
    return _with_channels(image, channels, path)


def read_image_size(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` of an image file (reads the file)."""
    image = read_image(path)
    return image.shape[1], image.shape[0]


def _read_cv2(path: Path) -> np.ndarray:
    import cv2

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ImageReadError(f"read_image(): OpenCV could not decode {str(path)!r}; the file is "
                             f"damaged or not an image — re-export it as PNG.")
    if raw.dtype == np.uint8:
        image = raw.astype(np.float32) / 255.0
    elif raw.dtype == np.uint16:
        image = raw.astype(np.float32) / 65535.0
    else:
        image = raw.astype(np.float32)
    if image.ndim == 2:
        return image[:, :, None]
    if image.shape[2] == 3:
        return image[:, :, ::-1].copy()
    if image.shape[2] == 4:
        return image[:, :, [2, 1, 0, 3]].copy()
    return image


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as exr:
            chans = exr.channels()
            ordered = _exr_channel_order(list(chans.keys()))
            planes = []
            for name in ordered:
                pix = np.asarray(chans[name].pixels, dtype=np.float32)
                planes.append(pix if pix.ndim == 3 else pix[:, :, None])
    except ImageReadError:
        raise
    except Exception as err:  # OpenEXR raises bare RuntimeError for bad files
        raise ImageReadError(f"read_image(): cannot read EXR {str(path)!r}: {err}; re-export "
                             f"it as a scanline or tiled OpenEXR file.") from err
    return np.concatenate(planes, axis=2)


def _exr_channel_order(names: list[str]) -> list[str]:
    """Orders EXR channel groups R, G, B, A first (OpenEXR's own order is alphabetical)."""
    rank = {"RGBA": 0, "RGB": 0, "R": 0, "G": 1, "B": 2, "A": 3, "Y": 0}
    return sorted(names, key=lambda n: (rank.get(n, 10), n))


def _with_channels(image: np.ndarray, channels: int | None, path: Path) -> np.ndarray:
    c = image.shape[2]
    if channels is None or channels == c:
        return image
    if channels == 1:
        return image[:, :, :1]
    if channels == 3:
        if c == 1:
            return np.repeat(image, 3, axis=2)
        if c >= 3:
            return image[:, :, :3]
    if channels == 4:
        if c == 1:
            image = np.repeat(image, 3, axis=2)
            c = 3
        if c == 3:
            return np.concatenate([image, np.ones_like(image[:, :, :1])], axis=2)
    raise ImageReadError(f"read_image(): {str(path)!r} has {c} channels; cannot provide "
                         f"{channels} (expected a grey, RGB or RGBA image).")


# --------------------------------------------------------------------------
#  Writing
# --------------------------------------------------------------------------

def _tmp_path(path: Path) -> Path:
    return path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}")


def write_png(path: str | os.PathLike, image: np.ndarray, *, bits: int = 8) -> Path:
    """Writes an RGB(A) or grey image with values in [0, 1] (encoding unchanged).

    Args:
        path: target file (``.png``); parent folders are created.
        image: ``[H, W]``, ``[H, W, 1]``, ``[H, W, 3]`` or ``[H, W, 4]``; values are
            clipped to [0, 1] and quantized to ``bits`` bits.
        bits: 8 or 16.

    Returns:
        The path written.
    """
    import cv2

    path = Path(path)
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[2] not in (1, 3, 4):
        raise ValueError(f"write_png(): image for {str(path)!r} has shape {image.shape}; "
                         f"expected [H, W], [H, W, 3] or [H, W, 4]")
    q = quantize(image, bits)
    if q.shape[2] == 3:
        q = q[:, :, ::-1]
    elif q.shape[2] == 4:
        q = q[:, :, [2, 1, 0, 3]]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    if not cv2.imwrite(str(tmp), np.ascontiguousarray(q)):
        raise OSError(f"write_png(): OpenCV failed to write {str(tmp)!r}; check that the "
                      f"folder is writable.")
    os.replace(tmp, path)
    return path


def write_exr(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Writes a linear ``float32`` image as OpenEXR (1 channel ``Y``, or RGB(A)).

    Args:
        path: target file (``.exr``); parent folders are created.
        image: ``[H, W]``, ``[H, W, 1]``, ``[H, W, 3]`` or ``[H, W, 4]``.

    Returns:
        The path written.
    """
    import OpenEXR

    path = Path(path)
    image = np.asarray(image, dtype=np.float32)
    if image.ndim == 2:
        image = image[:, :, None]
    names = {1: "Y", 3: "RGB", 4: "RGBA"}
    if image.ndim != 3 or image.shape[2] not in names:
        raise ValueError(f"write_exr(): image for {str(path)!r} has shape {image.shape}; "
                         f"expected [H, W], [H, W, 3] or [H, W, 4]")
    data = image[:, :, 0] if image.shape[2] == 1 else image
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    with OpenEXR.File(header, {names[image.shape[2]]: np.ascontiguousarray(data)}) as exr:
        exr.write(str(tmp))
    os.replace(tmp, path)
    return path


def resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resizes ``[H, W, C]`` to ``[height, width, C]`` (area filter when shrinking)."""
    import cv2

    if image.shape[1] == width and image.shape[0] == height:
        return image
    shrink = width < image.shape[1]
    out = cv2.resize(image, (width, height),
                     interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return out[:, :, None] if out.ndim == 2 else out


# --------------------------------------------------------------------------
#  Sampling
# --------------------------------------------------------------------------

def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``image`` [H, W] or [H, W, C] sampled at continuous pixel coordinates ``uv`` [N, 2]
    (pixel centres at +0.5), bilinearly, clamped at the borders: [N] or [N, C]."""
    h, w = image.shape[:2]
    x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    if image.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]

    def at(j: np.ndarray, i: np.ndarray) -> np.ndarray:
        return image[np.clip(j, 0, h - 1), np.clip(i, 0, w - 1)]

    return ((at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx) * (1 - fy)
            + (at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx) * fy)
