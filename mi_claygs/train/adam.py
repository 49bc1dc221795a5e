"""The one place that reads and writes the state of Dr.Jit's Adam (``mi.ad.Adam``).

Dr.Jit keeps each parameter's state as ``opt.state[key] = (value, promoted, lr,
(t, m, v, v_max))``: a private layout, documented only by its source. Two
things need more than its public API: densification resizes a parameter
(assigning a new size resets its moments and drops its learning rate) and
checkpoints save and restore the moments. Both go through :func:`moments` and
:func:`set_moments`; ``tests/test_adam.py`` checks the layout against a NumPy
Adam, so a Dr.Jit release that changes it fails there, not deep in a run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


class AdamLayoutError(RuntimeError):
    """Dr.Jit's Adam keeps its state in a layout this mi_claygs does not know."""


@dataclass
class Moments:
    """One parameter's Adam state, as NumPy arrays.

    Attributes:
        step: the step count t (uint32, one value).
        m, v: first and second moments, flat (the parameter's element count).
        lr: the parameter's own learning rate, or ``None`` for the optimiser's.
    """

    step: np.ndarray
    m: np.ndarray
    v: np.ndarray
    lr: float | None


def _entry(opt: Any, key: str) -> tuple:
    entry = opt.state[key]
    if not (isinstance(entry, tuple) and len(entry) == 4 and isinstance(entry[3], tuple)
            and len(entry[3]) == 4):
        raise AdamLayoutError(
            f"adam: the state of {key!r} is not Dr.Jit 1.5's (value, promoted, lr, (t, m, v, v_max)); "
            f"this mi_claygs needs drjit>=1.5,<1.6 (pip install 'drjit>=1.5,<1.6')")
    return entry


def moments(opt: Any, key: str) -> Moments:
    """The Adam state of parameter ``key`` of ``opt``."""
    _, _, lr, (t, m, v, _) = _entry(opt, key)
    return Moments(step=np.array(t, dtype=np.uint32).reshape(-1)[:1],
                   m=np.array(m, dtype=np.float32).ravel(), v=np.array(v, dtype=np.float32).ravel(),
                   lr=None if lr is None else float(np.array(lr).ravel()[0]))


def set_moments(opt: Any, key: str, state: Moments) -> None:
    """Gives parameter ``key`` of ``opt`` (already registered at its size) the state ``state``."""
    import mitsuba as mi

    value, promoted, lr, (t, m, _, v_max) = _entry(opt, key)
    size = int(np.prod(opt[key].shape))
    if state.m.size != size or state.v.size != size:
        raise ValueError(f"adam: moments of {state.m.size} values for {key!r} of {size}")
    leaf = type(m)
    # v_max (AMSGrad) is not used by mi_claygs: kept only as a zero array of the right size.
    vmax = None if v_max is None else leaf(np.zeros(size, np.float32))
    opt.state[key] = (value, promoted, lr, (mi.UInt32(int(state.step.ravel()[0])), leaf(state.m),
                                            leaf(state.v), vmax))
    if state.lr is not None:
        opt.set_learning_rate({key: state.lr})


def resize(opt: Any, key: str, value: np.ndarray, index: np.ndarray) -> None:
    """Sets ``opt[key] = value`` at a new size, carrying the Adam state over by ``index``.

    Args:
        opt: a ``mi.ad.Adam``.
        key: parameter name.
        value: the new parameter [M, ...].
        index: [M] row of the old parameter whose moments each new row inherits, or -1 for
            fresh rows (zero moments). The step count and learning rate carry over.
    """
    import mitsuba as mi

    old = moments(opt, key)
    shape = value.shape
    ok = index >= 0

    def remap(a: np.ndarray) -> np.ndarray:
        a = a.reshape((-1,) + shape[1:])
        out = np.zeros(shape, np.float32)
        out[ok] = a[index[ok]]
        return out.ravel()

    opt[key] = mi.TensorXf(value)   # registers the new size (resets the state) ...
    set_moments(opt, key, Moments(old.step, remap(old.m), remap(old.v), old.lr))   # ... restores it


def reset(opt: Any, key: str) -> None:
    """Zeroes parameter ``key``'s moments and step count, keeping its own learning rate
    (``opt.reset(key)`` alone drops it, so the parameter would fall back to the optimiser's)."""
    lr = moments(opt, key).lr
    opt.reset(key)
    if lr is not None:
        opt.set_learning_rate({key: lr})
