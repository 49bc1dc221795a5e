"""Shared test helpers: central finite differences, exception chains, test environments."""

from __future__ import annotations

from typing import Callable, Sequence

import mitsuba as mi
import numpy as np


def central_differences(params, key: str, picks: Sequence[int], h: float,
                        loss: Callable[[], float]) -> np.ndarray:
    """(L(x + h e_j) - L(x - h e_j)) / 2h for the flat entries ``picks`` of ``params[key]``.

    The parameter is restored afterwards.
    """
    base = np.array(params[key])
    flat = base.ravel()
    out = []
    for j in picks:
        vals = []
        for sgn in (1.0, -1.0):
            f = flat.copy()
            f[j] += sgn * h
            params[key] = mi.TensorXf(f.reshape(base.shape).astype(np.float32))
            params.update()
            vals.append(loss())
        out.append((vals[0] - vals[1]) / (2 * h))
    params[key] = mi.TensorXf(base)
    params.update()
    return np.array(out)


def messages(exc: BaseException) -> list[str]:
    """The messages of an exception and its causes (mi.render wraps plugin errors)."""
    out = []
    while exc is not None:
        out.append(str(exc))
        exc = exc.__cause__ or exc.__context__
    return out


def lobe_env(h: int, w: int, *, seed: int, ambient: float, strength: tuple[float, float],
             sharpness: float, theta_rows: str = "centres") -> np.ndarray:
    """An HDR map [h, w, 3]: constant ``ambient`` plus four random coloured lobes.

    ``theta_rows``: ``"centres"`` puts row j at theta = (j + 0.5) pi / h, ``"mitsuba"``
    at j pi / (h - 1) (Mitsuba's envmap rows).
    """
    rng = np.random.default_rng(seed)
    rows = np.arange(h)
    theta = (rows + 0.5) / h * np.pi if theta_rows == "centres" else rows / (h - 1) * np.pi
    phi = (np.arange(w) + 0.5) / w * 2 * np.pi
    T, P = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    img = np.full((h, w, 3), ambient)
    for _ in range(4):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        img += rng.uniform(*strength, 3) * np.exp(sharpness * (d @ c - 1.0))[..., None]
    return img.astype(np.float32)


def synthetic_dataset(folder, *, views: int, test_views: int, size: int, spp: int, max_depth: int,
                      clay: bool = True):
    """The default synthetic scene rendered into ``folder`` (``views`` + ``test_views`` views of
    ``size``² at ``spp``), loaded; with its exact clay attached when ``clay``."""
    from dataclasses import replace

    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    cfg = replace(default_scene_config(), views=views, test_views=test_views, width=size, height=size,
                  spp=spp, clay_spp=spp, max_depth=max_depth)
    render_dataset(cfg, folder, progress=False)
    data = load_dataset(folder)
    return attach_clay(data, "rendered") if clay else data
