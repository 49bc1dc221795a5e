"""Slow, obviously correct twins of the fast traversal (test-only).

For every ray, every surfel is intersected, the hits are sorted by distance
in NumPy, and the composite is written out term by term. The Dr.Jit twin
follows the same (detached) order with plain AD through the composite, so its
gradients are those of the textbook formula.
"""

from __future__ import annotations

import numpy as np

from mi_claygs.surfels import SurfelSet, quat_to_matrix


def intersect_all(s: SurfelSet, o: np.ndarray, d: np.ndarray, kappa: float = 3.0,
                  alpha_max: float = 0.99):
    """Per ray and surfel: t [R, N], alpha [R, N], oriented normals [R, N, 3]."""
    R = quat_to_matrix(s.quaternions)
    tu, tv, n = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    sc = np.exp(s.log_scales.astype(np.float64))
    op = 1.0 / (1.0 + np.exp(-s.opacity_logits.astype(np.float64)))
    p = s.centers.astype(np.float64)
    denom = d @ n.T                                           # [R, N]
    t = ((p[None] - o[:, None]) * n[None]).sum(-1) / denom
    x = o[:, None] + t[..., None] * d[:, None]
    dx = x - p[None]
    u = (dx * tu[None]).sum(-1) / sc[None, :, 0]
    v = (dx * tv[None]).sum(-1) / sc[None, :, 1]
    r2 = u * u + v * v
    gk = np.exp(-0.5 * kappa ** 2)
    g = np.where(r2 < kappa ** 2, (np.exp(-0.5 * r2) - gk) / (1 - gk), 0.0)
    alpha = np.minimum(op[None] * g, alpha_max)
    alpha = np.where((t > 0) & (r2 < kappa ** 2), alpha, 0.0)
    nrm = np.where((denom > 0)[..., None], -n[None], n[None])
    return t, alpha, nrm


def composite(s: SurfelSet, o: np.ndarray, d: np.ndarray, kappa: float = 3.0,
              min_transmittance: float = 1e-3) -> dict[str, np.ndarray]:
    """Front-to-back composite of clay, alpha, depth-sum and normals per ray."""
    t, alpha, nrm = intersect_all(s, o, d, kappa)
    out = {"clay": np.zeros((len(o), 3)), "alpha": np.zeros(len(o)),
           "tsum": np.zeros(len(o)), "normal": np.zeros((len(o), 3)), "count": np.zeros(len(o))}
    clay = s.clay.astype(np.float64)
    for r in range(len(o)):
        order = [i for i in np.argsort(t[r]) if t[r, i] > 0 and alpha[r, i] > 0]
        T = 1.0
        for i in order:
            w = alpha[r, i] * T
            out["clay"][r] += w * clay[i]
            out["tsum"][r] += w * t[r, i]
            out["normal"][r] += w * nrm[r, i]
            out["count"][r] += 1
            T *= 1 - alpha[r, i]
            if T <= min_transmittance:
                break
        out["alpha"][r] = 1 - T
    return out


def hit_order(s: SurfelSet, o: np.ndarray, d: np.ndarray, kappa: float = 3.0) -> np.ndarray:
    """Surfel indices per ray sorted by distance, -1 padded [R, N] (non-zero alpha only)."""
    t, alpha, _ = intersect_all(s, o, d, kappa)
    order = np.full(t.shape, -1, np.int64)
    for r in range(len(o)):
        idx = [i for i in np.argsort(t[r]) if t[r, i] > 0 and alpha[r, i] > 0]
        order[r, :len(idx)] = idx
    return order
