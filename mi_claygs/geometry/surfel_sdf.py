"""The surfels' own signed distance, to refine a TSDF fused from their depth renders.

Fused depth loses what the surfels know: a pixel's median depth is where the accumulated
opacity crosses one half, which lies in front of the surface wherever surfels overlap at a
slant (the nearer ones reach it first), and the silhouettes bloat by the surfels' tails. The
surfels' centres and normals themselves are an oriented point cloud that lies on the surface.
:func:`refine_volume` replaces the TSDF inside its truncation band by the implicit moving
least squares (IMLS, Kolluri 2005; Öztireli et al. 2009) of the surfels' planes:

    sdf(x) = sum_i w_i(x) n_i . (x - c_i) / sum_i w_i(x),
    w_i(x) = alpha_i exp(-|x - c_i|^2 / (2 h_i(x)^2)),
    h_i(x) = max(bandwidth * sqrt(s_u s_v), voxel, d(x) / 2)

over the ``neighbours`` nearest centres of the surfels at least ``min_opacity`` opaque
(``c``: centre, ``n``: normal, ``s``: the two scales, ``alpha``: opacity; ``d(x)``: the distance
to the nearest of them, so that a gap between surfels is bridged by its neighbours' planes
rather than left to the fused value, which there may disagree in sign and raise a blister).
Band voxels farther than the truncation distance from every such centre keep their fused value
(they are where the fused surface has no opaque surfel: its sign is the fusion's). The fused
TSDF still
decides the topology and everything away from the surface (the masks' carving, the
unobserved inside); only the band's values move, so marching cubes places the zero crossing
on the surfels' planes rather than on their depth renders' bias. Surfel normals are two-sided;
each is first turned to face where the fused TSDF grows (outwards).

:func:`plane_sdf` is the fast path (a k-d tree, chunks); :func:`plane_sdf_reference` is its slow,
obviously-correct twin (every surfel, one point at a time).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .tsdf import FusionError, TSDFVolume

#: Surfels averaged per point (the nearest centres).
DEFAULT_NEIGHBOURS = 16
#: The kernel's width in units of a surfel's own size, sqrt(s_u s_v).
DEFAULT_BANDWIDTH = 1.0
#: Surfels less opaque than this take no part (floaters, the transparent fringe). Chosen on the
#: development scenes only (docs/protocol.md; Chamfer / mesh normal MAE, 0.5 -> 0.2): D3
#: 0.00404 / 3.63 deg -> 0.00399 / 3.61, D4 0.00532 / 8.84 -> 0.00520 / 8.76 (no refinement:
#: 0.00470 / 4.16, 0.00721 / 9.81; all at 160 voxels). Bandwidths 0.5 and 2 and 32 neighbours moved
#: either by less than the seed spread.
DEFAULT_MIN_OPACITY = 0.2
#: Points per chunk of :func:`plane_sdf` (bounds its memory: chunk x neighbours x 3 doubles).
CHUNK = 1 << 15


def plane_sdf(points: np.ndarray, centers: np.ndarray, normals: np.ndarray, widths: np.ndarray,
              weights: np.ndarray, *, neighbours: int = DEFAULT_NEIGHBOURS) -> tuple[np.ndarray, np.ndarray]:
    """The IMLS signed distance of oriented planes at ``points``, from each point's
    ``neighbours`` nearest plane centres (see the module doc).

    Args:
        points: ``[M, 3]`` where to evaluate.
        centers, normals: ``[N, 3]`` the planes' points and unit normals (the side they face is
            the positive side).
        widths: ``[N]`` each plane's Gaussian kernel width h_i (> 0).
        weights: ``[N]`` each plane's weight (its opacity).
        neighbours: nearest centres per point (all of them where there are fewer).

    Returns:
        ``(sdf [M], nearest [M])``: the distance and each point's distance to the nearest centre
        (each kernel at least half that wide, see the module doc).
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(centers)
    if n == 0:
        return np.zeros(len(points)), np.full(len(points), np.inf)
    k = int(min(neighbours, n))
    tree = cKDTree(centers)
    sdf = np.zeros(len(points))
    nearest = np.zeros(len(points))
    for start in range(0, len(points), CHUNK):
        p = points[start:start + CHUNK]
        dist, idx = tree.query(p, k=k)
        dist, idx = dist.reshape(len(p), k), idx.reshape(len(p), k)
        h = np.maximum(widths[idx], 0.5 * dist[:, :1])
        w = weights[idx] * np.exp(-0.5 * (dist / h) ** 2)
        off = np.einsum("mkc,mkc->mk", p[:, None, :] - centers[idx], normals[idx])
        total = w.sum(1)
        sdf[start:start + CHUNK] = (w * off).sum(1) / np.maximum(total, 1e-300)
        nearest[start:start + CHUNK] = dist[:, 0]
    return sdf, nearest


