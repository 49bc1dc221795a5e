"""The ground-truth maps that the field's Blender-rendered datasets carry beside their images,
found by file name (no ``normal_path`` key needed):

=============================  ===============================================================
``test/r_<i>_normal.png``      Shiny Blender (Ref-NeRF): world-space normals as 8-bit RGB,
                               ``n = 2 · rgb − 1``, alpha = the object's mask
``test/r_<i>_normal.exr``      a Cycles Normal pass (``mi-claygs-synth --renderer blender``):
                               world-space unit normals, Blender Z-up, 0 off the object
``test/r_<i>_depth.exr``       a Cycles Z pass: planar camera z (0, or Blender's 1e10, off the
                               object)
=============================  ===============================================================

NeRF-synthetic's own ``r_<i>_depth_0000.png`` files are 8-bit pictures of depth, not metric,
and are not read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..imageio import read_image
from .dataset import ArrayLoader, View

#: Depths at or above this are a Blender background (Cycles writes 1e10 there).
BACKGROUND_DEPTH = 1e9


def normal_map_for(image: Path) -> Path | None:
    """``<stem>_normal.exr`` (preferred) or ``<stem>_normal.png`` beside ``image``, if any."""
    for ext in (".exr", ".png"):
        p = image.with_name(f"{image.stem}_normal{ext}")
        if p.is_file():
            return p
    return None


def depth_map_for(image: Path) -> Path | None:
    """``<stem>_depth.exr`` beside ``image`` (a Blender Z pass: planar depth), if any."""
    p = image.with_name(f"{image.stem}_depth.exr")
    return p if p.is_file() else None


def decode_normal_png(rgba: np.ndarray) -> np.ndarray:
    """Shiny Blender's normal PNG ``[H, W, 4]`` (values in [0, 1]) → unit normals ``[H, W, 3]``,
    0 where its alpha is below 0.5 (the background)."""
    rgba = np.asarray(rgba, np.float32)
    n = 2.0 * rgba[..., :3] - 1.0
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-8)
    if rgba.shape[-1] == 4:
        n = np.where(rgba[..., 3:4] >= 0.5, n, 0.0)
    return n.astype(np.float32)


def blender_depth_loader(path: Path) -> ArrayLoader:
    """Loader of a Blender Z-pass EXR as ``[H, W, 1]`` planar depth, background set to 0."""
    def load() -> np.ndarray:
        d = read_image(path, channels=1)
        return np.where((d > 0) & (d < BACKGROUND_DEPTH), d, 0.0).astype(np.float32)
    return load


@dataclass(frozen=True)
class PngNormalView(View):
    """A :class:`View` whose ground-truth normals are a Shiny Blender normal PNG."""

    def normals(self) -> np.ndarray | None:
        if self.normal_path is None:
            return None
        n = decode_normal_png(read_image(self.normal_path, channels=4))
        self._check_size(n, self.normal_path, "normal map")
        return n


def found_maps(image: Path) -> tuple[dict, type[View]]:
    """The ``View`` keyword arguments for the maps found beside ``image`` and the View class
    that reads them."""
    extra: dict = {}
    cls: type[View] = View
    normal = normal_map_for(image)
    if normal is not None:
        extra["normal_path"] = normal
        if normal.suffix.lower() == ".png":
            cls = PngNormalView
    depth = depth_map_for(image)
    if depth is not None:
        extra.update(depth_path=depth, load_depth=blender_depth_loader(depth), depth_kind="planar")
    return extra, cls
