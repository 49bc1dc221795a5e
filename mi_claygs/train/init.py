"""Initial surfels for a dataset: visual hull of the masks, bounding sphere, or points."""

from __future__ import annotations

import numpy as np

from ..data.dataset import Dataset
from ..surfels import SurfelSet


def visual_hull(dataset: Dataset, *, resolution: int = 96, threshold: float = 0.5,
                max_views: int = 64) -> tuple[np.ndarray, np.ndarray, float]:
    """Carves a voxel grid with the training masks.

    Args:
        dataset: views with masks (alpha); views without a mask carve nothing.
        resolution: voxels along each side of the bounding cube.
        threshold: mask value above which a pixel is foreground.
        max_views: use at most this many views (evenly spaced).

    Returns:
        ``(occupancy [R, R, R] bool, origin [3], voxel size)``.
    """
    center, radius = dataset.bounding_sphere()
    half = 1.1 * radius
    origin = center - half
    voxel = 2 * half / resolution
    g = (np.arange(resolution) + 0.5) * voxel
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1) + origin
    occ = np.ones(len(pts), bool)
    views = dataset.train[:: max(1, len(dataset.train) // max_views)]
    for view in views:
        mask = view.mask()
        if mask.min() >= 1.0:
            continue
        uv, z = view.camera.project(pts)
        i = np.floor(uv[:, 0]).astype(np.int64)
        j = np.floor(uv[:, 1]).astype(np.int64)
        inside = (z > 0) & (i >= 0) & (j >= 0) & (i < mask.shape[1]) & (j < mask.shape[0])
        fg = np.zeros(len(pts), bool)
        fg[inside] = mask[j[inside], i[inside]] > threshold
        occ &= fg | ~inside
    return occ.reshape(resolution, resolution, resolution), origin, voxel


def hull_mesh(dataset: Dataset, *, resolution: int = 96):
    """The visual hull as a triangle mesh (marching cubes, largest component)."""
    import trimesh
    from skimage.measure import marching_cubes

    occ, origin, voxel = visual_hull(dataset, resolution=resolution)
    if occ.sum() < 8:
        raise ValueError("visual hull: the masks carve away everything; check the cameras "
                         "and masks of the dataset, or use --init sphere")
    vol = np.pad(occ.astype(np.float32), 1)
    verts, faces, _, _ = marching_cubes(vol, level=0.5)
    verts = (verts - 1 + 0.5) * voxel + origin
    mesh = trimesh.Trimesh(verts, faces, process=True)
    parts = mesh.split(only_watertight=False)
    return max(parts, key=lambda m: m.area) if len(parts) else mesh


def initial_surfels(dataset: Dataset, *, method: str, count: int, opacity: float,
                    ind_degree: int, seed: int) -> SurfelSet:
    """The initial surfel set for ``method`` (``hull``, ``sphere``, ``points``, ``mesh``).

    Raises:
        ValueError: the method needs what the dataset lacks (masks, points, a mesh).
    """
    common = dict(opacities=opacity, ind_degree=ind_degree, albedo=0.5, metallic=0.5,
                  roughness=0.4, clay=0.8)
    if method == "hull":
        if all(v.mask().min() >= 1.0 for v in dataset.train[:4]):
            raise ValueError("init 'hull' needs masks, but the dataset's images have none; "
                             "use --init sphere or --init points")
        return SurfelSet.on_mesh(hull_mesh(dataset), count, seed=seed, **common)
    if method == "sphere":
        center, radius = dataset.bounding_sphere()
        return SurfelSet.in_sphere(count, radius=radius, center=center, seed=seed, **common)
    if method == "points":
        if dataset.points is None or len(dataset.points) < 4:
            raise ValueError("init 'points' needs sparse points (a COLMAP dataset); use --init hull")
        rng = np.random.default_rng(seed)
        pts = dataset.points
        cols = dataset.point_colors
        if len(pts) > count:
            pick = rng.choice(len(pts), count, replace=False)
            pts, cols = pts[pick], None if cols is None else cols[pick]
        return SurfelSet.from_points(pts, colors=cols, seed=seed, **common)
    if method == "mesh":
        if dataset.mesh_path is None:
            raise ValueError("init 'mesh' needs a ground-truth mesh in the dataset; use --init hull")
        return SurfelSet.on_mesh(dataset.mesh_path, count, seed=seed, **common)
    raise ValueError(f"unknown init {method!r}; use hull, sphere, points or mesh")
