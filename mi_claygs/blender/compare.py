"""Blender against Mitsuba, view by view: the numbers and the pictures of ``mi-claygs-validate``.

Every channel is compared as people look at it: ``rgb`` and ``clay`` as premultiplied colour
(transparent background) encoded to sRGB and clipped to [0, 1]; ``alpha`` as coverage;
``normal`` as ``(n + 1) / 2`` and as the angle between the normals; ``depth`` as ray distance
from the camera centre (Blender's planar Z converted by :mod:`conventions`). Normals and depth
are compared where both renders cover the pixel fully. The **noise floor** is the same
comparison between two Cycles renders with different seeds: a Mitsuba render that is as close
to Cycles as Cycles is to itself differs only by noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..data.cameras import Camera
from ..figures import Bar, Panel, grid
from ..imageio import linear_to_srgb
from ..metrics import psnr, ssim
from . import conventions as cv

#: The channels ``--what`` can name, in the order the report lists them.
CHANNELS = ("rgb", "clay", "normal", "depth", "alpha")
#: Coverage above which a pixel counts as fully covered (normals and depth are compared there).
FULL = 0.999


@dataclass
class Render:
    """One renderer's output of one view, as arrays.

    Attributes:
        rgba: ``[H, W, 4]`` premultiplied linear RGBA of the object's material.
        clay: ``[H, W, 4]`` the same with the clay material, or ``None``.
        normal: ``[H, W, 3]`` world-space normals (0 where nothing is hit), or ``None``.
        depth: ``[H, W]`` ray distance from the camera centre (0: background), or ``None``.
    """

    rgba: np.ndarray
    clay: np.ndarray | None = None
    normal: np.ndarray | None = None
    depth: np.ndarray | None = None


def from_blender(rgba: np.ndarray, camera: Camera, *, clay: np.ndarray | None = None,
                 normal: np.ndarray | None = None, depth: np.ndarray | None = None) -> Render:
    """A :class:`Render` from the Cycles renders of one view (premultiplied RGBA each, as
    :func:`runner.read_render` gives them): the object, the clay, and the ``normal`` and
    ``depth`` pass renders (``(N + 1) / 2`` and the planar camera z as colour, decoded here)."""
    full = rgba[..., 3] > FULL
    n = d = None
    if normal is not None:
        a = np.maximum(normal[..., 3:4], 1e-6)
        n = 2.0 * normal[..., :3] / a - 1.0
        n = np.where(full[..., None], n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True),
                                                     1e-8), 0.0)
    if depth is not None:
        planar = depth[..., 0] / np.maximum(depth[..., 3], 1e-6)
        d = cv.planar_to_ray_distance(planar, camera, full & (depth[..., 3] > FULL))
    return Render(rgba, clay, n, d)


def expected_psnr(floor_a: dict[str, float] | None, floor_b: dict[str, float] | None
                  ) -> float | None:
    """The PSNR two unbiased renderers reach against each other, from each one's noise floor
    (its PSNR against itself with another seed): the mean squared errors add, each floor holds
    twice a renderer's variance, so MSE = (MSE_a + MSE_b) / 2."""
    if not floor_a or not floor_b:
        return None
    mse = 0.5 * sum(10 ** (-f["psnr"] / 10.0) for f in (floor_a, floor_b))
    return round(float(-10.0 * np.log10(mse)), 3) if mse > 0 else float("inf")


def display(rgba: np.ndarray, background: float = 0.0) -> np.ndarray:
    """Premultiplied linear RGBA → sRGB RGB in [0, 1], over black (as the film shows it) or
    over a grey ``background`` (linear; 1 = white, as NeRF datasets are shown)."""
    rgb = np.clip(rgba[..., :3], 0.0, None) + background * (1.0 - np.clip(rgba[..., 3:4], 0, 1))
    return np.clip(linear_to_srgb(rgb), 0.0, 1.0)


