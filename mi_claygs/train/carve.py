"""Carving the visual hull with the clay images: where does the surface under each hull point lie?

The visual hull bounds the object from outside and spans every concavity at the height of its
rim; the masks cannot say how deep a concavity goes (every point of a visual hull lies on some
view's silhouette cone). The clay images can: they show the object as Lambertian clay, whose
radiance does not depend on the view, so the views that see a point of the true surface agree
on its clay colour, while a point of the hull floating over a concavity projects onto different
parts of it in different views. The reflective photographs cannot serve here, their colour
moves with the view.

:func:`clay_carve_depths` searches, for each point on the hull, along its inward normal for the
depth at which the views that see the hull point agree best on the clay colour (classic
photo-consistency, Seitz and Dyer's voxel colouring on the clay), and keeps the hull where no
depth agrees clearly better than the hull itself. Measured on the bench's three scenes (64²,
32 views; :mod:`bench.bench_concavity` bands): see ``docs/experiments/optimiser.md`` (stop of 22 December).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..data.dataset import Dataset
from ..imageio import sample_bilinear


class CarveError(ValueError):
    """The dataset cannot be carved (no clay images, no masks)."""


def clay_carve_depths(dataset: Dataset, hull: Any, points: np.ndarray, normals: np.ndarray, *,
                      max_depth: float, steps: int = 25, min_views: int = 4,
                      min_gain: float = 2.0, min_cos: float = 0.15, smooth: float = 0.0,
                      max_views: int = 64) -> np.ndarray:
    """How far under each of ``points`` (on the visual hull) the clay says the surface lies.

    For each point, the training views that see it (a ray from the camera reaches it on the
    ``hull``, at less than ``acos(min_cos)`` from its normal) each give a clay colour at the
    projection of every candidate depth ``d`` in ``linspace(0, max_depth, steps)`` along the
    inward normal (bilinearly, where the projection lies inside the view's mask). The depth
    whose colours vary least over the views wins, if its variance is at least ``min_gain``
    times below the hull's own (``d = 0``) and at least ``min_views`` views gave colours at both;
    else the point stays on the hull (depth 0). With ``smooth`` > 0 each point then takes the
    median depth of the points within that distance: a concavity is a region, while the clay's
    noise and the hull's own facets carve single points (on the bench's tight hulls, the knot
    and the torus, a third to a half of the stray depths go).

    Args:
        dataset: views with clay images and masks.
        hull: the visual hull (``trimesh.Trimesh``, faces wound outwards), for visibility.
        points: ``[N, 3]`` points on the hull.
        normals: ``[N, 3]`` their outward normals (need not be unit).
        max_depth: deepest candidate (the scene's units).
        steps: candidates from 0 to ``max_depth``.
        min_views: views that must agree.
        min_gain: how much better than the hull the best depth must agree.
        min_cos: grazing limit of the views that count.
        smooth: radius of the median over neighbouring points (the scene's units); 0: none.
        max_views: use at most this many training views (evenly spaced).

    Returns:
        ``[N]`` depths (float64, 0 where the hull stays).

    Raises:
        CarveError: the dataset has no clay images, or its views no masks.
        ValueError: an argument out of range.
    """
    import mitsuba as mi

    from ..geometry.raycast import mitsuba_mesh
    from ..rotations import unit_rows

    if not dataset.has_clay:
        raise CarveError("carving the hull needs clay images; attach them (--clay rendered | "
                         "folder:PATH | an adapter) or set init_carve=0")
    if not max_depth > 0 or steps < 2 or min_views < 2 or not min_gain >= 1:
        raise ValueError(f"clay_carve_depths(): need max_depth > 0, steps >= 2, min_views >= 2, "
                         f"min_gain >= 1 (got {max_depth}, {steps}, {min_views}, {min_gain})")
    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = unit_rows(np.asarray(normals, np.float64).reshape(-1, 3))
    views = dataset.train[:: max(1, len(dataset.train) // max_views)]
    if all(float(v.mask().min()) >= 1.0 for v in views[:4]):
        raise CarveError("carving the hull needs masks (the clay is compared inside them); the "
                         "dataset's images have none")
    depths = np.linspace(0.0, max_depth, steps)
    n = len(points)
    # Running sums over the views per (candidate, point): count, colour sum, squared sum.
    count = np.zeros((steps, n))
    total = np.zeros((steps, n, 3))
    square = np.zeros((steps, n))
    scene = mi.load_dict({"type": "scene", "hull": mitsuba_mesh(hull, "carve_hull")})
    for view in views:
        cam = view.camera
        to_point = points - cam.center
        dist = np.linalg.norm(to_point, axis=1)
        direction = to_point / np.maximum(dist, 1e-12)[:, None]
        facing = -(direction * normals).sum(1) > min_cos
        d32 = direction.astype(np.float32)
        ray = mi.Ray3f(mi.Point3f(*[float(x) for x in cam.center]),
                       mi.Vector3f(*[mi.Float(np.ascontiguousarray(d32[:, k])) for k in range(3)]))
        t = np.asarray(scene.ray_intersect(ray).t, np.float64)
        # Seen: the first hit along the ray is the point itself (a hair's tolerance for the
        # float32 traversal and the hull's own facets).
        seen = facing & (np.abs(t - dist) < 1e-3 * (1.0 + dist))
        if not seen.any():
            continue
        # Clay and mask side by side: one bilinear lookup per candidate gives both.
        clay_mask = np.concatenate([np.asarray(view.clay(linear=True), np.float32)[..., :3],
                                    np.asarray(view.mask(), np.float32)[..., None]], axis=2)
        h, w = clay_mask.shape[:2]
        idx = np.nonzero(seen)[0]
        for k, d in enumerate(depths):
            uv, z = cam.project(points[idx] - d * normals[idx])
            ok = (z > 0) & (uv[:, 0] >= 0.5) & (uv[:, 1] >= 0.5) & (uv[:, 0] <= w - 0.5) \
                & (uv[:, 1] <= h - 0.5)
            sample = sample_bilinear(clay_mask, uv[ok])
            inside = sample[:, 3] > 0.99
            ok[ok] = inside
            j = idx[ok]
            c = sample[inside, :3].astype(np.float64)
            count[k, j] += 1
            total[k, j] += c
            square[k, j] += (c * c).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = square / count - (total * total).sum(2) / (count * count)
    var = np.where(count >= min_views, np.maximum(var, 0.0), np.inf)
    best = np.argmin(var, axis=0)
    best_var = var[best, np.arange(n)]
    carve = np.isfinite(var[0]) & (best_var * min_gain <= var[0]) & (best > 0)
    out = np.where(carve, depths[best], 0.0)
    if smooth > 0 and n > 1:
        from scipy.spatial import cKDTree

        near = cKDTree(points).query_ball_point(points, smooth)
        out = np.array([np.median(out[i]) for i in near])
    return out
