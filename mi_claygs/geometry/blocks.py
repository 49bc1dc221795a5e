"""The TSDF grid's traversal: voxel centres, chunks of every voxel, and the blocks of voxels
that may lie near some view's depth band (the rest are uniform in every view).

See :mod:`mi_claygs.geometry.tsdf` for the fusion that uses them.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..data.cameras import Camera

#: Voxels per processing chunk (bounds the temporaries: ~60 bytes per voxel).
CHUNK_VOXELS = 1 << 18
#: Edge (voxels) of the blocks culled as a whole when far from every depth surface.
BLOCK = 4


def voxel_centres(lo: np.ndarray, vs: float, ijk: np.ndarray) -> list[np.ndarray]:
    """World x, y, z ``[N]`` (float32, contiguous) of voxels ``ijk`` ``[N, 3]``."""
    return [(lo[a] + vs * ijk[:, a].astype(np.float64)).astype(np.float32) for a in range(3)]


def dense_chunks(shape: tuple[int, int, int], lo: np.ndarray, vs: float):
    """Every voxel, :data:`CHUNK_VOXELS` at a time: ``(flat indices, centres [N, 3])``."""
    n = int(np.prod(shape))
    for start in range(0, n, CHUNK_VOXELS):
        flat = np.arange(start, min(start + CHUNK_VOXELS, n))
        ijk = np.stack(np.unravel_index(flat, shape), 1)
        yield flat, voxel_centres(lo, vs, ijk)


def cull_blocks(shape: tuple[int, int, int], lo: np.ndarray, vs: float, trunc: float,
                 planars: Sequence[np.ndarray], fgs: Sequence[np.ndarray],
                 cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """Splits the blocks into those near a depth band (``kept``) and the rest.

    Returns ``(kept [K, 3], other [M, 3])`` block indices. The grid is split into
    blocks of :data:`BLOCK` ^3 voxels. A block is kept if,
    in some view, its bounding sphere -- grown by one voxel diagonal, so the
    neighbours of every band voxel are kept too -- overlaps the truncation band
    ``[D - trunc, D + trunc]`` of the foreground depths D over its image footprint
    (a square of radius r px around the centre's pixel; min/max filters of the
    depth with r rounded up). In every view, the voxels of any other block are all
    in front of the band or all behind it, so the block is uniform (free, or not
    updated) -- except where its footprint straddles the silhouette or the image
    border, which only matters for surfaces away from every depth band (visual-hull
    walls of unobserved regions).
    """
    from scipy.ndimage import maximum_filter, minimum_filter

    nb = [int(math.ceil(s / BLOCK)) for s in shape]
    bijk = np.stack(np.meshgrid(*[np.arange(n) for n in nb], indexing="ij"), -1).reshape(-1, 3)
    centres = lo + vs * (bijk * BLOCK + 0.5 * (BLOCK - 1))
    radius = vs * math.sqrt(3.0) * (0.5 * (BLOCK - 1) + 1.0)
    keep = np.zeros(len(bijk), bool)
    cols = [np.ascontiguousarray(centres[:, a]) for a in range(3)]
    for planar, fg, cam in zip(planars, fgs, cameras):
        w2c = cam.w2c
        x, y, z = (cols[0] * w2c[a, 0] + cols[1] * w2c[a, 1] + cols[2] * w2c[a, 2] + w2c[a, 3]
                   for a in range(3))
        front = z > radius
        zs = z * front + ~front  # 1 where not in front (masked out below)
        u = x / zs * cam.K[0, 0] + cam.K[0, 2]
        v = y / zs * cam.K[1, 1] + cam.K[1, 2]
        # |projection offset| of a point within `radius` of the centre, plus rounding.
        slope = np.maximum(np.abs(x), np.abs(y)) / zs
        f = max(cam.K[0, 0], cam.K[1, 1])
        r_px = np.ceil(f * radius * (1.0 + slope) / np.maximum(zs - radius, 1e-12) + 1.0)
        r_px = (np.minimum(r_px, max(cam.width, cam.height)) * front).astype(np.int64)
        radii = np.nonzero(np.bincount(r_px[front]))[0] if front.any() else np.zeros(0, int)
        pad = int(radii.max()) if len(radii) else 0
        dmin_img = np.pad(np.where(fg, planar, np.inf), pad, constant_values=np.inf)
        dmax_img = np.pad(np.where(fg, planar, -np.inf), pad, constant_values=-np.inf)
        # One min and max filter per footprint radius in use, stacked for one lookup.
        which = np.zeros(max(int(r_px.max()) + 1, 1), np.int64)
        which[radii] = np.arange(len(radii))
        lo_stack = np.stack([minimum_filter(dmin_img, size=2 * int(r) + 1, mode="nearest")
                             for r in radii] or [dmin_img])
        hi_stack = np.stack([maximum_filter(dmax_img, size=2 * int(r) + 1, mode="nearest")
                             for r in radii] or [dmax_img])
        iu = np.clip(np.floor(u), -pad, cam.width + pad - 1).astype(np.int64) + pad
        iv = np.clip(np.floor(v), -pad, cam.height + pad - 1).astype(np.int64) + pad
        flat = (which[r_px] * lo_stack.shape[1] + iv) * lo_stack.shape[2] + iu
        dmin = np.take(lo_stack, flat)
        dmax = np.take(hi_stack, flat)
        hit = (z - radius <= dmax + trunc) & (z + radius >= dmin - trunc)
        # Blocks straddling the camera plane cannot be bounded: keep them (rare). Blocks
        # wholly behind the camera are never updated by this view.
        keep |= (hit & front) | (np.abs(z) <= radius)
    return bijk[keep], bijk[~keep]


def block_voxels(blocks: np.ndarray, shape: tuple[int, int, int], lo: np.ndarray, vs: float):
    """The voxels of ``blocks`` ``[K, 3]``, chunk by chunk: ``(flat indices, centres)``."""
    local = np.stack(np.meshgrid(*[np.arange(BLOCK)] * 3, indexing="ij"), -1).reshape(1, -1, 3)
    step = max(1, CHUNK_VOXELS // BLOCK ** 3)
    for start in range(0, len(blocks), step):
        ijk = (blocks[start:start + step, None, :] * BLOCK + local).reshape(-1, 3)
        ijk = ijk[np.all(ijk < np.asarray(shape), axis=1)]
        yield np.ravel_multi_index(ijk.T, shape), voxel_centres(lo, vs, ijk)
