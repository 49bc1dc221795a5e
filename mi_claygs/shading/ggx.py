"""GGX microfacet terms and the split-sum DFG lookup (Karis 2013, "Real Shading in UE4").

Conventions (one place for all of them):

- **Roughness.** Perceptual roughness ``r`` in [0, 1]; the GGX width is ``α = r²``
  (Disney / UE4 remapping).
- **D.** GGX / Trowbridge–Reitz, ``D(h) = α² / (π ((n·h)² (α² − 1) + 1)²)``,
  normalised so that ``∫ D(h) (n·h) dh = 1`` over the hemisphere.
- **G.** *Separable* Smith with the Schlick-GGX approximation and ``k = α / 2``
  (Karis's choice for image-based lighting): ``G = G1(n·v) G1(n·l)``,
  ``G1(x) = x / (x (1 − k) + k)``. Not height-correlated; this is the form of
  UE4's split-sum table. (:func:`smith_G1_exact` — exact Smith masking — is only
  used to normalise visible-normal sampling when building the table.)
- **F.** Schlick, ``F = F0 + (1 − F0) (1 − v·h)⁵``.

With these, the specular BRDF is ``f = D G F / (4 (n·l)(n·v))`` and the split sum
writes the specular integral as ``L_pre(ω_r, r) · (F0 · A + B)`` where

    A(n·v, r) = ∫ f/F · (1 − (1 − v·h)⁵) (n·l) dl,
    B(n·v, r) = ∫ f/F · (1 − v·h)⁵ (n·l) dl

(:func:`dfg_table`, looked up by :class:`DFG`), and ``L_pre`` is the environment
prefiltered with the GGX lobe (:mod:`mi_claygs.shading.envlight`).

:func:`ggx_D`, :func:`smith_G` and :func:`fresnel_schlick` only use arithmetic, so
they work on NumPy arrays and Dr.Jit arrays alike.
"""

from __future__ import annotations

import functools
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

__all__ = ["ggx_D", "smith_G", "smith_G1", "smith_G1_exact", "fresnel_schlick", "hammersley",
           "dfg_table", "DFG"]


# ---------------------------------------------------------------------------
# Pure microfacet terms (NumPy or Dr.Jit)
# ---------------------------------------------------------------------------

def ggx_D(n_dot_h: Any, roughness: Any) -> Any:
    """GGX normal distribution ``D`` with ``α = roughness²``.

    Args:
        n_dot_h: cosine between the normal and the half vector, in [0, 1].
        roughness: perceptual roughness r > 0 (r = 0 is a delta distribution).

    Returns:
        ``α² / (π ((n·h)² (α² − 1) + 1)²)``, same shape/type as the inputs.
    """
    a2 = (roughness * roughness) * (roughness * roughness)
    t = n_dot_h * n_dot_h * (a2 - 1.0) + 1.0
    return a2 / (np.pi * t * t)


def smith_G1(n_dot_x: Any, roughness: Any) -> Any:
    """Schlick-GGX masking ``G1(x) = x / (x (1 − k) + k)`` with ``k = α / 2``."""
    k = 0.5 * roughness * roughness
    return n_dot_x / (n_dot_x * (1.0 - k) + k)


def smith_G(n_dot_v: Any, n_dot_l: Any, roughness: Any) -> Any:
    """Separable Smith shadowing-masking ``G1(n·v) G1(n·l)`` (Schlick-GGX, k = α/2).

    Args:
        n_dot_v: cosine of the view direction, in (0, 1].
        n_dot_l: cosine of the light direction, in [0, 1].
        roughness: perceptual roughness r in [0, 1].
    """
    return smith_G1(n_dot_v, roughness) * smith_G1(n_dot_l, roughness)


def fresnel_schlick(f0: Any, v_dot_h: Any) -> Any:
    """Schlick's Fresnel ``F0 + (1 − F0) (1 − v·h)⁵``.

    Args:
        f0: reflectance at normal incidence (scalar, array or colour).
        v_dot_h: cosine between the view direction and the half vector, in [0, 1].
    """
    c = 1.0 - v_dot_h
    c2 = c * c
    return f0 + (1.0 - f0) * (c2 * c2 * c)


# ---------------------------------------------------------------------------
# Pre-integrated table
# ---------------------------------------------------------------------------

