"""How far a flat surfel stands off the curved surface it sits on.

A surfel is a flat disc. Tangent to a surface of curvature ``c`` at its centre, its rim at
distance ``r`` stands off the surface by the sagitta ``c r^2 / 2``. On a convex object the
silhouettes then pull the discs in until their rims fit, leaving their centres inside the
surface, and the fused median depth (which the first, outermost discs along a ray decide) is
coarse. Measured on the bench's chrome dimpled sphere (32 views at 64^2): surfels placed on
the true surface fuse to Chamfer 0.0081 at 6000 surfels (2-sigma sagitta 0.0053 radii) and to
0.0034 at 24000 (0.0013); the mask term pushes 85% of the 6000 inward and 61% of the 24000,
11 times less hard. :func:`max_curvature` estimates ``c`` from the surfels themselves, so
that densification can split the surfels that are too large for the surface under them
(``DensifyConfig.flat_tolerance``).
"""

from __future__ import annotations

import numpy as np

from ..surfels import quat_from_normals, quat_to_matrix


def max_curvature(centers: np.ndarray, normals: np.ndarray, *, k: int = 32,
                  valid: np.ndarray | None = None, min_cos: float = 0.5) -> np.ndarray:
    """The largest absolute principal curvature of the surface at each surfel.

    Fits the shape operator ``S`` (a symmetric 2 x 2 matrix in the surfel's tangent plane) to
    ``dn = S dp`` over the surfel's ``k`` nearest neighbours by least squares, where ``dp`` and
    ``dn`` are a neighbour's offset and normal difference projected on the tangent plane. Normal
    noise enters ``dn`` linearly with zero mean, so it averages out rather than adding up as it
    would in ``|dn| / |dp|``. Neighbours are oriented to agree with the surfel (surfels are
    double-sided) and dropped where their normals differ by more than ``acos(min_cos)`` (another
    sheet, a crease). Exact on a sphere of radius ``R`` (``1 / R``) and a cylinder (``1 / R``,
    the largest of ``1 / R`` and 0). With noisy normals the largest eigenvalue is biased up:
    on a sphere of 6000 surfels with 5 degrees of normal noise the median estimate is 1.16 / R
    at ``k = 32`` (1.33 / R at 16, 1.74 / R at 8), so a split rule built on it errs towards
    splitting.

    Args:
        centers: [N, 3] surfel centres.
        normals: [N, 3] surfel normals (any length, either sign).
        k: neighbours per surfel.
        valid: [N] which surfels may serve as neighbours (e.g. the visible ones); all if None.
        min_cos: least |cos| between a neighbour's normal and the surfel's.

    Returns:
        [N] curvature in inverse scene units; 0 where fewer than 3 neighbours qualify.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(centers, np.float64)
    n = np.asarray(normals, np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    cand = np.arange(len(p)) if valid is None else np.flatnonzero(valid)
    out = np.zeros(len(p))
    if len(cand) < 4:
        return out
    kk = min(k + 1, len(cand))   # + 1: a valid surfel finds itself first
    _, idx = cKDTree(p[cand]).query(p, k=kk)
    nb = cand[idx]                                   # [N, kk]
    d = p[nb] - p[:, None]                           # [N, kk, 3]
    nj = n[nb]
    cos = np.einsum("nkc,nc->nk", nj, n)
    nj = nj * np.sign(np.where(cos == 0, 1.0, cos))[..., None]
    dn = nj - n[:, None]
    frames = quat_to_matrix(quat_from_normals(n))   # columns: two tangents and the normal
    t1, t2 = frames[:, :, 0], frames[:, :, 1]
    du = np.stack([np.einsum("nkc,nc->nk", d, t1), np.einsum("nkc,nc->nk", d, t2)], -1)
    dnu = np.stack([np.einsum("nkc,nc->nk", dn, t1), np.einsum("nkc,nc->nk", dn, t2)], -1)
    w = ((np.abs(cos) >= min_cos) & (np.einsum("nkc,nkc->nk", d, d) > 0)).astype(np.float64)
    A = np.einsum("nk,nki,nkj->nij", w, du, du)      # sum of dp dp^T
    B = np.einsum("nk,nki,nkj->nij", w, dnu, du)     # sum of dn dp^T
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] ** 2
    scale = np.maximum(A[:, 0, 0] + A[:, 1, 1], 1e-30)
    ok = (w.sum(1) >= 3) & (det > 1e-6 * scale ** 2)   # neighbours spread in two directions
    Ainv = np.zeros_like(A)
    Ainv[ok, 0, 0], Ainv[ok, 1, 1] = A[ok, 1, 1] / det[ok], A[ok, 0, 0] / det[ok]
    Ainv[ok, 0, 1] = Ainv[ok, 1, 0] = -A[ok, 0, 1] / det[ok]
    S = B @ Ainv
    a, c, b = S[:, 0, 0], S[:, 1, 1], 0.5 * (S[:, 0, 1] + S[:, 1, 0])
    out[ok] = (np.abs(0.5 * (a + c)) + np.sqrt(0.25 * (a - c) ** 2 + b ** 2))[ok]
    return out


def sagitta(curvature: np.ndarray, scales: np.ndarray, sigmas: float = 2.0) -> np.ndarray:
    """How far each surfel's rim at ``sigmas`` standard deviations (its larger axis) stands off a
    surface of the given curvature: ``curvature (sigmas s_max)^2 / 2``.

    Args:
        curvature: [N] from :func:`max_curvature`.
        scales: [N, 2] the surfels' standard deviations along their two axes.
        sigmas: where the rim is (2: alpha has fallen to exp(-2) = 13.5% of the opacity).
    """
    s = np.asarray(scales, np.float64).max(1)
    return 0.5 * np.asarray(curvature, np.float64) * (sigmas * s) ** 2
