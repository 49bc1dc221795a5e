"""Test meshes: procedural shapes by name, mesh files, and optional CGAL meshes.

Every mesh is first turned so that its own up axis (``up``, ``--mesh-up``: ``+y`` for the many
Y-up files, e.g. CGAL's armadillo) becomes +Z, then normalised to fit the unit sphere
(bounding-box centre at the origin, farthest vertex at distance 1) in the Z-up world of the
synthetic scenes.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import assets


class MeshError(ValueError):
    """A mesh name or file cannot be used."""


def _sphere():
    import trimesh

    return trimesh.creation.icosphere(subdivisions=5, radius=1.0)


def _torus():
    import trimesh

    return trimesh.creation.torus(major_radius=0.7, minor_radius=0.3, major_sections=128,
                                  minor_sections=48)


def _knot(n: int = 480, m: int = 32, tube: float = 0.42):
    """A trefoil knot tube (genus 1, self-occluding, with concave saddles)."""
    import trimesh

    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c = np.stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t),
                  -np.sin(3 * t)], 1)
    d = np.stack([np.cos(t) + 4 * np.cos(2 * t), -np.sin(t) + 4 * np.sin(2 * t),
                  -3 * np.cos(3 * t)], 1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # The tangent's xy part never vanishes on this curve, so cross(T, z) is a smooth frame.
    nrm = np.cross(d, [0.0, 0.0, 1.0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    bin_ = np.cross(d, nrm)
    a = np.linspace(0, 2 * np.pi, m, endpoint=False)
    verts = (c[:, None, :] + tube * (np.cos(a)[None, :, None] * nrm[:, None, :]
                                     + np.sin(a)[None, :, None] * bin_[:, None, :]))
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    v00, v10 = i * m + j, ((i + 1) % n) * m + j
    v01, v11 = i * m + (j + 1) % m, ((i + 1) % n) * m + (j + 1) % m
    faces = np.concatenate([np.stack([v00, v10, v11], -1).reshape(-1, 3),
                            np.stack([v00, v11, v01], -1).reshape(-1, 3)])
    mesh = trimesh.Trimesh(verts.reshape(-1, 3), faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _dimpled(depth: float = 0.32, width: float = 0.33):
    """A sphere with eight deep smooth dimples: concavities no silhouette reveals."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=6, radius=1.0)
    v = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    dirs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                    float) / np.sqrt(3.0)
    ang = np.arccos(np.clip(v @ dirs.T, -1.0, 1.0))          # [V, 8]
    r = 1.0 - depth * np.exp(-0.5 * (ang / width) ** 2).sum(1)
    return trimesh.Trimesh(v * r[:, None], mesh.faces, process=False)


#: Built-in procedural meshes.
PROCEDURAL: dict[str, Callable] = {"sphere": _sphere, "torus": _torus, "knot": _knot,
                                   "dimpled": _dimpled}


#: ``--mesh-up`` values -> the rotation [3, 3] that takes that axis of the source to +Z (a
#: quarter turn about X or Y, a half turn about X for ``-z``; proper rotations, no mirroring).
UP_ROTATIONS: dict[str, np.ndarray] = {
    "+z": np.eye(3),
    "-z": np.diag([1.0, -1.0, -1.0]),
    "+y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "+x": np.array([[0, 0, -1.0], [0, 1, 0], [1, 0, 0]]),
    "-x": np.array([[0, 0, 1.0], [0, 1, 0], [-1, 0, 0]]),
}


def up_rotation(up: str) -> np.ndarray:
    """The rotation [3, 3] that turns the source's ``up`` axis (one of :data:`UP_ROTATIONS`)
    into +Z.

    Raises:
        MeshError: an unknown axis (names the known ones).
    """
    if up not in UP_ROTATIONS:
        raise MeshError(f"--mesh-up {up!r}: expected one of {', '.join(UP_ROTATIONS)} (the "
                        f"source mesh's up axis; +z: as it is)")
    return UP_ROTATIONS[up]


def normalize(mesh) -> tuple[object, np.ndarray]:
    """Centres ``mesh`` on its bounding box and scales it into the unit sphere.

    Returns:
        ``(mesh, world_from_source)``: the normalised mesh and the ``[4, 4]``
        similarity that maps normalised coordinates back to the source file's.
    """
    lo, hi = mesh.bounds
    centre = 0.5 * (lo + hi)
    scale = float(np.linalg.norm(mesh.vertices - centre, axis=1).max())
    if not np.isfinite(scale) or scale <= 0:
        raise MeshError("normalize(): the mesh is empty or degenerate")
    out = mesh.copy()
    out.apply_translation(-centre)
    out.apply_scale(1.0 / scale)
    back = np.eye(4)
    back[:3, :3] *= scale
    back[:3, 3] = centre
    return out, back


#: The most Loop subdivisions ``load_mesh`` applies (each multiplies the faces by four).
MAX_SUBDIVIDE = 3


