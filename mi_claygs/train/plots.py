"""A run's history as a table and as curves: ``history.csv`` and ``curves.png``.

``curves.png`` has four panels: every loss term (log scale), the training PSNR with the test
views' PSNR at the checkpoints, the test views' normal error at the checkpoints, and the surfel
count with the clay phase shaded. matplotlib draws it when it is installed (``pip install
"mi-claygs[plots]"``); otherwise OpenCV does, with the same panels and real tick labels.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..figures import canvas, nice_ticks, put_text, text_size, tick_label, vstack
from ..imageio import write_png

#: History columns that are not loss terms.
NOT_LOSSES = ("it", "seconds", "surfels", "phase", "psnr", "loss")
#: The history columns of the test views' metrics at the checkpoints (:mod:`.monitor`).
TEST_PSNR, TEST_NORMAL = "test_psnr", "test_normal_mae_deg"
#: Colours of the curves (RGB in [0, 1]), by column; others cycle through :data:`PALETTE`.
COLOURS = {"loss": (0.1, 0.1, 0.1), "rgb": (0.80, 0.24, 0.16), "clay": (0.16, 0.47, 0.86),
           "mask": (0.24, 0.67, 0.24), "normal": (0.59, 0.31, 0.67), "psnr": (0.80, 0.24, 0.16),
           TEST_PSNR: (0.1, 0.1, 0.1), TEST_NORMAL: (0.59, 0.31, 0.67), "surfels": (0.2, 0.2, 0.2)}
PALETTE = ((0.93, 0.55, 0.1), (0.1, 0.6, 0.6), (0.6, 0.4, 0.2), (0.9, 0.4, 0.7), (0.5, 0.5, 0.1))


def history_columns(history: Sequence[dict[str, float]]) -> list[str]:
    """Every key of the history's rows, ``it`` first, then in the order they first appear."""
    cols: list[str] = ["it"]
    for row in history:
        for key in row:
            if key not in cols:
                cols.append(key)
    return cols


def write_history_csv(history: Sequence[dict[str, float]], path: str | os.PathLike) -> Path:
    """The history as CSV, one row per iteration (atomically); a value a row lacks is empty."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = history_columns(history)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in history:
            w.writerow(["" if row.get(c) is None else (int(row[c]) if c == "it" else f"{row[c]:.6g}")
                        for c in cols])
    os.replace(tmp, path)
    return path


def loss_terms(history: Sequence[dict[str, float]]) -> list[str]:
    """The loss columns: ``loss`` (the total) and each term the history holds."""
    terms = [k for k in history_columns(history) if k not in NOT_LOSSES and not k.startswith("test_")]
    return (["loss"] if any("loss" in r for r in history) else []) + terms


def series(history: Sequence[dict[str, float]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(iterations, values) of the rows that hold ``key`` with a finite value."""
    pts = [(r["it"], r[key]) for r in history if key in r and r[key] is not None and np.isfinite(r[key])]
    if not pts:
        return np.zeros(0), np.zeros(0)
    it, v = np.array(pts, np.float64).T
    return it, v


