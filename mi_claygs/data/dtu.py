"""DTU in the IDR / NeuS layout.

::

    root/cameras.npz  (IDR)  or  root/cameras_sphere.npz  (NeuS)
        world_mat_<i>  [4, 4]  P = K [R | t] in the original DTU frame (mm)
        scale_mat_<i>  [4, 4]  similarity taking the unit sphere to the object's region
    root/image/<id>.png        colour, sorted file order = view index i
    root/mask/<id>.png         (optional) object masks, > 0.5 = object

Cameras are expressed in the **normalised frame** (``P @ scale_mat``), where the
object sits inside the unit sphere, as IDR, NeuS and 2DGS do;
``Dataset.world_from_data`` is ``scale_mat`` so meshes can be mapped back to DTU's
frame for the official Chamfer evaluation.

DTU's intrinsics put pixel centres at integer coordinates; they are shifted by
+0.5 into this package's convention (see :mod:`mi_claygs.data.cameras`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import scipy.linalg

from ..imageio import read_image
from .cameras import Camera, CameraError
from .dataset import Dataset, DatasetError, View

FORMAT = "dtu"
CAMERA_FILES = ("cameras.npz", "cameras_sphere.npz")
IMAGE_DIRS = ("image", "images")
MASK_DIRS = ("mask", "masks")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
#: Largest skew |K[0,1]| / fx that is dropped silently (DTU's decompositions carry ~1e-5).
SKEW_TOL = 1e-3


def detect(root: Path) -> bool:
    """Whether ``root`` has a ``cameras.npz``/``cameras_sphere.npz`` and an image folder."""
    return any((root / c).is_file() for c in CAMERA_FILES) and \
        any((root / d).is_dir() for d in IMAGE_DIRS)


def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``P = K [R | t]`` ``[3, 4]`` → ``K`` ``[3, 3]`` (``K[2,2] = 1``), OpenCV c2w ``[4, 4]``.

    Uses an RQ decomposition with signs fixed so that ``K`` has a positive
    diagonal and ``R`` is a proper rotation.
    """
    P = np.asarray(P, dtype=np.float64)[:3, :4]
    M = P[:, :3]
    if abs(np.linalg.det(M)) < 1e-12:
        raise CameraError(f"decompose_projection(): singular 3x3 part of P:\n{P}")
    if np.linalg.det(M) < 0:  # P is defined up to scale, including its sign
        P, M = -P, -M
    K, R = scipy.linalg.rq(M)
    s = np.diag(np.sign(np.diag(K)))
    K, R = K @ s, s @ R
    centre = -np.linalg.solve(M, P[:, 3])
    c2w = np.eye(4)
    c2w[:3, :3] = R.T
    c2w[:3, 3] = centre
    return K / K[2, 2], c2w


def _find(root: Path, names: tuple[str, ...]) -> Path | None:
    return next((root / n for n in names if (root / n).exists()), None)


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)


def _rgba_loader(image: Path, mask: Path | None):
    def load() -> np.ndarray:
        rgb = read_image(image, channels=3)
        if mask is None:
            m = np.ones(rgb.shape[:2] + (1,), np.float32)
        else:
            m = read_image(mask, channels=1)
            if m.shape[:2] != rgb.shape[:2]:
                raise DatasetError(f"mask {str(mask)!r} is {m.shape[1]}x{m.shape[0]} but image "
                                   f"{str(image)!r} is {rgb.shape[1]}x{rgb.shape[0]}; "
                                   f"regenerate the mask at the image size.")
            m = (m > 0.5).astype(np.float32)
        return np.concatenate([rgb, m], axis=2)
    return load


def load(root: str | os.PathLike, *, test_every: int | None = None) -> Dataset:
    """Reads a DTU scan in the IDR/NeuS layout.

    Args:
        root: the scan folder (``.../DTU/scan65``).
        test_every: put every ``test_every``-th view (0, n, 2n, ...) in the test
            split; ``None`` trains on all views (as IDR, NeuS and 2DGS do on DTU).

    Returns:
        A :class:`Dataset` in the normalised (unit-sphere) frame.
    """
    root = Path(root)
    cam_file = _find(root, CAMERA_FILES)
    image_dir = _find(root, IMAGE_DIRS)
    if cam_file is None or image_dir is None:
        raise DatasetError(f"{str(root)!r} is not a DTU (IDR/NeuS) scan: it needs one of "
                           f"{list(CAMERA_FILES)} and an image folder {list(IMAGE_DIRS)}.")
    images = _images(image_dir)
    mask_dir = _find(root, MASK_DIRS)
    masks = _images(mask_dir) if mask_dir is not None else []
    if masks and len(masks) != len(images):
        raise DatasetError(f"DTU scan {str(root)!r}: {len(images)} images in {image_dir.name}/ "
                           f"but {len(masks)} masks in {mask_dir.name}/; masks are matched by "
                           f"sorted order, so the counts must agree — add or remove masks.")
    try:
        cams = np.load(cam_file)
    except Exception as err:
        raise DatasetError(f"cannot read {str(cam_file)!r} ({err}); it must be an .npz "
                           f"archive with world_mat_<i> and scale_mat_<i>.") from err
    missing = [f"world_mat_{i}" for i in range(len(images)) if f"world_mat_{i}" not in cams]
    if missing:
        raise DatasetError(f"{str(cam_file)!r} lacks {missing[:5]}{'...' if len(missing) > 5 else ''}"
                           f" for the {len(images)} images in {str(image_dir)!r}; remove extra "
                           f"images or use the cameras file of this scan.")
    first = read_image(images[0])
    h, w = first.shape[:2]
    scale0 = np.asarray(cams["scale_mat_0"], np.float64) if "scale_mat_0" in cams else np.eye(4)
    views = []
    for i, image in enumerate(images):
        scale = np.asarray(cams[f"scale_mat_{i}"], np.float64) if f"scale_mat_{i}" in cams \
            else scale0
        P = (np.asarray(cams[f"world_mat_{i}"], np.float64) @ scale)[:3, :4]
        try:
            K, c2w = decompose_projection(P)
        except CameraError as err:
            raise DatasetError(f"{str(cam_file)!r}: world_mat_{i}: {err}") from err
        if abs(K[0, 1]) > SKEW_TOL * K[0, 0]:
            raise DatasetError(f"{str(cam_file)!r}: world_mat_{i} has skew {K[0, 1]:.4g} (fx "
                               f"{K[0, 0]:.4g}); skewed pixels are not supported — resample "
                               f"the image to remove the skew.")
        K[0, 1] = 0.0
        K[:2, 2] += 0.5  # integer pixel centres -> +0.5 convention
        # Normalise the rotation's tiny numerical drift so Camera accepts it.
        u, _, vt = np.linalg.svd(c2w[:3, :3])
        c2w[:3, :3] = u @ vt
        split = "test" if test_every and i % test_every == 0 else "train"
        views.append(View(split=split, name=image.stem, camera=Camera(w, h, K, c2w),
                          image_path=image,
                          load_rgba=_rgba_loader(image, masks[i] if masks else None)))
    return Dataset(root=root, format=FORMAT, train=tuple(v for v in views if v.split == "train"),
                   test=tuple(v for v in views if v.split == "test"), background=None,
                   world_from_data=scale0, metadata={"cameras_file": cam_file,
                                                     "has_masks": bool(masks)})
