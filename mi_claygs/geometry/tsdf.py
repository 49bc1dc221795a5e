"""TSDF fusion of rendered depth maps and marching cubes (numpy, vectorised).

Projective TSDF (Curless & Levoy 1996, KinectFusion): every voxel centre is
projected into every view; with D the view's **planar** depth at the voxel's
pixel (nearest pixel) and z the voxel's camera depth, the view contributes

* ``clip((D - z) / trunc, -1, 1)`` where the pixel is foreground (alpha >= 0.5,
  D > 0) and ``D - z >= -trunc`` (voxels further behind the surface are
  occluded: no update);
* ``+1`` (free space) where the pixel is background (alpha < 0.5), so the
  masks carve the space around the object -- except on background pixels
  touching the foreground (:data:`SILHOUETTE_GUARD`), which would erode the
  object by up to half a pixel;
* nothing where the voxel falls outside the image or behind the camera.

Contributions are averaged with unit weights. Voxels no view updated are
*unobserved*: those that some image sees (occluded, or deep inside) are set to
-1 (solid, as a visual hull would have them), those outside every image to +1.
Marching cubes then needs no mask, and no false surface appears where the
observed band meets the unobserved interior.

Speed: voxels are processed only in blocks of ``BLOCK^3`` that may lie within
a truncation distance of some view's depth (a conservative test with min/max
filtered depth over the block's image footprint); every other block is uniform
in every view and takes the value of its centre voxel. ``cull_blocks=False`` is
the obviously-correct twin that evaluates every voxel.

Depth input is explicit: ``depth_kind='ray_distance'`` (distance along the pixel
ray from the camera centre, Mitsuba's ``depth`` AOV) or ``'planar'`` (camera z,
Blender/NeRO); conversion uses :func:`mi_claygs.data.cameras.ray_distance_to_planar_depth`.
Mitsuba's perspective sensor measures AOV depth from its near plane: pass its
``near_clip`` (``Camera.sensor()``'s default is 0.01) to add it back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..data.cameras import Camera, ray_distance_to_planar_depth
from . import blocks
from .blocks import BLOCK, CHUNK_VOXELS

#: Default voxel size: the bounding-box diagonal divided by this.
DEFAULT_VOXELS_PER_DIAGONAL = 512
#: Largest default grid (voxels); the voxel grows until the grid fits. Two float32
#: arrays of this size (TSDF and weight) take 216 MB; 300^3.
DEFAULT_MAX_VOXELS = 300 ** 3
#: Default truncation distance in voxels.
DEFAULT_TRUNC_VOXELS = 4.0
#: Default bounding box: the back-projected foreground depth, padded by this fraction
#: of its extent (plus two truncation distances) on each side.
DEFAULT_BBOX_PADDING = 0.05
#: A pixel is foreground where its alpha / mask is at least this.
MASK_THRESHOLD = 0.5
#: Background pixels next to the foreground (8-neighbourhood) do not carve: a voxel
#: inside the object near a silhouette can project onto such a pixel (its centre
#: misses the object), and carving it would erode the surface by up to half a pixel.
SILHOUETTE_GUARD = True

DEPTH_KINDS = ("ray_distance", "planar")
#: Lookup-image depths: background pixel (free space up to infinity) and no update.
_FAR = 1e20
_SKIP = -1e20
#: TSDF of unobserved voxels that some image sees (occluded or inside: solid) and
#: of voxels no image sees (unknown: empty).
_OCCLUDED = -1.0
_UNSEEN = 1.0


class FusionError(ValueError):
    """Inconsistent fusion inputs (sizes, counts) or no surface to extract."""


@dataclass
class TSDFVolume:
    """A dense TSDF grid.

    Attributes:
        tsdf: ``[nx, ny, nz]`` float32 truncated signed distance in units of
            ``trunc``, in [-1, 1]; positive outside (free space); unobserved voxels
            are -1 if an image sees them (occluded / inside), +1 if none does.
        weight: ``[nx, ny, nz]`` float32 number of views that updated the voxel (0:
            unobserved).
        origin: ``[3]`` world position of voxel ``(0, 0, 0)``'s centre.
        voxel_size: edge length of a voxel.
        trunc: truncation distance (world units).
    """

    tsdf: np.ndarray
    weight: np.ndarray
    origin: np.ndarray
    voxel_size: float
    trunc: float

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.tsdf.shape)  # type: ignore[return-value]


# --------------------------------------------------------------------------
#  Inputs
# --------------------------------------------------------------------------

def _check_inputs(depths: Sequence[np.ndarray], alphas: Sequence[np.ndarray] | None,
                  cameras: Sequence[Camera]) -> list[np.ndarray]:
    if len(depths) != len(cameras) or (alphas is not None and len(alphas) != len(cameras)):
        raise FusionError(f"tsdf: got {len(depths)} depth maps, "
                          f"{'no' if alphas is None else len(alphas)} alpha maps and "
                          f"{len(cameras)} cameras; pass one of each per view")
    if not cameras:
        raise FusionError("tsdf: no views to fuse; pass at least one (depth, alpha, camera)")
    out = []
    for i, (d, cam) in enumerate(zip(depths, cameras)):
        d = np.asarray(d, dtype=np.float32)
        if d.ndim == 3 and d.shape[2] == 1:
            d = d[:, :, 0]
        if d.shape != (cam.height, cam.width):
            raise FusionError(f"tsdf: depth map {i} has shape {d.shape} but camera {i} is "
                              f"{cam.width}x{cam.height}; pass each view's own depth [H, W]")
        if alphas is not None:
            a = np.asarray(alphas[i])
            if a.shape[:2] != d.shape or (a.ndim == 3 and a.shape[2] != 1) or a.ndim > 3:
                raise FusionError(f"tsdf: alpha map {i} has shape {a.shape}; expected "
                                  f"{d.shape} (or {d.shape + (1,)})")
        out.append(d)
    return out


def _planar(depth: np.ndarray, cam: Camera, kind: str, near_clip: float) -> np.ndarray:
    if kind not in DEPTH_KINDS:
        raise FusionError(f"tsdf: depth_kind={kind!r}; use 'ray_distance' (Mitsuba depth AOV) "
                          f"or 'planar' (camera z)")
    if kind == "planar":
        return depth
    # The near-plane offset of a ray is near_clip * |ray| (|ray| = pixel_ray_norms).
    hit = depth > 0
    return np.where(hit, ray_distance_to_planar_depth(depth, cam) + near_clip, 0.0).astype(
        np.float32)


def _foreground(depth: np.ndarray, alpha: np.ndarray | None) -> np.ndarray:
    fg = np.isfinite(depth) & (depth > 0)
    if alpha is not None:
        a = np.asarray(alpha, dtype=np.float32).reshape(depth.shape)
        fg &= a >= MASK_THRESHOLD
    return fg


def _backproject(planar: np.ndarray, fg: np.ndarray, cam: Camera) -> np.ndarray:
    """World points ``[N, 3]`` of the foreground pixels of a planar depth map."""
    v, u = np.nonzero(fg)
    z = planar[v, u].astype(np.float64)
    x = (u + 0.5 - cam.K[0, 2]) / cam.K[0, 0] * z
    y = (v + 0.5 - cam.K[1, 2]) / cam.K[1, 1] * z
    pc = np.stack([x, y, z], 1)
    return pc @ cam.c2w[:3, :3].T + cam.c2w[:3, 3]


def grid_shape(lo: np.ndarray, hi: np.ndarray, voxel_size: float) -> tuple[int, int, int]:
    """Voxels per axis of a grid with voxel centres from ``lo`` up to ``hi``."""
    return tuple(int(math.floor(e / voxel_size + 1e-9)) + 1 for e in (hi - lo))  # type: ignore


def auto_grid(points: np.ndarray, *, bbox: tuple[np.ndarray, np.ndarray] | None = None,
              voxel_size: float | None = None, trunc: float | None = None,
              max_voxels: int = DEFAULT_MAX_VOXELS) -> tuple[np.ndarray, np.ndarray, float,
                                                             float]:
    """Resolves the grid: ``(lo [3], hi [3], voxel_size, trunc)``.

    Defaults (documented in the module constants): ``bbox`` = bounds of ``points``
    padded by :data:`DEFAULT_BBOX_PADDING` of the extent plus ``2 trunc``;
    ``voxel_size`` = diagonal / :data:`DEFAULT_VOXELS_PER_DIAGONAL`, enlarged until
    the grid has at most ``max_voxels`` voxels; ``trunc`` =
    :data:`DEFAULT_TRUNC_VOXELS` voxels.

    Args:
        points: ``[N, 3]`` surface points (used when ``bbox`` is ``None``).
        bbox: ``(lo, hi)`` world-space corners.
        voxel_size: voxel edge length.
        trunc: truncation distance (world units).
        max_voxels: cap on the automatic grid size.
    """
    if bbox is None:
        if len(points) == 0:
            raise FusionError("tsdf: no foreground depth pixel in any view, so there is no "
                              "bounding box; check the alpha maps (>= 0.5 = object) or pass "
                              "bbox=(lo, hi)")
        lo, hi = points.min(0), points.max(0)
        pad = DEFAULT_BBOX_PADDING * (hi - lo).max()
        lo, hi = lo - pad, hi + pad
        auto_box = True
    else:
        lo, hi = (np.asarray(b, dtype=np.float64).reshape(3) for b in bbox)
        if not np.all(hi > lo):
            raise FusionError(f"tsdf: bbox=({lo.tolist()}, {hi.tolist()}) is empty; pass "
                              f"(lo, hi) with lo < hi on every axis")
        auto_box = False

    def grid(vs: float) -> tuple[float, np.ndarray, np.ndarray, int]:
        tr = trunc if trunc is not None else DEFAULT_TRUNC_VOXELS * vs
        pad = 2.0 * tr if auto_box else 0.0
        lo2, hi2 = lo - pad, hi + pad
        return tr, lo2, hi2, int(np.prod(grid_shape(lo2, hi2, vs)))

    if voxel_size is None:
        voxel_size = float(np.linalg.norm(hi - lo)) / DEFAULT_VOXELS_PER_DIAGONAL
        while grid(voxel_size)[3] > max_voxels:  # grow 1 % at a time until it fits
            voxel_size *= 1.01
    if not voxel_size > 0:
        raise FusionError(f"tsdf: voxel_size={voxel_size} must be > 0")
    if trunc is not None and not trunc > 0:
        raise FusionError(f"tsdf: trunc={trunc} must be > 0 (default {DEFAULT_TRUNC_VOXELS} "
                          f"voxels)")
    trunc, lo, hi, _ = grid(float(voxel_size))
    return lo, hi, float(voxel_size), float(trunc)


# --------------------------------------------------------------------------
#  Fusion
# --------------------------------------------------------------------------

def fuse_tsdf(depths: Sequence[np.ndarray], alphas: Sequence[np.ndarray] | None,
              cameras: Sequence[Camera], *, bbox: tuple[np.ndarray, np.ndarray] | None = None,
              voxel_size: float | None = None, trunc: float | None = None,
              depth_kind: str = "ray_distance", near_clip: float = 0.0,
              max_voxels: int = DEFAULT_MAX_VOXELS, cull_blocks: bool = True) -> TSDFVolume:
    """Fuses depth maps into a dense TSDF grid.

    Args:
        depths: per view ``[H, W]`` depth of ``depth_kind``, 0 = no surface.
        alphas: per view ``[H, W]`` alpha / mask in [0, 1] (>= 0.5 = object), or
            ``None`` (foreground = depth > 0).
        cameras: per view :class:`~mi_claygs.data.cameras.Camera`.
        bbox: ``(lo [3], hi [3])`` world box of the grid (default: see :func:`auto_grid`).
        voxel_size: voxel edge (default: see :func:`auto_grid`).
        trunc: truncation distance (default 4 voxels).
        depth_kind: ``'ray_distance'`` or ``'planar'``.
        near_clip: for ray distances measured from a Mitsuba sensor's near plane.
        max_voxels: cap of the automatic voxel size.
        cull_blocks: evaluate voxel by voxel only the blocks near some view's
            truncation band, the others by their centre voxel (fast); ``False``
            evaluates every voxel (the slow, obviously-correct twin). Both agree
            exactly on every band voxel and its neighbours.

    Returns:
        The :class:`TSDFVolume`.
    """
    from scipy.ndimage import binary_dilation

    raw = _check_inputs(depths, alphas, cameras)
    planars, fgs = [], []
    for i, (d, cam) in enumerate(zip(raw, cameras)):
        planars.append(_planar(d, cam, depth_kind, near_clip))
        fgs.append(_foreground(d, None if alphas is None else alphas[i]))
    pts = np.zeros((0, 3))
    if bbox is None:
        pts = np.concatenate([_backproject(p, f, c) for p, f, c in zip(planars, fgs, cameras)])
    lo, hi, vs, tr = auto_grid(pts, bbox=bbox, voxel_size=voxel_size, trunc=trunc,
                               max_voxels=max_voxels)
    shape = grid_shape(lo, hi, vs)
    n_vox = int(np.prod(shape))
    if n_vox > 4 * max_voxels:
        raise FusionError(f"tsdf: the grid {shape} has {n_vox} voxels, more than "
                          f"4 x max_voxels={max_voxels}; increase voxel_size or max_voxels")
    # Lookup images: planar depth; background pixels see nothing up to infinity
    # (_FAR: every voxel on their ray is free space); covered pixels without depth
    # and one sentinel pixel past the end, for voxels outside the image, never
    # update (_SKIP).
    looks = []
    for i, (p, f) in enumerate(zip(planars, fgs)):
        img = np.where(f, p, _FAR).astype(np.float32)
        if SILHOUETTE_GUARD:
            img[binary_dilation(f, np.ones((3, 3), bool)) & ~f] = _SKIP
        if alphas is not None:
            covered = np.asarray(alphas[i], dtype=np.float32).reshape(f.shape) >= MASK_THRESHOLD
            img[covered & ~f] = _SKIP
        looks.append(np.append(img.ravel(), np.float32(_SKIP)))

    def evaluate(pts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        acc_t = np.zeros(len(pts[0]), np.float32)
        acc_w = np.zeros_like(acc_t)
        acc_s = np.zeros(len(pts[0]), bool)
        for cam, look in zip(cameras, looks):
            _integrate(cam, look, pts, tr, acc_t, acc_w, acc_s)
        value = acc_t / np.maximum(acc_w, 1.0)
        # Unobserved voxels: solid if some image sees them (occluded or inside), else empty.
        value += (acc_w == 0) * (np.float32(_UNSEEN) * ~acc_s + np.float32(_OCCLUDED) * acc_s)
        return value, acc_w

    if cull_blocks:
        kept, other = blocks.cull_blocks(shape, lo, vs, tr, planars, fgs, cameras)
        # Blocks away from every depth band are uniform per view: their centre voxel
        # stands for the block.
        nb = tuple(int(math.ceil(n / BLOCK)) for n in shape)
        bval = np.zeros(nb, np.float32)
        bw = np.zeros(nb, np.float32)
        for start in range(0, len(other), CHUNK_VOXELS):
            blk = other[start:start + CHUNK_VOXELS]
            centre = np.minimum(blk * BLOCK + BLOCK // 2, np.asarray(shape) - 1)
            val, w = evaluate(blocks.voxel_centres(lo, vs, centre))
            bval[tuple(blk.T)], bw[tuple(blk.T)] = val, w
        up = (slice(0, shape[0]), slice(0, shape[1]), slice(0, shape[2]))
        tsdf = np.ascontiguousarray(_upsample(bval)[up])
        weight = np.ascontiguousarray(_upsample(bw)[up])
        chunks = blocks.block_voxels(kept, shape, lo, vs)
    else:
        tsdf = np.empty(shape, np.float32)
        weight = np.empty(shape, np.float32)
        chunks = blocks.dense_chunks(shape, lo, vs)
    for flat, pts in chunks:
        tsdf.ravel()[flat], weight.ravel()[flat] = evaluate(pts)
    return TSDFVolume(tsdf, weight, lo.astype(np.float64), vs, tr)


def _upsample(a: np.ndarray) -> np.ndarray:
    """Repeats every block value :data:`BLOCK` times along each axis."""
    for axis in range(3):
        a = np.repeat(a, BLOCK, axis=axis)
    return a


def _integrate(cam: Camera, look: np.ndarray, pts: Sequence[np.ndarray], trunc: float,
               acc_t: np.ndarray, acc_w: np.ndarray, acc_s: np.ndarray) -> None:
    """Adds one view's TSDF samples for voxel centres ``pts`` (x, y, z ``[N]``), in place.

    ``acc_t``/``acc_w`` accumulate values and weights, ``acc_s`` whether the voxel
    projects into the image. Branch-free arithmetic on purpose: ``np.where`` and
    boolean indexing with unpredictable masks cost ~10 ns per element here, the
    products below ~0.5.
    """
    w2c = cam.w2c.astype(np.float32)
    x, y, z = (pts[0] * w2c[a, 0] + pts[1] * w2c[a, 1] + pts[2] * w2c[a, 2] + w2c[a, 3]
               for a in range(3))
    w, h = cam.width, cam.height
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_z = np.float32(1.0) / z
        u = x * inv_z * np.float32(cam.K[0, 0]) + np.float32(cam.K[0, 2])
        v = y * inv_z * np.float32(cam.K[1, 1]) + np.float32(cam.K[1, 2])
        ok = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        # fmin/fmax drop NaN, so the casts below are always defined.
        ui = np.fmin(np.fmax(u, 0), w - 1).astype(np.int32)
        vi = np.fmin(np.fmax(v, 0), h - 1).astype(np.int32)
    pix = (vi * w + ui) * ok + (w * h) * ~ok
    sdf = np.take(look, pix) - z
    upd = sdf >= -trunc  # _SKIP pixels are far below -trunc, _FAR ones far above
    acc_t += np.minimum(sdf * np.float32(1.0 / trunc), np.float32(1.0)) * upd
    acc_w += upd
    acc_s |= ok


# --------------------------------------------------------------------------
#  Marching cubes
# --------------------------------------------------------------------------

def marching_cubes(volume: TSDFVolume):
    """The zero level set of ``volume`` as a ``trimesh.Trimesh`` (normals outward).

    Raises:
        FusionError: the TSDF has no zero crossing.
    """
    import trimesh
    from skimage import measure

    t = volume.tsdf
    if t.size == 0 or t.min() >= 0 or t.max() <= 0:
        raise FusionError(f"tsdf: no surface in the fused volume {volume.shape} "
                          f"(observed voxels: {int((volume.weight > 0).sum())}); check that "
                          f"the depth maps and cameras agree (depth_kind, near_clip) and that "
                          f"the bounding box contains the object")
    verts, faces, _, _ = measure.marching_cubes(t, level=0.0, spacing=(volume.voxel_size,) * 3)
    # skimage's default gradient_direction='descent' orients faces towards increasing
    # values, i.e. outwards for a TSDF that is positive outside.
    return trimesh.Trimesh(vertices=verts + volume.origin, faces=faces, process=False)


def extract_mesh(depths: Sequence[np.ndarray], alphas: Sequence[np.ndarray] | None,
                 cameras: Sequence[Camera], *, bbox: tuple[np.ndarray, np.ndarray] | None = None,
                 voxel_size: float | None = None, trunc: float | None = None,
                 depth_kind: str = "ray_distance", near_clip: float = 0.0,
                 max_voxels: int = DEFAULT_MAX_VOXELS, clean: bool = True,
                 refine: Callable[[TSDFVolume], TSDFVolume] | None = None):
    """Depth maps → TSDF (→ ``refine``) → marching cubes → (largest component, no degenerate
    faces).

    Args:
        depths: per view ``[H, W]`` depth (see :func:`fuse_tsdf`).
        alphas: per view ``[H, W]`` alpha / mask or ``None``.
        cameras: per view cameras.
        bbox: world box ``(lo, hi)``; default from the back-projected depth.
        voxel_size: default bbox diagonal / 512, capped at ``max_voxels`` voxels.
        trunc: default 4 voxels.
        depth_kind: ``'ray_distance'`` (from the camera centre) or ``'planar'``.
        near_clip: add back a Mitsuba sensor's near-plane offset to ray distances.
        max_voxels: grid size cap for the automatic voxel size.
        clean: apply :func:`mi_claygs.geometry.clean.clean_mesh`.
        refine: changes the fused volume before marching cubes (e.g. the surfels' own distance,
            :func:`mi_claygs.geometry.surfel_sdf.refine_volume`).

    Returns:
        ``trimesh.Trimesh`` in world coordinates.
    """
    from .clean import clean_mesh

    volume = fuse_tsdf(depths, alphas, cameras, bbox=bbox, voxel_size=voxel_size, trunc=trunc,
                       depth_kind=depth_kind, near_clip=near_clip, max_voxels=max_voxels)
    if refine is not None:
        volume = refine(volume)
    mesh = marching_cubes(volume)
    return clean_mesh(mesh) if clean else mesh


__all__ = ["TSDFVolume", "FusionError", "fuse_tsdf", "marching_cubes", "extract_mesh",
           "auto_grid", "DEFAULT_VOXELS_PER_DIAGONAL", "DEFAULT_MAX_VOXELS",
           "DEFAULT_TRUNC_VOXELS", "DEFAULT_BBOX_PADDING", "MASK_THRESHOLD"]
