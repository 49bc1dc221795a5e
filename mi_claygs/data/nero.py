"""NeRO GlossySynthetic raw layout.

One folder per object::

    root/<i>.png           colour (RGB or RGBA; rendered background kept)
    root/<i>-camera.pkl    pickled (pose, K): pose [3, 4] OpenCV world-to-camera, K [3, 3]
    root/<i>-depth.png     16-bit planar depth, metres = value / 65535 * 15; the
                           object mask is depth < 14.5
    root/eval_pts.ply      (optional) NeRO's evaluation points

for ``i = 0 .. N-1``. The NeRO evaluation split (``configs/synthetic_split_128.pkl``
in NeRO's code, 32 test / 96 train views of the 128) is built in as
:data:`NERO_TEST_IDS`; a ``synthetic_split_128.pkl`` next to or above the object
folder takes precedence.

.. warning:: ``-camera.pkl`` files are Python pickles: only load datasets you trust.
"""

from __future__ import annotations

import os
import pickle
import random
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..imageio import read_image
from .cameras import Camera, CameraError
from .dataset import Dataset, DatasetError, View

FORMAT = "nero"
#: Depth PNG value 65535 means this many metres (NeRO's ``get_depth``).
DEPTH_RANGE = 15.0
#: Pixels with depth below this (metres) are the object (NeRO's ``get_depth``).
MASK_DEPTH = 14.5
#: Test view ids of NeRO's ``synthetic_split_128.pkl`` (the rest of 0..127 train).
NERO_TEST_IDS: tuple[int, ...] = (0, 4, 19, 2, 127, 71, 73, 56, 75, 95, 93, 110, 91, 7, 5, 3,
                                  68, 30, 66, 113, 111, 33, 120, 31, 29, 14, 49, 11, 109, 61,
                                  59, 57)
SPLITS = ("nero-test", "nero-validation", "all-train")


def detect(root: Path) -> bool:
    """Whether ``root`` holds ``0-camera.pkl`` (a NeRO GlossySynthetic object)."""
    return (root / "0-camera.pkl").is_file()


def _read_camera(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        with open(path, "rb") as f:
            data = pickle.load(f)
        pose, K = np.asarray(data[0], dtype=np.float64), np.asarray(data[1], dtype=np.float64)
    except Exception as err:
        raise DatasetError(f"{str(path)!r} is not a NeRO camera pickle (pose [3,4], K [3,3]): "
                           f"{err}; restore the file from the dataset archive.") from err
    if pose.shape not in ((3, 4), (4, 4)) or K.shape != (3, 3):
        raise DatasetError(f"{str(path)!r}: expected (pose [3,4], K [3,3]), got shapes "
                           f"{pose.shape} and {K.shape}; restore the file.")
    return pose, K


def _split_ids(root: Path, n: int, split: str) -> tuple[list[int], list[int]]:
    if split == "all-train":
        return list(range(n)), []
    if split == "nero-validation":  # NeRO's get_database_split(..., 'validation')
        ids = [str(k) for k in range(n)]
        random.Random(6033).shuffle(ids)
        return sorted(int(i) for i in ids[1:]), [int(ids[0])]
    if split != "nero-test":
        raise DatasetError(f"NeRO loader: split={split!r}; use one of {list(SPLITS)}")
    for folder in (root, root.parent, root.parent.parent):
        f = folder / "synthetic_split_128.pkl"
        if f.is_file():
            with open(f, "rb") as fh:
                test, train = pickle.load(fh)
            return sorted(int(i) for i in train), [int(i) for i in test]
    test = [i for i in NERO_TEST_IDS if i < n]
    if n != 128:
        raise DatasetError(f"{str(root)!r} has {n} views but NeRO's evaluation split is for "
                           f"128; pass split='nero-validation' or 'all-train'.")
    return [i for i in range(n) if i not in set(test)], test


def _rgba_loader(image: Path, depth: Path):
    def load() -> np.ndarray:
        rgb = read_image(image, channels=3)
        d = read_image(depth, channels=1) * np.float32(DEPTH_RANGE)
        if d.shape[:2] != rgb.shape[:2]:
            raise DatasetError(f"{str(depth)!r} is {d.shape[1]}x{d.shape[0]} but "
                               f"{str(image)!r} is {rgb.shape[1]}x{rgb.shape[0]}; restore "
                               f"the depth file.")
        return np.concatenate([rgb, (d < MASK_DEPTH).astype(np.float32)], axis=2)
    return load


def _depth_loader(depth: Path):
    def load() -> np.ndarray:
        d = read_image(depth, channels=1) * np.float32(DEPTH_RANGE)
        return np.where(d < MASK_DEPTH, d, 0.0).astype(np.float32)
    return load


def load(root: str | os.PathLike, *, split: str = "nero-test") -> Dataset:
    """Reads one NeRO GlossySynthetic object folder.

    Args:
        root: the object folder (``.../GlossySynthetic/bell``).
        split: ``'nero-test'`` (NeRO's 96/32 evaluation split), ``'nero-validation'``
            (NeRO's seed-6033 single validation view) or ``'all-train'``.

    Returns:
        A :class:`Dataset`; masks come from the depth PNGs, depth is planar.
    """
    root = Path(root)
    if not detect(root):
        raise DatasetError(f"{str(root)!r} has no 0-camera.pkl; it is not a NeRO "
                           f"GlossySynthetic object folder.")
    n = len(list(root.glob("*-camera.pkl")))
    views: dict[int, View] = {}
    for i in range(n):
        cam_file, image, depth = (root / f"{i}-camera.pkl", root / f"{i}.png",
                                  root / f"{i}-depth.png")
        for f in (cam_file, image, depth):
            if not f.is_file():
                raise DatasetError(f"NeRO dataset {str(root)!r}: {f.name} is missing (views "
                                   f"must be numbered 0..{n - 1} with .png, -camera.pkl and "
                                   f"-depth.png each); restore it.")
        pose, K = _read_camera(cam_file)
        if i == 0:  # all views share the first image's size (checked on load)
            first = read_image(image)
            size = (first.shape[1], first.shape[0])
        w, h = size
        try:
            cam = Camera.from_w2c(pose, K, w, h)
        except CameraError as err:
            raise DatasetError(f"{str(cam_file)!r}: {err}") from err
        views[i] = View(split="train", name=str(i), camera=cam, image_path=image,
                        load_rgba=_rgba_loader(image, depth), depth_path=depth,
                        load_depth=_depth_loader(depth), depth_kind="planar")
    train_ids, test_ids = _split_ids(root, n, split)
    eval_pts = root / "eval_pts.ply"
    return Dataset(root=root, format=FORMAT, train=tuple(views[i] for i in train_ids),
                   test=tuple(replace(views[i], split="test") for i in test_ids),
                   background=None,
                   metadata={"split": split, "eval_pts": eval_pts if eval_pts.is_file()
                             else None})