def hammersley(n: int) -> np.ndarray:
    """The 2D Hammersley point set ``((i + 0.5) / n, radical_inverse_2(i))``.

    Returns:
        float64 array of shape [n, 2] in [0, 1)².
    """
    i = np.arange(n, dtype=np.uint32)
    b = i.copy()
    b = ((b << 16) | (b >> 16)) & 0xFFFFFFFF
    b = ((b & 0x55555555) << 1) | ((b & 0xAAAAAAAA) >> 1)
    b = ((b & 0x33333333) << 2) | ((b & 0xCCCCCCCC) >> 2)
    b = ((b & 0x0F0F0F0F) << 4) | ((b & 0xF0F0F0F0) >> 4)
    b = ((b & 0x00FF00FF) << 8) | ((b & 0xFF00FF00) >> 8)
    return np.stack([(i + 0.5) / n, b.astype(np.float64) * 2.0 ** -32], axis=-1)


def smith_G1_exact(n_dot_v: Any, roughness: Any) -> Any:
    """Exact Smith masking of GGX, ``2 / (1 + sqrt(1 + α² tan²θ))`` (NumPy only).

    Only used to normalise visible-normal sampling in :func:`dfg_table`; the
    shading itself uses :func:`smith_G1`.
    """
    a2 = roughness ** 4
    tan2 = (1.0 - n_dot_v * n_dot_v) / (n_dot_v * n_dot_v)
    return 2.0 / (1.0 + np.sqrt(1.0 + a2 * tan2))


@functools.lru_cache(maxsize=8)
def _dfg_table_cached(size: int, samples: int) -> np.ndarray:
    xi = hammersley(samples)                                   # [S, 2]
    centres = (np.arange(size) + 0.5) / size                   # bin centres
    n_dot_v = centres[:, None]                                 # [size, 1]
    sin_v = np.sqrt(1.0 - n_dot_v * n_dot_v)                   # v = (sin_v, 0, n·v)
    out = np.zeros((size, size, 2), dtype=np.float64)
    for ir, r in enumerate(centres):
        a = r * r
        # Visible-normal sampling (Heitz 2018): h ~ G1(v) max(v·h, 0) D(h) / (n·v).
        # Stretched view direction, then a point on the projected hemisphere.
        sx, sz = a * sin_v, n_dot_v
        norm = np.sqrt(sx * sx + sz * sz)
        sx, sz = sx / norm, sz / norm                          # [size, 1]
        rad = np.sqrt(xi[:, 0])
        t1 = rad * np.cos(2.0 * np.pi * xi[:, 1])              # along T1 = (0, 1, 0)
        t2 = rad * np.sin(2.0 * np.pi * xi[:, 1])
        blend = 0.5 * (1.0 + sz)
        t2 = (1.0 - blend) * np.sqrt(1.0 - t1 * t1) + blend * t2   # [size, S]
        t3 = np.sqrt(np.maximum(1.0 - t1 * t1 - t2 * t2, 0.0))
        # Back to the ellipsoid: T2 = (−sz, 0, sx), then unstretch and normalise.
        hx = a * (t3 * sx - t2 * sz)
        hy = a * t1 + 0.0 * sx
        hz = np.maximum(t2 * sx + t3 * sz, 0.0)
        hn = np.sqrt(hx * hx + hy * hy + hz * hz)
        v_dot_h = (sin_v * hx + n_dot_v * hz) / hn
        n_dot_l = 2.0 * v_dot_h * hz / hn - n_dot_v
        valid = (n_dot_l > 0.0) & (v_dot_h > 0.0)
        nl = np.where(valid, n_dot_l, 0.0)
        vh = np.where(valid, v_dot_h, 0.0)
        # f/F (n·l) / pdf(l) = G(v, l) / G1_exact(v): D and the Jacobian cancel.
        weight = np.where(valid, smith_G(n_dot_v, nl, r) / smith_G1_exact(n_dot_v, r), 0.0)
        fc = fresnel_schlick(0.0, vh)
        out[:, ir, 0] = np.mean((1.0 - fc) * weight, axis=1)
        out[:, ir, 1] = np.mean(fc * weight, axis=1)
    out = out.astype(np.float32)
    out.setflags(write=False)
    return out


