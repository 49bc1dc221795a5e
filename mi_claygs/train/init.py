"""Initial surfels for a dataset: visual hull of the masks, bounding sphere, or points."""

from __future__ import annotations

import numpy as np

from ..data.dataset import Dataset
from ..geometry.hull import floor_resolution, hull_field, hull_mesh   # noqa: F401 (the one visual hull)
from ..parameters import STARTS
from ..surfels import SurfelSet
from .config import check_init_carve, check_init_shell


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
