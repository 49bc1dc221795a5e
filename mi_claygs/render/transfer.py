"""Per-surfel shadowing and one bounce of the shaded clay, precomputed (radiance transfer).

A white Lambertian surfel i of reflectance rho, under a light whose radiance is
L(w) = sum_k L_k Y_k(w) (degree 2), receives E_i/pi = (1/pi) int L V_i cos + the light its
occluders reflect. With the light given as E/pi coefficients c_k = (A_l/pi) L_k (what the
shaded clay learns; A_0 = pi, A_1 = 2pi/3, A_2 = pi/4) and cosine-distributed directions
w_j about the surfel's normal (pdf cos/pi), each occluded with opacity occ_j by surfels of
blended normal n_h,j, it is a linear function of the c_k::

    E_i/pi = sum_k c_k [Y_k(n_i) - P_ik],
    P_ik   = mean_j occ_j [(pi/A_l) Y_k(w_j) - rho Y_k(n_h,j)],

the sky the occluders hide, less the clay light they reflect (itself unshadowed: one
bounce). :func:`clay_transfer` estimates P for both sides of every surfel (the side a ray
meets decides which applies) with ``rays`` stratified directions per side, one Cranley-
Patterson rotation per surfel side. P is a constant of the shading (refreshed while the
geometry moves); the normals' gradient flows through Y_k(n_i) alone.
"""

from __future__ import annotations

import math
from typing import Any

import drjit as dr
import mitsuba as mi

from ..shading.sh import sh_basis
from ..shape import frame
from .features import Features
from .traversal import MarchOptions, march

#: pi / A_l for l = 0, 1, 2, per degree-2 SH coefficient k.
_INV_LOBE = (1.0,) + (1.5,) * 3 + (4.0,) * 5
#: Coefficients per side (degree-2 SH).
COEFFS = 9
#: Rays traced at once (bounds the memory of one march).
_CHUNK = 1 << 20


def shadow_features() -> Features:
    """Channels blended along shadow rays: opacity and normal (also the ``clay_shadows`` rays)."""
    f = Features()
    f.add("one", 1, lambda h: [mi.Float(1.0)])
    f.add("normal", 3, lambda h: [h.shading_normal.x, h.shading_normal.y, h.shading_normal.z])
    return f


def _stratified(j: mi.UInt32, rays: int, shift: mi.Point2f) -> mi.Point2f:
    """Point ``j`` of a ``rays``-point rank-1 lattice (Fibonacci), rotated by ``shift``."""
    golden = 0.5 * (math.sqrt(5.0) - 1.0)
    x = (mi.Float(j) + 0.5) / rays + shift.x
    y = mi.Float(j) * golden + shift.y
    return mi.Point2f(x - dr.floor(x), y - dr.floor(y))


def clay_transfer(scene: mi.Scene, shape: Any, *, rays: int, offset: float, reflectance: float,
                  options: MarchOptions, seed: int = 0) -> mi.Float:
    """P of every surfel side, flat [N, 2, 9] (side 0: the side the stored normal points to).

    Args:
        scene, shape: the scene and its ``surfels`` shape.
        rays: directions per surfel side.
        offset: distance of the rays' origins from the centre along the normal.
        reflectance: the clay's rho (weight of the bounce).
        options: traversal options of the shadow rays.
        seed: seed of the rotations (same seed, same P).
    """
    if rays < 1:
        raise ValueError(f"clay_transfer(): rays={rays} must be >= 1")
    n_surfels = shape.surfel_count()
    sides = 2 * n_surfels
    features = shadow_features()
    per_chunk = max(1, _CHUNK // rays)
    out = dr.zeros(mi.Float, sides * COEFFS)
    with dr.suspend_grad():
        rng = mi.PCG32(sides, dr.arange(mi.UInt64, sides) + mi.UInt64(seed) * mi.UInt64(sides))
        shifts = mi.Point2f(rng.next_float32(), rng.next_float32())
        dr.eval(shifts)
        for start in range(0, sides, per_chunk):
            count = min(per_chunk, sides - start)
            lane = dr.arange(mi.UInt32, count * rays)
            side_id = start + lane // rays
            j = lane % rays
            surfel, back = side_id >> 1, (side_id & 1) == 1
            p = dr.gather(mi.Point3f, shape.centers.array, surfel)
            n = frame(dr.gather(mi.Vector4f, shape.quaternions.array, surfel))[2]
            n = dr.select(back, -n, n)
            u = _stratified(j, rays, dr.gather(mi.Point2f, shifts, side_id))
            w = mi.Frame3f(n).to_world(mi.warp.square_to_cosine_hemisphere(u))
            res = march(dr.ADMode.Primal, scene, shape, mi.Ray3f(p + n * offset, w), mi.Bool(True),
                        features, features.count, options=options)
            (occ,) = features.slice(res.blend, "one")
            occ = dr.clip(occ, 0.0, 1.0)
            n_h = mi.Vector3f(*features.slice(res.blend, "normal"))
            n_h = n_h * dr.rsqrt(dr.maximum(dr.squared_norm(n_h), 1e-20))
            # Evaluated once: each block sum below evaluates its input, and would otherwise
            # re-run the whole march (nine times; measured 237 s for a refresh at 24k surfels).
            dr.eval(occ, n_h, w)
            sky = sh_basis(2, w.x, w.y, w.z)
            bounce = sh_basis(2, n_h.x, n_h.y, n_h.z)
            hit = occ > 1e-4
            base = (dr.arange(mi.UInt32, count) + start) * COEFFS
            for k in range(COEFFS):
                value = occ * (_INV_LOBE[k] * sky[k] - dr.select(hit, reflectance * bounce[k], 0.0))
                dr.scatter(out, dr.block_sum(value, rays) / rays, base + k)
            dr.eval(out)
    return out
