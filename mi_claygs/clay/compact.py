"""The compact image-to-clay translator at run time: a small U-Net (:mod:`.unet`, trained by
``mi-claygs-translate train``) exported to ONNX and run by OpenCV's DNN module, so translating
needs neither torch nor a GPU.

A *compact model* is a folder with ``model.onnx`` (the network) and ``model.json`` (its
:data:`FORMAT`, input size, framing margin, test-time flip and how it was trained). The package
ships one, :data:`DEFAULT_MODEL`.

Any image size: the network sees the object, not the image. The mask's bounding box, grown by
``margin`` on each side and made square, is cut out (zero padding beyond the image), resized to
the network's input size, translated, resized back, and the prediction is pasted over the photo
where the mask is (the background stays the photo's, as ``folder+paste:`` does). The network's
input is the sRGB photo and the mask, ``[1, 4, S, S]`` in [0, 1]; its output the sRGB clay
``[1, 3, S, S]``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .registry import ClayError

#: ``model.json``'s ``format`` value.
FORMAT = "mi-claygs-compact-translator"
MODEL_FILE = "model.onnx"
META_FILE = "model.json"
#: The trained weights shipped with the package.
DEFAULT_MODEL = Path(__file__).resolve().parent / "weights" / "clay-unet"


@dataclass(frozen=True)
class Frame:
    """A square window ``[y0, y0 + side) x [x0, x0 + side)`` in image pixels (may overhang)."""

    x0: int
    y0: int
    side: int


def frame_of(mask: np.ndarray, margin: float) -> Frame:
    """The square window around ``mask > 0.5`` grown by ``margin`` of its side on each side;
    the whole image (squared) when the mask is empty or full."""
    h, w = mask.shape[:2]
    ys, xs = np.nonzero(mask > 0.5)
    if len(xs) == 0:
        y_lo, y_hi, x_lo, x_hi = 0, h, 0, w
    else:
        y_lo, y_hi, x_lo, x_hi = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    side = max(y_hi - y_lo, x_hi - x_lo)
    side = max(int(np.ceil(side * (1.0 + 2.0 * margin))), 8)
    cy, cx = (y_lo + y_hi) / 2.0, (x_lo + x_hi) / 2.0
    return Frame(int(round(cx - side / 2.0)), int(round(cy - side / 2.0)), side)


def _resize(image: np.ndarray, size: int) -> np.ndarray:
    import cv2

    interp = cv2.INTER_AREA if image.shape[0] > size else cv2.INTER_LINEAR
    out = cv2.resize(np.ascontiguousarray(image, np.float32), (size, size), interpolation=interp)
    return out.reshape(size, size, *image.shape[2:])


def crop(image: np.ndarray, frame: Frame, size: int) -> np.ndarray:
    """``image`` ``[H, W, C]`` inside ``frame`` (zero beyond the image), resized to ``size``²."""
    h, w = image.shape[:2]
    out = np.zeros((frame.side, frame.side) + image.shape[2:], np.float32)
    ys, xs = max(frame.y0, 0), max(frame.x0, 0)
    ye, xe = min(frame.y0 + frame.side, h), min(frame.x0 + frame.side, w)
    if ye > ys and xe > xs:
        out[ys - frame.y0:ye - frame.y0, xs - frame.x0:xe - frame.x0] = image[ys:ye, xs:xe]
    return _resize(out, size)


def uncrop(pred: np.ndarray, frame: Frame, height: int, width: int) -> np.ndarray:
    """``pred`` ``[S, S, C]`` of ``frame`` back in an ``[H, W, C]`` image (zero outside)."""
    big = _resize(pred, frame.side)
    out = np.zeros((height, width) + pred.shape[2:], np.float32)
    ys, xs = max(frame.y0, 0), max(frame.x0, 0)
    ye, xe = min(frame.y0 + frame.side, height), min(frame.x0 + frame.side, width)
    if ye > ys and xe > xs:
        out[ys:ye, xs:xe] = big[ys - frame.y0:ye - frame.y0, xs - frame.x0:xe - frame.x0]
    return out


def network_input(photo: np.ndarray, mask: np.ndarray, frame: Frame, size: int) -> np.ndarray:
    """The network's ``[4, S, S]`` input: the framed sRGB photo and mask."""
    x = crop(np.concatenate([photo[..., :3], mask[..., None]], axis=-1), frame, size)
    return np.ascontiguousarray(np.clip(x, 0.0, 1.0).transpose(2, 0, 1), np.float32)


