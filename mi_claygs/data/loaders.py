"""Format detection: :func:`load_dataset` picks the loader for a folder."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

from . import colmap, dtu, nerf, nero
from .dataset import Dataset, DatasetError

#: format name → (detector, loader, what the detector looks for). Order = detection order.
FORMATS: dict[str, tuple[Callable[[Path], bool], Callable[..., Dataset], str]] = {
    nerf.FORMAT: (nerf.detect, nerf.load, "transforms_train.json"),
    nero.FORMAT: (nero.detect, nero.load, "0-camera.pkl (+ <i>.png, <i>-depth.png)"),
    dtu.FORMAT: (dtu.detect, dtu.load, "cameras.npz or cameras_sphere.npz + image/"),
    colmap.FORMAT: (colmap.detect, colmap.load,
                    "cameras.{bin,txt} + images.{bin,txt} in sparse/0/, sparse/ or the folder"),
}


def detect_format(path: str | os.PathLike) -> str:
    """Name of the dataset format of ``path`` (see :data:`FORMATS`).

    Raises:
        DatasetError: ``path`` is missing or matches no format; the message lists
            what each format looks for.
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"dataset folder {str(root)!r} does not exist; check the path "
                           f"(build a synthetic one with `python -m mi_claygs.synth --out "
                           f"{root}`).")
    for name, (det, _, _) in FORMATS.items():
        if det(root):
            return name
    looked = "; ".join(f"{n}: {what}" for n, (_, _, what) in FORMATS.items())
    raise DatasetError(f"cannot tell the dataset format of {str(root)!r}: looked for {looked}. "
                       f"Pass format= explicitly or point at the scene folder itself.")


def load_dataset(path: str | os.PathLike, *, format: str | None = None,
                 **options: Any) -> Dataset:
    """Loads a dataset folder of any supported format.

    Args:
        path: dataset folder.
        format: ``'nerf'``, ``'nero'``, ``'dtu'`` or ``'colmap'``; ``None`` detects it.
        **options: passed to the format's ``load`` (e.g. ``background=`` for NeRF,
            ``split=`` for NeRO, ``undistort=`` for COLMAP).

    Returns:
        The :class:`Dataset`.
    """
    name = format if format is not None else detect_format(path)
    if name not in FORMATS:
        raise DatasetError(f"load_dataset(): unknown format {name!r}; use one of "
                           f"{list(FORMATS)} or None to detect it.")
    return FORMATS[name][1](path, **options)
