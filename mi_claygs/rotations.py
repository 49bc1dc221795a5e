"""Rotations of surfels: quaternions (w, x, y, z) as NumPy arrays, and their frames.

The Dr.Jit twin of :func:`quat_to_matrix` is :func:`mi_claygs.shape.frame`.
"""

from __future__ import annotations

import math

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] from quaternions (w, x, y, z) [N, 4] (normalised here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def unit_rows(v: np.ndarray) -> np.ndarray:
    """Each row of ``v`` [N, 3] scaled to unit length (zero rows stay zero)."""
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def quat_from_normals(normals: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """Quaternions [N, 4] whose third axis is ``normals`` [N, 3].

    The in-plane angle is random when ``rng`` is given, else fixed.
    """
    n = unit_rows(np.asarray(normals, dtype=np.float64))
    z = np.array([0.0, 0.0, 1.0])
    # Rotation taking z to n: axis z x n, half-angle form (stable except n = -z).
    w = 1.0 + n @ z
    xyz = np.cross(np.broadcast_to(z, n.shape), n)
    q = np.concatenate([w[:, None], xyz], axis=1)
    flip = w < 1e-8
    q[flip] = np.array([0.0, 1.0, 0.0, 0.0])  # 180 degrees about x
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if rng is not None:
        # Post-multiply by a rotation about the local z axis.
        half = rng.uniform(0, math.pi, size=len(n))
        qz = np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], 1)
        q = quat_multiply(q, qz)
    return q.astype(np.float32)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (w, x, y, z), broadcast over rows."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, np.float64), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def random_quaternions(count: int, rng: np.random.Generator) -> np.ndarray:
    """Uniformly distributed random rotations [count, 4]."""
    q = rng.normal(size=(count, 4))
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) [N, 4] of rotation matrices [N, 3, 3] (Shepperd's method:
    the largest of w, x, y, z is found first, so the division is always well conditioned);
    the inverse of :func:`quat_to_matrix` up to the sign of q."""
    m = np.asarray(m, np.float64)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cands = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], 1)
    k = np.argmax(cands, 1)
    q = np.empty((len(m), 4))
    for i in range(4):
        sel = k == i
        if not sel.any():
            continue
        a = m[sel]
        if i == 0:
            r = np.sqrt(1.0 + tr[sel]) * 2
            q[sel] = np.stack([0.25 * r, (a[:, 2, 1] - a[:, 1, 2]) / r, (a[:, 0, 2] - a[:, 2, 0]) / r,
                               (a[:, 1, 0] - a[:, 0, 1]) / r], 1)
        elif i == 1:
            r = np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2]) * 2
            q[sel] = np.stack([(a[:, 2, 1] - a[:, 1, 2]) / r, 0.25 * r, (a[:, 0, 1] + a[:, 1, 0]) / r,
                               (a[:, 0, 2] + a[:, 2, 0]) / r], 1)
        elif i == 2:
            r = np.sqrt(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2]) * 2
            q[sel] = np.stack([(a[:, 0, 2] - a[:, 2, 0]) / r, (a[:, 0, 1] + a[:, 1, 0]) / r, 0.25 * r,
                               (a[:, 1, 2] + a[:, 2, 1]) / r], 1)
        else:
            r = np.sqrt(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1]) * 2
            q[sel] = np.stack([(a[:, 1, 0] - a[:, 0, 1]) / r, (a[:, 0, 2] + a[:, 2, 0]) / r,
                               (a[:, 1, 2] + a[:, 2, 1]) / r, 0.25 * r], 1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)
