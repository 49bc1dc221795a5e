"""One scene for both renderers: meshes with materials, an environment, cameras.

:class:`Scene` is what ``mi-claygs-validate`` compares and ``mi-claygs-synth --renderer blender``
renders. :func:`write_job` writes it for Cycles (the job file :mod:`cycles_script` reads, and each
mesh as NPZ); :func:`mitsuba_dict` gives the same scene to ``mi.load_dict``. Both go through
:mod:`mi_claygs.blender.conventions`, the one place of the conventions.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..data.cameras import Camera
from . import conventions as cv

#: The materials a render can ask for: the object's own, Blender's clay, and Mitsuba's principled
#: at the clay settings (for the report: Burley vs Lambert).
MATERIALS = ("object", "clay", "clay_principled")


@dataclass(frozen=True)
class Material:
    """An object's material: a :class:`conventions.Principled` or a Lambertian ``diffuse``.

    Attributes:
        principled: the Principled material (``None`` for ``diffuse``).
        diffuse: the Lambertian reflectance (``None`` for Principled).
    """

    principled: cv.Principled | None = None
    diffuse: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if (self.principled is None) == (self.diffuse is None):
            raise ValueError("Material: give exactly one of principled and diffuse")

    def blender(self) -> dict[str, Any]:
        return (self.principled.blender() if self.principled is not None
                else cv.diffuse_blender(self.diffuse))

    def mitsuba(self) -> dict[str, Any]:
        if self.principled is not None:
            return self.principled.mitsuba()
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(self.diffuse)}}

    def describe(self) -> str:
        def rgb(c) -> str:
            return "(" + ", ".join(f"{float(x):.3g}" for x in c) + ")"
        if self.principled is None:
            return f"diffuse {rgb(self.diffuse)}"
        p = self.principled
        return (f"principled base {rgb(p.base_color)}, metallic {p.metallic:.3g}, roughness "
                f"{p.roughness:.3g}, specular {p.specular:.3g}")


@dataclass(frozen=True)
class Object:
    """A triangle mesh in world space and its material.

    Attributes:
        vertices: ``[V, 3]``.
        faces: ``[F, 3]`` vertex indices.
        normals: ``[V, 3]`` shading normals, or ``None`` (both renderers smooth the mesh).
        material: its :class:`Material`.
        name: for messages and reports.
    """

    vertices: np.ndarray = field(repr=False)
    faces: np.ndarray = field(repr=False)
    normals: np.ndarray | None = field(repr=False)
    material: Material
    name: str = "object"

    def shading_normals(self) -> np.ndarray:
        """``[V, 3]`` the normals both renderers use: :attr:`normals`, else trimesh's smooth
        (area-weighted) vertex normals."""
        if self.normals is not None:
            return np.asarray(self.normals, np.float64)
        import trimesh

        return np.asarray(trimesh.Trimesh(self.vertices, self.faces, process=False).vertex_normals,
                          np.float64)


@dataclass(frozen=True)
class Environment:
    """The light: an equirectangular map or a constant colour.

    Attributes:
        kind: ``'envmap'`` or ``'constant'``.
        path: the map (EXR/HDR) for ``'envmap'``.
        strength: radiance scale.
        rotation_deg: rotation about Z of a map in Blender's Z-up convention
            (:func:`conventions.envmap_to_world`); ignored when ``to_world`` is given.
        color: the constant radiance (before ``strength``).
        to_world: the Mitsuba ``envmap``'s ``to_world`` ``[4, 4]`` (a rotation) when it is not
            Blender's convention (a learned map: the identity).
    """

    kind: str
    path: str | None = None
    strength: float = 1.0
    rotation_deg: float = 0.0
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    to_world: tuple[tuple[float, ...], ...] | None = None

    def matrix(self) -> np.ndarray:
        """The Mitsuba ``to_world`` ``[4, 4]``."""
        if self.to_world is not None:
            return np.asarray(self.to_world, np.float64).reshape(4, 4)
        return cv.envmap_to_world(self.rotation_deg)

    def __post_init__(self) -> None:
        if self.kind not in ("envmap", "constant"):
            raise ValueError(f"Environment: kind={self.kind!r} must be 'envmap' or 'constant'")
        if self.kind == "envmap" and not self.path:
            raise ValueError("Environment: an envmap needs a path")

    def blender(self, folder: Path | None = None) -> dict[str, Any]:
        """The Cycles script's description; a small map is resampled for Cycles' texel layout
        (:func:`conventions.envmap_for_cycles`) into ``folder``."""
        d: dict[str, Any] = {"kind": self.kind, "strength": float(self.strength)}
        if self.kind == "envmap":
            path = Path(self.path).resolve()
            if folder is not None:
                from ..imageio import read_image, write_exr

                img = read_image(path, channels=3)
                if img.shape[0] < cv.CYCLES_ENVMAP_MIN_HEIGHT:
                    path = write_exr(Path(folder) / "env_cycles.exr",
                                     cv.envmap_for_cycles(img)).resolve()
            d.update(path=str(path), rotation_euler=cv.blender_world_euler(self.matrix()))
        else:
            d["color"] = [float(c) for c in self.color]
        return d

    def mitsuba(self) -> dict[str, Any]:
        import mitsuba as mi

        if self.kind == "constant":
            return {"type": "constant",
                    "radiance": {"type": "rgb", "value": [float(c) * self.strength
                                                          for c in self.color]}}
        return {"type": "envmap", "filename": str(self.path), "scale": float(self.strength),
                "to_world": mi.ScalarTransform4f(self.matrix().tolist())}


@dataclass(frozen=True)
class Scene:
    """Everything both renderers need.

    Attributes:
        objects: the meshes.
        environment: the light.
        cameras: the views.
        max_depth: Mitsuba's path length (Cycles gets :func:`conventions.cycles_bounces`).
        source: what it was made from (a folder, an XML file), for the report.
        kind: ``'dataset'``, ``'xml'``, ``'run'`` or ``'built'``.
        reference: per camera, optional ground-truth RGBA images ``[H, W, 4]`` (linear,
            straight alpha) for a trained run's report, else empty.
        model_renders: per camera, a trained run's own renders (``claygs``, sRGB over white
            ``[H, W, 3]``, from ``OUT/renders/``), else empty.
    """

    objects: tuple[Object, ...]
    environment: Environment
    cameras: tuple[Camera, ...]
    max_depth: int = 8
    source: str = ""
    kind: str = "built"
    reference: tuple[np.ndarray, ...] = ()
    model_renders: tuple[np.ndarray, ...] = ()

    def subset(self, views: Sequence[int]) -> Scene:
        """The scene seen from the cameras ``views`` only."""
        from dataclasses import replace

        def pick(t: tuple) -> tuple:
            return tuple(t[i] for i in views) if t else ()
        return replace(self, cameras=pick(self.cameras), reference=pick(self.reference),
                       model_renders=pick(self.model_renders))


def _material_for(obj: Object, which: str) -> Material:
    if which == "object":
        return obj.material
    if which == "clay":
        return Material(principled=cv.BLENDER_CLAY)
    raise ValueError(f"material {which!r} has no Blender twin; use one of {MATERIALS[:2]}")


def write_job(scene: Scene, folder: str | os.PathLike, renders: Sequence[dict[str, Any]], *,
              spp: int, threads: int | None = None) -> Path:
    """Writes the Cycles job for ``scene`` into ``folder`` and returns the job file.

    Args:
        scene: the scene.
        folder: where the job, the meshes (NPZ) and, by default, the renders go.
        renders: ``{'camera': i, 'material': 'object'|'clay', 'seed': s, 'out': path}`` each.
        spp: samples per pixel.
        threads: Cycles threads (``None``: all cores).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    objects = []
    for k, obj in enumerate(scene.objects):
        mesh = folder / f"mesh{k}.npz"
        np.savez(mesh, vertices=np.asarray(obj.vertices, np.float64),
                 faces=np.asarray(obj.faces, np.int64), normals=obj.shading_normals())
        objects.append({"mesh": str(mesh.resolve()),
                        "materials": {w: _material_for(obj, w).blender() for w in ("object", "clay")}})
    job = {"objects": objects, "environment": scene.environment.blender(folder),
           "cameras": [cv.blender_camera(c) for c in scene.cameras],
           "settings": {"spp": int(spp), "max_bounces": cv.cycles_bounces(scene.max_depth),
                        "threads": threads, "cycles": cv.CYCLES_SETTINGS,
                        "view_transform": cv.VIEW_TRANSFORM},
           "renders": [{**r, "out": str(Path(r["out"]).resolve())} for r in renders]}
    path = folder / "job.json"
    path.write_text(json.dumps(job, indent=1))
    return path


def mitsuba_dict(scene: Scene, folder: str | os.PathLike, *, material: str = "object") -> dict:
    """``scene`` for ``mi.load_dict`` (``path`` integrator, emitters hidden), each mesh written to
    ``folder`` as PLY; ``material`` is one of :data:`MATERIALS`."""
    from ..synth.meshes import write_ply
    import trimesh

    if material not in MATERIALS:
        raise ValueError(f"mitsuba_dict(): material={material!r} is not one of {MATERIALS}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    d: dict[str, Any] = {"type": "scene",
                         "integrator": {"type": "path", "max_depth": int(scene.max_depth),
                                        "hide_emitters": True},
                         "light": scene.environment.mitsuba()}
    for k, obj in enumerate(scene.objects):
        path = folder / f"mesh{k}.ply"
        if not path.is_file():
            mesh = trimesh.Trimesh(obj.vertices, obj.faces, process=False,
                                   vertex_normals=obj.shading_normals())
            write_ply(path, mesh)
        bsdf = {"object": obj.material.mitsuba(), "clay": cv.clay_bsdf(),
                "clay_principled": cv.clay_bsdf_principled()}[material]
        d[f"object{k}"] = {"type": "ply", "filename": str(path), "bsdf": bsdf}
    return d
