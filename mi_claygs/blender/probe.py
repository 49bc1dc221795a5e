"""The orientation probe and tiny test scenes: a mirror sphere inside a map with a coloured disc
around each world axis, seen from a camera on each axis, and a marker sphere off the axes.

The map is made with Cycles' own equirectangular formula (not with our
conventions), so a mirror sphere seen from +X must show the +X colour at its centre in both
renderers, and the marker must appear where :meth:`Camera.project` puts it: a regression in the
camera or environment conventions fails loudly (``tests/test_blender_probe.py``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..data.cameras import Camera
from ..imageio import write_exr
from . import conventions as cv
from . import runner
from .scene import Environment, Material, Object, Scene, write_job


def sphere(material: Material, radius: float = 1.0, centre=(0.0, 0.0, 0.0),
           subdivisions: int = 4, name: str = "sphere") -> Object:
    """An icosphere :class:`Object` with its smooth normals."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v = np.asarray(m.vertices) + np.asarray(centre, float)
    return Object(v, np.asarray(m.faces), np.asarray(m.vertex_normals), material, name)


def axis_cameras(res: int, distance: float = 4.0, fov: float = 40.0) -> list[Camera]:
    """Six cameras at ±X, ±Y, ±Z, each looking at the origin."""
    out = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            o = np.zeros(3)
            o[axis] = sign * distance
            up = [0, 1, 0] if axis == 2 else [0, 0, 1]
            out.append(Camera.look_at(o, [0, 0, 0], up, fov_deg=fov, width=res, height=res))
    return out


#: Probe colours: +X red, -X dark red, +Y green, -Y dark green, +Z blue, -Z dark blue.
AXIS_COLOURS = np.array([[4.0, 0.1, 0.1], [1.0, 0.05, 0.05], [0.1, 4.0, 0.1], [0.05, 1.0, 0.05],
                         [0.1, 0.1, 4.0], [0.05, 0.05, 1.0]], np.float32)


def blender_direction(height: int) -> np.ndarray:
    """World directions ``[H, 2H, 3]`` of an equirectangular map's texels as Cycles maps them
    (its kernel's ``direction_to_equirectangular``, not our conventions: u = ½ − atan2(y, x) / 2π,
    v = ½ + elevation / π, the file's top row at v = 1): the map's centre column looks along +X,
    its quarter column (u = ¼) along +Y."""
    w = 2 * height
    u = (np.arange(w) + 0.5) / w
    v = 1.0 - (np.arange(height) + 0.5) / height
    phi = (0.5 - u) * 2 * np.pi
    elev = (v - 0.5) * np.pi
    e, p = np.meshgrid(elev, phi, indexing="ij")
    return np.stack([np.cos(e) * np.cos(p), np.cos(e) * np.sin(p), np.sin(e)], -1)


def probe_map(path: Path, height: int = 128) -> Path:
    """A grey map with a coloured disc (25° radius) around each world axis (Z up)."""
    d = blender_direction(height)
    img = np.full(d.shape, 0.05, np.float32)
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    for a, c in zip(axes, AXIS_COLOURS):
        img[(d @ a) > math.cos(math.radians(25))] = c
    return write_exr(path, img)


def probe_scene(folder: Path, res: int = 32, rotation_deg: float = 0.0) -> Scene:
    """A mirror sphere in the probe map, seen from the six axis cameras, with a small white
    marker sphere off every axis (its projection pins the camera convention)."""
    mirror = Material(principled=cv.Principled((1.0, 1.0, 1.0), metallic=1.0, roughness=0.0))
    objects = [sphere(mirror, 0.8, subdivisions=5, name="mirror")]
    objects.append(sphere(Material(diffuse=(0.8, 0.8, 0.8)), 0.18, MARKER, 2, "marker"))
    env = Environment("envmap", str(probe_map(folder / "probe.exr")), rotation_deg=rotation_deg)
    return Scene(tuple(objects), env, tuple(axis_cameras(res)), max_depth=2, source="probe")


#: The marker's centre: off every axis, seen by all six cameras.
MARKER = (0.9, 1.1, 0.75)


def render_blender(blender: runner.Blender, scene: Scene, folder: Path, *, spp: int = 16,
                   materials: tuple[str, ...] = ("object",)) -> dict[tuple[int, str], np.ndarray]:
    """Cycles' premultiplied RGBA ``[H, W, 4]`` of every camera and material (or pass), keyed
    by ``(camera, material)``."""
    renders = [{"camera": i, "material": m, "seed": i, "out": str(folder / f"v{i}_{m}.exr")}
               for i in range(len(scene.cameras)) for m in materials]
    job = write_job(scene, folder / "job", renders, spp=spp, threads=2)
    runner.run_job(blender, job)
    return {(r["camera"], r["material"]): runner.read_render(Path(r["out"])) for r in renders}
