"""The glTF 2.0 export (``asset.glb``, written by trimesh): the mesh with one metallic-roughness
PBR material, its textures embedded.

glTF's conventions, which Blender's importer and three.js follow: +Y is up (our scenes are Z-up,
so positions and normals are rotated by -90° about X: ``(x, y, z) -> (x, z, -y)``, which Blender's
importer undoes), the base colour texture is sRGB, the ``metallicRoughnessTexture`` holds
roughness in its green and metallic in its blue channel (linear), and roughness is perceptual
(GGX α = roughness², as Mitsuba's ``principled`` and Blender's Principled BSDF). Without textures
(``--texture-res 0``) the material is the surface's mean and the albedo rides along as the
vertex colour ``COLOR_0``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..imageio import linear_to_srgb, quantize
from .asset import BakedAsset

GLB_FILE = "asset.glb"
#: Z-up (ours) to Y-up (glTF).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _image(array: np.ndarray):
    from PIL import Image

    return Image.fromarray(np.ascontiguousarray(quantize(array, 8)))


def gltf_mesh(asset: BakedAsset):
    """The asset as a ``trimesh.Trimesh`` with a ``PBRMaterial``, in glTF's Y-up frame."""
    import trimesh
    from trimesh.visual.material import PBRMaterial

    m = asset.mesh
    vertices = m.vertices @ Z_UP_TO_Y_UP.T
    normals = m.normals @ Z_UP_TO_Y_UP.T
    if asset.textured:
        t = asset.textures
        mr = np.zeros(t["metallic"].shape + (3,), np.float32)
        mr[..., 1], mr[..., 2] = t["roughness"], t["metallic"]
        material = PBRMaterial(name="claygs", baseColorTexture=_image(linear_to_srgb(t["albedo"])),
                               metallicRoughnessTexture=_image(mr), metallicFactor=1.0,
                               roughnessFactor=1.0, baseColorFactor=[255, 255, 255, 255])
        # trimesh keeps texture coordinates with v up (OpenGL) and flips them for glTF.
        uv = np.stack([m.uv[:, 0], 1.0 - m.uv[:, 1]], 1)
        visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    else:
        mat = asset.vertex
        material = PBRMaterial(name="claygs", metallicFactor=float(mat.metallic.mean()),
                               roughnessFactor=float(mat.roughness.mean()))
        rgb = quantize(linear_to_srgb(mat.albedo), 8)
        colours = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1)
        visual = trimesh.visual.ColorVisuals(vertex_colors=colours)
    out = trimesh.Trimesh(vertices=vertices, faces=m.faces, vertex_normals=normals, visual=visual,
                          process=False)
    if not asset.textured:
        out.visual.material = material   # ColorVisuals take no material in their constructor
    return out


def write_glb(folder: str | os.PathLike, asset: BakedAsset) -> Path:
    """Writes ``asset.glb`` into ``folder`` (atomically); returns its path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data = gltf_mesh(asset).export(file_type="glb", include_normals=True)
    tmp = folder / f"{GLB_FILE}.tmp{os.getpid()}"
    tmp.write_bytes(data)
    os.replace(tmp, folder / GLB_FILE)
    return folder / GLB_FILE
