"""Evaluation metrics: PSNR, SSIM, normal angular error, Chamfer distances (numpy).

Image metrics take ``float`` arrays ``[H, W, C]`` in [0, ``data_range``].
:func:`ssim` wraps scikit-image (the reference implementation evaluation
scripts quote); training uses the differentiable Dr.Jit SSIM of
:mod:`mi_claygs.train.losses`, which matches it on the image interior to float32
round-off (the two differ only in border handling, see there).

Chamfer distances follow two protocols:

* :func:`chamfer_nero` -- NeRO's GlossySynthetic ``eval_synthetic_shape.py``:
  both meshes are ray-cast into the *test* cameras (pixel centres), the visible
  surface points are voxel-downsampled at 0.01 (Open3D ``voxel_down_sample``:
  the centroid of each occupied voxel) and CD = (mean d(gt -> pred) + mean
  d(pred -> gt)) / 2. NeRO rasterises with nvdiffrast; we ray-trace with Mitsuba
  (same pixel-centre samples, so only sub-pixel edge coverage differs).
* :func:`chamfer_dtu` -- the DTU protocol in the shape of the official Python port
  (``DTUeval-python``) after 2DGS's mask culling; see its docstring for what is
  simplified.

Ray casting needs a JIT Mitsuba variant (``mi.set_variant('llvm_ad_rgb')``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .data.cameras import Camera
from .geometry.raycast import check_mesh, raycast_points

#: NeRO's voxel size for downsampling evaluation points (unit-scale objects).
NERO_VOXEL = 0.01
#: DTUeval-python: surface sampling / downsampling density and outlier distance (mm).
DTU_DENSITY_MM = 0.2
DTU_MAX_DIST_MM = 20.0
#: 2DGS/UNISURF mask culling: masks are dilated by a disk of this radius (pixels, at
#: DTU's 1600x1200); scaled with the image width for other resolutions.
DTU_MASK_DILATION_PX = 24
DTU_MASK_DILATION_WIDTH = 1600


# --------------------------------------------------------------------------
#  Images
# --------------------------------------------------------------------------

def _pair(img: np.ndarray, ref: np.ndarray, fn: str) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(img, dtype=np.float64)
    b = np.asarray(ref, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"{fn}(): img has shape {a.shape} but ref has {b.shape}; compare "
                         f"images of the same size and channel count")
    if a.ndim == 2:
        a, b = a[..., None], b[..., None]
    if a.ndim != 3:
        raise ValueError(f"{fn}(): expected images [H, W, C] or [H, W], got shape {a.shape}")
    return a, b


def _mask2d(mask: np.ndarray | None, shape: tuple[int, ...], fn: str) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.ndim == 3 and m.shape[2] == 1:
        m = m[..., 0]
    if m.shape != tuple(shape[:2]):
        raise ValueError(f"{fn}(): mask has shape {np.asarray(mask).shape}; expected "
                         f"{tuple(shape[:2])} to match the image")
    m = m.astype(bool) if m.dtype == bool else m > 0.5
    if not m.any():
        raise ValueError(f"{fn}(): the mask selects no pixel; pass mask=None or a mask "
                         f"with foreground (> 0.5) pixels")
    return m


def psnr(img: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None, *,
         data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB, ``10 log10(R^2 / MSE)``.

    Args:
        img: ``[H, W, C]`` (or ``[H, W]``).
        ref: same shape.
        mask: optional ``[H, W]`` (bool or > 0.5): the MSE is over these pixels.
        data_range: peak value R (1 for images in [0, 1]).

    Returns:
        PSNR in dB (``inf`` for identical images).
    """
    a, b = _pair(img, ref, "psnr")
    m = _mask2d(mask, a.shape, "psnr")
    err = (a - b) ** 2
    mse = float(err.mean() if m is None else err[m].mean())
    return float("inf") if mse == 0 else float(10.0 * np.log10(data_range ** 2 / mse))


