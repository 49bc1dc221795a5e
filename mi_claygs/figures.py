"""Readable pictures without a plotting library: labelled panels, colour maps with colour bars,
grids, text. OpenCV draws them (it is a dependency); images are float RGB in [0, 1], ``[H, W, 3]``.

Used for the pictures a run writes (``renders/*_compare.png``, ``summary.png``, the fallback
``curves.png``); sizes are chosen for reading on a screen, so small renders are upscaled
(:func:`upscale_to`) with nearest-neighbour sampling: a pixel stays a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

#: The font every label uses (OpenCV's Hershey simplex) and its scale for one text line.
FONT_SCALE = 0.45
#: Height in pixels of a panel's title bar.
TITLE_HEIGHT = 22
#: Gap between panels and around the grid.
GAP = 6
#: Background of the figures.
WHITE = (1.0, 1.0, 1.0)
#: Colour of text and frames.
INK = (0.1, 0.1, 0.1)


def text_size(text: str, scale: float = FONT_SCALE) -> tuple[int, int]:
    """(width, height) in pixels of ``text`` drawn by :func:`put_text`."""
    import cv2

    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    return w, h + base


def put_text(img: np.ndarray, text: str, xy: tuple[int, int], *, scale: float = FONT_SCALE,
             colour: Sequence[float] = INK, thickness: int = 1) -> np.ndarray:
    """Draws ``text`` with its baseline's left end at ``xy`` into the float image ``img`` (in
    place; returns ``img``). OpenCV draws text only into 8-bit images: it is drawn as an
    anti-aliased coverage mask and blended in."""
    import cv2

    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    x, y = int(xy[0]), int(xy[1])
    x0, y0 = max(x - 2, 0), max(y - h - 2, 0)
    x1, y1 = min(x + w + 2, img.shape[1]), min(y + base + 2, img.shape[0])
    if x1 <= x0 or y1 <= y0:
        return img
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.putText(mask, text, (x - x0, y - y0), cv2.FONT_HERSHEY_SIMPLEX, scale, 255, thickness, cv2.LINE_AA)
    m = (mask.astype(np.float32) / 255.0)[..., None]
    region = img[y0:y1, x0:x1]
    region[:] = region * (1 - m) + m * np.asarray(colour, np.float32)
    return img


def canvas(height: int, width: int, colour: Sequence[float] = WHITE) -> np.ndarray:
    """A blank float RGB image."""
    img = np.empty((height, width, 3), np.float32)
    img[:] = np.asarray(colour, np.float32)
    return img


def as_rgb(img: np.ndarray) -> np.ndarray:
    """``[H, W]``, ``[H, W, 1]``, ``[H, W, 3]`` or ``[H, W, 4]`` as float RGB in [0, 1]."""
    a = np.asarray(img, np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, -1)
    return np.clip(a[..., :3], 0.0, 1.0)


def upscale_to(img: np.ndarray, min_side: int) -> np.ndarray:
    """``img`` repeated by the smallest integer factor that makes its shorter side at least
    ``min_side`` (nearest neighbour); unchanged when it already is."""
    k = max(1, -(-min_side // max(1, min(img.shape[:2]))))
    return np.repeat(np.repeat(img, k, 0), k, 1) if k > 1 else img


def colormap(values: np.ndarray, lo: float, hi: float, *, name: str = "inferno",
             mask: np.ndarray | None = None) -> np.ndarray:
    """Scalar ``values`` [H, W] mapped through a colour map over [lo, hi] (clipped); pixels
    where ``mask`` is False are white."""
    import cv2

    t = np.clip((np.asarray(values, np.float64) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    t = np.nan_to_num(t, nan=0.0)
    maps = {"inferno": cv2.COLORMAP_INFERNO, "viridis": cv2.COLORMAP_VIRIDIS,
            "turbo": cv2.COLORMAP_TURBO, "magma": cv2.COLORMAP_MAGMA}
    if name not in maps:
        raise ValueError(f"colormap(): name={name!r} is not one of {sorted(maps)}")
    bgr = cv2.applyColorMap((t * 255).astype(np.uint8), maps[name])
    rgb = bgr[..., ::-1].astype(np.float32) / 255.0
    if mask is not None:
        rgb[~np.asarray(mask, bool)] = 1.0
    return rgb


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values (1, 2, 2.5 or 5 times a power of ten apart, at most ``count``
    intervals) covering [lo, hi]."""
    span = hi - lo
    if not np.isfinite(span) or span <= 0:
        return [lo]
    raw = span / max(count, 1)
    mag = 10.0 ** np.floor(np.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw * (1 - 1e-9)), default=10 * mag)
    first = np.ceil(lo / step - 1e-9)
    last = np.floor(hi / step + 1e-9)
    return [0.0 if k == 0 else round(float(k * step), 12) for k in np.arange(first, last + 1)]


def tick_label(value: float, step: float) -> str:
    """``value`` with as many decimals as the tick ``step`` needs (or in e-notation)."""
    if value != 0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
        return f"{value:.0e}"
    decimals = max(0, int(-np.floor(np.log10(step) + 1e-9))) if step > 0 else 0
    return f"{value:.{decimals}f}"


