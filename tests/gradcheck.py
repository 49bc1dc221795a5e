"""Shared test helpers: central finite differences of scene parameters, exception chains."""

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
