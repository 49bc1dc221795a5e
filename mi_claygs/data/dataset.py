"""The one dataset type everything downstream consumes.

A :class:`Dataset` is a train/test list of :class:`View` objects plus optional
scene-level ground truth (mesh, points). Images are loaded lazily, per view, by
small loader functions the format modules attach, so a 49-view DTU scan costs no
memory until it is read.

Colour encodings are explicit: every view knows the ``encoding`` its files are
stored in (``'srgb'`` for PNG/JPEG, ``'linear'`` for EXR) and :meth:`View.rgb`
and :meth:`View.clay` return whichever one is asked for. Compositing onto a
background happens **in the stored encoding**, as the NeRF-synthetic and Shiny
Blender loaders and their evaluations do.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np

from ..imageio import linear_to_srgb, read_image, srgb_to_linear
from .cameras import Camera

#: ``() -> [H, W, 4]`` float32: colour in the view's encoding, then coverage/mask.
RGBALoader = Callable[[], np.ndarray]
#: ``() -> [H, W, C]`` float32 array (C = 3 for colour/normals, 1 for depth).
ArrayLoader = Callable[[], np.ndarray]

ENCODINGS = ("srgb", "linear")
SPLITS = ("train", "test")


class DatasetError(ValueError):
    """A dataset folder is missing files, malformed or inconsistent."""


def _convert(rgb: np.ndarray, stored: str, linear: bool) -> np.ndarray:
    if linear and stored == "srgb":
        return srgb_to_linear(rgb)
    if not linear and stored == "linear":
        return linear_to_srgb(rgb)
    return rgb.astype(np.float32, copy=False)


@dataclass(frozen=True)
class View:
    """One calibrated image.

    Attributes:
        split: ``'train'`` or ``'test'``.
        name: file stem, unique within its split (``'r_12'``, ``'000023'``); clay
            folders are matched against it.
        camera: intrinsics and pose.
        image_path: the colour image file (for messages and provenance).
        load_rgba: loader of ``[H, W, 4]``: colour in ``encoding``, then the
            foreground mask / coverage in [0, 1] (1 everywhere if unknown).
        encoding: ``'srgb'`` or ``'linear'``: how ``load_rgba``'s colour is stored.
        clay_path: the clay image, if any.
        load_clay: loader of the clay image ``[H, W, 3]`` in ``clay_encoding``.
        clay_encoding: encoding of ``load_clay``'s output.
        normal_path: world-space unit normals ``[H, W, 3]`` (EXR), zero off the object.
        depth_path: depth ``[H, W]`` (EXR or 16-bit PNG, see ``depth_kind``).
        load_depth: loader of ``[H, W, 1]`` depth of kind ``depth_kind``, 0 = no surface.
        depth_kind: ``'ray_distance'`` (Mitsuba AOV) or ``'planar'`` (Blender Z, NeRO).
    """

    split: str
    name: str
    camera: Camera
    image_path: Path
    load_rgba: RGBALoader = field(repr=False, compare=False)
    encoding: str = "srgb"
    clay_path: Path | None = None
    load_clay: ArrayLoader | None = field(default=None, repr=False, compare=False)
    clay_encoding: str = "srgb"
    normal_path: Path | None = None
    depth_path: Path | None = None
    load_depth: ArrayLoader | None = field(default=None, repr=False, compare=False)
    depth_kind: str = "ray_distance"

    @property
    def key(self) -> str:
        """``'<split>/<name>'``, unique in a dataset."""
        return f"{self.split}/{self.name}"

    @property
    def width(self) -> int:
        return self.camera.width

    @property
    def height(self) -> int:
        return self.camera.height

    # ---- images ----------------------------------------------------------------------
    def rgba(self) -> np.ndarray:
        """``[H, W, 4]`` colour (stored encoding) and mask, validated against the camera."""
        image = self.load_rgba()
        self._check_size(image, self.image_path, "image")
        return image

    def rgb(self, *, linear: bool, background: Sequence[float] | None = None) -> np.ndarray:
        """Colour ``[H, W, 3]``.

        Args:
            linear: return linear values (``True``) or sRGB-encoded ones (``False``).
            background: colour (in the *stored* encoding) to composite behind the
                mask, ``rgb * a + bg * (1 - a)``; ``None`` keeps the image as stored.
        """
        image = self.rgba()
        rgb = image[:, :, :3]
        if background is not None:
            a = image[:, :, 3:4]
            rgb = rgb * a + np.asarray(background, dtype=np.float32)[None, None, :3] * (1 - a)
        return _convert(rgb, self.encoding, linear)

    def mask(self) -> np.ndarray:
        """Foreground mask / coverage ``[H, W]`` in [0, 1]."""
        return self.rgba()[:, :, 3]

    @property
    def has_clay(self) -> bool:
        return self.load_clay is not None

    def clay(self, *, linear: bool) -> np.ndarray:
        """The clay image ``[H, W, 3]``.

        Raises:
            DatasetError: the view has no clay image (attach a clay source first).
        """
        if self.load_clay is None:
            raise DatasetError(
                f"View {self.key!r} has no clay image; attach a clay source with "
                f"mi_claygs.clay.attach_clay(dataset, 'rendered' | 'folder:PATH').")
        clay = self.load_clay()
        self._check_size(clay, self.clay_path, "clay image")
        return _convert(clay[:, :, :3], self.clay_encoding, linear)

    def normals(self) -> np.ndarray | None:
        """World-space normals ``[H, W, 3]`` or ``None``."""
        if self.normal_path is None:
            return None
        n = read_image(self.normal_path, channels=3)
        self._check_size(n, self.normal_path, "normal map")
        return n

    def depth(self, *, kind: str = "ray_distance") -> np.ndarray | None:
        """Depth ``[H, W]`` of ``kind`` (``'ray_distance'`` or ``'planar'``), or ``None``."""
        if self.load_depth is None:
            return None
        if kind not in ("ray_distance", "planar"):
            raise ValueError(f"View.depth(): kind={kind!r}; use 'ray_distance' or 'planar'")
        d = self.load_depth()
        self._check_size(d, self.depth_path, "depth map")
        d = d[:, :, 0]
        if kind == self.depth_kind:
            return d
        norms = self.camera.pixel_ray_norms().astype(np.float32)
        return d * norms if kind == "ray_distance" else d / norms

    def _check_size(self, image: np.ndarray, path: Path | None, what: str) -> None:
        if image.shape[0] != self.height or image.shape[1] != self.width:
            raise DatasetError(
                f"{what} {str(path)!r} of view {self.key!r} is {image.shape[1]}x"
                f"{image.shape[0]} but its camera is {self.width}x{self.height}; the file was "
                f"resized or belongs to another view — restore it or fix the camera.")


@dataclass(frozen=True)
class Dataset:
    """Calibrated views of one object, with optional ground truth.

    Attributes:
        root: the folder the dataset was read from.
        format: loader name (``'nerf'``, ``'nero'``, ``'dtu'``, ``'colmap'``).
        train: training views.
        test: evaluation views (may be empty).
        background: default background colour (stored encoding) the format
            composites onto, ``None`` where images have a real background (DTU, COLMAP).
        mesh_path: ground-truth mesh in the dataset's frame, if known.
        points: ``[N, 3]`` sparse points (COLMAP) or ``None``.
        point_colors: ``[N, 3]`` sRGB colours in [0, 1] of ``points`` or ``None``.
        world_from_data: ``[4, 4]`` similarity from the dataset frame (cameras,
            ``points``) to the original capture frame, e.g. DTU's ``scale_mat``;
            evaluation meshes are mapped back with it.
        metadata: format-specific extras (scene.json contents, split file, ...).
    """

    root: Path
    format: str
    train: tuple[View, ...]
    test: tuple[View, ...] = ()
    background: tuple[float, float, float] | None = None
    mesh_path: Path | None = None
    points: np.ndarray | None = field(default=None, repr=False)
    point_colors: np.ndarray | None = field(default=None, repr=False)
    world_from_data: np.ndarray = field(default_factory=lambda: np.eye(4), repr=False)
    metadata: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "train", tuple(self.train))
        object.__setattr__(self, "test", tuple(self.test))
        if not self.train:
            raise DatasetError(f"Dataset {str(self.root)!r} ({self.format}) has no training "
                               f"views; check that its image folder is not empty.")
        keys = [v.key for v in self.views()]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise DatasetError(f"Dataset {str(self.root)!r}: duplicate view names {dup}; "
                               f"rename the files so each view is unique within its split.")

    def views(self, split: str | None = None) -> tuple[View, ...]:
        """Views of ``split`` (``'train'``, ``'test'``) or all of them (``None``)."""
        if split is None:
            return self.train + self.test
        if split not in SPLITS:
            raise ValueError(f"Dataset.views(): split={split!r}; use 'train', 'test' or None")
        return self.train if split == "train" else self.test

    def __iter__(self) -> Iterator[View]:
        return iter(self.views())

    def __len__(self) -> int:
        return len(self.train) + len(self.test)

    @property
    def has_clay(self) -> bool:
        """Whether every training view has a clay image."""
        return all(v.has_clay for v in self.train)

    def cameras(self, split: str = "train") -> list[Camera]:
        return [v.camera for v in self.views(split)]

    def replace_views(self, fn: Callable[[View], View]) -> Dataset:
        """A copy with every view replaced by ``fn(view)``."""
        return replace(self, train=tuple(fn(v) for v in self.train),
                       test=tuple(fn(v) for v in self.test))

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """Centre ``[3]`` and radius of a sphere around the object.

        From the ground-truth mesh or points when known, else from where the
        cameras' optical axes pass closest to each other (radius: a third of the
        mean camera distance).
        """
        pts = None
        if self.mesh_path is not None and Path(self.mesh_path).is_file():
            import trimesh

            pts = np.asarray(trimesh.load(self.mesh_path, force="mesh", process=False).vertices)
        elif self.points is not None and len(self.points) >= 4:
            pts = self.points
            lo, hi = np.percentile(pts, [2, 98], axis=0)
            pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
        if pts is not None:
            c = 0.5 * (pts.min(0) + pts.max(0))
            return c, float(np.linalg.norm(pts - c, axis=1).max())
        cams = self.cameras("train")
        o = np.stack([c.center for c in cams])
        d = np.stack([c.c2w[:3, 2] for c in cams])
        a = np.zeros((3, 3))
        b = np.zeros(3)
        for oi, di in zip(o, d):
            p = np.eye(3) - np.outer(di, di)
            a += p
            b += p @ oi
        c = np.linalg.lstsq(a, b, rcond=None)[0]
        return c, float(np.linalg.norm(o - c, axis=1).mean() / 3.0)


def depth_loader(path: Path, *, scale: float = 1.0) -> ArrayLoader:
    """Loader of a depth file as ``[H, W, 1]`` (EXR as is; 16-bit PNG times ``scale``)."""
    def load() -> np.ndarray:
        d = read_image(path, channels=1)
        return d if path.suffix.lower() == ".exr" else d * np.float32(scale)
    return load


def image_loader(path: Path, channels: int) -> ArrayLoader:
    """Loader of an image file with ``channels`` channels (see :func:`read_image`)."""
    def load() -> np.ndarray:
        return read_image(path, channels=channels)
    return load


__all__ = ["View", "Dataset", "DatasetError", "depth_loader", "image_loader"]