def smooth(values: np.ndarray) -> np.ndarray:
    """A running mean over about 2% of the run (at least one value), same length."""
    win = max(1, len(values) // 50)
    if win == 1:
        return values
    padded = np.pad(values, (win // 2, win - 1 - win // 2), mode="edge")
    return np.convolve(padded, np.ones(win) / win, mode="valid")


def _colour(key: str, k: int) -> tuple[float, float, float]:
    return COLOURS.get(key, PALETTE[k % len(PALETTE)])


def plot_curves(history: Sequence[dict[str, float]], path: str | os.PathLike, *,
                final: dict[str, Any] | None = None, use_matplotlib: bool | None = None) -> Path:
    """Writes ``curves.png`` (see the module doc).

    Args:
        history: ``Trainer.history`` (one dict per iteration; the checkpoints' rows also hold
            ``test_psnr`` and ``test_normal_mae_deg``).
        path: the PNG to write.
        final: the run's final metrics (``metrics.json``), drawn as the last test points.
        use_matplotlib: ``None``: when it is installed; ``False``: OpenCV's drawing.
    """
    history = list(history)
    if final and history:   # the final evaluation, at the last iteration
        extra = {k: final.get(m) for k, m in ((TEST_PSNR, "psnr"), (TEST_NORMAL, "normal_mae_deg"))
                 if isinstance(final.get(m), (int, float))}
        if extra:
            history.append({"it": history[-1]["it"], **extra})
    if use_matplotlib is None:
        try:
            import matplotlib  # noqa: F401
            use_matplotlib = True
        except ImportError:
            use_matplotlib = False
    return (_plot_matplotlib if use_matplotlib else _plot_opencv)(history, Path(path))


# ------------------------------------------------------------------ matplotlib

def _plot_matplotlib(history: list[dict[str, float]], path: Path) -> Path:
    import matplotlib.pyplot as plt   # the caller's backend (a notebook's stays inline)

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), dpi=100)
    (ax_loss, ax_psnr), (ax_normal, ax_count) = axes
    for k, key in enumerate(loss_terms(history)):
        it, v = series(history, key)
        v = np.where(v > 0, v, np.nan)
        if it.size:
            ax_loss.plot(it, smooth(v), color=_colour(key, k), lw=1.4 if key == "loss" else 1.0, label=key)
    ax_loss.set(yscale="log", title="loss terms (smoothed)", xlabel="iteration")
    ax_loss.legend(fontsize=8, ncol=2)
    it, v = series(history, "psnr")
    if it.size:
        ax_psnr.plot(it, smooth(v), color=_colour("psnr", 0), lw=1.0, label="training view (smoothed)")
    it, v = series(history, TEST_PSNR)
    if it.size:
        ax_psnr.plot(it, v, "o-", color=_colour(TEST_PSNR, 0), ms=5, label="test views")
    ax_psnr.set(title="PSNR (dB)", xlabel="iteration")
    ax_psnr.legend(fontsize=8)
    it, v = series(history, TEST_NORMAL)
    if it.size:
        ax_normal.plot(it, v, "o-", color=_colour(TEST_NORMAL, 0), ms=5)
    else:
        ax_normal.text(0.5, 0.5, "no test views with true normals", ha="center", va="center",
                       transform=ax_normal.transAxes)
    ax_normal.set(title="normal error on the test views (degrees)", xlabel="iteration")
    it, v = series(history, "surfels")
    if it.size:
        ax_count.plot(it, v, color=_colour("surfels", 0), lw=1.2)
    for lo, hi in _clay_spans(history):
        ax_count.axvspan(lo, hi, color=(0.16, 0.47, 0.86), alpha=0.12, lw=0,
                         label="clay phase" if lo == _clay_spans(history)[0][0] else None)
    ax_count.set(title="surfels", xlabel="iteration")
    if _clay_spans(history):
        ax_count.legend(fontsize=8)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _clay_spans(history: Sequence[dict[str, float]]) -> list[tuple[float, float]]:
    """(first, last) iteration of each run of rows in the clay phase."""
    spans: list[tuple[float, float]] = []
    start = None
    last = None
    for r in history:
        if "phase" not in r:
            continue
        if r["phase"] and start is None:
            start = r["it"]
        if not r["phase"] and start is not None:
            spans.append((start, last))
            start = None
        last = r["it"]
    if start is not None:
        spans.append((start, last))
    return spans


# --------------------------------------------------------------------- OpenCV

PANEL = (560, 300)   # width, height of one panel
MARGIN = (64, 16, 34, 40)   # left, right, top, bottom


def log_ticks(lo: float, hi: float) -> list[float]:
    """Ticks of a log axis over [lo, hi] (both > 0): the decades when it spans two or more,
    else round values (:func:`~mi_claygs.figures.nice_ticks`)."""
    a, b = np.log10(lo), np.log10(hi)
    decades = [10.0 ** e for e in range(int(np.ceil(a - 1e-9)), int(np.floor(b + 1e-9)) + 1)]
    if len(decades) >= 2:
        return decades
    return [t for t in nice_ticks(lo, hi, 5) if t > 0]


class _Axes:
    """One OpenCV panel: a frame, ticks and labels, and a mapping from data to pixels."""

    def __init__(self, title: str, xlim: tuple[float, float], ylim: tuple[float, float], *, log: bool):
        self.img = canvas(PANEL[1], PANEL[0])
        self.log = log
        self.x0, self.x1 = MARGIN[0], PANEL[0] - MARGIN[1]
        self.y0, self.y1 = MARGIN[2], PANEL[1] - MARGIN[3]
        self.xlim = xlim if xlim[1] > xlim[0] else (xlim[0], xlim[0] + 1)
        lo, hi = ylim
        if log:
            lo, hi = max(lo, 1e-12), max(hi, 1e-12)
            lo, hi = (lo / 1.5, hi * 1.5) if hi <= lo * 1.01 else (lo / 1.1, hi * 1.1)
        else:
            pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo) * 0.1, 1.0)
            lo, hi = lo - pad, hi + pad
        self.ylim = (lo, hi)
        put_text(self.img, title, (self.x0, 20), scale=0.5)
        self._frame()

    def px(self, x: np.ndarray) -> np.ndarray:
        return self.x0 + (np.asarray(x) - self.xlim[0]) / (self.xlim[1] - self.xlim[0]) * (self.x1 - self.x0)

    def py(self, y: np.ndarray) -> np.ndarray:
        lo, hi = self.ylim
        t = (np.log10(y) - np.log10(lo)) / (np.log10(hi) - np.log10(lo)) if self.log else (np.asarray(y) - lo) / (hi - lo)
        return self.y1 - t * (self.y1 - self.y0)

    def _frame(self) -> None:
        import cv2

        ink, grid = (0.1, 0.1, 0.1), (0.88, 0.88, 0.88)
        xt = nice_ticks(*self.xlim, 6)
        xstep = xt[1] - xt[0] if len(xt) > 1 else 1.0
        for t in xt:
            x = int(round(self.px(t)))
            cv2.line(self.img, (x, self.y0), (x, self.y1), grid, 1)
            s = tick_label(t, xstep)
            put_text(self.img, s, (x - text_size(s, 0.38)[0] // 2, self.y1 + 16), scale=0.38)
        put_text(self.img, "iteration", ((self.x0 + self.x1) // 2 - 30, PANEL[1] - 6), scale=0.4)
        yt = log_ticks(*self.ylim) if self.log else nice_ticks(*self.ylim, 5)
        ystep = yt[1] - yt[0] if len(yt) > 1 else 1.0
        for t in yt:
            if not (self.ylim[0] <= t <= self.ylim[1]):
                continue
            y = int(round(self.py(t)))
            cv2.line(self.img, (self.x0, y), (self.x1, y), grid, 1)
            s = f"{t:g}" if self.log else tick_label(t, ystep)
            put_text(self.img, s, (self.x0 - 6 - text_size(s, 0.38)[0], y + 4), scale=0.38)
        cv2.rectangle(self.img, (self.x0, self.y0), (self.x1, self.y1), ink, 1)

    def line(self, x: np.ndarray, y: np.ndarray, colour, *, markers: bool = False, width: int = 1) -> None:
        import cv2

        ok = np.isfinite(y) & ((y > 0) if self.log else True)
        if ok.sum() == 0:
            return
        pts = np.stack([self.px(x[ok]), self.py(y[ok])], 1).round().astype(np.int32)
        if len(pts) > 1:
            cv2.polylines(self.img, [pts], False, tuple(colour), width, cv2.LINE_AA)
        if markers or len(pts) == 1:
            for p in pts:
                cv2.circle(self.img, (int(p[0]), int(p[1])), 4, tuple(colour), -1, cv2.LINE_AA)

    def shade(self, lo: float, hi: float, colour, alpha: float = 0.12) -> None:
        a, b = int(self.px(lo)), int(self.px(hi))
        region = self.img[self.y0 + 1:self.y1, max(a, self.x0 + 1):min(b, self.x1) + 1]
        region[:] = (1 - alpha) * region + alpha * np.asarray(colour, np.float32)

    def legend(self, entries: Sequence[tuple[str, Any]]) -> None:
        if not entries:
            return
        w = max(text_size(name, 0.4)[0] for name, _ in entries)
        x = self.x1 - w - 8
        self.img[self.y0 + 2:self.y0 + 6 + 15 * len(entries), x - 4:self.x1 - 2] = 1.0
        y = self.y0 + 16
        for name, colour in entries:
            put_text(self.img, name, (x, y), scale=0.4, colour=colour)
            y += 15

    def note(self, text: str) -> None:
        put_text(self.img, text, ((self.x0 + self.x1) // 2 - text_size(text, 0.45)[0] // 2,
                                  (self.y0 + self.y1) // 2), scale=0.45)


def _plot_opencv(history: list[dict[str, float]], path: Path) -> Path:
    its = np.array([r["it"] for r in history], np.float64) if history else np.zeros(0)
    xlim = (float(its.min()), float(its.max())) if its.size else (0.0, 1.0)

    def panel(title: str, curves: list[tuple[str, np.ndarray, np.ndarray, Any, bool]], *,
              log: bool, empty: str) -> _Axes:
        vals = np.concatenate([v[np.isfinite(v) & ((v > 0) if log else True)] for _, _, v, _, _ in curves]
                              or [np.zeros(0)])
        ax = _Axes(title, xlim, (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0), log=log)
        if not vals.size:
            ax.note(empty)
            return ax
        for _, x, y, colour, markers in curves:
            ax.line(x, y, colour, markers=markers, width=2 if markers else 1)
        ax.legend([(name, colour) for name, _, _, colour, _ in curves if name])
        return ax

    losses = []
    for k, key in enumerate(loss_terms(history)):
        it, v = series(history, key)
        losses.append((key, it, smooth(v), _colour(key, k), False))
    psnr = []
    it, v = series(history, "psnr")
    if it.size:
        psnr.append(("training view (smoothed)", it, smooth(v), _colour("psnr", 0), False))
    it, v = series(history, TEST_PSNR)
    if it.size:
        psnr.append(("test views", it, v, _colour(TEST_PSNR, 0), True))
    it, v = series(history, TEST_NORMAL)
    normal = [("", it, v, _colour(TEST_NORMAL, 0), True)] if it.size else []
    it, v = series(history, "surfels")
    count = [("", it, v, _colour("surfels", 0), False)] if it.size else []
    a = panel("loss terms (smoothed, log scale)", losses, log=True, empty="no history")
    b = panel("PSNR (dB)", psnr, log=False, empty="no history")
    c = panel("normal error on the test views (degrees)", normal, log=False,
              empty="no test views with true normals")
    d = panel("surfels (shaded: the clay phase)", count, log=False, empty="no history")
    for lo, hi in _clay_spans(history):
        d.shade(lo, hi, (0.16, 0.47, 0.86))
    top = np.concatenate([a.img, b.img], axis=1)
    bottom = np.concatenate([c.img, d.img], axis=1)
    return write_png(path, vstack([top, bottom], gap=0))