def ssim(img: np.ndarray, ref: np.ndarray, *, data_range: float = 1.0) -> float:
    """Mean SSIM, scikit-image's ``structural_similarity`` with the standard settings.

    Gaussian window (sigma 1.5, 11 taps), population covariances, averaged over
    channels and the image interior (scikit-image drops 5 pixels at each border).

    Args:
        img: ``[H, W, C]`` or ``[H, W]``, at least 11 x 11.
        ref: same shape.
        data_range: dynamic range (1 for [0, 1]).
    """
    from skimage.metrics import structural_similarity

    a, b = _pair(img, ref, "ssim")
    if min(a.shape[:2]) < 11:
        raise ValueError(f"ssim(): images of {a.shape[1]}x{a.shape[0]} are smaller than the "
                         f"11x11 Gaussian window; evaluate at a higher resolution")
    return float(structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
                                       use_sample_covariance=False, data_range=data_range,
                                       channel_axis=-1))


def normal_angles_deg(n_pred: np.ndarray, n_gt: np.ndarray) -> np.ndarray:
    """Per-pixel angle in degrees between two normal maps of the same shape (``[..., 3]``),
    each normalised first; NaN where either has (near) zero length."""
    p = np.asarray(n_pred, dtype=np.float64)
    g = np.asarray(n_gt, dtype=np.float64)
    if p.shape != g.shape or p.shape[-1] != 3:
        raise ValueError(f"normal maps of {p.shape} and {g.shape}: both must be [..., 3] of the "
                         f"same shape (the prediction's and the truth's of one view)")
    lp, lg = np.linalg.norm(p, axis=-1), np.linalg.norm(g, axis=-1)
    valid = (lp > 1e-6) & (lg > 1e-6)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(p * g, axis=-1) / (lp * lg)
    return np.where(valid, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), np.nan)


def normal_mae_deg(n_pred: np.ndarray, n_gt: np.ndarray, mask: np.ndarray | None) -> float:
    """Mean angular error in degrees between normal maps.

    Both maps are normalised per pixel first; pixels where either has (near) zero
    length are skipped (:func:`normal_angles_deg`).

    Args:
        n_pred: ``[H, W, 3]`` (or ``[N, 3]``) predicted normals.
        n_gt: same shape, ground-truth normals.
        mask: ``[H, W]`` (or ``[N]``) pixels to average over, or ``None`` for all.
    """
    a = normal_angles_deg(n_pred, n_gt).reshape(-1)
    valid = ~np.isnan(a)
    if mask is not None:
        m = np.asarray(mask).reshape(-1)
        if m.shape[0] != a.shape[0]:
            raise ValueError(f"normal_mae_deg(): mask has {m.shape[0]} entries for "
                             f"{a.shape[0]} normals; pass the [H, W] mask of the same view")
        valid &= m.astype(bool) if m.dtype == bool else m > 0.5
    if not valid.any():
        raise ValueError("normal_mae_deg(): no pixel has both normals defined inside the mask")
    return float(a[valid].mean())


# --------------------------------------------------------------------------
#  Point sets
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class ChamferResult:
    """One Chamfer evaluation.

    Attributes:
        accuracy: mean distance from predicted points to the ground truth.
        completeness: mean distance from ground-truth points to the prediction.
        n_pred: number of predicted points used.
        n_gt: number of ground-truth points used.
    """

    accuracy: float
    completeness: float
    n_pred: int
    n_gt: int

    @property
    def chamfer(self) -> float:
        """``(accuracy + completeness) / 2``."""
        return 0.5 * (self.accuracy + self.completeness)

    def __float__(self) -> float:
        return self.chamfer


