"""Initial surfels for a dataset: visual hull of the masks, bounding sphere, or points."""

from __future__ import annotations

import numpy as np

from ..data.dataset import Dataset
from ..imageio import sample_bilinear
from ..parameters import STARTS
from ..surfels import SurfelSet
from .config import check_init_carve, check_init_shell


def hull_field(dataset: Dataset, *, resolution: int = 96,
               max_views: int = 64) -> tuple[np.ndarray, np.ndarray, float]:
    """The soft visual hull: at each voxel centre, the smallest mask value over the views,
    each view's mask bilinearly interpolated at the centre's projection.

    A mask's pixels hold coverage, so the true silhouette passes where the interpolated
    coverage is 0.5, between pixels: the field's 0.5 level follows it to a fraction of a pixel.
    Carving with a nearest-pixel test instead (a voxel survives a view if its pixel's
    coverage exceeds 0.5) misplaces the silhouette by up to half a pixel in every view, and the
    intersection over all views keeps each view's error inwards. Measured at 64 x 64 (the
    bench's gold knot, 24 views, and chrome dimpled sphere, 32 views): the binary hull's surface
    lay a median 0.011 / 0.014 bounding radii from the true surface, 79% / 68% of it inside, with
    Chamfer 0.0170 / 0.0222; this field's 0.5 level lies 0.0034 / 0.0041 from it (61% / 57%
    inside), Chamfer 0.0068 / 0.0147. What remains on the sphere is its dimples, which no
    silhouette shows.

    Args:
        dataset: views with masks (alpha); views without a mask carve nothing.
        resolution: voxels along each side of the bounding cube (1.1 bounding radii each way).
        max_views: use at most this many views (evenly spaced).

    Returns:
        ``(field [R, R, R] float32 in [0, 1], origin [3], voxel size)``; voxel (i, j, k) is
        centred at ``origin + (i, j, k) + 0.5`` voxels. Parts of the grid no view sees stay 1.
    """
    center, radius = dataset.bounding_sphere()
    half = 1.1 * radius
    origin = center - half
    voxel = 2 * half / resolution
    g = (np.arange(resolution) + 0.5) * voxel
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1) + origin
    field = np.ones(len(pts), np.float32)
    alive = np.arange(len(pts))   # voxels not yet carved to 0 (the only ones a view can change)
    views = dataset.train[:: max(1, len(dataset.train) // max_views)]
    for view in views:
        mask = np.asarray(view.mask(), np.float32)
        if mask.min() >= 1.0:
            continue
        uv, z = view.camera.project(pts[alive])
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < mask.shape[1]) \
            & (uv[:, 1] < mask.shape[0])
        idx = alive[inside]
        field[idx] = np.minimum(field[idx], sample_bilinear(mask, uv[inside]))
        alive = alive[field[alive] > 0]
    return field.reshape(resolution, resolution, resolution), origin, voxel


def hull_mesh(dataset: Dataset, *, resolution: int = 96, level: float = 0.5):
    """The visual hull as a triangle mesh: the ``level`` set of :func:`hull_field` (marching
    cubes, so the surface lies between voxel centres), largest component."""
    import trimesh
    from skimage.measure import marching_cubes

    field, origin, voxel = hull_field(dataset, resolution=resolution)
    if (field > level).sum() < 8:
        raise ValueError("visual hull: the masks carve away everything; check the cameras "
                         "and masks of the dataset, or use --init sphere")
    vol = np.pad(field, 1)   # zero outside the grid: the surface closes
    # The field is high inside: faces towards increasing values (skimage's default) would face
    # in, so ask for the other winding; normals then point out, as the fused meshes' do.
    verts, faces, _, _ = marching_cubes(vol, level=level, gradient_direction="ascent")
    verts = (verts - 1 + 0.5) * voxel + origin
    mesh = trimesh.Trimesh(verts, faces, process=True)
    parts = mesh.split(only_watertight=False)
    return max(parts, key=lambda m: m.area) if len(parts) else mesh


#: Radius of the median that smooths the clay's carved depths, in bounding radii: about 0.3 of
#: a dimple of the bench's chrome sphere, and 16 neighbours at 6000 surfels. Measured on 20k
#: hull points of the bench's scenes (mean distance from the truth, radii, hull -> carved):
#: chrome sphere 0.0103 -> 0.0060 (0.0076 unsmoothed), knot 0.0010 -> 0.0019 (0.0033), torus
#: 0.0018 -> 0.0022 (0.0033).
CARVE_SMOOTH = 0.08


def initial_surfels(dataset: Dataset, *, method: str, count: int, opacity: float,
                    ind_degree: int, seed: int, shell: float = 0.0,
                    carve: float = 0.0, hull_resolution: int = 0) -> SurfelSet:
    """The initial surfel set for ``method`` (``hull``, ``sphere``, ``points``, ``mesh``).

    ``shell`` (``hull`` only) spreads half of the surfels through a shell under the visual
    hull, this thick as a fraction of the bounding radius (the other half stay on it): the hull
    bounds the object from outside, so where it spans a concavity the true surface lies under it,
    and surfels started there can be kept by their opacities instead of having to travel there.

    ``carve`` (``hull`` only) first moves each surfel down to the depth, at most this fraction
    of the bounding radius under the hull, where the clay images agree best
    (:func:`~mi_claygs.train.carve.clay_carve_depths`); the shell, if any, lies under that.

    ``hull_resolution`` (``hull`` only): voxels along the side of the hull's grid; 0: the
    floor's (:func:`mi_claygs.geometry.hull.floor_resolution`, about one mask pixel a voxel, so
    the start is the very hull the run is scored against).

    Raises:
        ValueError: the method needs what the dataset lacks (masks, points, a mesh, clay
            images for ``carve``), or ``shell`` or ``carve`` is out of range or given with
            another method than ``hull``.
    """
    check_init_shell(shell, method)
    check_init_carve(carve, method)
    common = dict(opacities=opacity, ind_degree=ind_degree, **STARTS)
    if method == "hull":
        if all(v.mask().min() >= 1.0 for v in dataset.train[:4]):
            raise ValueError("init 'hull' needs masks, but the dataset's images have none; "
                             "use --init sphere or --init points")
        radius = dataset.bounding_sphere()[1]
        from ..geometry.hull import floor_resolution

        hull = hull_mesh(dataset, resolution=hull_resolution or floor_resolution(dataset))
        offset = None
        if carve > 0:
            from .carve import clay_carve_depths

            def offset(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
                return clay_carve_depths(dataset, hull, points, normals, max_depth=carve * radius,
                                         smooth=CARVE_SMOOTH * radius)
        return SurfelSet.on_mesh(hull, count, seed=seed, inset=shell * radius, offset=offset,
                                 **common)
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
