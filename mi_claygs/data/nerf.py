"""NeRF-synthetic / Shiny Blender layout: ``transforms_{train,test}.json`` + RGBA PNGs.

Layout (what the field's loaders read)::

    root/transforms_train.json   {"camera_angle_x": rad, "frames": [{"file_path": "./train/r_0",
                                  "transform_matrix": 4x4 Blender/OpenGL camera-to-world}, ...]}
    root/transforms_test.json
    root/train/r_0.png ...       RGBA, sRGB colour with straight (un-premultiplied) alpha

``camera_angle_x`` is the horizontal field of view (every NeRF loader computes
``focal = 0.5 * W / tan(0.5 * camera_angle_x)``). Per-file instant-ngp style
intrinsics (``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``, ``h``) override it when present.

Our generator adds optional keys other loaders ignore: ``frames[].normal_path``
(world-space normal EXR), ``frames[].depth_path`` (ray-distance EXR), and
``clay/<split>/<name>.png`` files found by the ``rendered`` clay source. Without those keys, the
maps Blender datasets carry beside an image are found by name
(:mod:`mi_claygs.data.blender_maps`: Shiny Blender's ``r_<i>_normal.png``, a Cycles Normal pass
``r_<i>_normal.exr`` and Z pass ``r_<i>_depth.exr``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..imageio import read_image
from .blender_maps import found_maps
from .cameras import Camera, CameraError
from .dataset import Dataset, DatasetError, View, depth_loader

FORMAT = "nerf"
SPLIT_FILES = {"train": "transforms_train.json", "test": "transforms_test.json"}
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".exr")


def detect(root: Path) -> bool:
    """Whether ``root`` looks like a NeRF-synthetic dataset."""
    return (root / SPLIT_FILES["train"]).is_file()


def _read_json(path: Path) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except json.JSONDecodeError as err:
        raise DatasetError(f"{str(path)!r} is not valid JSON ({err}); re-export the "
                           f"transforms file.") from err
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise DatasetError(f"{str(path)!r} has no 'frames' list; a NeRF transforms file needs "
                           f"'camera_angle_x' and 'frames': [{{'file_path', "
                           f"'transform_matrix'}}].")
    return data


def _resolve_image(root: Path, file_path: object, json_path: Path) -> Path:
    if not isinstance(file_path, str) or not file_path.strip() or "\x00" in file_path:
        raise DatasetError(f"{str(json_path)!r}: frame file_path {file_path!r} is not a path; give "
                           f"the image's path relative to the dataset folder (e.g. './train/r_0')")
    p = (root / file_path).resolve() if not os.path.isabs(file_path) else Path(file_path)
    if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file():
        return p
    for ext in IMAGE_EXTENSIONS:
        q = p.with_name(p.name + ext)
        if q.is_file():
            return q
    raise DatasetError(f"{str(json_path)!r}: frame file_path {file_path!r} matches no image "
                       f"(tried {p.name} with {list(IMAGE_EXTENSIONS)} in {str(p.parent)!r}); "
                       f"restore the image or remove the frame.")


def _number(d: dict, key: str, json_path: Path, *, positive: bool = True,
            below: float | None = None) -> float:
    """``d[key]`` as a finite float (> 0 with ``positive``, < ``below`` if given), else a
    DatasetError naming the file, the field and the value."""
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise DatasetError(f"{str(json_path)!r}: {key!r} = {d[key]!r} is not a number") from None
    if not math.isfinite(v) or (positive and v <= 0) or (below is not None and v >= below):
        want = f"in (0, {below:g})" if below is not None else ("> 0" if positive else "finite")
        raise DatasetError(f"{str(json_path)!r}: {key!r} = {d[key]!r} must be {want}"
                           + (" (radians)" if key == "camera_angle_x" else ""))
    return v


def _intrinsics(meta: dict, frame: dict, width: int, height: int, json_path: Path) -> np.ndarray:
    d = {**meta, **frame}
    if "fl_x" in d:
        fx = _number(d, "fl_x", json_path)
        fy = _number(d, "fl_y", json_path) if "fl_y" in d else fx
        cx = _number(d, "cx", json_path, positive=False) if "cx" in d else 0.5 * width
        cy = _number(d, "cy", json_path, positive=False) if "cy" in d else 0.5 * height
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    if "camera_angle_x" not in d:
        raise DatasetError(f"{str(json_path)!r} has neither 'camera_angle_x' nor 'fl_x'; add "
                           f"the horizontal field of view in radians as 'camera_angle_x'.")
    angle = _number(d, "camera_angle_x", json_path, below=math.pi)
    fx = 0.5 * width / math.tan(0.5 * angle)
    return np.array([[fx, 0, 0.5 * width], [0, fx, 0.5 * height], [0, 0, 1.0]])


def _rgba_loader(path: Path):
    def load() -> np.ndarray:
        return read_image(path, channels=4)
    return load


def load(root: str | os.PathLike, *, background: Sequence[float] | None = (1.0, 1.0, 1.0),
         test_split: str = "test") -> Dataset:
    """Reads a NeRF-synthetic / Shiny Blender dataset.

    Args:
        root: folder with ``transforms_train.json``.
        background: colour composited behind the alpha by :meth:`View.rgb` callers
            that use ``dataset.background`` (NeRF's ``white_bkgd``: white).
        test_split: which transforms file provides the test views (``'test'`` or
            ``'val'``).

    Returns:
        A :class:`Dataset` whose mask is the PNG alpha.
    """
    root = Path(root)
    if not detect(root):
        raise DatasetError(f"{str(root)!r} has no {SPLIT_FILES['train']}; it is not a "
                           f"NeRF-synthetic dataset.")
    files = {"train": root / SPLIT_FILES["train"], "test": root / f"transforms_{test_split}.json"}
    splits: dict[str, list[View]] = {"train": [], "test": []}
    for split, json_path in files.items():
        if not json_path.is_file():
            continue
        meta = _read_json(json_path)
        size: tuple[int, int] | None = None
        for i, frame in enumerate(meta["frames"]):
            if not isinstance(frame, dict) or "file_path" not in frame or "transform_matrix" not in frame:
                raise DatasetError(f"{str(json_path)!r}: frames[{i}] lacks 'file_path' or "
                                   f"'transform_matrix'.")
            image = _resolve_image(root, frame["file_path"], json_path)
            if "w" in frame or "w" in meta:
                wh = {**meta, **frame}
                if "h" not in wh:
                    raise DatasetError(f"{str(json_path)!r}: 'w' is given without 'h'; give both "
                                       f"image sizes in pixels, or neither")
                w, h = (int(_number(wh, k, json_path)) for k in ("w", "h"))
            else:
                if size is None:  # all frames of a split share the first one's size
                    first = read_image(image)
                    size = (first.shape[1], first.shape[0])
                w, h = size
            try:
                cam = Camera.from_opengl(frame["transform_matrix"], w, h,
                                         K=_intrinsics(meta, frame, w, h, json_path))
            except CameraError as err:
                raise DatasetError(f"{str(json_path)!r}: frames[{i}] ({frame['file_path']}): "
                                   f"{err}") from err
            # Maps beside the image by name (Shiny Blender, Cycles passes); keys override them.
            extra, view_cls = found_maps(image)
            if frame.get("normal_path"):
                view_cls = View
                extra["normal_path"] = root / frame["normal_path"]
            if frame.get("depth_path"):
                extra["depth_path"] = root / frame["depth_path"]
                extra["load_depth"] = depth_loader(root / frame["depth_path"])
                extra["depth_kind"] = frame.get("depth_kind", "ray_distance")
            splits[split].append(view_cls(split=split, name=image.stem, camera=cam,
                                      image_path=image, load_rgba=_rgba_loader(image),
                                      encoding="linear" if image.suffix.lower() == ".exr"
                                      else "srgb", **extra))
    mesh = next((root / n for n in ("mesh_gt.ply", "mesh.ply") if (root / n).is_file()), None)
    scene = root / "scene.json"
    metadata = {"scene": json.loads(scene.read_text())} if scene.is_file() else {}
    return Dataset(root=root, format=FORMAT, train=tuple(splits["train"]),
                   test=tuple(splits["test"]),
                   background=None if background is None else tuple(background),
                   mesh_path=mesh, metadata=metadata)


def transforms_dict(frames: Sequence[tuple[str, Camera, dict]]) -> dict:
    """A ``transforms_*.json`` dictionary for ``(file_path, camera, extra_keys)`` frames.

    Writes ``camera_angle_x`` from the first camera; cameras with off-centre
    principal points, anisotropic pixels or another focal length also get
    instant-ngp ``fl_x``/``fl_y``/``cx``/``cy`` keys so nothing is lost.
    """
    if not frames:
        raise ValueError("transforms_dict(): no frames")
    ref = frames[0][1]
    out: dict = {"camera_angle_x": math.radians(ref.fov_x_deg), "frames": []}
    for file_path, cam, extra in frames:
        entry = {"file_path": file_path,
                 "transform_matrix": np.round(cam.c2w_opengl, 10).tolist(), **extra}
        centred = np.allclose(cam.K[:2, 2], [0.5 * cam.width, 0.5 * cam.height])
        if not (centred and np.isclose(cam.K[0, 0], cam.K[1, 1])
                and np.isclose(cam.fov_x_deg, ref.fov_x_deg)):
            entry.update(fl_x=cam.K[0, 0], fl_y=cam.K[1, 1], cx=cam.K[0, 2], cy=cam.K[1, 2])
        entry.update(w=cam.width, h=cam.height)
        out["frames"].append(entry)
    return out


def write_transforms(path: str | os.PathLike, frames: Sequence[tuple[str, Camera, dict]]) -> Path:
    """Writes :func:`transforms_dict` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(transforms_dict(frames), indent=2))
    os.replace(tmp, path)
    return path
