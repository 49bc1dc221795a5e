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

**Prefiltering and levels**: :mod:`mi_claygs.shading.prefilter` (exact zonal GGX
convolution per level, the roughness of each level, and how a query blends two).

**Irradiance.** With ``α = 1`` GGX is uniform (``D = 1/π``), so the ``r = 1`` level
*is* the cosine convolution ``∫ L max(n·l, 0) dl / π = E(n)/π`` — exact up to the
bilinear lookup of that level (no SH truncation error).

**Values.** Negative texels are clamped to 0 before use (the map is radiance);
prefiltered values are clamped at 0 against float round-off. NaN/Inf texels are
*not* checked in :meth:`~EnvironmentLight.update` (it would force a host sync);
call :func:`check_texels` where a sync is acceptable.
"""

from __future__ import annotations

import math
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from .prefilter import Product, default_min_roughness, operators, product

__all__ = ["EnvironmentLight", "check_texels"]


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
            min_roughness = default_min_roughness(int(height))
        if not 0.0 < float(min_roughness) < 1.0:
            raise ValueError(f"EnvironmentLight(): min_roughness={min_roughness!r} must lie "
                             "in (0, 1)")
        self.kind = "envmap"
        self.height, self.width, self.levels = int(height), int(width), int(levels)
        self.min_roughness = float(min_roughness) if levels > 2 else 1.0
        self._set_to_world(to_world)
        self._scale = mi.Float(scale)
        specs, dft, mats = operators(self.height, self.width, self.levels,
                                             self.min_roughness)
        self._specs = specs
        H, W = self.height, self.width
        self._dft = Product(H, W, 3, W, mi.Float(dft.ravel()))
        self._mix, self._synth = [], []
        for spec, (mix, synth) in zip(specs[1:], mats):
            self._mix.append(Product(1, H, 3 * W, spec.height, mi.Float(mix.ravel()),
                                      group=3, paired=True))
            self._synth.append(Product(spec.height, W, 3, spec.width,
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
        coeffs = product(base, self._dft)                      # [H, W (q), 3]
        parts = [base]
        for mix, synth in zip(self._mix, self._synth):
            parts.append(product(product(coeffs, mix), synth))   # [H_k, W_k, 3]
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
