"""GGX prefiltering of a lat-long environment map: the operators behind
:class:`~mi_claygs.shading.envlight.EnvironmentLight`.

The grid is Mitsuba's (see :mod:`mi_claygs.shading.envlight`): real column ``i`` at
``u = (i + 0.5) / W``, row ``j`` at ``θ_j = jπ/(H − 1)``.

**Prefiltering.** ``L_pre(R) = ∫ L(l) D(h) max(R·l, 0) dl / ∫ D(h) max(R·l, 0) dl``,
``h = normalize(R + l)``. This is the expectation of Karis's estimator
``Σ L(l_i)(n·l_i) / Σ (n·l_i)`` with ``h_i ~ D(h)(n·h)`` and ``n = v = R``: the pdf
of ``l`` is ``D(h)(n·h) / (4 v·h) = D(h) / 4`` because ``n·h = v·h``, and the 1/4
cancels between numerator and denominator. Since ``R·h = cos(γ/2)`` with
``γ = ∠(R, l)``, the weight depends only on γ: the filter is a zonal spherical
convolution. Both integrals are evaluated as the exact sum over every base texel
with its solid angle, ``ΔΩ_j = (2π / W)(cos θ_j⁻ − cos θ_j⁺)`` for the row band
``[θ_j − Δθ/2, θ_j + Δθ/2] ∩ [0, π]``. Because the kernel depends only on
``φ_out − φ_in``, each pair of (output row, input row) is a circulant in φ,
diagonalised by a real DFT along the rows: the operator is applied *exactly* (no
truncated taps) as ``DFT → per-frequency mixing of rows → inverse DFT at the
output columns``: three dense products precomputed once per (H, W, levels),
each applied by a symbolic ``dr.while_loop`` of ``dr.gather`` + FMA per output
inside a ``dr.CustomOp`` whose backward is the transposed product (no atomics).
Gradients reach the base texels (and ``scale``).

**Levels.** Level 0 is the unfiltered base map (``r_0 = 0``). Levels 1..L−1 have
geometrically spaced roughness ``r_k = r_1^((L−1−k)/(L−2))`` from ``r_1`` (the
*min_roughness*; by default the roughness whose lobe is 3 base rows wide at half
maximum; 0.34 / 0.24 / 0.17 for 32 / 64 / 128 rows) to ``r_{L−1} = 1``. A query at
roughness ``r`` uses the fractional level ``t = (r / r_1)²`` (= α / α_1) for
``r < r_1`` and ``t = 1 + (L − 2) log(r / r_1) / log(1 / r_1)`` above, and blends
levels ``⌊t⌋`` and ``⌊t⌋ + 1`` linearly in ``t``
(:meth:`~mi_claygs.shading.envlight.EnvironmentLight.level_fraction`).
Geometric spacing keeps the lobe-width ratio between neighbouring levels constant,
which is what linear blending needs (uniform spacing in r is 3-5x worse near
bright features at low roughness). Level ``k`` is stored at a reduced resolution
(``SAMPLES_PER_LOBE`` samples per lobe width at half maximum, at least
``MIN_LEVEL_ROWS`` rows, ``IRRADIANCE_ROWS`` for r = 1, never finer than the base)
on rows ``θ = jπ/(H_k − 1)`` and at the base columns ``s_k i`` (``s_k`` a power of
two dividing W), i.e. level column ``i`` sits at ``u = (s_k i + 0.5) / W``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_claygs.shading.ggx import ggx_D

__all__ = ["texel_directions", "texel_solid_angles", "prefilter_weight", "default_min_roughness",
           "operators", "Product", "product"]


#: Samples per lobe width (full width at half maximum) on a prefiltered level.
SAMPLES_PER_LOBE = 4.0
#: Fewest rows of a prefiltered level (the smooth, wide-lobe levels).
MIN_LEVEL_ROWS = 17
#: Rows of the r = 1 (irradiance) level: its cosine lobe has a kink at 90°.
IRRADIANCE_ROWS = 33
#: Width of the sharpest prefiltered lobe, in base rows (sets the default r_1).
MIN_LOBE_ROWS = 3.0


# ---------------------------------------------------------------------------
# Geometry of Mitsuba's lat-long grid (NumPy, float64)
# ---------------------------------------------------------------------------

def texel_solid_angles(height: int, width: int) -> np.ndarray:
    """Solid angle of each row's texels, [height] (they sum to 4π over the map).

    Row ``j`` (at ``θ_j = jπ/(H−1)``) owns the band ``[θ_j − Δθ/2, θ_j + Δθ/2]``
    clipped to [0, π], split into ``width`` equal wedges.
    """
    theta = np.arange(height) * np.pi / (height - 1)
    half = 0.5 * np.pi / (height - 1)
    lo = np.clip(theta - half, 0.0, np.pi)
    hi = np.clip(theta + half, 0.0, np.pi)
    return (2.0 * np.pi / width) * (np.cos(lo) - np.cos(hi))


def texel_directions(height: int, width: int) -> np.ndarray:
    """Local (emitter-frame) unit directions of the texel centres, [height, width, 3]."""
    theta = np.arange(height) * np.pi / (height - 1)
    phi = 2.0 * np.pi * (np.arange(width) + 0.5) / width
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    return np.stack(np.broadcast_arrays(np.sin(phi)[None] * st, ct, -np.cos(phi)[None] * st),
                    axis=-1)


def prefilter_weight(cos_gamma: Any, roughness: float) -> Any:
    """GGX prefilter weight ``D(h) max(R·l, 0)`` as a function of ``cos γ = R·l``.

    With ``n = v = R``, ``R·h = cos(γ/2) = sqrt((1 + cos γ) / 2)``.
    """
    r_dot_h = np.sqrt(np.clip((1.0 + cos_gamma) * 0.5, 0.0, 1.0))
    return ggx_D(r_dot_h, roughness) * np.maximum(cos_gamma, 0.0)


def _half_max_angle(roughness: float) -> float:
    """Angle γ at which :func:`prefilter_weight` falls to half its peak (bisection)."""
    peak = prefilter_weight(1.0, roughness)
    lo, hi = 0.0, 0.5 * np.pi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if prefilter_weight(np.cos(mid), roughness) > 0.5 * peak:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _roughness_for_half_max_angle(angle: float) -> float:
    """Inverse of :func:`_half_max_angle` (bisection over roughness in [1e-3, 1])."""
    lo, hi = 1e-3, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _half_max_angle(mid) < angle:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------------------
# Dense products with a transposed backward (Dr.Jit)
# ---------------------------------------------------------------------------

class Product:
    """``y[a, o, e] = Σ_n M[g(e), o, n] · x[a, n, e]`` on flat row-major arrays.

    ``g(e) = 0`` when ``group == 0``, else ``e // group``, mapped to ``(g + 1) // 2``
    when ``paired`` — one matrix shared by the cosine and sine coefficients of a
    frequency. (A plain class, not a dataclass: Dr.Jit must not traverse it as a
    PyTree when it is handed to ``dr.custom``.)
    """

    def __init__(self, a: int, n: int, e: int, n_out: int, matrix: Any, *,
                 group: int = 0, paired: bool = False) -> None:
        self.a, self.n, self.e, self.n_out = a, n, e, n_out
        self.matrix = matrix      # mi.Float, [G, n_out, n] flattened
        self.group, self.paired = group, paired

    def _g(self, e: Any) -> Any:
        if self.group == 0:
            return 0
        g = e // self.group
        return (g + 1) // 2 if self.paired else g

    def _loop(self, src: Any, n_out: int, n_sum: int, src_base, src_stride: int,
              mat_base, mat_stride: int) -> Any:
        """``out[a, o, e] = Σ_t src[src_base + t·src_stride] · M[mat_base + t·mat_stride]``.

        A symbolic loop over ``t`` per output element (bases are functions of
        ``(a, o, e, g)``): no intermediate array of size ``out × n_sum`` (≈ 4x
        faster than gather + ``dr.block_sum`` on LLVM). Only ever called on
        detached inputs (inside :class:`_ProductOp`).
        """
        idx = dr.arange(mi.UInt32, self.a * n_out * self.e)
        e = idx % self.e
        r = idx // self.e
        o = r % n_out
        a = r // n_out
        g = self._g(e)
        sb = src_base(a, o, e)
        mb = mat_base(g, o)

        def body(t, acc):
            acc = dr.fma(dr.gather(mi.Float, src, sb + t * src_stride),
                         dr.gather(mi.Float, self.matrix, mb + t * mat_stride), acc)
            return t + 1, acc

        _, acc = dr.while_loop((mi.UInt32(0), dr.zeros(mi.Float, dr.width(idx))),
                               lambda t, acc: t < n_sum, body)
        return acc

    def apply(self, x: Any) -> Any:
        """``y`` ([a, n_out, e] flat) from ``x`` ([a, n, e] flat)."""
        n, n_out, e_ = self.n, self.n_out, self.e
        return self._loop(x, n_out, n,
                          lambda a, o, e: a * (n * e_) + e, e_,
                          lambda g, o: (g * n_out + o) * n, 1)

    def apply_transpose(self, y: Any) -> Any:
        """``x̄[a, n, e] = Σ_o M[g(e), o, n] ȳ[a, o, e]`` ([a, n, e] flat)."""
        n, n_out, e_ = self.n, self.n_out, self.e
        return self._loop(y, n, n_out,
                          lambda a, o, e: a * (n_out * e_) + e, e_,
                          lambda g, o: g * (n_out * n) + o, n)


class _ProductOp(dr.CustomOp):
    """Differentiable :class:`Product`: forward = the product, backward = transpose."""

    def eval(self, x, product):  # noqa: D102 (Dr.Jit callback)
        self.product = product
        return product.apply(x)

    def forward(self):  # noqa: D102
        self.set_grad_out(self.product.apply(self.grad_in("x")))

    def backward(self):  # noqa: D102
        self.set_grad_in("x", self.product.apply_transpose(self.grad_out()))

    def name(self):  # noqa: D102
        return "EnvironmentLight product"


def product(x: Any, op: Product) -> Any:
    """Apply ``op`` to ``x``, differentiably (``dr.custom``)."""
    return dr.custom(_ProductOp, x, op)


# ---------------------------------------------------------------------------
# Precomputed operators (NumPy, cached per configuration)
# ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _LevelSpec:
    roughness: float
    height: int
    width: int
    stride: int       # output column i' sits at base column stride * i'
    offset: int       # first texel of this level in the packed buffer


def _frequency_basis(width: int) -> tuple[np.ndarray, np.ndarray]:
    """Real DFT basis order: q → (m, is_cos); m = (q + 1) // 2, sine for even q > 0."""
    q = np.arange(width)
    m = (q + 1) // 2
    is_cos = (q == 0) | (q % 2 == 1)
    return m, is_cos


