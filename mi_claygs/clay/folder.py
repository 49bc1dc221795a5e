"""``folder:PATH``: clay images produced by any external image-to-clay model.

Files are matched to views by name: ``PATH/<split>/<name>.<ext>`` first, then
``PATH/<name>.<ext>`` (``ext`` in :data:`EXTENSIONS`). Images of another size
but the same aspect ratio (e.g. a model's 512² output for 800² photos) are
resized on load; other sizes are refused. With ``+paste`` (``folder+paste:PATH``)
only the view's masked foreground is taken from the clay image and the rest is
the original photo, as the paper does for DTU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..data.dataset import Dataset, View
from ..imageio import linear_to_srgb, read_image, resize, srgb_to_linear
from .registry import ClayError

EXTENSIONS = (".png", ".jpg", ".jpeg", ".exr", ".webp")
#: Largest relative aspect-ratio difference accepted for resizing.
ASPECT_TOL = 0.01
OPTIONS = ("paste",)


@dataclass(frozen=True)
class FolderClay:
    """Clay images from a folder.

    Attributes:
        path: the folder.
        paste_foreground: composite ``clay * mask + photo * (1 - mask)``.
        name: registry name.
    """

    path: Path
    paste_foreground: bool = False
    name: str = "folder"

    def find(self, view: View) -> Path | None:
        for folder in (self.path / view.split, self.path):
            for ext in EXTENSIONS:
                p = folder / f"{view.name}{ext}"
                if p.is_file():
                    return p
        return None

    def attach(self, dataset: Dataset) -> Dataset:
        if not self.path.is_dir():
            raise ClayError(f"clay folder {str(self.path)!r} does not exist; run the "
                            f"image-to-clay model first or fix --clay folder:PATH.")
        found = {v.key: self.find(v) for v in dataset.views()}
        missing = [v.key for v in dataset.train if found[v.key] is None]
        if missing:
            used = {p.resolve() for p in found.values() if p is not None}
            extra = sorted(str(p.relative_to(self.path)) for p in self.path.rglob("*")
                           if p.suffix.lower() in EXTENSIONS and p.resolve() not in used)
            raise ClayError(
                f"clay folder {str(self.path)!r}: no clay image for {len(missing)} of "
                f"{len(dataset.train)} training views: {missing[:10]}"
                f"{' ...' if len(missing) > 10 else ''} (looked for <split>/<name>.png or "
                f"<name>.png). Unmatched files there: {extra[:10] or 'none'}. Name each clay "
                f"image after its view's image file.")
        bad = []
        for v in dataset.views():
            p = found[v.key]
            if p is None:
                continue
            img = read_image(p)
            h, w = img.shape[:2]
            if abs((w / h) / (v.width / v.height) - 1.0) > ASPECT_TOL:
                bad.append(f"{p.name} is {w}x{h}, view {v.key} is {v.width}x{v.height}")
        if bad:
            raise ClayError(f"clay folder {str(self.path)!r}: images with another aspect ratio "
                            f"than their views (cannot be resized without distortion): "
                            f"{bad[:10]}; regenerate them at the views' size.")

        def with_clay(v: View) -> View:
            p = found[v.key]
            if p is None:
                return v
            encoding = v.encoding if self.paste_foreground else _file_encoding(p)
            return replace(v, clay_path=p, load_clay=_loader(p, v, self.paste_foreground),
                           clay_encoding=encoding)
        return dataset.replace_views(with_clay)


def _file_encoding(path: Path) -> str:
    return "linear" if path.suffix.lower() == ".exr" else "srgb"


def _loader(path: Path, view: View, paste: bool):
    def load() -> np.ndarray:
        clay = resize(read_image(path, channels=3), view.width, view.height)
        if paste:  # composite in the view's encoding
            enc = _file_encoding(path)
            if enc != view.encoding:
                clay = linear_to_srgb(clay) if enc == "linear" else srgb_to_linear(clay)
            rgba = view.rgba()
            m = rgba[:, :, 3:4]
            clay = clay * m + rgba[:, :, :3] * (1.0 - m)
        return clay.astype(np.float32)
    return load


def factory(arg: str | None, options: frozenset[str]) -> FolderClay:
    if not arg:
        raise ClayError("--clay folder: needs a path, e.g. folder:data/scan65/clay")
    unknown = sorted(options - set(OPTIONS))
    if unknown:
        raise ClayError(f"--clay folder: unknown options {unknown}; known: {list(OPTIONS)}")
    return FolderClay(Path(os.path.expanduser(arg)), paste_foreground="paste" in options)