def read_meta(path: Path) -> dict[str, Any]:
    """``model.json`` of a compact model folder, checked.

    Raises:
        ClayError: no such folder or files, or not a compact model.
    """
    meta_file, onnx_file = path / META_FILE, path / MODEL_FILE
    if not path.is_dir():
        raise ClayError(f"compact translator {str(path)!r} is not a folder; give the folder that "
                        f"mi-claygs-translate train --out wrote ({MODEL_FILE} + {META_FILE})")
    for f in (meta_file, onnx_file):
        if not f.is_file():
            raise ClayError(f"compact translator {str(path)!r} has no {f.name}; train one with "
                            f"mi-claygs-translate train, or re-export it with "
                            f"mi-claygs-translate export {path}")
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, ValueError) as err:
        raise ClayError(f"{str(meta_file)!r}: not readable JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ClayError(f"{str(meta_file)!r}: not a compact translator (format is not {FORMAT!r})")
    return meta


def is_compact_model(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a compact model folder (has ``model.json`` of :data:`FORMAT`)."""
    try:
        read_meta(Path(path))
        return True
    except ClayError:
        return False


class CompactTranslator:
    """A compact model on OpenCV's DNN module (CPU).

    Args:
        path: the model folder; ``None``: :data:`DEFAULT_MODEL`.
        flip: average with the prediction of the mirrored photo (``None``: the model's setting).
    """

    def __init__(self, path: str | os.PathLike | None = None, *, flip: bool | None = None) -> None:
        import cv2

        self.path = Path(os.path.expanduser(str(path))) if path is not None else DEFAULT_MODEL
        self.meta = read_meta(self.path)
        self.size = int(self.meta["input_size"])
        self.margin = float(self.meta.get("margin", 0.12))
        self.flip = bool(self.meta.get("flip", True)) if flip is None else bool(flip)
        try:
            self._net = cv2.dnn.readNetFromONNX(str(self.path / MODEL_FILE))
        except cv2.error as err:
            raise ClayError(f"{str(self.path / MODEL_FILE)!r}: OpenCV cannot read the network "
                            f"({str(err).strip().splitlines()[-1]}); re-export it with "
                            f"mi-claygs-translate export {self.path}") from None

    def predict(self, x: np.ndarray) -> np.ndarray:
        """The network on ``[N, 4, S, S]`` inputs: ``[N, 3, S, S]`` sRGB clay."""
        x = np.ascontiguousarray(x, np.float32)
        self._net.setInput(x)
        y = np.asarray(self._net.forward(), np.float32)
        if self.flip:
            self._net.setInput(np.ascontiguousarray(x[..., ::-1]))
            y = 0.5 * (y + np.asarray(self._net.forward(), np.float32)[..., ::-1])
        return y

    def translate(self, photo: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Clay ``[H, W, 3]`` (sRGB, [0, 1]) for an sRGB ``photo`` ``[H, W, 3]``.

        Args:
            photo: the reflective photo, sRGB in [0, 1] (its background composited).
            mask: the object's coverage ``[H, W]`` in [0, 1]; ``None``: the whole image. The
                prediction replaces the photo where the mask is; the rest stays the photo.

        Raises:
            ClayError: ``photo`` is not ``[H, W, 3]``, or holds NaN/Inf values.
        """
        photo = np.asarray(photo, np.float32)
        if photo.ndim != 3 or photo.shape[2] < 3:
            raise ClayError(f"translate(): the photo has shape {photo.shape}; expected [H, W, 3]")
        if not np.isfinite(photo).all():
            raise ClayError("translate(): the photo holds NaN or Inf values; fix the image file")
        h, w = photo.shape[:2]
        mask = np.ones((h, w), np.float32) if mask is None else np.asarray(mask, np.float32)
        if mask.shape[:2] != (h, w):
            raise ClayError(f"translate(): the mask is {mask.shape[1]}x{mask.shape[0]}, the "
                            f"photo {w}x{h}")
        mask = mask.reshape(h, w)
        frame = frame_of(mask, self.margin)
        pred = self.predict(network_input(photo, mask, frame, self.size)[None])[0]
        clay = uncrop(pred.transpose(1, 2, 0), frame, h, w)
        m = np.clip(mask, 0.0, 1.0)[..., None]
        return np.clip(clay * m + photo[..., :3] * (1.0 - m), 0.0, 1.0).astype(np.float32)


#: ``--clay translate+OPTION``: ``noflip`` turns the test-time mirror averaging off.
OPTIONS = ("noflip",)


@dataclass(frozen=True)
class TranslateClay:
    """The ``translate`` clay source: every training view's photo translated by a compact
    model (``translate`` = the shipped :data:`DEFAULT_MODEL`, ``translate:MODEL`` another),
    the prediction pasted over the photo inside the view's mask. Translated once per view, when
    the trainer first reads its clay.

    Attributes:
        path: the model folder (``None``: :data:`DEFAULT_MODEL`).
        flip: test-time mirror averaging (``None``: the model's setting).
    """

    path: Path | None = None
    flip: bool | None = None
    name: str = "translate"

    def attach(self, dataset):
        from dataclasses import replace

        translator = CompactTranslator(self.path, flip=self.flip)
        background = dataset.background

        def with_clay(v):
            def load(v=v) -> np.ndarray:
                photo = v.rgb(linear=False, background=background)
                return translator.translate(photo, v.mask())
            return replace(v, clay_path=None, load_clay=load, clay_encoding="srgb")
        return dataset.replace_views(with_clay)


def factory(arg: str | None, options: frozenset[str]) -> TranslateClay:
    unknown = sorted(options - set(OPTIONS))
    if unknown:
        raise ClayError(f"--clay translate: unknown options {unknown}; known: {list(OPTIONS)}")
    path = Path(os.path.expanduser(arg)) if arg else None
    if path is not None:
        read_meta(path)
    elif not (DEFAULT_MODEL / MODEL_FILE).is_file():
        raise ClayError(f"--clay translate: the package's default weights are missing "
                        f"({DEFAULT_MODEL}); reinstall mi-claygs or give translate:MODEL")
    return TranslateClay(path, flip=False if "noflip" in options else None)