def _basis_at(width: int, columns: np.ndarray) -> np.ndarray:
    """Real DFT basis at integer base columns, [len(columns), width] (q last)."""
    m, is_cos = _frequency_basis(width)
    ang = 2.0 * np.pi * np.outer(columns, m) / width
    return np.where(is_cos[None, :], np.cos(ang), np.sin(ang))


def _level_specs(height: int, width: int, levels: int, min_roughness: float
                 ) -> list[_LevelSpec]:
    specs = [_LevelSpec(0.0, height, width, 1, 0)]
    offset = height * width
    base_step = np.pi / (height - 1)
    for k in range(1, levels):
        r = 1.0 if levels == 2 else min_roughness ** ((levels - 1 - k) / (levels - 2))
        step = 2.0 * _half_max_angle(r) / SAMPLES_PER_LOBE
        step = min(step, np.pi / ((IRRADIANCE_ROWS if k == levels - 1 else MIN_LEVEL_ROWS) - 1))
        h = int(min(height, max(3, math.ceil(np.pi / max(step, base_step) - 1e-9) + 1)))
        s = 1
        while width % (2 * s) == 0 and width // (2 * s) >= 4 \
                and 2 * s * 2.0 * np.pi / width <= step:
            s *= 2
        specs.append(_LevelSpec(float(r), h, width // s, s, offset))
        offset += h * (width // s)
    return specs


def _mixing_matrix(height: int, width: int, spec: _LevelSpec) -> np.ndarray:
    """Per-frequency row mixing for one level, [W//2 + 1 (m), H_k (out row), H (in row)].

    Includes the normalisation by ``Σ weight · ΔΩ`` and the inverse-DFT weights,
    so that ``level = synth @ (mix_m @ (dft @ base))`` is the exact texel sum.
    """
    theta_in = np.arange(height) * np.pi / (height - 1)
    theta_out = np.arange(spec.height) * np.pi / (spec.height - 1)
    dphi = 2.0 * np.pi * np.arange(width) / width
    cos_g = (np.cos(theta_out)[:, None, None] * np.cos(theta_in)[None, :, None]
             + np.sin(theta_out)[:, None, None] * np.sin(theta_in)[None, :, None]
             * np.cos(dphi)[None, None, :])
    w = prefilter_weight(cos_g, spec.roughness) * texel_solid_angles(height, width)[None, :, None]
    norm = w.sum(axis=(1, 2))                                   # [H_k]
    spectrum = np.fft.rfft(w, axis=2).real                      # [H_k, H, W//2+1]
    m = np.arange(width // 2 + 1)
    inv_w = np.where((m == 0) | (2 * m == width), 1.0, 2.0) / width
    mix = spectrum * inv_w[None, None, :] / norm[:, None, None]
    return np.ascontiguousarray(np.transpose(mix, (2, 0, 1)))


@functools.lru_cache(maxsize=4)
def operators(height: int, width: int, levels: int, min_roughness: float):
    """Level layout and float32 operator matrices (module constants read at first build)."""
    specs = _level_specs(height, width, levels, min_roughness)
    dft = _basis_at(width, np.arange(width)).T                  # [W (q), W (i)]
    mats = []
    for spec in specs[1:]:
        mix = _mixing_matrix(height, width, spec)
        synth = _basis_at(width, spec.stride * np.arange(spec.width))   # [W_k, W (q)]
        mats.append((mix.astype(np.float32), synth.astype(np.float32)))
    return specs, dft.astype(np.float32), mats


def default_min_roughness(height: int) -> float:
    """Roughness whose prefilter lobe is ``MIN_LOBE_ROWS`` base rows wide at half
    maximum (at most 0.5)."""
    return float(min(0.5, _roughness_for_half_max_angle(
        0.5 * MIN_LOBE_ROWS * np.pi / (height - 1))))
