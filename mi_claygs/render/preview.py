"""Pictures of rendered AOVs: split a multichannel film, colourise, tile.

Used by ``python -m mi_claygs.render`` and by the optimiser's ``renders/``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..imageio import linear_to_srgb


#: Scalar AOVs with values in [0, 1], shown as grey levels rather than colour-mapped.
UNIT_SCALARS = ("metallic", "roughness")


def split_channels(image: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Groups film channels by AOV name.

    Args:
        image: [H, W, C] developed film.
        names: C channel names, e.g. ``R G B alpha depth normal.X ...``
            (``R G B`` become the AOV ``rgb``).

    Returns:
        AOV name -> [H, W] or [H, W, k] array, in channel order.
    """
    if image.shape[-1] != len(names):
        raise ValueError(f"split_channels(): image has {image.shape[-1]} channels but "
                         f"{len(names)} names were given: {list(names)}")
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        key = "rgb" if name in ("R", "G", "B") else name.split(".")[0]
        groups.setdefault(key, []).append(i)
    return {k: image[..., idx[0]] if len(idx) == 1 else image[..., idx] for k, idx in groups.items()}


def colourise(name: str, value: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
    """An [H, W, 3] picture in [0, 1] (display-ready) of one AOV.

    Colours are linear -> sRGB; normals map [-1, 1] -> [0, 1] after
    renormalisation; depths and other scalars are normalised over the covered
    pixels (alpha > 0.5 when ``alpha`` is given) and colour-mapped (turbo).
    """
    import cv2

    covered = np.ones(value.shape[:2], bool) if alpha is None else alpha > 0.5
    if value.ndim == 3 and name in ("normal",):
        n = value / np.maximum(np.linalg.norm(value, axis=-1, keepdims=True), 1e-8)
        return np.where(covered[..., None], 0.5 * (n + 1.0), 0.0)
    if value.ndim == 3:
        return linear_to_srgb(np.clip(value[..., :3], 0.0, 1.0))
    v = value.astype(np.float64)
    if name == "alpha":
        return np.repeat(np.clip(v, 0, 1)[..., None], 3, axis=-1)
    if name in UNIT_SCALARS:
        # Blended attributes are premultiplied by alpha: show the average.
        a = np.ones_like(v) if alpha is None else np.maximum(alpha, 1e-6)
        u = np.where(covered, np.clip(v / a, 0, 1), 0.0)
        return np.repeat(u[..., None], 3, axis=-1)
    sel = v[covered & np.isfinite(v)]
    lo, hi = (np.percentile(sel, 1), np.percentile(sel, 99)) if sel.size else (0.0, 1.0)
    u = np.clip((v - lo) / max(hi - lo, 1e-12), 0, 1)
    rgb = cv2.applyColorMap((u * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1] / 255.0
    return np.where(covered[..., None], rgb, 0.0)


def contact_sheet(tiles: dict[str, np.ndarray], *, columns: int = 4, scale: int = 1) -> np.ndarray:
    """Labelled tiles side by side, [H', W', 3] in [0, 1]."""
    import cv2

    if not tiles:
        raise ValueError("contact_sheet(): no tiles")
    h, w = next(iter(tiles.values())).shape[:2]
    h, w = h * scale, w * scale
    band = 18
    cols = min(columns, len(tiles))
    rows = (len(tiles) + cols - 1) // cols
    sheet = np.full((rows * (h + band), cols * w, 3), 255, np.uint8)
    for k, (label, img) in enumerate(tiles.items()):
        r, c = divmod(k, cols)
        big = cv2.resize(np.clip(img, 0, 1).astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
        y0 = r * (h + band)
        sheet[y0 + band:y0 + band + h, c * w:(c + 1) * w] = np.round(big * 255).astype(np.uint8)
        cv2.putText(sheet, label, (c * w + 3, y0 + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return sheet.astype(np.float32) / 255.0
