"""A mesh's UV atlas (xatlas) and its texels as surface points.

:func:`uv_atlas` cuts the mesh into charts and packs them into one texture (xatlas, which Godot's
lightmapper unwraps with: charts that follow the surface's creases, packed with padding so that
bilinear lookups do not bleed across charts). Vertices on a seam are
split, so the atlas mesh has more vertices than the input; ``source`` maps each back.

:func:`texel_points` finds, for every texel centre, the atlas triangle it lies in and its
barycentric coordinates: it ray-traces the atlas *in UV space* with Mitsuba (the triangles laid
flat at z = 0, one ray per texel), so no hand-written rasteriser is involved. The interpolated 3D
position and normal are where the materials are sampled (:mod:`mi_claygs.export.bake`).

UV convention: ``uv = (0, 0)`` is the top-left corner of the texture image (row 0), ``v`` grows
downwards: Mitsuba's ``bitmap`` texture and glTF both read textures this way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class AtlasError(RuntimeError):
    """The mesh cannot be given a UV atlas (xatlas missing, or it failed)."""


@dataclass
class AtlasMesh:
    """A mesh with a UV atlas.

    Attributes:
        vertices: [V, 3] positions (seam vertices duplicated).
        normals: [V, 3] unit vertex normals (area-weighted, of the input mesh).
        faces: [F, 3] vertex indices.
        uv: [V, 2] texture coordinates in [0, 1] (origin top-left, v down).
        source: [V] index of each vertex in the input mesh.
        width, height: the texture's size in texels that the atlas was packed for (0: no atlas).
    """

    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    source: np.ndarray
    width: int = 0
    height: int = 0


@dataclass
class Texels:
    """The texels of an atlas that lie on the surface.

    Attributes:
        height, width: the texture's size.
        rows, cols: [T] indices of the covered texels.
        points: [T, 3] surface positions.
        normals: [T, 3] unit interpolated normals.
    """

    height: int
    width: int
    rows: np.ndarray
    cols: np.ndarray
    points: np.ndarray
    normals: np.ndarray


def xatlas_available() -> bool:
    """Whether the ``xatlas`` package (the ``export`` extra) is installed."""
    try:
        import xatlas  # noqa: F401
    except ImportError:
        return False
    return True


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals [V, 3] (a vertex of no face gets +z)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])   # length = 2 area
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.maximum(length, 1e-30), [0.0, 0.0, 1.0])
    return n.astype(np.float32)


def decimate(mesh, faces: int):
    """``mesh`` (a ``trimesh.Trimesh``) simplified to about ``faces`` triangles by quadric error
    (fast-simplification); as it is when it has no more than that, or ``faces`` is 0.

    A marching-cubes mesh has far more triangles than its shape needs (the run's default grid
    gives a few hundred thousand), and xatlas' time grows faster than linearly with them.
    """
    import trimesh

    if not faces or len(mesh.faces) <= faces:
        return mesh
    try:
        from fast_simplification import simplify
    except ImportError:
        raise AtlasError("simplifying the mesh needs the fast-simplification package: pip install "
                         "'mi-claygs[export]'; or keep every triangle with --faces 0") from None
    v, f = simplify(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32),
                    target_count=int(faces))
    return trimesh.Trimesh(v, f, process=False)


def uv_atlas(vertices: np.ndarray, faces: np.ndarray, *, size: int, padding: int = 2) -> AtlasMesh:
    """Charts and packs ``(vertices, faces)`` into a texture of about ``size`` x ``size`` with
    xatlas. xatlas estimates the texel density for that size; where the charts with their padding
    do not fit, it makes the atlas larger (:attr:`AtlasMesh.width`, ``height``: the size the
    textures then take, so that the padding stays whole texels).

    Args:
        vertices: [V, 3] positions.
        faces: [F, 3] triangles.
        size: the texture's side in texels, as asked.
        padding: empty texels between charts (the baked colours are dilated into them).

    Raises:
        AtlasError: xatlas is not installed (``pip install 'mi-claygs[export]'``) or packed the
            charts into more than one texture.
    """
    try:
        import xatlas
    except ImportError:
        raise AtlasError("textures need the xatlas package: pip install 'mi-claygs[export]' (or "
                         "xatlas); --texture-res 0 exports per-vertex materials without it") from None
    v = np.ascontiguousarray(vertices, np.float32)
    f = np.ascontiguousarray(faces, np.uint32)
    atlas = xatlas.Atlas()
    atlas.add_mesh(v, f)
    pack = xatlas.PackOptions()
    pack.resolution = int(size)
    pack.padding = int(padding)
    pack.bilinear = True
    pack.blockAlign = False
    atlas.generate(xatlas.ChartOptions(), pack)
    if atlas.atlas_count != 1:
        raise AtlasError(f"xatlas packed the mesh into {atlas.atlas_count} textures of {size}²; "
                         f"raise --texture-res")
    source, index, uv = atlas[0]
    n = vertex_normals(v, f)[source]
    return AtlasMesh(vertices=v[source], normals=n, faces=np.asarray(index, np.int64),
                     uv=np.asarray(uv, np.float32), source=np.asarray(source, np.int64),
                     width=int(atlas.width), height=int(atlas.height))


def texel_points(mesh: AtlasMesh) -> Texels:
    """The texel centres of the atlas' texture that some triangle covers, as surface points:
    Mitsuba ray-traces the atlas laid flat in UV space, one ray per texel centre."""
    import drjit as dr
    import mitsuba as mi

    from ..runtime import check_variant

    check_variant()
    flat = np.zeros((len(mesh.uv), 3), np.float32)
    flat[:, :2] = mesh.uv
    m = mi.Mesh("atlas", len(flat), len(mesh.faces), has_vertex_normals=False,
                has_vertex_texcoords=False)
    params = mi.traverse(m)
    params["vertex_positions"] = mi.Float(flat.ravel())
    params["faces"] = mi.UInt32(mesh.faces.astype(np.uint32).ravel())
    params.update()
    scene = mi.load_dict({"type": "scene", "atlas": m})
    h, w = mesh.height, mesh.width
    if h < 1 or w < 1:
        raise ValueError("texel_points(): the mesh has no UV atlas (its width and height are 0)")
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    u = ((cols.ravel() + 0.5) / w).astype(np.float32)
    v = ((rows.ravel() + 0.5) / h).astype(np.float32)
    ray = mi.Ray3f(mi.Point3f(mi.Float(u), mi.Float(v), 1.0), mi.Vector3f(0.0, 0.0, -1.0))
    pi = scene.ray_intersect_preliminary(ray)
    hit, prim, bary = pi.is_valid(), pi.prim_index, pi.prim_uv
    dr.eval(hit, prim, bary)
    hit = np.array(hit, bool)
    prim = np.array(prim, np.int64)[hit]
    b1, b2 = (np.array(bary[i], np.float64)[hit] for i in range(2))
    tri = mesh.faces[prim]
    w = np.stack([1.0 - b1 - b2, b1, b2], 1)[:, :, None]
    points = (mesh.vertices[tri] * w).sum(1)
    normals = (mesh.normals[tri] * w).sum(1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return Texels(height=h, width=w, rows=rows.ravel()[hit], cols=cols.ravel()[hit],
                  points=points.astype(np.float32), normals=normals.astype(np.float32))


def fill_texture(height: int, width: int, rows: np.ndarray, cols: np.ndarray,
                 values: np.ndarray) -> np.ndarray:
    """A ``[height, width, C]`` texture holding ``values`` [T, C] at the covered texels and, at every
    other texel, the value of the nearest covered one (so that bilinear and mip-mapped lookups
    near a chart's edge never blend in an undefined colour)."""
    from scipy.ndimage import distance_transform_edt

    values = np.asarray(values, np.float32).reshape(len(rows), -1)
    image = np.zeros((height, width, values.shape[1]), np.float32)
    image[rows, cols] = values
    empty = np.ones((height, width), bool)
    empty[rows, cols] = False
    if empty.all():
        return image
    _, (ii, jj) = distance_transform_edt(empty, return_indices=True)
    return image[ii, jj]