def colour_bar(lo: float, hi: float, height: int, *, name: str = "inferno", unit: str = "",
               width: int = 14) -> np.ndarray:
    """A vertical colour bar for :func:`colormap` over [lo, hi], ``height`` pixels tall, with
    tick labels (and ``unit`` after the top one) to its right."""
    ticks = nice_ticks(lo, hi, 5)
    step = ticks[1] - ticks[0] if len(ticks) > 1 else max(hi - lo, 1.0)
    labels = [tick_label(t, step) for t in ticks]
    if unit:
        labels[-1] += f" {unit}"
    pad = 8
    label_w = max(text_size(s, 0.4)[0] for s in labels)
    img = canvas(height, width + 6 + label_w + 2)
    inner = height - 2 * pad
    ramp = np.linspace(hi, lo, inner)[:, None].repeat(width, 1)
    img[pad:pad + inner, :width] = colormap(ramp, lo, hi, name=name)
    img[pad:pad + inner, [0, width - 1]] = INK
    img[[pad, pad + inner - 1], :width] = INK
    for t, s in zip(ticks, labels):
        y = pad + int(round((hi - t) / max(hi - lo, 1e-12) * (inner - 1)))
        img[y, width:width + 4] = INK
        put_text(img, s, (width + 6, y + 4), scale=0.4)
    return img


@dataclass(frozen=True)
class Bar:
    """A colour bar's range, unit and colour map (drawn by :func:`colour_bar` at the height
    of the picture it labels)."""

    lo: float
    hi: float
    unit: str = ""
    name: str = "inferno"


@dataclass
class Panel:
    """One labelled picture of a grid: ``image`` [H, W, 3] under ``title``, with an optional
    colour bar to its right and an optional ``note`` written across the picture."""

    title: str
    image: np.ndarray
    bar: Bar | None = None
    note: str | None = None

    def render(self, side: int) -> np.ndarray:
        """The panel with its title bar, the image upscaled to at least ``side`` pixels."""
        pic = upscale_to(as_rgb(self.image), side)
        h, w = pic.shape[:2]
        bar = None if self.bar is None else colour_bar(self.bar.lo, self.bar.hi, h, name=self.bar.name,
                                                       unit=self.bar.unit)
        bar_w = 0 if bar is None else bar.shape[1] + GAP
        out = canvas(TITLE_HEIGHT + h, w + bar_w)
        out[TITLE_HEIGHT:, :w] = pic
        title = self.title
        while len(title) > 4 and text_size(title)[0] > w + bar_w - 4:
            title = title[:-4] + "..."
        put_text(out, title, (2, TITLE_HEIGHT - 7))
        if self.note:
            for k, line in enumerate(self.note.split("\n")):
                put_text(out, line, (6, TITLE_HEIGHT + 20 + 18 * k), scale=0.42)
        if bar is not None:
            out[TITLE_HEIGHT:, w + GAP:w + GAP + bar.shape[1]] = bar
        return out


def empty_panel(title: str, like: np.ndarray, note: str) -> Panel:
    """A grey panel of ``like``'s size saying ``note`` (what is missing and why)."""
    return Panel(title, canvas(like.shape[0], like.shape[1], (0.9, 0.9, 0.9)), note=note)


def grid(rows: Sequence[Sequence[Panel | None]], *, side: int = 192, title: str | None = None) -> np.ndarray:
    """Panels in rows (``None``: an empty cell), each image upscaled to at least ``side``
    pixels, columns aligned, with an optional figure title on top."""
    rendered = [[None if p is None else p.render(side) for p in row] for row in rows]
    ncol = max(len(r) for r in rendered)
    col_w = [max((r[c].shape[1] for r in rendered if c < len(r) and r[c] is not None), default=0)
             for c in range(ncol)]
    row_h = [max((p.shape[0] for p in r if p is not None), default=0) for r in rendered]
    top = TITLE_HEIGHT + GAP if title else 0
    out = canvas(top + sum(row_h) + GAP * (len(rows) + 1), sum(col_w) + GAP * (ncol + 1))
    if title:
        put_text(out, title, (GAP, TITLE_HEIGHT - 4), scale=0.55)
    y = top + GAP
    for r, h in zip(rendered, row_h):
        x = GAP
        for c, p in enumerate(r):
            if p is not None:
                out[y:y + p.shape[0], x:x + p.shape[1]] = p
            x += col_w[c] + GAP
        y += h + GAP
    return out


def text_block(lines: Sequence[tuple[str, str]], *, width: int, title: str | None = None,
               scale: float = 0.5) -> np.ndarray:
    """A white block listing ``(name, value)`` pairs in two aligned columns."""
    line_h = text_size("Ag", scale)[1] + 8
    top = line_h + 6 if title else 6
    img = canvas(top + line_h * len(lines) + 6, width)
    if title:
        put_text(img, title, (8, line_h - 2), scale=scale * 1.15, thickness=1)
    name_w = max((text_size(n, scale)[0] for n, _ in lines), default=0)
    for k, (name, value) in enumerate(lines):
        y = top + line_h * (k + 1) - 8
        put_text(img, name, (8, y), scale=scale)
        put_text(img, value, (8 + name_w + 16, y), scale=scale)
    return img


def hstack(images: Sequence[np.ndarray], *, gap: int = GAP) -> np.ndarray:
    """Images side by side, top-aligned, on white."""
    h = max(i.shape[0] for i in images)
    out = canvas(h, sum(i.shape[1] for i in images) + gap * (len(images) - 1))
    x = 0
    for i in images:
        out[:i.shape[0], x:x + i.shape[1]] = as_rgb(i)
        x += i.shape[1] + gap
    return out


def vstack(images: Sequence[np.ndarray], *, gap: int = GAP) -> np.ndarray:
    """Images one above the other, left-aligned, on white."""
    w = max(i.shape[1] for i in images)
    out = canvas(sum(i.shape[0] for i in images) + gap * (len(images) - 1), w)
    y = 0
    for i in images:
        out[y:y + i.shape[0], :i.shape[1]] = as_rgb(i)
        y += i.shape[0] + gap
    return out