def dfg_table(size: int = 64, samples: int = 1024) -> np.ndarray:
    """The split-sum (A, B) table, importance sampled with a Hammersley set.

    Half vectors are drawn from the GGX distribution of *visible* normals
    (Heitz 2018) driven by the deterministic point set :func:`hammersley`; the
    per-sample weight ``G(v, l) / G1_exact(v)`` is bounded and smooth, so 1024
    samples reach < 1e-3 absolute error against dense quadrature (measured worst
    6.8e-4 over 81 sampled entries); plain ``D (n·h)`` sampling had errors up to
    3e-2 at grazing ``n·v`` and needed ~64× more samples. Entry ``[i, j]`` is
    evaluated at the bin centres ``n·v = (i + 0.5) / size`` and
    ``roughness = (j + 0.5) / size``. Deterministic and cached in-process (the
    returned array is read-only; copy it to modify); ≈ 0.3 s for the defaults.

    Args:
        size: bins per axis (≥ 2).
        samples: Hammersley samples per entry (≥ 16).

    Returns:
        float32 array of shape [size (n·v), size (roughness), 2] holding (A, B).
    """
    if int(size) != size or size < 2:
        raise ValueError(f"dfg_table(): size={size!r} must be an integer >= 2")
    if int(samples) != samples or samples < 16:
        raise ValueError(f"dfg_table(): samples={samples!r} must be an integer >= 16")
    return _dfg_table_cached(int(size), int(samples))


class DFG:
    """Bilinear, differentiable lookup of the split-sum (A, B) table in Dr.Jit.

    Texel ``[i, j]`` sits at ``((i + 0.5) / size, (j + 0.5) / size)``; lookups
    outside the bin centres clamp to the border (zero gradient there). The table
    itself is a constant (no gradient).

    Args:
        table: array of shape [size (n·v), size (roughness), 2]; ``None`` uses
            :func:`dfg_table` with its defaults.
    """

    def __init__(self, table: np.ndarray | None = None) -> None:
        table = dfg_table() if table is None else np.asarray(table, dtype=np.float32)
        if table.ndim != 3 or table.shape[2] != 2 or min(table.shape[:2]) < 2:
            raise ValueError(f"DFG(): table has shape {table.shape}, expected "
                             "[size (n·v), size (roughness), 2] with size >= 2; "
                             "build one with dfg_table()")
        if not np.all(np.isfinite(table)):
            raise ValueError("DFG(): table holds non-finite values; rebuild it with dfg_table()")
        self.shape = table.shape[:2]
        self._a = mi.Float(np.ascontiguousarray(table[..., 0]).ravel())
        self._b = mi.Float(np.ascontiguousarray(table[..., 1]).ravel())

    def eval(self, n_dot_v: mi.Float, roughness: mi.Float) -> tuple[mi.Float, mi.Float]:
        """Look up (A, B) at (n·v, roughness); differentiable w.r.t. both inputs.

        Args:
            n_dot_v: cosine of the view direction, [N] (clamped to the table).
            roughness: perceptual roughness, [N] (clamped to the table).

        Returns:
            (A, B), each [N]; the specular weight is ``F0 · A + B``.
        """
        n_v, n_r = self.shape
        x = dr.clip(mi.Float(n_dot_v) * n_v - 0.5, 0.0, n_v - 1.0)
        y = dr.clip(mi.Float(roughness) * n_r - 0.5, 0.0, n_r - 1.0)
        x0 = dr.minimum(mi.UInt32(dr.floor(dr.detach(x))), n_v - 2)
        y0 = dr.minimum(mi.UInt32(dr.floor(dr.detach(y))), n_r - 2)
        fx = x - mi.Float(x0)
        fy = y - mi.Float(y0)
        i00 = x0 * n_r + y0
        out = []
        for tab in (self._a, self._b):
            v00 = dr.gather(mi.Float, tab, i00)
            v01 = dr.gather(mi.Float, tab, i00 + 1)
            v10 = dr.gather(mi.Float, tab, i00 + n_r)
            v11 = dr.gather(mi.Float, tab, i00 + n_r + 1)
            out.append(dr.lerp(dr.lerp(v00, v01, fy), dr.lerp(v10, v11, fy), fx))
        return out[0], out[1]
