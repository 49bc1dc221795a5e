"""Training and test views ready for rendering: cameras, sensors and target tensors."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..data.cameras import NEAR_CLIP, Camera
from ..data.dataset import Dataset
from ..imageio import resize, srgb
from .errors import TrainingError

#: Image side (pixels) below which a downscaled training view is warned about.
MIN_SIDE = 16


@dataclass
class TrainView:
    """A training or test view, ready for rendering.

    Only the linear targets are stored (premultiplied by the mask, clipped to [0, 1]); the
    sRGB ones are encoded when asked for, which halves the image memory of a run.
    """

    name: str
    camera: Camera
    sensor: Any
    mask: Any         # mi.TensorXf [H, W, 1]
    has_mask: bool
    rgb_linear: Any          # mi.TensorXf [H, W, 3], linear, premultiplied by the mask
    clay_linear: Any | None  # the same for the clay image, or None

    @property
    def rgb(self) -> Any:
        """The sRGB target over black (mi.TensorXf [H, W, 3])."""
        return srgb(self.rgb_linear)

    @property
    def clay(self) -> Any | None:
        """The sRGB clay target over black, or ``None`` without clay."""
        return None if self.clay_linear is None else srgb(self.clay_linear)

    def target(self, which: str, background: Any | None) -> Any:
        """The sRGB target of ``which`` (``"rgb"`` or ``"clay"``) over ``background``
        (a [1, 1, 3] linear colour tensor; ``None``: black, i.e. the stored image)."""
        lin = self.rgb_linear if which == "rgb" else self.clay_linear
        if background is None or not self.has_mask:
            return srgb(lin)
        return srgb(lin + (1.0 - self.mask) * background)


def _area(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """``image`` [H, W, C] area-filtered to [height, width, C] (float32)."""
    return resize(np.asarray(image, np.float32), width, height)


def prepare_views(dataset: Dataset, split: str, res: int, *, with_clay: bool,
                  max_views: int = 0) -> list[TrainView]:
    """Loads and downsamples the images of ``split`` into Dr.Jit tensors."""
    import mitsuba as mi

    views = list(dataset.views(split))
    if max_views:
        views = views[:: max(1, len(views) // max_views)][:max_views]
    out = []
    for v in views:
        w, h = v.width // res, v.height // res
        if min(w, h) < 1:
            raise TrainingError(
                f"--res {res} is a downscale factor (2 halves the resolution): view {v.name!r}'s "
                f"{v.width}x{v.height} image would be smaller than a pixel; give --res between 1 and "
                f"{min(v.width, v.height)} (1: full resolution)")
        if min(w, h) < MIN_SIDE and min(v.width, v.height) >= MIN_SIDE:
            warnings.warn(f"--res {res} trains on {w}x{h} images (view {v.name!r} is {v.width}x"
                          f"{v.height}): below {MIN_SIDE} px a side the losses see little of the "
                          f"object; --res is a downscale factor, not a size", stacklevel=2)
        cam = v.camera.resized(w, h)
        # Premultiply in linear at full resolution, then area-filter (straight-alpha images).
        full_mask = v.mask()
        lin = _area(v.rgb(linear=True) * full_mask[..., None], w, h)
        mask = _area(full_mask[..., None], w, h)[..., 0]
        has_mask = bool(mask.min() < 1.0)
        clay_lin = None
        if with_clay:
            if not v.has_clay:
                raise TrainingError(f"view {v.name!r} has no clay image; use --clay rendered, "
                                    f"--clay folder:PATH or --clay none")
            c = _area(v.clay(linear=True) * full_mask[..., None], w, h)
            clay_lin = mi.TensorXf(np.clip(c, 0.0, 1.0).astype(np.float32))
        for arr, what in ((lin, "image"), (mask, "mask")):
            if not np.isfinite(arr).all():
                raise TrainingError(f"view {v.name!r}: the {what} has NaN/inf values ({v.image_path})")
        sensor = cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP)
        out.append(TrainView(v.name, cam, sensor, mi.TensorXf(mask[..., None].astype(np.float32)),
                             has_mask, mi.TensorXf(np.clip(lin, 0.0, 1.0).astype(np.float32)),
                             clay_lin))
    return out
