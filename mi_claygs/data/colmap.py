"""COLMAP sparse models (text and binary) and their image folders.

Looked for, in order: ``root/sparse/0/``, ``root/sparse/``, ``root/`` holding
``cameras``, ``images`` and ``points3D`` as ``.bin`` or ``.txt``; images in
``root/images/`` (``images.txt`` names are relative to it); optional masks in
``root/masks/<image name>.png`` or ``root/masks/<stem>.png``.

Camera models: ``SIMPLE_PINHOLE`` and ``PINHOLE`` load directly. ``SIMPLE_RADIAL``,
``RADIAL`` and ``OPENCV`` are undistorted on load when ``undistort=True`` (the
image is remapped to the pinhole part of the model, same size and ``K``);
otherwise they are refused. Other models are refused; run
``colmap image_undistorter`` first. COLMAP's pixel convention (centre of the
first pixel at 0.5) is this package's.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..imageio import read_image
from .cameras import Camera, CameraError
from .dataset import Dataset, DatasetError, View

FORMAT = "colmap"
#: model id → (name, number of parameters)
CAMERA_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
    4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12)}
MODEL_IDS = {name: i for i, (name, _) in CAMERA_MODELS.items()}
SUPPORTED_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV")
MODEL_DIRS = ("sparse/0", "sparse", ".")


@dataclass(frozen=True)
class ColmapCamera:
    """One entry of ``cameras.{bin,txt}``."""

    id: int
    model: str
    width: int
    height: int
    params: np.ndarray

    def intrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """``K`` ``[3, 3]`` and OpenCV distortion ``[k1, k2, p1, p2]``."""
        p = self.params
        dist = np.zeros(4)
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
            fx = fy = p[0]
            cx, cy = p[1], p[2]
            if self.model == "SIMPLE_RADIAL":
                dist[0] = p[3]
            elif self.model == "RADIAL":
                dist[:2] = p[3:5]
        elif self.model in ("PINHOLE", "OPENCV"):
            fx, fy, cx, cy = p[:4]
            if self.model == "OPENCV":
                dist[:] = p[4:8]
        else:
            raise CameraError(f"COLMAP camera {self.id}: model {self.model} is not supported; "
                              f"run `colmap image_undistorter` to get PINHOLE cameras, or use "
                              f"one of {list(SUPPORTED_MODELS)}.")
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), dist


@dataclass(frozen=True)
class ColmapImage:
    """One entry of ``images.{bin,txt}`` (2D observations are not kept)."""

    id: int
    qvec: np.ndarray
    tvec: np.ndarray
    camera_id: int
    name: str


@dataclass(frozen=True)
class ColmapModel:
    """A sparse model: cameras by id, images by id, points ``[N, 3]`` and colours ``[N, 3]``."""

    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: np.ndarray
    colors: np.ndarray
    folder: Path


# --------------------------------------------------------------------------
#  Reading
# --------------------------------------------------------------------------

class _Reader:
    def __init__(self, path: Path):
        self.path = path
        self.data = path.read_bytes()
        self.pos = 0

    def read(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise DatasetError(f"{str(self.path)!r} ends early (truncated at byte {self.pos}); "
                               f"re-export the model with `colmap model_converter`.")
        out = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return out

    def string(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise DatasetError(f"{str(self.path)!r}: unterminated image name at byte "
                               f"{self.pos}; the file is truncated — re-export it.")
        s = self.data[self.pos:end].decode("utf-8")
        self.pos = end + 1
        return s


def _model_name(model_id: int, path: Path) -> tuple[str, int]:
    if model_id not in CAMERA_MODELS:
        raise DatasetError(f"{str(path)!r}: unknown COLMAP camera model id {model_id}; the file "
                           f"is damaged or from an unsupported COLMAP version.")
    return CAMERA_MODELS[model_id]


def _read_cameras_bin(path: Path) -> dict[int, ColmapCamera]:
    r = _Reader(path)
    out = {}
    for _ in range(r.read("Q")[0]):
        cam_id, model_id, w, h = r.read("iiQQ")
        name, n = _model_name(model_id, path)
        out[cam_id] = ColmapCamera(cam_id, name, w, h, np.array(r.read("d" * n)))
    return out


def _read_images_bin(path: Path) -> dict[int, ColmapImage]:
    r = _Reader(path)
    out = {}
    for _ in range(r.read("Q")[0]):
        image_id, *rest = r.read("idddddddi")
        qvec, tvec, cam_id = np.array(rest[:4]), np.array(rest[4:7]), rest[7]
        name = r.string()
        n2d = r.read("Q")[0]
        r.pos += n2d * struct.calcsize("<ddq")
        out[image_id] = ColmapImage(image_id, qvec, tvec, cam_id, name)
    return out


def _read_points_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    r = _Reader(path)
    pts, cols = [], []
    for _ in range(r.read("Q")[0]):
        _pid, x, y, z, cr, cg, cb, _err = r.read("QdddBBBd")
        track = r.read("Q")[0]
        r.pos += track * struct.calcsize("<ii")
        pts.append((x, y, z))
        cols.append((cr, cg, cb))
    return np.array(pts, np.float64).reshape(-1, 3), np.array(cols, np.float32).reshape(-1, 3) / 255


def _text_lines(path: Path) -> list[str]:
    return [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines()
            if ln.strip() and not ln.lstrip().startswith("#")]


def _read_cameras_txt(path: Path) -> dict[int, ColmapCamera]:
    out = {}
    for ln in _text_lines(path):
        f = ln.split()
        try:
            cam_id, model, w, h = int(f[0]), f[1], int(f[2]), int(f[3])
            params = np.array([float(x) for x in f[4:]])
        except (ValueError, IndexError) as err:
            raise DatasetError(f"{str(path)!r}: bad camera line {ln!r} (expected CAMERA_ID MODEL "
                               f"WIDTH HEIGHT PARAMS...)") from err
        if model not in MODEL_IDS:
            raise DatasetError(f"{str(path)!r}: unknown camera model {model!r} in line {ln!r}; "
                               f"known models: {sorted(MODEL_IDS)}")
        n = CAMERA_MODELS[MODEL_IDS[model]][1]
        if len(params) != n:
            raise DatasetError(f"{str(path)!r}: camera {cam_id} ({model}) has {len(params)} "
                               f"parameters, expected {n}.")
        out[cam_id] = ColmapCamera(cam_id, model, w, h, params)
    return out


def _read_images_txt(path: Path) -> dict[int, ColmapImage]:
    # Two lines per image; the points line may be empty, so parse raw lines.
    lines = [ln for ln in path.read_text(encoding="utf-8").splitlines()
             if not ln.lstrip().startswith("#")]
    out = {}
    i = 0
    while i < len(lines):
        ln = lines[i].strip()
        i += 1
        if not ln:
            continue
        f = ln.split()
        try:
            image_id = int(f[0])
            q = np.array([float(x) for x in f[1:5]])
            t = np.array([float(x) for x in f[5:8]])
            cam_id, name = int(f[8]), " ".join(f[9:])
        except (ValueError, IndexError) as err:
            raise DatasetError(f"{str(path)!r}: bad image line {ln!r} (expected IMAGE_ID QW QX QY "
                               f"QZ TX TY TZ CAMERA_ID NAME)") from err
        if not name:
            raise DatasetError(f"{str(path)!r}: image {image_id} has no NAME")
        out[image_id] = ColmapImage(image_id, q, t, cam_id, name)
        i += 1  # skip the POINTS2D line
    return out


def _read_points_txt(path: Path) -> tuple[np.ndarray, np.ndarray]:
    pts, cols = [], []
    for ln in _text_lines(path):
        f = ln.split()
        try:
            pts.append([float(x) for x in f[1:4]])
            cols.append([int(x) for x in f[4:7]])
        except (ValueError, IndexError) as err:
            raise DatasetError(f"{str(path)!r}: bad point line {ln!r}") from err
    return np.array(pts, np.float64).reshape(-1, 3), np.array(cols, np.float32).reshape(-1, 3) / 255


def find_model(root: Path) -> tuple[Path, str] | None:
    """``(folder, '.bin' | '.txt')`` of the COLMAP model under ``root``, or ``None``."""
    for sub in MODEL_DIRS:
        folder = root / sub
        for ext in (".bin", ".txt"):
            if (folder / f"cameras{ext}").is_file() and (folder / f"images{ext}").is_file():
                return folder, ext
    return None


def detect(root: Path) -> bool:
    return find_model(root) is not None


def read_model(folder: str | os.PathLike, ext: str | None = None) -> ColmapModel:
    """Reads ``cameras``, ``images`` and (if present) ``points3D`` from ``folder``."""
    folder = Path(folder)
    if ext is None:
        ext = ".bin" if (folder / "cameras.bin").is_file() else ".txt"
    cams = (_read_cameras_bin if ext == ".bin" else _read_cameras_txt)(folder / f"cameras{ext}")
    images = (_read_images_bin if ext == ".bin" else _read_images_txt)(folder / f"images{ext}")
    pfile = folder / f"points3D{ext}"
    if pfile.is_file():
        pts, cols = (_read_points_bin if ext == ".bin" else _read_points_txt)(pfile)
    else:
        pts, cols = np.zeros((0, 3)), np.zeros((0, 3), np.float32)
    return ColmapModel(cams, images, pts, cols, folder)


# --------------------------------------------------------------------------
#  Writing (export, and test fixtures)
# --------------------------------------------------------------------------

def write_model(folder: str | os.PathLike, model: ColmapModel, *, binary: bool = True) -> Path:
    """Writes ``model`` as COLMAP ``cameras``/``images``/``points3D`` (no 2D observations)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if binary:
        b = struct.pack("<Q", len(model.cameras))
        for c in model.cameras.values():
            b += struct.pack("<iiQQ", c.id, MODEL_IDS[c.model], c.width, c.height)
            b += struct.pack("<" + "d" * len(c.params), *c.params)
        (folder / "cameras.bin").write_bytes(b)
        b = struct.pack("<Q", len(model.images))
        for im in model.images.values():
            b += struct.pack("<idddddddi", im.id, *im.qvec, *im.tvec, im.camera_id)
            b += im.name.encode("utf-8") + b"\0" + struct.pack("<Q", 0)
        (folder / "images.bin").write_bytes(b)
        b = struct.pack("<Q", len(model.points))
        for k, (p, c) in enumerate(zip(model.points, model.colors)):
            rgb = np.round(np.clip(c, 0, 1) * 255).astype(int)
            b += struct.pack("<QdddBBBdQ", k + 1, *p, *rgb, 0.0, 0)
        (folder / "points3D.bin").write_bytes(b)
    else:
        (folder / "cameras.txt").write_text("".join(
            f"{c.id} {c.model} {c.width} {c.height} {' '.join(repr(float(x)) for x in c.params)}\n"
            for c in model.cameras.values()))
        (folder / "images.txt").write_text("".join(
            f"{im.id} {' '.join(repr(float(x)) for x in im.qvec)} "
            f"{' '.join(repr(float(x)) for x in im.tvec)} {im.camera_id} {im.name}\n\n"
            for im in model.images.values()))
        (folder / "points3D.txt").write_text("".join(
            f"{k + 1} {p[0]!r} {p[1]!r} {p[2]!r} "
            f"{' '.join(str(int(round(x * 255))) for x in np.clip(c, 0, 1))} 0.0\n"
            for k, (p, c) in enumerate(zip(model.points.tolist(), model.colors))))
    return folder


