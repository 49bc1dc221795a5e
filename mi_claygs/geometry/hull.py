"""The visual-hull floor: what the masks alone give, scored like a reconstruction.

Every method must beat the visual hull of the dataset's masks -- at their full resolution, even
where the training is downscaled -- in Chamfer and in normals, or the appearance and the clay have
not earned their keep. :func:`floor_meshes` carves it (:func:`mi_claygs.train.init.hull_mesh`, the
one visual hull, on a grid whose voxel is about one pixel of the masks at the object) and smooths a
copy; :func:`mesh_normal_maps` renders a mesh's interpolated normals from cameras, as the test
views' true normals are rendered, for the normal error. :func:`mi_claygs.evaluate.hull_metrics`
scores both into ``metrics.json`` (``hull_*``, ``hull_smooth_*``).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from ..data.cameras import Camera

#: The floor's grid: voxels along the bounding cube's side at most (the carving's cost grows
#: with its cube: 10 s at 128, 19 s at 192, 51 s at 256 for 80 views of 256², 2 shared cores).
MAX_RESOLUTION = 192
#: ... and at least.
MIN_RESOLUTION = 64
#: Taubin smoothing of the smoothed hull: iterations and its two factors (lambda > 0 smooths,
#: mu < -lambda inflates back, so the hull does not shrink as under plain Laplacian smoothing).
#: Chosen on development scenes only (docs/protocol.md): normal MAE of the hull, 0 / 5 / 10 / 20
#: iterations: default scene (128², 8 test views) 6.42 / 6.01 / 6.03 / 6.27 deg, gold camel
#: (256², city, 80 views) 9.16 / 8.28 / 8.77 / 9.80 deg; the Chamfer grows with each (0.0127 /
#: 0.0134 / 0.0141 / 0.0155 and 0.0053 / 0.0062 / 0.0069 / 0.0082): the smoothed hull is the
#: floor for the normals, the raw one for the Chamfer.
SMOOTH_ITERATIONS = 5
SMOOTH_LAMBDA = 0.5
SMOOTH_MU = -0.53
#: Samples per pixel of the normal renders (the dataset's true normals are averaged alike).
NORMAL_SPP = 4


def floor_resolution(dataset: Any) -> int:
    """Voxels along the bounding cube's side (2.2 bounding radii) such that a voxel is about
    one mask pixel wide at the object's centre, seen by the finest training camera; clipped to
    [:data:`MIN_RESOLUTION`, :data:`MAX_RESOLUTION`]."""
    center, radius = dataset.bounding_sphere()
    footprint = math.inf
    for view in dataset.train:
        cam = view.camera
        dist = float(np.linalg.norm(np.asarray(center) - cam.center))
        footprint = min(footprint, dist / float(cam.K[0, 0]))
    if not math.isfinite(footprint) or footprint <= 0:
        return MIN_RESOLUTION
    return int(np.clip(math.ceil(2.2 * radius / footprint), MIN_RESOLUTION, MAX_RESOLUTION))


def smooth_hull(mesh, *, iterations: int = SMOOTH_ITERATIONS):
    """A Taubin-smoothed copy of ``mesh`` (the voxel staircase and the carving's facets
    rounded off, its volume about kept)."""
    import trimesh

    out = mesh.copy()
    trimesh.smoothing.filter_taubin(out, lamb=SMOOTH_LAMBDA, nu=SMOOTH_MU, iterations=iterations)
    return out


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
    from ..train.init import hull_mesh   # the one visual hull (the surfels' start)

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
