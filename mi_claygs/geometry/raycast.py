"""Meshes in Mitsuba: a trimesh as a Mitsuba ``Mesh``, and first-hit points through every pixel
of a set of cameras (needs a JIT variant)."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..data.cameras import Camera


def check_mesh(mesh, what: str):
    """``mesh`` if it is a ``trimesh.Trimesh`` with faces; else a TypeError or ValueError naming ``what``."""
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"{what}: expected a trimesh.Trimesh, got {type(mesh).__name__}; load "
                        f"files with trimesh.load(path, force='mesh')")
    if len(mesh.faces) == 0:
        raise ValueError(f"{what}: the mesh has no faces")
    return mesh


def mitsuba_mesh(mesh, name: str = "mesh"):
    """A Mitsuba ``Mesh`` with ``mesh``'s vertices and faces (needs a JIT variant)."""
    import mitsuba as mi

    from ..runtime import check_variant

    check_variant()
    mesh = check_mesh(mesh, "mitsuba_mesh()")
    v = np.asarray(mesh.vertices, dtype=np.float32)
    f = np.asarray(mesh.faces, dtype=np.uint32)
    out = mi.Mesh(name, len(v), len(f), has_vertex_normals=False, has_vertex_texcoords=False)
    params = mi.traverse(out)
    params["vertex_positions"] = mi.Float(v.ravel())
    params["faces"] = mi.UInt32(f.ravel())
    params.update()
    return out


def as_mitsuba_mesh(mesh: Any, what: str, *, name: str = "mesh") -> Any:
    """``mesh`` as a Mitsuba ``Mesh``: a Mitsuba mesh as it is, a ``trimesh.Trimesh`` converted,
    a file (any format trimesh reads; resolved by Mitsuba's file resolver) loaded.

    Raises:
        FileNotFoundError / TypeError / ValueError: naming ``what`` (e.g. ``"claygs:
            visibility_mesh"``) and what it must be.
    """
    import os

    import mitsuba as mi
    import trimesh

    if isinstance(mesh, mi.Mesh):
        return mesh
    if isinstance(mesh, (str, bytes)) or hasattr(mesh, "__fspath__"):
        path = str(mi.file_resolver().resolve(os.fspath(mesh)))
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{what} {str(mesh)!r} does not exist")
        mesh = trimesh.load(path, force="mesh")
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"{what} must be a Mitsuba mesh, a trimesh.Trimesh or a mesh file, not "
                        f"{type(mesh).__name__}")
    return mitsuba_mesh(mesh, name)


def raycast_points(mesh, cameras: Sequence[Camera]) -> list[np.ndarray]:
    """First-hit surface points of ``mesh`` through every pixel centre of every camera.

    Args:
        mesh: ``trimesh.Trimesh`` in the cameras' frame.
        cameras: the views.

    Returns:
        Per camera, the hit points ``[N_i, 3]`` (float64).
    """
    import drjit as dr
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "mesh": mitsuba_mesh(mesh)})
    out = []
    for cam in cameras:
        u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
        d = cam.ray_directions(np.stack([u.ravel(), v.ravel()], 1))
        o = cam.center
        ray = mi.Ray3f(mi.Point3f(*[float(x) for x in o]),
                       mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)]))
        si = scene.ray_intersect(ray)
        t = si.t
        dr.eval(t)
        t = np.array(t, dtype=np.float64)
        hit = np.isfinite(t) & np.array(si.is_valid())
        out.append(o + d[hit] * t[hit, None])
    return out