def _points(p: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{what}: expected points [N, 3], got shape {a.shape}")
    if len(a) == 0:
        raise ValueError(f"{what}: the point set is empty (an empty mesh, a mesh no camera "
                         f"sees, or everything culled); check the mesh frame and cameras")
    return a


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """The centroid of the points in each occupied voxel (Open3D's ``voxel_down_sample``).

    Args:
        points: ``[N, 3]``.
        voxel: voxel edge length.

    Returns:
        ``[M, 3]`` with ``M <=`` N, in the order of the sorted voxel keys.
    """
    p = _points(points, "voxel_downsample()")
    if not voxel > 0:
        raise ValueError(f"voxel_downsample(): voxel={voxel} must be > 0")
    ijk = np.floor((p - p.min(0)) / voxel).astype(np.int64)
    dims = ijk.max(0) + 1
    if float(np.prod(dims.astype(np.float64))) < 2.0 ** 62:
        keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]  # one int64 per voxel
        _, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
    else:  # a huge extent in voxels: fall back to row-wise unique
        _, inv, counts = np.unique(ijk, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.stack([np.bincount(inv, weights=p[:, a], minlength=len(counts)) for a in range(3)],
                   1)
    return out / counts[:, None]


def nearest_distances(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Distance from every point of ``src`` ``[N, 3]`` to its nearest point of ``dst``."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(_points(dst, "nearest_distances(dst)")).query(
        _points(src, "nearest_distances(src)"), k=1, workers=-1)
    return d


def chamfer(points_pred: np.ndarray, points_gt: np.ndarray, *,
            max_dist: float | None = None) -> ChamferResult:
    """Symmetric Chamfer distance: the mean of the two one-sided mean NN distances.

    Args:
        points_pred: ``[N, 3]`` predicted points.
        points_gt: ``[M, 3]`` reference points.
        max_dist: if given, distances ``>= max_dist`` are left out of each mean
            (outlier exclusion as DTUeval-python does, *not* clamping).

    Returns:
        :class:`ChamferResult` (``float(result)`` is the Chamfer distance).
    """
    d_pg = nearest_distances(points_pred, points_gt)
    d_gp = nearest_distances(points_gt, points_pred)
    if max_dist is not None:
        d_pg, d_gp = d_pg[d_pg < max_dist], d_gp[d_gp < max_dist]
        if len(d_pg) == 0 or len(d_gp) == 0:
            raise ValueError(f"chamfer(): every distance is >= max_dist={max_dist}; the two "
                             f"point sets are not in the same frame or units")
    return ChamferResult(float(d_pg.mean()), float(d_gp.mean()), len(points_pred),
                         len(points_gt))


# --------------------------------------------------------------------------
#  Meshes: surface sampling (ray casting: mi_claygs.geometry.raycast)
# --------------------------------------------------------------------------

def sample_surface(mesh, density: float, *, seed: int = 0) -> np.ndarray:
    """Points on ``mesh``, two random samples per ``density^2`` of area, voxel-downsampled.

    Args:
        mesh: ``trimesh.Trimesh``.
        density: target spacing (DTUeval-python: 0.2 mm).
        seed: random seed (deterministic evaluation).

    Returns:
        ``[N, 3]``.
    """
    import trimesh

    mesh = check_mesh(mesh, "sample_surface()")
    n = int(np.clip(2.0 * mesh.area / density ** 2, 1000, 20_000_000))
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return voxel_downsample(pts, density)


# --------------------------------------------------------------------------
#  Protocols
# --------------------------------------------------------------------------

def nero_points(mesh, cameras: Sequence[Camera], *, voxel: float = NERO_VOXEL) -> np.ndarray:
    """NeRO's evaluation points of a mesh: visible from ``cameras``, voxel-downsampled."""
    pts = np.concatenate(raycast_points(mesh, cameras))
    if len(pts) == 0:
        raise ValueError("nero_points(): no camera sees the mesh; check that the mesh and the "
                         "cameras share a frame (and the mesh scale)")
    return voxel_downsample(pts, voxel)


def chamfer_nero(pred_mesh, gt_mesh, cameras: Sequence[Camera], *,
                 voxel: float = NERO_VOXEL) -> ChamferResult:
    """Chamfer distance of NeRO's GlossySynthetic protocol (see the module docstring).

    Args:
        pred_mesh: ``trimesh.Trimesh`` in the dataset frame.
        gt_mesh: ``trimesh.Trimesh`` (ray-cast like the prediction), or ground-truth
            evaluation points ``[N, 3]`` used as given (NeRO's ``eval_pts.ply`` are
            already visible and downsampled).
        cameras: the test cameras.
        voxel: downsampling voxel (0.01 for unit-scale objects).

    Returns:
        :class:`ChamferResult`.
    """
    if not cameras:
        raise ValueError("chamfer_nero(): no cameras; pass the test views' cameras")
    pred = nero_points(pred_mesh, cameras, voxel=voxel)
    if isinstance(gt_mesh, np.ndarray):
        gt = _points(gt_mesh, "chamfer_nero(gt points)")
    else:
        gt = nero_points(gt_mesh, cameras, voxel=voxel)
    return chamfer(pred, gt)


def mask_cull_fn(masks: Sequence[np.ndarray], cameras: Sequence[Camera], *,
                 dilation_px: float | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """2DGS / UNISURF mask culling as a function ``points [N, 3] -> keep [N]``.

    A point is kept unless it projects, in front of some camera and inside its
    image, onto a pixel outside that view's (dilated) mask.

    Args:
        masks: per view ``[H, W]`` object mask (> 0.5 = object).
        cameras: per view cameras (the frame the points are given in).
        dilation_px: disk radius of the mask dilation; default 24 px at 1600 px width,
            scaled with the image width, at least 1 px (a point on the silhouette can
            fall between pixel centres of its own mask).
    """
    from scipy.ndimage import binary_dilation

    if len(masks) != len(cameras) or not cameras:
        raise ValueError(f"mask_cull_fn(): {len(masks)} masks for {len(cameras)} cameras; "
                         f"pass one mask per camera (at least one)")
    dilated = []
    for i, (m, cam) in enumerate(zip(masks, cameras)):
        m = np.asarray(m)
        m = m[..., 0] if m.ndim == 3 else m
        if m.shape != (cam.height, cam.width):
            raise ValueError(f"mask_cull_fn(): mask {i} is {m.shape}, camera {i} is "
                             f"{cam.height}x{cam.width}")
        r = dilation_px if dilation_px is not None else \
            max(1.0, DTU_MASK_DILATION_PX * cam.width / DTU_MASK_DILATION_WIDTH)
        r = int(round(r))
        mb = m > 0.5
        if r >= 1:
            y, x = np.mgrid[-r:r + 1, -r:r + 1]
            mb = binary_dilation(mb, structure=x * x + y * y <= r * r)
        dilated.append(mb)

    def keep(points: np.ndarray) -> np.ndarray:
        p = _points(points, "mask culling")
        ok = np.ones(len(p), bool)
        for m, cam in zip(dilated, cameras):
            # Camera.project, column by column (numpy's [N, 3] @ [3, 3] is slow here).
            w2c = cam.w2c
            x, y, z = (p[:, 0] * w2c[a, 0] + p[:, 1] * w2c[a, 1] + p[:, 2] * w2c[a, 2] +
                       w2c[a, 3] for a in range(3))
            zs = np.where(z > 0, z, 1.0)
            u = x / zs * cam.K[0, 0] + cam.K[0, 2]
            v = y / zs * cam.K[1, 1] + cam.K[1, 2]
            inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
            ui = np.clip(u[inside].astype(np.int64), 0, cam.width - 1)
            vi = np.clip(v[inside].astype(np.int64), 0, cam.height - 1)
            bad = np.zeros(len(p), bool)
            bad[np.nonzero(inside)[0]] = ~m[vi, ui]
            ok &= ~bad
        return ok

    return keep


def chamfer_dtu(pred_mesh, gt_points: np.ndarray, *,
                masks: Sequence[np.ndarray] | None = None,
                cameras: Sequence[Camera] | None = None,
                mask_fn: Callable[[np.ndarray], np.ndarray] | None = None,
                world_from_data: np.ndarray | None = None,
                density: float = DTU_DENSITY_MM, max_dist: float = DTU_MAX_DIST_MM,
                cull_gt: bool = True, seed: int = 0) -> ChamferResult:
    """DTU-protocol Chamfer distance (accuracy, completeness, overall), in GT units.

    Steps: cull the predicted mesh's surface samples with the masks (2DGS's
    ``cull_scan``: dilated masks, a point goes if any view sees it outside its
    mask), map them with ``world_from_data`` into the frame of ``gt_points`` (DTU:
    ``scale_mat``, millimetres), voxel-downsample both sets at ``density`` and
    average the nearest-neighbour distances below ``max_dist`` each way.

    Simplifications vs the official MATLAB script / DTUeval-python:

    * no ``ObsMask`` volume and no ground plane (they are not in the IDR/NeuS
      data): the predicted points are culled by the image masks instead of the
      observation volume, and the GT points (when ``cull_gt``) by the same masks
      instead of the plane;
    * distances ``>= max_dist`` (20 mm) are *excluded* from the means, as
      DTUeval-python does (the MATLAB script does the same with its outlier
      threshold); nothing is clamped;
    * downsampling keeps voxel centroids (Open3D style) rather than the port's
      greedy radius-neighbour thinning.

    Args:
        pred_mesh: ``trimesh.Trimesh`` in the dataset (data) frame.
        gt_points: ``[N, 3]`` ground-truth points in the evaluation frame
            (``stl<scan>_total.ply``).
        masks: per view object masks (with ``cameras``) for culling, or
        cameras: per view cameras in the data frame.
        mask_fn: instead of masks: ``points [N, 3] (data frame) -> keep [N]``.
        world_from_data: ``[4, 4]`` data -> evaluation frame (``Dataset.world_from_data``);
            identity if ``None``.
        density: sampling / downsampling spacing in evaluation units (0.2 mm).
        max_dist: outlier distance in evaluation units (20 mm).
        cull_gt: also cull the GT points with the masks.
        seed: surface-sampling seed.

    Returns:
        :class:`ChamferResult` in evaluation units.
    """
    if mask_fn is None:
        if masks is None or cameras is None:
            raise ValueError("chamfer_dtu(): pass masks= and cameras= (2DGS-style culling) "
                             "or mask_fn=")
        mask_fn = mask_cull_fn(masks, cameras)
    m = np.eye(4) if world_from_data is None else np.asarray(world_from_data, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"chamfer_dtu(): world_from_data has shape {m.shape}; expected 4x4")
    scale = float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))
    if not scale > 0:
        raise ValueError("chamfer_dtu(): world_from_data is singular")
    gt = _points(gt_points, "chamfer_dtu(gt_points)")
    # Sample in the data frame at the density the evaluation frame asks for.
    pred = sample_surface(pred_mesh, density / scale, seed=seed)
    pred = pred[mask_fn(pred)]
    if len(pred) == 0:
        raise ValueError("chamfer_dtu(): the masks cull every predicted point; check that the "
                         "mesh is in the dataset frame of the cameras")
    pred = pred @ m[:3, :3].T + m[:3, 3]
    if cull_gt:
        inv = np.linalg.inv(m)
        gt = gt[mask_fn(gt @ inv[:3, :3].T + inv[:3, 3])]
    gt = voxel_downsample(gt, density)
    pred = voxel_downsample(pred, density)
    return chamfer(pred, gt, max_dist=max_dist)


__all__ = ["psnr", "ssim", "normal_angles_deg", "normal_mae_deg", "ChamferResult", "chamfer", "chamfer_nero",
           "chamfer_dtu", "voxel_downsample", "nearest_distances",
           "nero_points", "mask_cull_fn", "sample_surface",
           "NERO_VOXEL", "DTU_DENSITY_MM", "DTU_MAX_DIST_MM"]
