"""The visual-hull floor: what the masks alone give, scored like a reconstruction.

Every method must beat the visual hull of the dataset's masks -- at their full resolution, even
where the training is downscaled -- in Chamfer and in normals, or the appearance and the clay have
not earned their keep. :func:`floor_meshes` carves it (:func:`hull_mesh`, the one visual hull, also the
surfels' start, on a grid whose voxel is about one pixel of the masks at the object) and smooths a
copy; :func:`mesh_normal_maps` renders a mesh's interpolated normals from cameras, as the test
views' true normals are rendered, for the normal error. :func:`mi_claygs.evaluate.hull_metrics`
scores both into ``metrics.json`` (``hull_*``, ``hull_smooth_*``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Sequence

import numpy as np

from ..data.cameras import Camera
from ..imageio import sample_bilinear

#: The floor's grid: voxels along the bounding cube's side at most (the carving's cost grows
#: with its cube: 10 s at 128, 19 s at 192, 51 s at 256 for 80 views of 256², 2 shared cores).
MAX_RESOLUTION = 192
#: ... and at least.
MIN_RESOLUTION = 64
#: Taubin steps of the smoothed hull (:func:`mi_claygs.geometry.clean.taubin_smooth`). Chosen
#: on development scenes only (docs/protocol.md, "The smoothed hull, mended"): normal MAE /
#: Chamfer of the hull at 0 / 20 / 40 / 80 / 160 steps, D3 bear 3.14 / 2.66 / 2.53 / 2.44 /
#: 2.40 deg (Chamfer 0.00286 -> 0.00282 at 40), D4 bull 7.49 / 7.28 / 7.24 / 7.23 / 7.27, D2m
#: homer 4.86 / 4.50 / 4.40 / 4.36 / 4.40, D5 man 6.24 / 6.07 / 6.10 / 6.17 / 6.29; at 40 the
#: Chamfer is below the raw hull's on all four. (Until 25 December the steps all shrank:
#: trimesh's factor was given Taubin's sign, so the floor was 5 Laplacian steps.)
SMOOTH_ITERATIONS = 40
#: Samples per pixel of the normal renders (the dataset's true normals are averaged alike).
NORMAL_SPP = 4


def mask_hull_values(points: np.ndarray, views: Sequence[Any], *, max_views: int | None = None) -> np.ndarray:
    """The soft visual hull at ``points`` [N, 3]: the smallest mask value over the views (each
    view's mask bilinearly interpolated at the point's projection), 1 where no view with a mask
    sees the point; float32 [N] in [0, 1]. ``max_views``: use at most this many views (evenly
    spaced). Views without a mask (coverage 1 everywhere) carve nothing."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    field = np.ones(len(pts), np.float32)
    alive = np.arange(len(pts))   # points not yet carved to 0 (the only ones a view can change)
    views = list(views)
    if max_views is not None:
        views = views[:: max(1, len(views) // max_views)]
    for view in views:
        if not len(alive):
            break
        mask = np.asarray(view.mask(), np.float32)
        if mask.min() >= 1.0:
            continue
        uv, z = view.camera.project(pts[alive])
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < mask.shape[1]) \
            & (uv[:, 1] < mask.shape[0])
        idx = alive[inside]
        field[idx] = np.minimum(field[idx], sample_bilinear(mask, uv[inside]))
        alive = alive[field[alive] > 0]
    return field


def hull_field(dataset: Any, *, resolution: int = 96,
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
    field = mask_hull_values(pts, dataset.train, max_views=max_views)
    return field.reshape(resolution, resolution, resolution), origin, voxel


#: The last hull :func:`hull_mesh` carved: ``(weak reference to the dataset, resolution, level,
#: mesh)``. A run carves the same hull twice, for the surfels' start and for the floor it is
#: scored against (tens of seconds on 192³); the second time it is copied from here.
_last_hull: tuple[Any, int, float, Any] | None = None


def hull_mesh(dataset: Any, *, resolution: int = 96, level: float = 0.5):
    """The visual hull as a triangle mesh: the ``level`` set of :func:`hull_field` (marching
    cubes, so the surface lies between voxel centres), largest component. A new mesh each
    call; asked again for the same dataset object and grid, it is a copy of the last one."""
    global _last_hull
    import weakref

    if _last_hull is not None:
        ref, res, lev, mesh = _last_hull
        if ref() is dataset and res == resolution and lev == level:
            return mesh.copy()
    mesh = _carve_hull_mesh(dataset, resolution, level)
    _last_hull = (weakref.ref(dataset), resolution, level, mesh.copy())
    return mesh


def _carve_hull_mesh(dataset: Any, resolution: int, level: float):
    """:func:`hull_mesh` itself, uncached."""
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


def mask_footprint(dataset: Any) -> float:
    """The world width of one mask pixel at the object's centre, seen by the finest training
    camera (``inf`` without training views)."""
    center, _ = dataset.bounding_sphere()
    footprint = math.inf
    for view in dataset.train:
        cam = view.camera
        dist = float(np.linalg.norm(np.asarray(center) - cam.center))
        footprint = min(footprint, dist / float(cam.K[0, 0]))
    return footprint


def floor_resolution(dataset: Any) -> int:
    """Voxels along the bounding cube's side (2.2 bounding radii) such that a voxel is about
    one mask pixel wide at the object's centre (:func:`mask_footprint`); clipped to
    [:data:`MIN_RESOLUTION`, :data:`MAX_RESOLUTION`]."""
    _, radius = dataset.bounding_sphere()
    footprint = mask_footprint(dataset)
    if not math.isfinite(footprint) or footprint <= 0:
        return MIN_RESOLUTION
    return int(np.clip(math.ceil(2.2 * radius / footprint), MIN_RESOLUTION, MAX_RESOLUTION))


def carve_volume(volume: Any, views: Sequence[Any], *, footprint: float, level: float = 0.5) -> tuple[Any, float]:
    """A fused TSDF ``volume`` cut back to the visual hull of the views' masks.

    A voxel whose centre the masks put outside the hull (:func:`mask_hull_values` below
    ``level``) takes at least the hull's signed distance there, ``(level - value) * footprint``
    (a silhouette's coverage falls from 1 to 0 across about one pixel, ``footprint`` wide at
    the object): the fused surface cannot stand outside any view's silhouette, where the
    surfels' depth, trained at a lower resolution or behind the object, may put it. Voxels
    inside the hull keep their values, so the hull only ever removes.

    Args:
        volume: a :class:`~mi_claygs.geometry.tsdf.TSDFVolume`.
        views: views with masks (at the resolution the masks have; views without one carve
            nothing).
        footprint: world width of a mask pixel at the object (:func:`mask_footprint`).
        level: the mask coverage at the silhouette.

    Returns:
        ``(carved volume, fraction of the non-empty voxels outside the hull)``; the volume passed
        in is left as it was.
    """
    if not (math.isfinite(footprint) and footprint > 0):
        raise ValueError(f"carve_volume(): footprint={footprint} must be a positive width (mask_footprint())")
    t = volume.tsdf
    ijk = np.argwhere(t < 1.0)   # voxels already empty cannot change
    if not len(ijk):
        return volume, 0.0
    values = mask_hull_values(volume.origin + ijk * volume.voxel_size, views)
    outside = values < level
    i, j, k = ijk[outside].T
    hull = np.clip((level - values[outside]) * footprint / volume.trunc, -1.0, 1.0).astype(t.dtype)
    carved = t.copy()
    carved[i, j, k] = np.maximum(t[i, j, k], hull)
    return replace(volume, tsdf=carved), float(outside.mean())


def smooth_hull(mesh, *, iterations: int = SMOOTH_ITERATIONS):
    """A Taubin-smoothed copy of ``mesh`` (the voxel staircase and the carving's facets
    rounded off, its volume about kept)."""
    from .clean import taubin_smooth

    return taubin_smooth(mesh, iterations)


def floor_meshes(dataset: Any, *, resolution: int | None = None) -> dict[str, Any]:
    """``{"hull": mesh, "hull_smooth": mesh}``: the visual hull of the dataset's training masks
    at their full resolution, and a smoothed copy (:func:`smooth_hull`).

    Args:
        dataset: a :class:`~mi_claygs.data.Dataset` with masks, at the resolution it was loaded
            (a run's ``--res`` downscales only its training views, not the dataset).
        resolution: voxels along the bounding cube's side (default :func:`floor_resolution`).

    Raises:
        ValueError: the dataset has no masks, or they carve everything away.
    """
    if all(v.mask().min() >= 1.0 for v in dataset.train[:4]):
        raise ValueError("visual hull floor: the dataset's images have no masks (alpha); "
                         "nothing to carve (turn the floor off with --no-hull-floor)")
    hull = hull_mesh(dataset, resolution=resolution or floor_resolution(dataset))
    return {"hull": hull, "hull_smooth": smooth_hull(hull)}


def mesh_normal_maps(mesh, cameras: Sequence[Camera], *, spp: int = NORMAL_SPP) -> list[np.ndarray]:
    """World-space normals ``[H, W, 3]`` of ``mesh`` seen from each camera: the mesh's
    area-weighted vertex normals interpolated over its faces (smooth shading), averaged over
    ``spp`` samples per pixel, zero where nothing is hit (needs a JIT variant)."""
    import mitsuba as mi

    from ..data.cameras import NEAR_CLIP
    from ..runtime import check_variant
    from .raycast import check_mesh

    check_variant()
    mesh = check_mesh(mesh, "mesh_normal_maps()")
    v = np.asarray(mesh.vertices, np.float32)
    f = np.asarray(mesh.faces, np.uint32)
    shape = mi.Mesh("floor", len(v), len(f), has_vertex_normals=True, has_vertex_texcoords=False)
    params = mi.traverse(shape)
    params["vertex_positions"] = mi.Float(v.ravel())
    params["faces"] = mi.UInt32(f.ravel())
    params["vertex_normals"] = mi.Float(np.asarray(mesh.vertex_normals, np.float32).ravel())
    params.update()
    scene = mi.load_dict({"type": "scene", "mesh": shape,
                          "integrator": {"type": "aov", "aovs": "nn:sh_normal"}})
    out = []
    for cam in cameras:
        img = np.array(mi.render(scene, sensor=cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP),
                                 spp=spp))[..., :3]
        out.append(img.astype(np.float32))
    return out
