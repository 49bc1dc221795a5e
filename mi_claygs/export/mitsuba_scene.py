"""The Mitsuba export: ``scene.xml`` beside the mesh, its textures and the learned environment.

``scene.xml`` holds the mesh (``mesh.ply``: positions, normals, the atlas' texture coordinates and
the per-vertex materials) with a ``principled`` BSDF whose ``base_color`` (sRGB PNG), ``metallic``
and ``roughness`` (linear PNGs) are the baked textures, the learned ``env.exr`` as an ``envmap``
(in Mitsuba's own frame, as the run rendered it), a ``path`` integrator, and the dataset's
cameras as sensors (``train_<i>``, ``test_<i>``). Without textures the BSDF reads the per-vertex
attributes (``mesh_attribute``). Its ``<default>`` parameters: ``spp`` and ``max_depth``.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

from ..data.cameras import NEAR_CLIP, Camera
from ..imageio import linear_to_srgb, write_png
from .asset import BakedAsset

#: What the Mitsuba export writes (beside ``scene.xml``): mesh, textures, environment.
MESH_FILE = "mesh.ply"
TEXTURE_FILES = {"albedo": "albedo.png", "metallic": "metallic.png", "roughness": "roughness.png"}
ENV_FILE = "env.exr"
SCENE_FILE = "scene.xml"
#: Per-vertex properties in ``mesh.ply``. Mitsuba's PLY reader groups ``<name>_r/_g/_b`` into the
#: colour attribute ``vertex_<name>_color`` and reads ``<name>_0`` as the scalar ``vertex_<name>``:
#: :data:`MESH_ATTRIBUTES` are those names.
VERTEX_ATTRIBUTES = {"albedo": ("albedo_r", "albedo_g", "albedo_b"), "metallic": ("metallic_0",),
                     "roughness": ("roughness_0",)}
MESH_ATTRIBUTES = {"albedo": "vertex_albedo_color", "metallic": "vertex_metallic",
                   "roughness": "vertex_roughness"}


def write_mesh_ply(path: str | os.PathLike, asset: BakedAsset) -> Path:
    """Writes the asset's mesh as binary PLY: ``x y z nx ny nz``, ``u v`` (with textures) and the
    materials as float vertex properties (:data:`VERTEX_ATTRIBUTES`), atomically. (No 8-bit
    ``red green blue``: Mitsuba warns about integer colours.)"""
    from plyfile import PlyData, PlyElement

    m, mat = asset.mesh, asset.vertex
    cols: list[tuple[str, np.ndarray]] = [(k, m.vertices[:, i]) for i, k in enumerate("xyz")]
    cols += [(k, m.normals[:, i]) for i, k in enumerate(("nx", "ny", "nz"))]
    if asset.textured:
        cols += [("u", m.uv[:, 0]), ("v", m.uv[:, 1])]
    cols += [(k, mat.albedo[:, i]) for i, k in enumerate(VERTEX_ATTRIBUTES["albedo"])]
    cols += [(VERTEX_ATTRIBUTES["metallic"][0], mat.metallic),
             (VERTEX_ATTRIBUTES["roughness"][0], mat.roughness)]
    vertex = np.empty(len(m.vertices), dtype=[(k, "f4") for k, _ in cols])
    for k, a in cols:
        vertex[k] = a
    face = np.empty(len(m.faces), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = m.faces
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}")
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")]).write(str(tmp))
    os.replace(tmp, path)
    return path


def write_textures(folder: Path, asset: BakedAsset) -> list[Path]:
    """Writes ``albedo.png`` (sRGB), ``metallic.png`` and ``roughness.png`` (linear grey)."""
    t = asset.textures
    return [write_png(folder / TEXTURE_FILES["albedo"], linear_to_srgb(t["albedo"])),
            write_png(folder / TEXTURE_FILES["metallic"], t["metallic"]),
            write_png(folder / TEXTURE_FILES["roughness"], t["roughness"])]


def _matrix(m: np.ndarray) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.asarray(m, np.float64).ravel())


def sensor_xml(camera: Camera, sensor_id: str, indent: str = "    ") -> str:
    """A ``perspective`` sensor (the dataset's camera, as :meth:`Camera.sensor_dict` builds it)."""
    intr = camera.mitsuba_intrinsics()
    i2 = indent * 2
    lines = [f'{indent}<sensor type="perspective" id={quoteattr(sensor_id)}>',
             f'{i2}<string name="fov_axis" value="x"/>',
             f'{i2}<float name="fov" value="{intr["fov"]:.9g}"/>',
             f'{i2}<float name="principal_point_offset_x" value="{intr["principal_point_offset_x"]:.9g}"/>',
             f'{i2}<float name="principal_point_offset_y" value="{intr["principal_point_offset_y"]:.9g}"/>',
             f'{i2}<float name="near_clip" value="{NEAR_CLIP:g}"/>',
             f'{i2}<float name="far_clip" value="10000"/>',
             f'{i2}<transform name="to_world"><matrix value="{_matrix(camera.to_world_mitsuba)}"/></transform>',
             f'{i2}<sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>',
             f'{i2}<film type="hdrfilm">',
             f'{i2}{indent}<integer name="width" value="{camera.width}"/>',
             f'{i2}{indent}<integer name="height" value="{camera.height}"/>',
             f'{i2}{indent}<string name="pixel_format" value="rgba"/>',
             f'{i2}{indent}<rfilter type="box"/>',
             f'{i2}</film>',
             f'{indent}</sensor>']
    return "\n".join(lines)


def _texture(name: str, file: str, raw: bool) -> str:
    raw_line = '<boolean name="raw" value="true"/>' if raw else ""
    return (f'        <texture type="bitmap" name="{name}"><string name="filename" value="{file}"/>'
            f'{raw_line}</texture>')


def scene_xml(asset: BakedAsset, cameras: Sequence[Camera], test_cameras: Sequence[Camera] = ()) -> str:
    """The text of ``scene.xml`` (see the module doc)."""
    if asset.textured:
        bsdf = [_texture("base_color", TEXTURE_FILES["albedo"], False),
                _texture("metallic", TEXTURE_FILES["metallic"], True),
                _texture("roughness", TEXTURE_FILES["roughness"], True)]
    else:
        bsdf = [f'        <texture type="mesh_attribute" name="{arg}"><string name="name" '
                f'value="{MESH_ATTRIBUTES[k]}"/></texture>'
                for arg, k in (("base_color", "albedo"), ("metallic", "metallic"), ("roughness", "roughness"))]
    sensors = [sensor_xml(c, f"train_{i}") for i, c in enumerate(cameras)]
    sensors += [sensor_xml(c, f"test_{i}") for i, c in enumerate(test_cameras)]
    return "\n".join([
        '<?xml version="1.0" encoding="utf-8"?>',
        "<!-- Written by mi-claygs-export: the reconstruction with its learned materials under its",
        "     learned environment. Render: mitsuba scene.xml, or mi.render(mi.load_file('scene.xml')).",
        "     Relight: mi-claygs-export RUN --relight ENV (or swap the envmap's filename). -->",
        '<scene version="3.0.0">',
        '    <default name="spp" value="64"/>',
        '    <default name="max_depth" value="8"/>',
        '    <integrator type="path" id="integrator">',
        '        <integer name="max_depth" value="$max_depth"/>',
        '        <boolean name="hide_emitters" value="true"/>',
        "    </integrator>",
        '    <bsdf type="principled" id="material">',
        *bsdf,
        "    </bsdf>",
        '    <shape type="ply" id="asset">',
        f'        <string name="filename" value="{MESH_FILE}"/>',
        '        <ref id="material"/>',
        "    </shape>",
        '    <emitter type="envmap" id="env">',
        f'        <string name="filename" value="{ENV_FILE}"/>',
        "    </emitter>",
        *sensors,
        "</scene>",
        ""])


def write_mitsuba(folder: str | os.PathLike, asset: BakedAsset, env_path: Path,
                  cameras: Sequence[Camera], test_cameras: Sequence[Camera] = ()) -> Path:
    """Writes ``scene.xml`` with ``mesh.ply``, the textures and ``env.exr`` into ``folder``;
    returns the scene's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_mesh_ply(folder / MESH_FILE, asset)
    if asset.textured:
        write_textures(folder, asset)
    tmp = folder / f"{ENV_FILE}.tmp{os.getpid()}"
    shutil.copyfile(env_path, tmp)
    os.replace(tmp, folder / ENV_FILE)
    text = scene_xml(asset, cameras, test_cameras)
    tmp = folder / f"{SCENE_FILE}.tmp{os.getpid()}"
    tmp.write_text(text)
    os.replace(tmp, folder / SCENE_FILE)
    return folder / SCENE_FILE
