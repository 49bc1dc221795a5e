"""Per-hit feature channels shared by the surfel integrators."""

from __future__ import annotations

import math
from typing import Any, Callable

import drjit as dr
import mitsuba as mi

from ..shading.sh import sh_eval_rgb
from .traversal import Hit
from ..properties import prop


def gather_rows(tensor: mi.TensorXf, index: mi.UInt32, width: int, active: mi.Bool) -> list[mi.Float]:
    """Row ``index`` of a per-surfel tensor flattened to ``width`` floats."""
    base = index * width
    return [dr.gather(mi.Float, tensor.array, base + j, active) for j in range(width)]


class Features:
    """Per-hit feature channels, deduplicated by key, shared across outputs.

    Each key maps to a function of a :class:`Hit` returning a list of Floats;
    :meth:`slice` gives the channels of a key inside the blend.
    """

    def __init__(self) -> None:
        self._fns: dict[str, tuple[int, Callable[[Hit], list]]] = {}
        self._offset: dict[str, int] = {}
        self.count = 0

    def add(self, key: str, width: int, fn: Callable[[Hit], list]) -> None:
        if key not in self._fns:
            self._fns[key] = (width, fn)
            self._offset[key] = self.count
            self.count += width

    def __call__(self, hit: Hit) -> list:
        out: list = []
        for _, (width, fn) in self._fns.items():
            vals = fn(hit)
            out.extend(vals)
        return out

    def slice(self, blend: list, key: str) -> list:
        off = self._offset[key]
        return blend[off:off + self._fns[key][0]]


def sh_colour(tensor: mi.TensorXf, h: Hit, direction: Any) -> list:
    """max(0.5 + SH(direction), 0) of the hit surfel's RGB SH ``tensor`` [N, K, 3]
    (the 3DGS colour convention; ``direction`` points away from the viewer)."""
    k = tensor.shape[1]
    degree = int(round(math.sqrt(k))) - 1
    coeffs = gather_rows(tensor, h.index, 3 * k, h.valid)
    rgb = sh_eval_rgb(coeffs, degree, direction.x, direction.y, direction.z)
    return [dr.maximum(c + 0.5, 0.0) for c in rgb]


def read_depth_planes(props: mi.Properties, plugin: str) -> tuple[float, float]:
    """The ``near``/``far`` planes of the distortion's NDC depth mapping (2DGS: 0.2, 100)."""
    near, far = prop(props, plugin, "near", float, 0.2), prop(props, plugin, "far", float, 100.0)
    if not 0 < near < far:
        raise ValueError(f"{plugin}: need 0 < near < far, got near={near}, far={far}")
    return near, far


def add_distortion_feature(f: Features, near: float, far: float) -> None:
    """The per-hit channels of the 2DGS depth distortion: 1 and the NDC depth m with m^2, where
    m = far/(far-near) (1 - near/t)."""
    scale = far / (far - near)

    def moments(h: Hit) -> list:
        m = scale * (1.0 - near / dr.maximum(h.t, 1e-6))
        return [m, m * m]

    f.add("one", 1, lambda h: [mi.Float(1.0)])
    f.add("m", 2, moments)


def distortion(f: Features, blend: list) -> Any:
    """The 2DGS depth distortion sum_ij w_i w_j (m_i - m_j)^2 / 2 = alpha M2 - M1^2 of a blend
    whose features include :func:`add_distortion_feature`'s."""
    (alpha,), (m1, m2) = f.slice(blend, "one"), f.slice(blend, "m")
    return alpha * m2 - m1 * m1

