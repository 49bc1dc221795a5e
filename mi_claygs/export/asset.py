"""The baked asset: the mesh with a UV atlas, its material textures and per-vertex materials.

:func:`bake_asset` is the whole bake: the atlas (:mod:`.atlas`), the G-buffer of the training
views, and the materials sampled (:mod:`.bake`) at every covered texel and at every vertex (the
per-vertex attributes: the fallback where textures cannot be used, and what
``--texture-res 0`` exports alone, without xatlas).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np

from ..surfels import SurfelSet
from .atlas import AtlasMesh, decimate, fill_texture, texel_points, uv_atlas, vertex_normals
from .bake import SurfaceMaterials, bake_points, render_gbuffers


@dataclass
class BakedAsset:
    """A mesh with its learned materials.

    Attributes:
        mesh: vertices, normals, faces and (with textures) the UV atlas.
        vertex: the materials at each vertex.
        textures: ``albedo`` [S, S, 3] linear, ``metallic`` and ``roughness`` [S, S]; empty
            without a UV atlas.
        stats: what the bake did (texels, coverage by the views, time), for ``bake.json``.
    """

    mesh: AtlasMesh
    vertex: SurfaceMaterials
    textures: dict[str, np.ndarray] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def textured(self) -> bool:
        return bool(self.textures)


def plain_mesh(vertices: np.ndarray, faces: np.ndarray) -> AtlasMesh:
    """``(vertices, faces)`` as an :class:`AtlasMesh` without texture coordinates."""
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int64)
    return AtlasMesh(vertices=v, normals=vertex_normals(v, f), faces=f,
                     uv=np.zeros((len(v), 2), np.float32), source=np.arange(len(v)))


#: Triangles the mesh is simplified to before the atlas (``--faces``).
DEFAULT_FACES = 30000


def bake_asset(mesh: Any, surfels: SurfelSet, cameras: list, *, texture_res: int = 1024,
               faces: int = DEFAULT_FACES,
               sampling: Literal["gbuffer", "nearest"] = "gbuffer", max_hits: int = 128,
               kappa: float = 3.0, atlas: AtlasMesh | None = None,
               stage: Callable[[str], None] | None = None) -> BakedAsset:
    """Bakes ``surfels``' materials onto ``mesh``.

    Args:
        mesh: a ``trimesh.Trimesh`` (the run's ``mesh.ply``, or any surface in its frame).
        surfels: the learned surfels.
        cameras: the training cameras (the ``gbuffer`` sampler's views; ``[]``: ``nearest``).
        texture_res: side of the textures (0: per-vertex materials only, no atlas); xatlas may
            enlarge it to fit its charts (``stats["texture_size"]``).
        faces: simplify the mesh to about this many triangles first (0: keep them all).
        sampling: ``gbuffer`` or ``nearest`` (see :mod:`mi_claygs.export.bake`).
        max_hits, kappa: how the run rendered its surfels.
        atlas: the mesh with its atlas from an earlier bake of ``mesh`` (``asset.mesh``): skips
            the simplification and the atlas (to bake other surfels, or with another sampler).
        stage: called with the name of each step (a progress bar's label).
    """
    import time

    from ..geometry.raycast import mitsuba_mesh

    t0 = time.time()
    say = stage or (lambda _name: None)
    faces_in = len(mesh.faces)
    if atlas is not None:
        import trimesh

        mesh = trimesh.Trimesh(atlas.vertices, atlas.faces, process=False)
        texture_res = texture_res if atlas.width else 0
    else:
        if faces and faces_in > faces:
            say("simplifying the mesh")
            mesh = decimate(mesh, faces)
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        if texture_res:
            say("UV atlas")
            atlas = uv_atlas(v, f, size=texture_res)
        else:
            atlas = plain_mesh(v, f)
    views = []
    if sampling == "gbuffer" and cameras:
        say("G-buffer of the training views")
        views = render_gbuffers(surfels, cameras, max_hits=max_hits, kappa=kappa)
    else:
        sampling = "nearest"
    surface = mitsuba_mesh(mesh, "surface") if views else None
    lo, hi = np.asarray(mesh.bounds, np.float64)
    offset = 2e-3 * float(np.linalg.norm(hi - lo))

    def sample(points, normals):
        return bake_points(points, normals, surfels, sampling=sampling, views=views,
                           surface=surface, offset=offset)

    say("materials at the vertices")
    vertex = sample(atlas.vertices, atlas.normals)
    asset = BakedAsset(mesh=atlas, vertex=vertex)
    stats: dict[str, Any] = {"sampling": sampling, "views": len(views), "faces_in": faces_in,
                             "vertices": len(atlas.vertices), "faces": len(atlas.faces),
                             "texture_res": int(texture_res),
                             "vertices_seen": round(float(vertex.seen.mean()), 4)}
    if texture_res:
        say("materials at the texels")
        texels = texel_points(atlas)
        m = sample(texels.points, texels.normals)
        values = m.stack()
        full = fill_texture(atlas.height, atlas.width, texels.rows, texels.cols, values)
        asset.textures = {"albedo": full[..., :3], "metallic": full[..., 3], "roughness": full[..., 4]}
        stats.update(texture_size=[atlas.width, atlas.height], texels=len(texels.rows),
                     texture_used=round(len(texels.rows) / (atlas.width * atlas.height), 4),
                     texels_seen=round(float(m.seen.mean()), 4))
        mean = values.mean(0)
    else:
        mean = vertex.stack().mean(0)
    stats["mean"] = {"albedo": [round(float(x), 4) for x in mean[:3]],
                     "metallic": round(float(mean[3]), 4), "roughness": round(float(mean[4]), 4)}
    stats["seconds"] = round(time.time() - t0, 1)
    asset.stats = stats
    return asset
