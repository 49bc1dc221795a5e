"""Synthetic reflective datasets rendered with Mitsuba's own ``path`` integrator.

The ground truth is independent of the surfel code: a mesh with a ``principled``
material under an environment, rendered by Mitsuba's reference path tracer, and
the same mesh as white Lambertian clay under the same light. Output layout
(NeRF-synthetic / Shiny Blender, read by :mod:`mi_claygs.data.nerf`)::

    out/transforms_train.json  transforms_test.json
    out/train/r_<i>.png                      RGBA, sRGB colour, straight alpha
    out/test/r_<i>.png
    out/test/r_<i>_normal.exr                world-space unit normals (0 = background)
    out/test/r_<i>_depth.exr                 ray distance from the camera centre (0 = bg)
    out/clay/train/r_<i>.png  clay/test/…    clay images, RGBA like the colour images
    out/mesh_gt.ply                          the rendered mesh, world frame (Z up)
    out/env_<name>.exr                       the environment map it was lit by
    out/scene.json                           the resolved SceneConfig + provenance
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..data.cameras import Camera
from ..data.nerf import write_transforms
from ..imageio import linear_to_srgb, write_exr, write_png
from .environments import Environment, resolve_environment
from .materials import CLAY_REFLECTANCE, Material, clay_bsdf_dict, resolve_material
from .meshes import check_subdivide, load_mesh, up_rotation, write_ply
from ..folders import publish_folder

SCENE_FILE = "scene.json"


class DatasetExistsError(FileExistsError):
    """The output folder already holds a dataset and ``force`` was not given."""


@dataclass(frozen=True)
class CameraRig:
    """Where the cameras are (all look at the origin, Z up).

    Attributes:
        distance: camera distance from the origin (the object fits the unit sphere).
        fov_deg: horizontal field of view in degrees.
        min_elevation_deg: lowest camera elevation.
        max_elevation_deg: highest camera elevation.
    """

    distance: float = 4.0
    fov_deg: float = 40.0
    min_elevation_deg: float = -25.0
    max_elevation_deg: float = 75.0

    def __post_init__(self) -> None:
        half = math.radians(self.fov_deg) / 2
        if self.distance <= 1.0 or math.tan(half) * self.distance < 1.05:
            raise ValueError(f"CameraRig: distance={self.distance}, fov={self.fov_deg} does not "
                             f"frame the unit sphere; increase the distance or the fov.")
        if not -90 <= self.min_elevation_deg < self.max_elevation_deg <= 90:
            raise ValueError(f"CameraRig: elevation range [{self.min_elevation_deg}, "
                             f"{self.max_elevation_deg}] must be increasing, within ±90.")

    def cameras(self, n: int, res: tuple[int, int], rng: np.random.Generator) -> list[Camera]:
        """``n`` cameras spread evenly (Fibonacci lattice) over the elevation band."""
        z0, z1 = (math.sin(math.radians(a)) for a in (self.min_elevation_deg,
                                                       self.max_elevation_deg))
        offset = rng.uniform(0, 2 * np.pi)
        golden = math.pi * (3.0 - math.sqrt(5.0))
        out = []
        for i in range(n):
            z = z0 + (z1 - z0) * (i + 0.5) / n
            r = math.sqrt(max(0.0, 1.0 - z * z))
            a = offset + golden * i
            o = self.distance * np.array([r * math.cos(a), r * math.sin(a), z])
            out.append(Camera.look_at(o, [0, 0, 0], [0, 0, 1], fov_deg=self.fov_deg,
                                      width=res[0], height=res[1]))
        return out


@dataclass(frozen=True)
class SceneConfig:
    """Everything that defines a synthetic dataset (written to ``scene.json``).

    Attributes:
        mesh: procedural name, mesh file or asset name (see :func:`load_mesh`).
        mesh_up: the source mesh's up axis, turned to +Z (``+y`` for Y-up files; see
            :data:`~mi_claygs.synth.meshes.UP_ROTATIONS`).
        mesh_subdivide: Loop subdivisions of the mesh before rendering (see
            :func:`~mi_claygs.synth.meshes.load_mesh`; 0: the mesh as it is).
        material: the object's material.
        material_name: preset the material came from (``None``: explicit).
        env: ``'studio'``, ``'sunsky'``, an HDR file or an asset name.
        env_strength: environment radiance scale.
        env_rotation_deg: environment rotation about Z.
        views: number of training views.
        test_views: number of test views (with normal and depth maps).
        width: image width.
        height: image height.
        spp: samples per pixel of the colour images.
        clay_spp: samples per pixel of the clay images (diffuse converges slower).
        max_depth: path length (Mitsuba ``max_depth``; 2 = direct light only).
        seed: seed of the camera placement and the renders.
        rig: camera placement.
        clay_reflectance: albedo of the clay material.
        asset_dirs: extra folders searched for asset meshes / environments.
    """

    mesh: str = "dimpled"
    mesh_up: str = "+z"
    mesh_subdivide: int = 0
    material: Material = field(default_factory=lambda: resolve_material("gold"))
    material_name: str | None = "gold"
    env: str = "studio"
    env_strength: float = 1.0
    env_rotation_deg: float = 0.0
    views: int = 48
    test_views: int = 8
    width: int = 128
    height: int = 128
    spp: int = 64
    clay_spp: int = 128
    max_depth: int = 8
    seed: int = 0
    rig: CameraRig = field(default_factory=CameraRig)
    clay_reflectance: float = CLAY_REFLECTANCE
    asset_dirs: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for k in ("views", "width", "height", "spp", "clay_spp", "max_depth"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"SceneConfig: {k}={getattr(self, k)} must be >= 1")
        if self.test_views < 0:
            raise ValueError(f"SceneConfig: test_views={self.test_views} must be >= 0")
        up_rotation(self.mesh_up)   # a MeshError (a ValueError) naming the known axes
        check_subdivide(self.mesh_subdivide)

    def load_mesh(self) -> tuple[object, dict]:
        """The scene's mesh, turned Z-up and normalised (:func:`~mi_claygs.synth.meshes.load_mesh`):
        the one call both renderers make."""
        return load_mesh(self.mesh, asset_dirs=self.asset_dirs, up=self.mesh_up,
                         subdivide=self.mesh_subdivide)

    def to_json(self) -> dict:
        """The fields as JSON values (``mesh_up`` and ``mesh_subdivide`` only where they change
        the mesh, so a record written before the fields existed still describes the same scene)."""
        d = asdict(self)
        if d["mesh_up"] == "+z":
            del d["mesh_up"]
        if d["mesh_subdivide"] == 0:
            del d["mesh_subdivide"]
        return d

    @classmethod
    def from_json(cls, d: dict) -> SceneConfig:
        d = dict(d)
        d["material"] = Material(**{**d["material"],
                                    "base_color": tuple(d["material"]["base_color"])})
        d["rig"] = CameraRig(**d["rig"])
        d["asset_dirs"] = tuple(d.get("asset_dirs", ()))
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in known})


def default_scene_config() -> SceneConfig:
    """The built-in default scene: a gold sphere with eight deep dimples in a studio.

    Concavities (invisible to silhouettes) under broad studio highlights, 48 + 8
    views at 128², 64 spp (clay 128): a couple of minutes on 2 CPU cores.
    """
    return SceneConfig()


# --------------------------------------------------------------------------
#  Rendering
# --------------------------------------------------------------------------

def scene_dict(mesh_file: Path, bsdf: dict, env: Environment, max_depth: int,
                integrator: dict | None = None) -> dict:
    """A ``mi.load_dict`` scene: the PLY mesh with ``bsdf``, lit by ``env``, emitters hidden."""
    return {"type": "scene",
            "integrator": integrator or {"type": "path", "max_depth": max_depth,
                                         "hide_emitters": True},
            "object": {"type": "ply", "filename": str(mesh_file), "bsdf": bsdf},
            "light": env.emitter_dict()}


def render_rgba(scene, sensor, spp: int, seed: int, integrator=None) -> tuple[np.ndarray, dict]:
    """Renders one view.

    Args:
        scene: a scene from :func:`scene_dict`.
        sensor: the camera (``Camera.sensor()``, RGBA film).
        spp: samples per pixel.
        seed: sampler seed (same seed, same image).
        integrator: optional ``aov`` integrator wrapping ``path``.

    Returns:
        ``(rgba, channels)``: straight-alpha linear RGBA ``[H, W, 4]`` and the film's
        channel groups ``{name: [H, W, C]}`` (AOVs are premultiplied by coverage).
    """
    import mitsuba as mi

    mi.render(scene, sensor=sensor, spp=spp, seed=seed, integrator=integrator)
    bmp = sensor.film().bitmap(raw=False)
    chans = {}
    for name, b in bmp.split():
        a = np.array(b, copy=True)
        chans[name] = a.reshape(a.shape[0], a.shape[1], -1).astype(np.float32)
    if integrator is not None:  # aov(path): colour is the nested integrator's
        rgba = chans["integrator"]
    else:
        rgba = chans.get("<root>", np.array(bmp, copy=True))
    rgba = np.asarray(rgba, np.float32).reshape(rgba.shape[0], rgba.shape[1], -1)[:, :, :4]
    if rgba.shape[2] != 4:
        raise RuntimeError(f"synth: the film returned {rgba.shape[2]} colour channels, expected "
                           f"RGBA; channels: {sorted(chans)}")
    a = rgba[:, :, 3:4]
    rgb = np.where(a > 1e-4, rgba[:, :, :3] / np.maximum(a, 1e-4), 0.0)
    return np.concatenate([rgb, a], 2).astype(np.float32), chans


def encode_rgba(rgba: np.ndarray) -> np.ndarray:
    """Linear straight-alpha RGBA → sRGB colour with the alpha unchanged."""
    return np.concatenate([linear_to_srgb(rgba[:, :, :3]), rgba[:, :, 3:4]], 2)


def render_dataset(config: SceneConfig, out: str | os.PathLike, *, force: bool = False,
                   progress: bool = True) -> Path:
    """Renders ``config`` into ``out`` (atomically: a temporary folder renamed at the end).

    Args:
        config: the scene.
        out: target folder; must not hold a dataset unless ``force``.
        force: replace an existing dataset.
        progress: show a tqdm progress bar.

    Returns:
        ``out``.

    Raises:
        DatasetExistsError: ``out`` exists, is not empty, and ``force`` is false.
    """
    import mitsuba as mi
    from tqdm import tqdm

    from ..runtime import check_variant

    check_variant()
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise DatasetExistsError(f"{str(out)!r} already exists and is not empty; pass --force "
                                 f"(force=True) to replace it, or choose another --out.")
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    t0 = time.time()
    try:
        mesh, mesh_info = config.load_mesh()
        mesh_file = write_ply(tmp / "mesh_gt.ply", mesh)
        env = resolve_environment(config.env, out_dir=tmp, strength=config.env_strength,
                                  rotation_deg=config.env_rotation_deg,
                                  asset_dirs=config.asset_dirs)
        rng = np.random.default_rng(config.seed)
        res = (config.width, config.height)
        cams = {"train": config.rig.cameras(config.views, res, rng),
                "test": config.rig.cameras(config.test_views, res, rng)}
        scene = mi.load_dict(scene_dict(mesh_file, config.material.bsdf_dict(), env,
                                         config.max_depth))
        clay = mi.load_dict(scene_dict(mesh_file, clay_bsdf_dict(config.clay_reflectance),
                                        env, config.max_depth))
        aov = mi.load_dict({"type": "aov", "aovs": "dd:depth,nn:sh_normal",
                            "integrator": {"type": "path", "max_depth": config.max_depth,
                                           "hide_emitters": True}})
        total = sum(len(c) for c in cams.values())
        bar = tqdm(total=total, desc=f"synth {out.name}", unit="view", disable=not progress)
        frames: dict[str, list] = {"train": [], "test": []}
        for split, split_cams in cams.items():
            for i, cam in enumerate(split_cams):
                seed = config.seed * 1_000_003 + (0 if split == "train" else 500_000) + i
                near_clip = 1e-2
                sensor = cam.sensor(near_clip=near_clip, far_clip=100.0)
                is_test = split == "test"
                rgba, chans = render_rgba(scene, sensor, config.spp, seed,
                                           aov if is_test else None)
                write_png(tmp / split / f"r_{i}.png", encode_rgba(rgba))
                extra: dict = {}
                if is_test:
                    a = np.maximum(rgba[:, :, 3:4], 1e-4)
                    hit = rgba[:, :, 3:4] > 1e-4
                    # Stored as the distance from the camera centre (Mitsuba's is from the near plane).
                    depth = cam.distance_from_center(chans["dd"][:, :, 0] / a[:, :, 0], near_clip,
                                                     hit[:, :, 0])
                    n = np.where(hit, chans["nn"] / a, 0.0)
                    n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-8)
                    write_exr(tmp / split / f"r_{i}_depth.exr", depth)
                    write_exr(tmp / split / f"r_{i}_normal.exr", n)
                    extra = {"normal_path": f"./{split}/r_{i}_normal.exr",
                             "depth_path": f"./{split}/r_{i}_depth.exr",
                             "depth_kind": "ray_distance"}
                clay_rgba, _ = render_rgba(clay, sensor, config.clay_spp, seed)
                write_png(tmp / "clay" / split / f"r_{i}.png", encode_rgba(clay_rgba))
                frames[split].append((f"./{split}/r_{i}", cam, extra))
                bar.update(1)
        bar.close()
        for split, fr in frames.items():
            if fr:
                write_transforms(tmp / f"transforms_{split}.json", fr)
            else:  # keep the layout complete for loaders that expect both files
                (tmp / f"transforms_{split}.json").write_text(json.dumps(
                    {"camera_angle_x": math.radians(config.rig.fov_deg), "frames": []}))
        record = {"config": config.to_json(), "mesh": mesh_info, "environment": env.to_json(),
                  "renderer": {"mitsuba": mi.__version__, "variant": mi.variant(),
                               "integrator": "path", "hide_emitters": True,
                               "clay_bsdf": clay_bsdf_dict(config.clay_reflectance)},
                  "seconds": round(time.time() - t0, 2)}
        # Paths relative to the dataset so the folder can be moved.
        record["environment"]["path"] = (Path(env.path).name if env.path else None)
        (tmp / SCENE_FILE).write_text(json.dumps(record, indent=2))
        publish_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def build_default_dataset(out: str | os.PathLike, *, force: bool = False,
                          progress: bool = True, **overrides) -> Path:
    """Renders :func:`default_scene_config` (with ``overrides``) into ``out`` once.

    If ``out/scene.json`` already records the same configuration, nothing is
    rendered (a cache for the optimiser and the README's main command).
    """
    config = replace(default_scene_config(), **overrides)
    out = Path(out)
    rec = out / SCENE_FILE
    if rec.is_file() and not force:
        try:
            if json.loads(rec.read_text())["config"] == json.loads(json.dumps(config.to_json())):
                return out
        except (KeyError, json.JSONDecodeError):
            pass
        raise DatasetExistsError(f"{str(out)!r} holds a different dataset than the default "
                                 f"scene; pass force=True to re-render it or choose another "
                                 f"folder.")
    return render_dataset(config, out, force=force, progress=progress)