def vs_truth(rgb: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """A picture against the ground truth, both sRGB ``[H, W, 3]`` over white."""
    return _pair_metrics(rgb, truth)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def _pair_metrics(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    out = {"psnr": round(psnr(a, b, mask), 3)}
    if min(a.shape[:2]) >= 11:
        out["ssim"] = round(ssim(a, b), 4)
    return out


def channel_images(r: Render, channel: str) -> np.ndarray | None:
    """The picture of ``channel`` of a render ``[H, W, 3]`` in [0, 1] (``None``: not rendered)."""
    if channel == "rgb":
        return display(r.rgba)
    if channel == "clay":
        return None if r.clay is None else display(r.clay)
    if channel == "alpha":
        return np.repeat(np.clip(r.rgba[..., 3:4], 0, 1), 3, -1)
    if channel == "normal":
        return None if r.normal is None else np.where(np.any(r.normal != 0, -1, keepdims=True),
                                                      0.5 * (r.normal + 1.0), 1.0)
    if channel == "depth":
        if r.depth is None:
            return None
        return r.depth
    raise ValueError(f"channel {channel!r} is not one of {CHANNELS}")


def compare(a: Render, b: Render, channel: str) -> dict[str, float] | None:
    """``a`` against ``b`` in ``channel``: PSNR (dB), SSIM, and for normals the mean angle
    (degrees), for depth the mean absolute difference (scene units); ``None`` when either lacks
    the channel."""
    ia, ib = channel_images(a, channel), channel_images(b, channel)
    if ia is None or ib is None:
        return None
    if channel in ("normal", "depth"):
        both = (a.rgba[..., 3] > FULL) & (b.rgba[..., 3] > FULL)
        if channel == "depth":
            both &= (a.depth > 0) & (b.depth > 0)
        if not both.any():
            return None
        if channel == "normal":
            out = _pair_metrics(ia, ib, both)
            out["mean_angle_deg"] = round(float(_angle_deg(a.normal, b.normal)[both].mean()), 4)
            return out
        hi = float(max(a.depth[both].max(), b.depth[both].max()))
        out = {"psnr": round(psnr(a.depth / hi, b.depth / hi, both), 3),
               "mean_abs": round(float(np.abs(a.depth - b.depth)[both].mean()), 6)}
        return out
    return _pair_metrics(ia, ib)


def difference(a: Render, b: Render, channel: str) -> tuple[np.ndarray, str] | None:
    """``[H, W]`` the difference heat map's values and their unit."""
    ia, ib = channel_images(a, channel), channel_images(b, channel)
    if ia is None or ib is None:
        return None
    if channel == "normal":
        both = (a.rgba[..., 3] > FULL) & (b.rgba[..., 3] > FULL)
        return np.where(both, _angle_deg(a.normal, b.normal), 0.0), "deg"
    if channel == "depth":
        return np.abs(a.depth - b.depth), "units"
    return np.abs(ia - ib).mean(-1), "|sRGB|"


def _depth_picture(d: np.ndarray, lo: float, hi: float) -> np.ndarray:
    from ..figures import colormap

    return colormap(d, lo, hi, name="viridis", mask=d > 0)


def side_by_side(blender: Render, mitsuba: Render, channels: tuple[str, ...], *, title: str,
                 reference: np.ndarray | None = None, model: np.ndarray | None = None,
                 labels: tuple[str, str] = ("Blender (Cycles)",
                                                                                  "Mitsuba"),
                 side: int = 192) -> np.ndarray:
    """A labelled grid, one row per channel: Blender | Mitsuba | difference heat map with a
    colour bar (for a trained run first its ``reference`` photo and its own ``model`` render,
    both over white, as the run shows them).

    Returns:
        ``[H, W, 3]`` float RGB.
    """
    rows = []
    for ch in channels:
        ia, ib = channel_images(blender, ch), channel_images(mitsuba, ch)
        if ia is None or ib is None:
            continue
        if ch == "depth":
            both = np.concatenate([blender.depth[blender.depth > 0], mitsuba.depth[mitsuba.depth > 0]])
            lo, hi = (float(both.min()), float(both.max())) if both.size else (0.0, 1.0)
            ia, ib = _depth_picture(ia, lo, hi), _depth_picture(ib, lo, hi)
        diff, unit = difference(blender, mitsuba, ch)
        top = float(np.percentile(diff, 99.5)) if diff.size else 0.0
        hi_bar = {"deg": max(5.0, top), "units": max(1e-3, top)}.get(unit, max(0.05, top))
        row = []
        if reference is not None:
            row.append(Panel("ground truth", display(np.concatenate(
                [reference[..., :3] * reference[..., 3:4], reference[..., 3:4]], -1), 1.0))
                       if ch == "rgb" else None)
        if model is not None:
            row.append(Panel("the run's render", model) if ch == "rgb" else None)
        row += [Panel(f"{labels[0]}: {ch}", ia), Panel(f"{labels[1]}: {ch}", ib),
                Panel(f"difference: {ch}", _heat(diff, hi_bar), Bar(0.0, hi_bar, unit))]
        rows.append(row)
    return grid(rows, side=side, title=title)


def _heat(values: np.ndarray, hi: float) -> np.ndarray:
    from ..figures import colormap

    return colormap(values, 0.0, hi, name="inferno")


def summarise(views: list[dict[str, Any]], channels: tuple[str, ...]) -> dict[str, Any]:
    """Per channel, the mean of each metric over the views (``vs_blender`` and ``noise_floor``)."""
    out: dict[str, Any] = {}
    for ch in channels:
        entry: dict[str, Any] = {}
        for part in ("mitsuba_vs_blender", "noise_floor", "mitsuba_noise_floor", "expected",
                     "principled_clay_vs_blender",
                     "blender_vs_ground_truth", "mitsuba_vs_ground_truth",
                     "claygs_vs_ground_truth"):
            vals = [v["channels"][ch][part] for v in views
                    if ch in v["channels"] and v["channels"][ch].get(part)]
            if not vals:
                continue
            keys = sorted(set().union(*[x.keys() for x in vals]))
            entry[part] = {k: round(float(np.mean([x[k] for x in vals if k in x])), 4) for k in keys}
        if entry:
            out[ch] = entry
    return out
