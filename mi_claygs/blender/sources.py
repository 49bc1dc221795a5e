"""What ``mi-claygs-validate SCENE`` accepts, read into a :class:`~mi_claygs.blender.scene.Scene`:

* a dataset folder written by ``mi-claygs-synth`` (its ``scene.json``, ``mesh_gt.ply``, its
  environment map and its test cameras);
* a Mitsuba XML scene: triangle meshes with a ``principled``, ``diffuse`` or ``conductor`` /
  ``roughconductor`` material, an ``envmap`` or ``constant`` emitter, ``perspective`` sensors;
* a trained run folder (``OUT/`` of ``mi-claygs-optimize``): its ``mesh.ply`` with the learned
  material (the opacity-weighted median of the surfels' albedo, metallic and roughness: one
  material for the mesh), its learned ``env.exr``, and the dataset's test cameras and photos.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ..data.cameras import Camera
from . import conventions as cv
from .scene import Environment, Material, Object, Scene


#: Mitsuba's ``max_depth`` for a trained run (its model has no interreflections).
RUN_MAX_DEPTH = 2


class SceneError(ValueError):
    """SCENE cannot be read; the message names the file and what to change."""


def detect(path: Path) -> str:
    """``'dataset'``, ``'run'`` or ``'xml'`` for ``path``.

    Raises:
        SceneError: none of them.
    """
    if path.is_file() and path.suffix.lower() == ".xml":
        return "xml"
    if path.is_dir() and (path / "scene.json").is_file() and (path / "transforms_test.json").is_file():
        return "dataset"
    if path.is_dir() and (path / "mesh.ply").is_file() and (path / "config.toml").is_file():
        return "run"
    raise SceneError(f"SCENE {str(path)!r} is neither a dataset folder written by mi-claygs-synth "
                     f"(scene.json + transforms_test.json), a Mitsuba .xml scene, nor a run "
                     f"folder of mi-claygs-optimize (mesh.ply + config.toml)")


def load(path: str | Path, work: str | Path) -> Scene:
    """Reads SCENE (see the module docstring); ``work`` is a folder for files it must write (an
    XML scene's environment map)."""
    path = Path(path)
    kind = detect(path)
    if kind == "xml":
        return from_xml(path, Path(work))
    return {"dataset": from_dataset, "run": from_run}[kind](path)


def _mesh_object(path: Path, material: Material, name: str) -> Object:
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:  # trimesh raises many kinds
        raise SceneError(f"{str(path)!r}: cannot read the mesh ({err})") from None
    if len(mesh.faces) == 0:
        raise SceneError(f"{str(path)!r} has no triangles")
    # The file's vertex normals when it has them, else trimesh's smooth ones: both renderers
    # get the same.
    return Object(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                  np.asarray(mesh.vertex_normals), material, name)


def _test_cameras(root: Path) -> tuple[list[Camera], list]:
    from ..data import nerf

    ds = nerf.load(root)
    views = ds.test or ds.train
    return [v.camera for v in views], list(views)


def from_dataset(root: Path) -> Scene:
    """A ``mi-claygs-synth`` dataset: mesh, material, environment, test cameras."""
    from .. import synth

    rec = json.loads((root / "scene.json").read_text())
    try:
        config = synth.SceneConfig.from_json(rec["config"])
        env = rec["environment"]
    except (KeyError, TypeError, ValueError) as err:
        raise SceneError(f"{str(root / 'scene.json')!r} is not a mi-claygs-synth record ({err}); "
                         f"re-render the dataset") from None
    m = config.material
    if m.anisotropic > 0:
        raise SceneError(f"{str(root)!r}: anisotropic materials have no Blender twin here "
                         f"(anisotropic={m.anisotropic}); validate an isotropic material")
    material = Material(principled=cv.Principled(tuple(m.base_color), m.metallic, m.roughness,
                                                 m.specular))
    if env["kind"] == "sunsky":
        raise SceneError(f"{str(root)!r} is lit by Mitsuba's procedural sunsky, which Blender does "
                         f"not have; render the dataset with an --env map")
    environment = (Environment("constant", strength=env["strength"]) if env["kind"] == "constant"
                   else Environment("envmap", str(root / env["path"]), env["strength"],
                                    env.get("rotation_deg", 0.0)))
    cams, _ = _test_cameras(root)
    obj = _mesh_object(root / "mesh_gt.ply", material, "mesh_gt")
    return Scene((obj,), environment, tuple(cams), max_depth=config.max_depth, source=str(root),
                 kind="dataset")


# --------------------------------------------------------------------------
#  XML scenes
# --------------------------------------------------------------------------

def _value(params, key: str, default):
    if key not in params:
        return default
    v = np.asarray(params[key], np.float64).ravel()
    return v if v.size > 1 else float(v[0])


def _material_of(bsdf, where: str) -> Material:
    import mitsuba as mi

    name = bsdf.class_name()
    p = mi.traverse(bsdf)
    if name == "Principled":
        base = np.broadcast_to(_value(p, "base_color.value", 0.5), 3)
        return Material(principled=cv.Principled(tuple(np.clip(base, 0, 1)),
                                                 float(np.clip(_value(p, "metallic.value", 0.0), 0, 1)),
                                                 float(np.clip(_value(p, "roughness.value", 0.5), 0, 1)),
                                                 float(np.clip(_value(p, "specular", 0.5), 0, 1))))
    if name == "SmoothDiffuse":
        refl = np.broadcast_to(_value(p, "reflectance.value", 0.5), 3)
        return Material(diffuse=tuple(float(c) for c in np.clip(refl, 0, 1)))
    if name in ("SmoothConductor", "RoughConductor"):
        refl = np.broadcast_to(_value(p, "specular_reflectance.value", 1.0), 3)
        alpha = _value(p, "alpha.value", _value(p, "alpha", 0.0))
        return Material(principled=cv.conductor_to_principled(refl, float(np.sqrt(max(alpha, 0)))))
    raise SceneError(f"{where}: material {name!r} has no Blender twin here; use principled, "
                     f"diffuse or (rough)conductor")


def from_xml(path: Path, work: Path) -> Scene:
    """A Mitsuba XML scene (meshes, one envmap/constant emitter, perspective sensors); its
    environment map is written to ``work/env.exr``."""
    import mitsuba as mi

    from ..properties import plugin_error_message

    try:
        scene = mi.load_file(str(path), parallel=False)
    except Exception as err:  # Mitsuba's parser raises RuntimeError with a traceback text
        raise SceneError(f"{str(path)!r}: {plugin_error_message(err)}") from None
    objects = []
    for k, shape in enumerate(scene.shapes()):
        where = f"{path.name}: shape {shape.id() or k}"
        if not shape.is_mesh() or "Surfels" in str(type(shape)):
            raise SceneError(f"{where} is not a triangle mesh; Blender gets meshes only (a surfel "
                             f"model: validate its run folder, whose mesh.ply is fused from it)")
        v = np.asarray(shape.vertex_positions_buffer(), np.float64).reshape(-1, 3)
        f = np.asarray(shape.faces_buffer(), np.int64).reshape(-1, 3)
        n = (np.asarray(shape.vertex_normals_buffer(), np.float64).reshape(-1, 3)
             if shape.has_vertex_normals() else None)
        objects.append(Object(v, f, n, _material_of(shape.bsdf(), where), shape.id() or f"shape{k}"))
    if not objects:
        raise SceneError(f"{str(path)!r} has no shapes")
    emitters = list(scene.emitters())
    if len(emitters) != 1:
        raise SceneError(f"{str(path)!r} has {len(emitters)} emitters; validate needs exactly one "
                         f"envmap or constant emitter")
    em = emitters[0]
    p = mi.traverse(em)
    name = em.class_name()
    if "data" in p and "to_world" in p:
        from ..imageio import write_exr

        data = np.asarray(p["data"], np.float32)
        h = data.shape[0]
        to_world = np.asarray(p["to_world"].matrix, np.float64).reshape(4, 4)
        try:
            cv.blender_world_euler(to_world)
        except ValueError as err:
            raise SceneError(f"{path.name}: {err}") from None
        env_file = write_exr(work / "env.exr", data[:, :2 * h, :3])
        environment = Environment("envmap", str(env_file), float(np.ravel(p["scale"])[0]),
                                  to_world=tuple(map(tuple, to_world)))
    elif "radiance.value" in p:
        rad = np.broadcast_to(_value(p, "radiance.value", 1.0), 3)
        environment = Environment("constant", color=tuple(float(c) for c in rad))
    else:
        raise SceneError(f"{path.name}: emitter {name!r} is neither an envmap nor a constant")
    cams = []
    for k, sensor in enumerate(scene.sensors()):
        sp = mi.traverse(sensor)
        if "x_fov" not in sp:
            raise SceneError(f"{path.name}: sensor {sensor.id() or k} is not perspective")
        w, h = (int(x) for x in sensor.film().size())
        tw = np.asarray(sp["to_world"].matrix, np.float64).reshape(4, 4)
        cams.append(Camera.from_mitsuba(tw, float(np.ravel(sp["x_fov"])[0]), w, h, fov_axis="x"))
    if not cams:
        raise SceneError(f"{str(path)!r} has no sensor")
    return Scene(tuple(objects), environment, tuple(cams), max_depth=_max_depth(path),
                 source=str(path), kind="xml")


def _max_depth(path: Path) -> int:
    """The XML's ``max_depth`` integer (8 when it names none)."""
    m = re.search(r'name="max_depth"\s+value="(-?\d+)"', path.read_text(errors="replace"))
    d = int(m.group(1)) if m else 8
    return d if d > 0 else 8


# --------------------------------------------------------------------------
#  Trained runs
# --------------------------------------------------------------------------

def _learned_material(surfels_path: Path) -> Material:
    from ..surfels import SurfelSet, opacity_of

    s = SurfelSet.load_ply(surfels_path)
    w = np.asarray(opacity_of(s.opacity_logits), np.float64).ravel()

    def median(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64).reshape(len(x), -1)
        if w.sum() <= 0:
            return np.median(x, 0)
        order = np.argsort(x, 0)
        out = []
        for c in range(x.shape[1]):
            xs, ws = x[order[:, c], c], w[order[:, c]]
            out.append(xs[np.searchsorted(np.cumsum(ws), 0.5 * ws.sum())])
        return np.array(out)
    return Material(principled=cv.Principled(tuple(np.clip(median(s.albedo), 0, 1)),
                                             float(np.clip(median(s.metallic)[0], 0, 1)),
                                             float(np.clip(median(s.roughness)[0], 0, 1))))


def from_run(root: Path) -> Scene:
    """A run folder: its fused mesh with the learned material and light, the dataset's test
    views (cameras and photos, the report's ground truth)."""
    from ..train import config_io

    try:
        config = config_io.load_toml(root / "config.toml")
    except Exception as err:
        raise SceneError(f"{str(root / 'config.toml')!r}: {err}") from None
    data = Path(config.data.dataset) if config.data.dataset else None
    if data is None or not (data / "transforms_train.json").is_file():
        raise SceneError(f"{str(root)!r}: its dataset {str(data)!r} is not a NeRF-synthetic folder "
                         f"here; validate runs on NeRF-synthetic / mi-claygs-synth datasets")
    for f in ("surfels.ply", "env.exr"):
        if not (root / f).is_file():
            raise SceneError(f"{str(root)!r} has no {f}; finish the run (mi-claygs-optimize "
                             f"--resume) first")
    obj = _mesh_object(root / "mesh.ply", _learned_material(root / "surfels.ply"), "mesh")
    # The learned light is a plain Mitsuba envmap (to_world = identity).
    environment = Environment("envmap", str(root / "env.exr"),
                              to_world=tuple(map(tuple, np.eye(4))))
    cams, views = _test_cameras(data)
    reference = tuple(np.concatenate([v.rgb(linear=True), v.mask()[..., None]], -1)
                      for v in views)
    model = _model_renders(root, cams)
    # The reflective branch shades with the environment only (split sum, no interreflection):
    # the path tracers get direct light only.
    return Scene((obj,), environment, tuple(cams), max_depth=RUN_MAX_DEPTH, source=str(root),
                 kind="run", reference=reference, model_renders=model)


def _model_renders(root: Path, cams: list[Camera]) -> tuple[np.ndarray, ...]:
    """The run's own test renders (``renders/test_<i>_rgb.png``, sRGB over the dataset's white
    background), when there is one of the right size for every camera; else ``()``."""
    from ..imageio import read_image

    out = []
    for i, cam in enumerate(cams):
        f = root / "renders" / f"test_{i}_rgb.png"
        if not f.is_file():
            return ()
        img = read_image(f, channels=3)
        if img.shape[:2] != (cam.height, cam.width):
            return ()
        out.append(img)
    return tuple(out)
