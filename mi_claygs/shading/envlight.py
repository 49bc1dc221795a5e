"""Split-sum environment lighting from a Mitsuba ``envmap`` or ``constant`` emitter.

:class:`EnvironmentLight` turns the emitter's (optimisable) texels into three
lookups used by the reflective integrator:

- :meth:`~EnvironmentLight.radiance` — the unfiltered map, equal to ``emitter.eval``;
- :meth:`~EnvironmentLight.specular` — ``L_pre(ω_r, r)``, the map prefiltered with
  the GGX lobe of roughness ``r`` under the split-sum ``n = v = ω_r`` assumption;
- :meth:`~EnvironmentLight.irradiance` — ``E(n) / π``, the outgoing radiance of a
  white Lambertian surface.

**Mitsuba's envmap layout** (3.9, ``src/emitters/envmap.cpp``). ``params['data']``
is a ``TensorXf`` of shape [H, W + 2, 3]: columns 1..W hold the image, column 0 a
copy of the last real column and column W + 1 a copy of the first (a halo that
makes clamped bilinear lookups periodic in φ). Mitsuba refreshes the halo from the
real columns in ``parameters_changed`` and routes the halo's gradients onto them;
this module likewise reads only the real columns. A world direction ``d`` maps to
the local ``d_l = to_world⁻¹ d``, then ``u = atan2(d_l.x, −d_l.z) / 2π`` (wrapped to
[0, 1)) and ``v = acos(d_l.y) / π``; real column ``i`` is centred at
``u = (i + 0.5) / W`` and row ``j`` at ``v = j / (H − 1)`` (poles on the first and
last rows); lookups are bilinear, periodic in u, clamped in v, times ``scale``.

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
levels ``⌊t⌋`` and ``⌊t⌋ + 1`` linearly in ``t`` (:meth:`EnvironmentLight.level_fraction`).
Geometric spacing keeps the lobe-width ratio between neighbouring levels constant,
which is what linear blending needs (uniform spacing in r is 3-5x worse near
bright features at low roughness). Level ``k`` is stored at a reduced resolution
(``SAMPLES_PER_LOBE`` samples per lobe width at half maximum, at least
``MIN_LEVEL_ROWS`` rows, ``IRRADIANCE_ROWS`` for r = 1, never finer than the base)
on rows ``θ = jπ/(H_k − 1)`` and at the base columns ``s_k i`` (``s_k`` a power of
two dividing W), i.e. level column ``i`` sits at ``u = (s_k i + 0.5) / W``.

**Irradiance.** With ``α = 1`` GGX is uniform (``D = 1/π``), so the ``r = 1`` level
*is* the cosine convolution ``∫ L max(n·l, 0) dl / π = E(n)/π`` — exact up to the
bilinear lookup of that level (no SH truncation error).

**Values.** Negative texels are clamped to 0 before use (the map is radiance);
prefiltered values are clamped at 0 against float round-off. NaN/Inf texels are
*not* checked in :meth:`~EnvironmentLight.update` (it would force a host sync);
call :func:`check_texels` where a sync is acceptable.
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

__all__ = ["EnvironmentLight", "check_texels", "texel_directions", "texel_solid_angles",
           "prefilter_weight"]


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

class _Product:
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
    """Differentiable :class:`_Product`: forward = the product, backward = transpose."""

    def eval(self, x, product):  # noqa: D102 (Dr.Jit callback)
        self.product = product
        return product.apply(x)

    def forward(self):  # noqa: D102
        self.set_grad_out(self.product.apply(self.grad_in("x")))

    def backward(self):  # noqa: D102
        self.set_grad_in("x", self.product.apply_transpose(self.grad_out()))

    def name(self):  # noqa: D102
        return "EnvironmentLight product"


def _product(x: Any, product: _Product) -> Any:
    """Apply ``product`` to ``x``, differentiably (``dr.custom``)."""
    return dr.custom(_ProductOp, x, product)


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
def _operators_cached(height: int, width: int, levels: int, min_roughness: float):
    """Level layout and float32 operator matrices (module constants read at first build)."""
    specs = _level_specs(height, width, levels, min_roughness)
    dft = _basis_at(width, np.arange(width)).T                  # [W (q), W (i)]
    mats = []
    for spec in specs[1:]:
        mix = _mixing_matrix(height, width, spec)
        synth = _basis_at(width, spec.stride * np.arange(spec.width))   # [W_k, W (q)]
        mats.append((mix.astype(np.float32), synth.astype(np.float32)))
    return specs, dft.astype(np.float32), mats


def _default_min_roughness(height: int) -> float:
    """Roughness whose prefilter lobe is ``MIN_LOBE_ROWS`` base rows wide at half
    maximum (at most 0.5)."""
    return float(min(0.5, _roughness_for_half_max_angle(
        0.5 * MIN_LOBE_ROWS * np.pi / (height - 1))))


# ---------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------

def check_texels(tensor: Any, *, name: str = "envmap data") -> None:
    """Raise ``ValueError`` if the real texels of an envmap tensor are not finite.

    Forces a host sync; call it where that is acceptable (e.g. after an
    optimiser step), not inside a render.

    Args:
        tensor: the emitter's ``data`` tensor, [H, W + 2, 3] (halo columns 0 and
            W + 1 are ignored; they are re-derived by Mitsuba).
        name: how to refer to the tensor in the message (e.g. its parameter key).
    """
    arr = np.asarray(tensor.numpy() if hasattr(tensor, "numpy") else tensor)
    if arr.ndim != 3 or arr.shape[1] < 3:
        raise ValueError(f"check_texels(): {name} has shape {arr.shape}, expected "
                         "[H, W + 2, C] (Mitsuba's envmap layout with two halo columns)")
    real = arr[:, 1:-1]
    bad = ~np.isfinite(real)
    count = int(bad.sum())
    if count:
        j, i, c = (int(v) for v in np.argwhere(bad)[0])
        raise ValueError(
            f"check_texels(): {name} holds {count} non-finite value(s); the first is "
            f"{real[j, i, c]!r} at row {j}, column {i} (tensor column {i + 1}), channel {c}. "
            "Lower the environment learning rate or clip its gradients, and restore the "
            "texels (e.g. from the last finite state or the original image) before rendering.")


def _to_matrix(transform: Any) -> np.ndarray:
    mat = np.asarray(transform.matrix, dtype=np.float64)
    return mat.reshape(4, 4)


# ---------------------------------------------------------------------------
# The light
# ---------------------------------------------------------------------------

class EnvironmentLight:
    """Split-sum lookups (radiance, GGX-prefiltered specular, irradiance) of an envmap.

    Build it with :meth:`from_emitter` (or :meth:`constant`), call :meth:`update`
    with the emitter's texels before each render (differentiable), then query.

    Args:
        height: base map rows H (≥ 3, as Mitsuba pads).
        width: base map real columns W (≥ 2).
        levels: pyramid levels L including the unfiltered base (≥ 2).
        to_world: the emitter's ``to_world`` (a rotation; Mitsuba's own mapping
            is only meaningful for rotations).
        scale: the emitter's ``scale``.
        min_roughness: roughness ``r_1`` of the sharpest prefiltered level; ``None``
            picks the roughness whose lobe spans 3 base rows at half maximum.
    """

    def __init__(self, height: int, width: int, *, levels: int = 8,
                 to_world: Any = None, scale: float = 1.0,
                 min_roughness: float | None = None) -> None:
        if int(height) != height or height < 3 or int(width) != width or width < 2:
            raise ValueError(f"EnvironmentLight(): base map {height}x{width} (H x W) is too "
                             "small; Mitsuba's envmap has at least 3 rows and 2 columns")
        if int(levels) != levels or levels < 2:
            raise ValueError(f"EnvironmentLight(): levels={levels!r} must be an integer >= 2 "
                             "(the base map plus at least the r = 1 level)")
        if min_roughness is None:
            min_roughness = _default_min_roughness(int(height))
        if not 0.0 < float(min_roughness) < 1.0:
            raise ValueError(f"EnvironmentLight(): min_roughness={min_roughness!r} must lie "
                             "in (0, 1)")
        self.kind = "envmap"
        self.height, self.width, self.levels = int(height), int(width), int(levels)
        self.min_roughness = float(min_roughness) if levels > 2 else 1.0
        self._set_to_world(to_world)
        self._scale = mi.Float(scale)
        specs, dft, mats = _operators_cached(self.height, self.width, self.levels,
                                             self.min_roughness)
        self._specs = specs
        H, W = self.height, self.width
        self._dft = _Product(H, W, 3, W, mi.Float(dft.ravel()))
        self._mix, self._synth = [], []
        for spec, (mix, synth) in zip(specs[1:], mats):
            self._mix.append(_Product(1, H, 3 * W, spec.height, mi.Float(mix.ravel()),
                                      group=3, paired=True))
            self._synth.append(_Product(spec.height, W, 3, spec.width,
                                        mi.Float(synth.ravel())))
        self._meta_offset = mi.UInt32([s.offset for s in specs])
        self._meta_height = mi.UInt32([s.height for s in specs])
        self._meta_width = mi.UInt32([s.width for s in specs])
        self._meta_half = mi.Float([0.5 / s.stride for s in specs])
        self._buffer = dr.zeros(mi.Float, 3 * (specs[-1].offset + specs[-1].height
                                               * specs[-1].width))
        self._value = None

    # -- construction -------------------------------------------------------

    @classmethod
    def from_emitter(cls, emitter: mi.Emitter, levels: int = 8, *,
                     min_roughness: float | None = None) -> EnvironmentLight:
        """Build the light for an ``envmap`` or ``constant`` emitter and load its texels.

        Reads ``data``, ``scale`` and ``to_world`` (envmap) or ``radiance.value``
        (constant) through ``mi.traverse(emitter)``; operators are cached per
        (H, W, levels, min_roughness), so rebuilding for the same resolution is cheap.
        """
        params = mi.traverse(emitter)
        name = emitter.class_name() if hasattr(emitter, "class_name") else type(emitter).__name__
        if "data" in params and "to_world" in params:
            data = params["data"]
            if len(data.shape) != 3 or data.shape[1] < 4 or data.shape[2] != 3:
                raise ValueError(f"EnvironmentLight.from_emitter(): {name}.data has shape "
                                 f"{tuple(data.shape)}, expected [H, W + 2, 3] (an RGB variant's "
                                 "envmap)")
            light = cls(data.shape[0], data.shape[1] - 2, levels=levels,
                        to_world=params["to_world"], scale=params["scale"],
                        min_roughness=min_roughness)
            light.update(data)
            return light
        if "radiance.value" in params:
            return cls.constant(params["radiance.value"])
        raise ValueError(f"EnvironmentLight.from_emitter(): emitter {name} is neither an "
                         "'envmap' (parameters data/to_world) nor a 'constant' emitter with a "
                         "uniform RGB radiance; use one of those for the environment")

    @classmethod
    def constant(cls, value: Any) -> EnvironmentLight:
        """A light of uniform radiance (specular = irradiance = radiance = value)."""
        light = cls.__new__(cls)
        light.kind = "constant"
        light.levels = 1
        light._value = None
        light.update(value)
        return light

    def _set_to_world(self, to_world: Any) -> None:
        mat = np.eye(4) if to_world is None else _to_matrix(to_world)
        lin = mat[:3, :3]
        if not np.allclose(lin @ lin.T, np.eye(3), atol=1e-4):
            raise ValueError("EnvironmentLight(): to_world must be a rotation (orthonormal "
                             f"3x3 part), got\n{lin}\nnormalise the rotation axis / drop "
                             "scaling from the emitter's to_world")
        self._to_local = mi.Matrix3f(lin.T.astype(np.float32))
        self.to_world = mat

    # -- per-render update --------------------------------------------------

    def update(self, data: Any, *, scale: Any = None) -> None:
        """Rebuild the pyramid from (possibly AD-attached) texels.

        Args:
            data: envmap: the emitter's ``data`` tensor [H, W + 2, 3] (halo columns
                ignored), e.g. ``mi.traverse(emitter)['data']``; constant: the
                radiance (``mi.Color3f`` or 3 floats).
            scale: optional new ``scale`` (mi.Float, may be AD-attached).
        """
        if self.kind == "constant":
            self._value = dr.maximum(mi.Color3f(data), 0.0)
            return
        shape = tuple(data.shape)
        if shape != (self.height, self.width + 2, 3):
            raise ValueError(f"EnvironmentLight.update(): data has shape {shape}, expected "
                             f"({self.height}, {self.width + 2}, 3); build a new light with "
                             "EnvironmentLight.from_emitter() when the resolution changes")
        if scale is not None:
            self._scale = mi.Float(scale)
        H, W = self.height, self.width
        src = (data if isinstance(data, mi.TensorXf)
               else mi.TensorXf(np.asarray(data, dtype=np.float32))).array
        idx = dr.arange(mi.UInt32, H * W * 3)
        c = idx % 3
        t = idx // 3
        base = dr.maximum(dr.gather(mi.Float, src, ((t // W) * (W + 2) + t % W + 1) * 3 + c), 0.0)
        coeffs = _product(base, self._dft)                      # [H, W (q), 3]
        parts = [base]
        for mix, synth in zip(self._mix, self._synth):
            parts.append(_product(_product(coeffs, mix), synth))   # [H_k, W_k, 3]
        self._buffer = dr.concat(parts)
        dr.eval(self._buffer)

    # -- lookups ------------------------------------------------------------

    @property
    def level_roughness(self) -> tuple[float, ...]:
        """Roughness of each pyramid level (level 0 = 0, last = 1)."""
        return tuple(s.roughness for s in self._specs) if self.kind == "envmap" else ()

    @property
    def level_shapes(self) -> tuple[tuple[int, int], ...]:
        """(rows, columns) of each pyramid level."""
        return tuple((s.height, s.width) for s in self._specs) if self.kind == "envmap" else ()

    def operator_nbytes(self) -> int:
        """Bytes held by the precomputed operators (float32 matrices)."""
        if self.kind != "envmap":
            return 0
        prods = [self._dft, *self._mix, *self._synth]
        return 4 * sum(dr.width(p.matrix) for p in prods)

    def _local_uv(self, direction: mi.Vector3f) -> tuple[mi.Float, mi.Float]:
        d = self._to_local @ dr.normalize(mi.Vector3f(direction))
        u = dr.atan2(d.x, -d.z) * dr.inv_two_pi
        u = u - dr.floor(u)
        v = dr.safe_acos(d.y) * dr.inv_pi
        return u, v

    def _lookup(self, level: mi.UInt32, u: mi.Float, v: mi.Float) -> mi.Color3f:
        """Bilinear lookup of pyramid level ``level`` (per lane) at (u, v)."""
        offset = dr.gather(mi.UInt32, self._meta_offset, level)
        h = dr.gather(mi.UInt32, self._meta_height, level)
        w = dr.gather(mi.UInt32, self._meta_width, level)
        half = dr.gather(mi.Float, self._meta_half, level)
        x = u * mi.Float(w) - half
        x0f = dr.floor(dr.detach(x))
        fx = x - x0f
        c0 = dr.select(x0f < 0.0, w - 1, mi.UInt32(dr.maximum(x0f, 0.0)))
        c1 = dr.select(c0 + 1 >= w, 0, c0 + 1)
        y = dr.clip(v, 0.0, 1.0) * mi.Float(h - 1)
        r0 = dr.minimum(mi.UInt32(dr.floor(dr.detach(y))), h - 2)
        fy = y - mi.Float(r0)
        row0 = offset + r0 * w
        row1 = row0 + w
        t00 = dr.gather(mi.Color3f, self._buffer, row0 + c0)
        t01 = dr.gather(mi.Color3f, self._buffer, row0 + c1)
        t10 = dr.gather(mi.Color3f, self._buffer, row1 + c0)
        t11 = dr.gather(mi.Color3f, self._buffer, row1 + c1)
        return dr.lerp(dr.lerp(t00, t01, fx), dr.lerp(t10, t11, fx), fy)

    def level_fraction(self, roughness: mi.Float) -> mi.Float:
        """Fractional pyramid level ``t(r)`` of a roughness (see the module doc)."""
        r = dr.clip(mi.Float(roughness), 0.0, 1.0)
        r1 = self.min_roughness
        if self.levels == 2:
            return r
        above = 1.0 + (self.levels - 2) * dr.log(dr.maximum(r, r1) / r1) / math.log(1.0 / r1)
        return dr.select(r < r1, dr.square(r / r1), above)

    def radiance(self, direction: mi.Vector3f) -> mi.Color3f:
        """The unfiltered map along world ``direction`` (= ``emitter.eval`` with
        ``si.wi = -direction``, for non-negative texels), [N]."""
        if self.kind == "constant":
            return self._value + 0.0 * direction.x
        u, v = self._local_uv(direction)
        return self._lookup(dr.zeros(mi.UInt32, dr.width(u)), u, v) * self._scale

    def specular(self, direction: mi.Vector3f, roughness: mi.Float) -> mi.Color3f:
        """GGX-prefiltered radiance ``L_pre(ω_r, r)`` (split sum, n = v = ω_r), [N].

        Args:
            direction: world reflection direction ω_r (need not be unit), [N].
            roughness: perceptual roughness in [0, 1] (clamped), [N].
        """
        if self.kind == "constant":
            return self._value + 0.0 * direction.x + 0.0 * roughness
        u, v = self._local_uv(direction)
        t = self.level_fraction(roughness)
        k0 = dr.minimum(mi.UInt32(dr.floor(dr.detach(t))), self.levels - 2)
        w = t - mi.Float(k0)
        out = dr.lerp(self._lookup(k0, u, v), self._lookup(k0 + 1, u, v), w)
        return dr.maximum(out, 0.0) * self._scale

    def irradiance(self, normal: mi.Vector3f) -> mi.Color3f:
        """``E(n) / π`` — outgoing radiance of a white Lambertian surface, [N].

        Looked up in the r = 1 level, which is exactly the cosine-weighted
        average of the map (GGX with α = 1 is uniform).
        """
        if self.kind == "constant":
            return self._value + 0.0 * normal.x
        u, v = self._local_uv(normal)
        last = dr.full(mi.UInt32, self.levels - 1, dr.width(u))
        return dr.maximum(self._lookup(last, u, v), 0.0) * self._scale