# --------------------------------------------------------------------------
#  Dataset
# --------------------------------------------------------------------------

def _rgba_loader(image: Path, mask: Path | None, K: np.ndarray, dist: np.ndarray):
    def load() -> np.ndarray:
        rgb = read_image(image, channels=3)
        m = np.ones(rgb.shape[:2] + (1,), np.float32) if mask is None else \
            (read_image(mask, channels=1) > 0.5).astype(np.float32)
        rgba = np.concatenate([rgb, m], axis=2)
        if np.any(dist != 0):
            import cv2

            # cv2 uses integer pixel centres; K is in the +0.5 convention.
            Kc = K.copy()
            Kc[:2, 2] -= 0.5
            h, w = rgba.shape[:2]
            mx, my = cv2.initUndistortRectifyMap(Kc, dist, None, Kc, (w, h), cv2.CV_32FC1)
            rgba = cv2.remap(rgba, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return rgba
    return load


def _find_mask(root: Path, name: str) -> Path | None:
    for cand in (root / "masks" / f"{name}.png", root / "masks" / Path(name).with_suffix(".png")):
        if cand.is_file():
            return cand
    return None


def load(root: str | os.PathLike, *, undistort: bool = False, test_every: int | None = None,
         image_dir: str = "images") -> Dataset:
    """Reads a COLMAP reconstruction as a :class:`Dataset`.

    Args:
        root: scene folder (``images/`` + ``sparse/0/``), or a model folder.
        undistort: remap images of ``SIMPLE_RADIAL``/``RADIAL``/``OPENCV`` cameras to
            their pinhole part on load; ``False`` refuses distorted cameras.
        test_every: every ``test_every``-th image (sorted by name) is a test view
            (LLFF's ``llffhold=8``); ``None``: all train.
        image_dir: image folder relative to ``root``.

    Returns:
        A :class:`Dataset` with ``points`` / ``point_colors`` from ``points3D``.
    """
    root = Path(root)
    found = find_model(root)
    if found is None:
        raise DatasetError(f"{str(root)!r} has no COLMAP model: looked for cameras/images "
                           f"(.bin or .txt) in {[str(root / d) for d in MODEL_DIRS]}.")
    model = read_model(*found)
    images_root = root / image_dir
    views = []
    for k, im in enumerate(sorted(model.images.values(), key=lambda m: m.name)):
        if im.camera_id not in model.cameras:
            raise DatasetError(f"{str(found[0])!r}: image {im.name!r} uses camera "
                               f"{im.camera_id}, which cameras{found[1]} does not define.")
        c = model.cameras[im.camera_id]
        try:
            K, dist = c.intrinsics()
        except CameraError as err:
            raise DatasetError(f"{str(found[0] / ('cameras' + found[1]))!r}: {err}") from err
        if np.any(dist != 0) and not undistort:
            raise DatasetError(f"COLMAP camera {c.id} ({c.model}) of image {im.name!r} has lens "
                               f"distortion {dist.tolist()}; pass undistort=True to remap the "
                               f"images on load, or run `colmap image_undistorter`.")
        path = images_root / im.name
        if not path.is_file():
            raise DatasetError(f"COLMAP image {im.name!r} not found at {str(path)!r}; point "
                               f"image_dir at the folder the model's names are relative to.")
        split = "test" if test_every and k % test_every == 0 else "train"
        cam = Camera.from_colmap(im.qvec, im.tvec, K, c.width, c.height)
        name = Path(im.name).stem if "/" not in im.name else im.name.rsplit(".", 1)[0]
        views.append(View(split=split, name=name, camera=cam, image_path=path,
                          load_rgba=_rgba_loader(path, _find_mask(root, im.name), K, dist)))
    return Dataset(root=root, format=FORMAT,
                   train=tuple(v for v in views if v.split == "train"),
                   test=tuple(v for v in views if v.split == "test"), background=None,
                   points=model.points, point_colors=model.colors,
                   metadata={"model": str(found[0]), "undistorted": undistort})