def check_subdivide(n: int) -> int:
    """``n`` if it is a valid number of Loop subdivisions, else a :class:`MeshError` naming the range."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 0 <= n <= MAX_SUBDIVIDE:
        raise MeshError(f"--subdivide {n}: give 0 to {MAX_SUBDIVIDE} Loop subdivisions "
                        f"(each multiplies the faces by four)")
    return int(n)


def load_mesh(spec: str, *, asset_dirs: Sequence[str | os.PathLike] = (), up: str = "+z",
              subdivide: int = 0) -> tuple[object, dict]:
    """Resolves a ``--mesh`` value into a normalised, Z-up :class:`trimesh.Trimesh`.

    The one place a source mesh is turned and normalised: Mitsuba's dataset and Blender's
    (``--renderer blender``) both take their mesh from here.

    Args:
        spec: a procedural name (:data:`PROCEDURAL`), a mesh file trimesh reads,
            or the name of an asset mesh (``armadillo``; ``cgal:knot`` forces the asset
            over the procedural shape of the same name).
        asset_dirs: extra folders to search for asset meshes.
        up: the source's up axis (:data:`UP_ROTATIONS`), turned to +Z before normalising.
        subdivide: Loop subdivisions of the normalised mesh (0 to :data:`MAX_SUBDIVIDE`): a
            coarse mesh's faces lie degrees off the smooth normals it is shaded (and its true
            normal maps rendered) with, so a reconstruction of its geometry cannot score below
            that; each subdivision smooths the surface towards its shading.

    Returns:
        ``(mesh, info)``; ``info`` records the source, ``up`` and ``world_from_source`` (the
        [4, 4] map from the dataset's frame back to the source file's, the turn included).

    Raises:
        MeshError: unknown name (lists the choices and how to get the assets),
            unreadable file, a file without triangles, an unknown ``up``, or ``subdivide``
            out of range.
    """
    import trimesh

    turn = up_rotation(up)
    subdivide = check_subdivide(subdivide)

    name = spec[5:] if spec.startswith("cgal:") else spec
    if spec in PROCEDURAL:
        mesh = PROCEDURAL[spec]()
        source = f"procedural:{spec}"
    else:
        path = Path(spec)
        if not path.is_file():
            found = assets.find_mesh(name, asset_dirs) if os.sep not in spec else None
            if found is None:
                raise MeshError(
                    f"--mesh {spec!r}: not a procedural shape {sorted(PROCEDURAL)}, not a file, "
                    f"and no asset mesh of that name was found (searched "
                    f"{[str(p) for p in assets.mesh_archives(asset_dirs)] or 'no CGAL archive'}"
                    f"). Get CGAL's meshes with `apt-get download libcgal-demo && dpkg-deb -x "
                    f"libcgal-demo_*.deb ~/.cache/mi_claygs/assets`, or pass a mesh file.")
            path = found
        try:
            mesh = trimesh.load(path, force="mesh", process=True)
        except Exception as err:
            raise MeshError(f"--mesh {spec!r}: trimesh cannot read {str(path)!r} ({err}); "
                            f"convert it to PLY, OBJ, OFF or STL.") from err
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise MeshError(f"--mesh {spec!r}: {str(path)!r} has no triangles; pass a surface "
                            f"mesh, not a point cloud.")
        source = str(Path(path).resolve())
    if up != "+z":
        rot = np.eye(4)
        rot[:3, :3] = turn
        mesh = mesh.copy()
        mesh.apply_transform(rot)   # a proper rotation: the winding and the normals stay outward
    mesh, back = normalize(mesh)
    if subdivide:
        # Loop subdivision commutes with the similarity ``back``: it still maps the subdivided
        # surface onto the subdivided source (which lies a little inside the unit sphere).
        mesh = mesh.subdivide_loop(iterations=subdivide)
    back = turn.T @ back[:3] if up != "+z" else back[:3]
    back = np.vstack([back, [0.0, 0.0, 0.0, 1.0]])
    info = {"source": source, "up": up, "world_from_source": back.tolist(),
            "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces))}
    if subdivide:   # recorded only where it changes the mesh, as a record from before it
        info["subdivide"] = subdivide
    return mesh, info


def write_ply(path: str | os.PathLike, mesh) -> Path:
    """Writes vertices, smooth vertex normals and faces as binary PLY (atomically)."""
    from plyfile import PlyData, PlyElement

    path = Path(path)
    v = np.asarray(mesh.vertices, np.float32)
    n = np.asarray(mesh.vertex_normals, np.float32)
    vert = np.empty(len(v), dtype=[(k, "f4") for k in ("x", "y", "z", "nx", "ny", "nz")])
    for k, col in zip(("x", "y", "z"), v.T):
        vert[k] = col
    for k, col in zip(("nx", "ny", "nz"), n.T):
        vert[k] = col
    faces = np.empty(len(mesh.faces), dtype=[("vertex_indices", "i4", (3,))])
    faces["vertex_indices"] = np.asarray(mesh.faces, np.int32)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    PlyData([PlyElement.describe(vert, "vertex"), PlyElement.describe(faces, "face")],
            text=False).write(str(tmp))
    os.replace(tmp, path)
    return path