def plane_sdf_reference(points: np.ndarray, centers: np.ndarray, normals: np.ndarray,
                        widths: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`plane_sdf` over every plane, one point at a time (the slow twin; equal to it when
    ``neighbours`` covers all planes)."""
    sdf, nearest = [], []
    for p in np.asarray(points, np.float64).reshape(-1, 3):
        d2 = np.sum((p - centers) ** 2, 1)
        nearest.append(np.sqrt(d2.min()))
        h = np.maximum(widths, 0.5 * nearest[-1])
        w = weights * np.exp(-0.5 * d2 / h ** 2)
        sdf.append((w * np.sum((p - centers) * normals, 1)).sum() / w.sum())
    return np.asarray(sdf), np.asarray(nearest)


def _sample(volume: TSDFVolume, points: np.ndarray) -> np.ndarray:
    """The fused TSDF at ``points`` ``[N, 3]``, trilinear (the nearest border value outside)."""
    from scipy.ndimage import map_coordinates

    ijk = (points - volume.origin) / volume.voxel_size
    return map_coordinates(volume.tsdf, ijk.T, order=1, mode="nearest")


def _orient(volume: TSDFVolume, centers: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``normals`` turned to face where the fused TSDF grows (outwards), judged half a truncation
    distance to either side of each centre: wide enough that the fusion's voxel-scale noise does
    not turn one."""
    step = 0.5 * volume.trunc * normals
    flip = _sample(volume, centers + step) < _sample(volume, centers - step)
    return np.where(flip[:, None], -normals, normals)


def refine_volume(volume: TSDFVolume, centers: np.ndarray, normals: np.ndarray, scales: np.ndarray,
                  opacities: np.ndarray, *, neighbours: int = DEFAULT_NEIGHBOURS,
                  bandwidth: float = DEFAULT_BANDWIDTH,
                  min_opacity: float = DEFAULT_MIN_OPACITY) -> tuple[TSDFVolume, float]:
    """The fused ``volume`` with its truncation band's values replaced by the surfels' IMLS
    distance (see the module doc); the volume itself is left as it was.

    Args:
        volume: a fused :class:`~mi_claygs.geometry.tsdf.TSDFVolume`.
        centers, normals: ``[N, 3]`` the surfels' centres and (two-sided) normals.
        scales: ``[N, 2]`` their two scales (world units).
        opacities: ``[N]`` in [0, 1].
        neighbours, bandwidth, min_opacity: see :data:`DEFAULT_NEIGHBOURS`,
            :data:`DEFAULT_BANDWIDTH`, :data:`DEFAULT_MIN_OPACITY`.

    Returns:
        ``(refined volume, fraction of the band's voxels that moved)``; where no surfel is opaque
        enough the volume comes back unchanged with fraction 0.

    Raises:
        FusionError: arrays of different lengths, non-finite values, or a bad parameter.
    """
    centers = np.asarray(centers, np.float64).reshape(-1, 3)
    n = len(centers)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    scales = np.asarray(scales, np.float64).reshape(-1, 2)
    opacities = np.asarray(opacities, np.float64).reshape(-1)
    if not len(normals) == len(scales) == len(opacities) == n:
        raise FusionError(f"refine_volume: {n} centres, {len(normals)} normals, {len(scales)} scale "
                          f"pairs and {len(opacities)} opacities; pass one of each per surfel")
    for name, a in (("centres", centers), ("normals", normals), ("scales", scales),
                    ("opacities", opacities)):
        if not np.all(np.isfinite(a)):
            raise FusionError(f"refine_volume: the surfels' {name} hold NaN or inf; the model "
                              f"diverged (lower the learning rates) or its file is damaged")
    if neighbours < 1 or not bandwidth > 0 or not 0 <= min_opacity < 1:
        raise FusionError(f"refine_volume: neighbours={neighbours} (>= 1), bandwidth={bandwidth} "
                          f"(> 0), min_opacity={min_opacity} (in [0, 1)) out of range")
    keep = opacities >= min_opacity
    if not keep.any():
        return volume, 0.0
    c = centers[keep]
    nrm = normals[keep] / np.maximum(np.linalg.norm(normals[keep], axis=1, keepdims=True), 1e-12)
    nrm = _orient(volume, c, nrm)
    widths = np.maximum(bandwidth * np.sqrt(np.prod(np.abs(scales[keep]), 1)), volume.voxel_size)

    band = (np.abs(volume.tsdf) < 1.0) & (volume.weight > 0)
    ijk = np.argwhere(band)
    if len(ijk) == 0:
        return volume, 0.0
    pts = volume.origin + ijk * volume.voxel_size
    sdf, nearest = plane_sdf(pts, c, nrm, widths, opacities[keep], neighbours=neighbours)
    ok = nearest <= volume.trunc
    tsdf = volume.tsdf.copy()
    i = ijk[ok]
    tsdf[i[:, 0], i[:, 1], i[:, 2]] = np.clip(sdf[ok] / volume.trunc, -1.0, 1.0)
    return replace(volume, tsdf=tsdf), float(ok.mean())


__all__ = ["plane_sdf", "plane_sdf_reference", "refine_volume", "DEFAULT_NEIGHBOURS",
           "DEFAULT_BANDWIDTH", "DEFAULT_MIN_OPACITY"]
