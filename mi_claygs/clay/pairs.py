"""Paired (reflective photo, clay) training data for image-to-clay translators (paper §3.2).

Per sample: a random mesh and environment (:mod:`.pair_sources`), a random object pose, camera
and environment rotation; a reflective render with Mitsuba's ``principled`` material (a random
preset's colour, metallic = 1 for 70 % of the samples and else the preset's own value - a
dielectric preset made metal gets a random tint in [0.5, 1] - roughness ~ U(0.03, 0.3)); the
matching clay render (white Lambertian ``diffuse`` of
:data:`~mi_claygs.parameters.CLAY_REFLECTANCE`, the synthetic scenes' clay, which matches
Blender's Principled clay, DESIGN.md); about 30 % of the pairs with the background removed
(white), the others in front of the environment, the same background in both images.

Everything about sample ``i`` comes from ``SeedSequence([seed, i])``, so a sample is the same
whichever worker renders it and in whatever order. The folder::

    OUT/pairs.json                   the configuration (a resumed run must match it)
    OUT/photo/<id>.png  clay/<id>.png  mask/<id>.png    sRGB, 8 bit; mask = object coverage
    OUT/records/<id>.json            one sample's record, written last: the sample is done
    OUT/manifest.jsonl               every record, one JSON object a line, sorted by id;
    OUT/manifest_train.jsonl, manifest_test.jsonl       the split: no mesh in both

A record has the columns diffusers' training scripts read (``image`` = the clay target,
``conditioning_image`` = the photo, ``text`` = the prompt) and the provenance: mesh, env,
material, camera (NeRF ``transform_matrix`` and ``camera_angle_x``), object pose, seeds.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..parameters import CLAY_REFLECTANCE
from .pair_sources import Item

CONFIG_FILE = "pairs.json"
MANIFEST = "manifest.jsonl"
SPLIT_MANIFEST = "manifest_{split}.jsonl"
DIRS = ("photo", "clay", "mask", "records")
#: The instruction recorded with every pair (OminiControl-style fine-tuning takes a text too).
PROMPT = "the same object as a white matte clay sculpture, same view, same background"
FORMAT = 3   # 2: two-sided materials; 3: consistent winding


class PairsError(ValueError):
    """A bad configuration, or an output folder that holds something else."""


@dataclass(frozen=True)
class PairsConfig:
    """What defines a set of pairs (``pairs.json``; ``count`` may grow between runs).

    Attributes:
        count: number of samples.
        meshes: the meshes (name, load spec), sorted.
        envs: the environments, sorted.
        res: image side in pixels.
        seed: the set's seed.
        test_fraction: share of the meshes held out for the test split (at least one of two).
        metallic_fraction: share of samples rendered with metallic = 1.
        roughness: range of the uniform roughness.
        background_removed: share of pairs whose background is removed (white).
        spp: samples per pixel of the reflective render.
        clay_spp: samples per pixel of the clay render.
        max_depth: Mitsuba path length.
        clay_reflectance: the clay's albedo.
        prompt: the text recorded with every pair.
    """

    count: int
    meshes: tuple[Item, ...]
    envs: tuple[Item, ...]
    res: int = 512
    seed: int = 0
    test_fraction: float = 0.1
    metallic_fraction: float = 0.7
    roughness: tuple[float, float] = (0.03, 0.3)
    background_removed: float = 0.3
    spp: int = 64
    clay_spp: int = 64
    max_depth: int = 6
    clay_reflectance: float = CLAY_REFLECTANCE
    prompt: str = PROMPT

    def __post_init__(self) -> None:
        for k in ("count", "res", "spp", "clay_spp", "max_depth"):
            if int(getattr(self, k)) < 1:
                raise PairsError(f"pairs: {k}={getattr(self, k)} must be >= 1")
        for k in ("test_fraction", "metallic_fraction", "background_removed"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise PairsError(f"pairs: {k}={getattr(self, k)} must be in [0, 1]")
        if not 0.0 <= self.roughness[0] <= self.roughness[1] <= 1.0:
            raise PairsError(f"pairs: roughness range {self.roughness} must be increasing in [0, 1]")

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, **asdict(self)}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> PairsConfig:
        d = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        d["meshes"] = tuple(Item(**m) for m in d["meshes"])
        d["envs"] = tuple(Item(**e) for e in d["envs"])
        d["roughness"] = tuple(d["roughness"])
        return cls(**d)

    def identity(self) -> dict[str, Any]:
        """Everything but ``count``: what a resumed run must share."""
        d = json.loads(json.dumps(self.to_json()))
        d.pop("count")
        return d

    def test_meshes(self) -> frozenset[str]:
        """The held-out meshes: a seeded draw of ``test_fraction`` of them (at least one when
        there are two or more, never all)."""
        names = [m.name for m in self.meshes]
        if len(names) < 2 or self.test_fraction == 0:
            return frozenset()
        n = min(len(names) - 1, max(1, round(self.test_fraction * len(names))))
        order = np.random.default_rng(np.random.SeedSequence([self.seed, 2**31 - 1])).permutation(len(names))
        return frozenset(names[k] for k in order[:n])


def sample_id(i: int) -> str:
    return f"{i:06d}"


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation ``[3, 3]`` (a normalised Gaussian quaternion)."""
    from ..rotations import quat_to_matrix

    return quat_to_matrix(rng.normal(size=(1, 4)))[0]


def sample_spec(config: PairsConfig, i: int) -> dict[str, Any]:
    """The random choices of sample ``i`` (JSON-able; a function of ``config`` and ``i`` only)."""
    from ..synth.materials import PRESETS

    rng = np.random.default_rng(np.random.SeedSequence([config.seed, i]))
    mesh = config.meshes[int(rng.integers(len(config.meshes)))]
    env = config.envs[int(rng.integers(len(config.envs)))]
    preset = sorted(PRESETS)[int(rng.integers(len(PRESETS)))]
    base = PRESETS[preset]
    metallic = 1.0 if rng.random() < config.metallic_fraction else float(base.metallic)
    colour = list(base.base_color)
    if metallic == 1.0 and base.metallic < 1.0:   # a dielectric's colour made metal: a tinted metal
        colour = rng.uniform(0.5, 1.0, 3).tolist()
    roughness = float(rng.uniform(*config.roughness))
    pose = np.eye(4)
    pose[:3, :3] = random_rotation(rng)
    fov = float(rng.uniform(30.0, 50.0))
    az, el = rng.uniform(0, 2 * np.pi), math.radians(rng.uniform(-20.0, 60.0))
    # The unit sphere filling 75-95 % of the frame.
    dist = 1.0 / math.sin(math.radians(fov) / 2) / rng.uniform(0.75, 0.95)
    origin = dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return {"index": i, "mesh": mesh.name, "env": env.name,
            "env_rotation_deg": float(rng.uniform(0, 360)), "env_strength": float(rng.uniform(0.8, 1.5)),
            "material": {"preset": preset, "base_color": colour, "metallic": metallic,
                         "roughness": roughness, "specular": float(base.specular)},
            "background": "removed" if rng.random() < config.background_removed else "kept",
            "object_to_world": pose.tolist(), "camera_origin": origin.tolist(), "fov_deg": fov,
            "seed": int(rng.integers(2**31 - 1)), "sample_seed": [config.seed, i]}


@dataclass
class _Worker:
    """A worker process's state: the variant it set, its cached meshes and environments."""

    variant: str | None = None
    meshes: dict[str, Path] = field(default_factory=dict)
    envs: dict[str, Any] = field(default_factory=dict)


_STATE = _Worker()


def _mesh_file(out: Path, item: Item) -> Path | None:
    """The normalised PLY of ``item`` (converted once), or ``None`` if it is no surface mesh."""
    from ..synth.meshes import MeshError, load_mesh, write_ply

    if item.name not in _STATE.meshes:
        path = out / ".cache" / "meshes" / f"{item.name}.ply"
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            try:
                write_ply(path, _consistent(load_mesh(item.spec)[0]))
            except (MeshError, ValueError):
                path = None
        _STATE.meshes[item.name] = path
    return _STATE.meshes[item.name]


def _consistent(mesh):
    """``mesh`` with consistently wound faces; unmerged (flat shading) where its smooth vertex
    normals still cancel out (a cube of eight shared corners with shuffled winding rendered black:
    its normals were zero)."""
    mesh = mesh.copy()
    mesh.fix_normals()
    n = np.asarray(mesh.vertex_normals)
    if not (np.isfinite(n).all() and (np.linalg.norm(n, axis=1) > 0.5).all()):
        mesh.unmerge_vertices()
    return mesh


def _usable_mesh(out: Path, config: PairsConfig, name: str) -> tuple[Item, Path, list[str]]:
    """The drawn mesh, or, if it does not load (a point cloud, a broken file), the next one in the
    list that does: the same for every worker, since it depends on the files only."""
    k = [m.name for m in config.meshes].index(name)
    skipped = []
    for step in range(len(config.meshes)):
        item = config.meshes[(k + step) % len(config.meshes)]
        path = _mesh_file(out, item)
        if path is not None:
            return item, path, skipped
        skipped.append(item.name)
    raise PairsError(f"pairs: none of the {len(config.meshes)} meshes is a surface mesh trimesh "
                     f"can read; check --meshes")


def _environment(out: Path, item: Item):
    from dataclasses import replace

    from ..synth.environments import resolve_environment

    if item.name not in _STATE.envs:
        import mitsuba as mi

        from ..imageio import read_image

        folder = out / ".cache" / "envs" / item.name
        folder.mkdir(parents=True, exist_ok=True)
        env = resolve_environment(item.spec, out_dir=folder)
        if env.path is not None:
            # As Radiance .hdr: Mitsuba decodes an EXR on OpenEXR's thread pool, which hung in
            # worker processes with one thread (both workers waiting in readPixels).
            hdr = folder / "env.hdr"
            tmp = folder / f"env.tmp{os.getpid()}.hdr"   # the extension names the format
            mi.Bitmap(read_image(env.path, channels=3)).write(str(tmp))
            os.replace(tmp, hdr)
            env = replace(env, path=str(hdr))
        _STATE.envs[item.name] = env
    return _STATE.envs[item.name]


def render_pair(job: tuple[str, dict, int, int | None]) -> dict[str, Any]:
    """Renders and writes sample ``i`` (a scheduler job: ``(out, config json, i, threads)``).

    Images are written atomically and the record last, so a killed job leaves either a
    finished sample or none. Returns the record.
    """
    from dataclasses import replace

    import mitsuba as mi

    from ..data.cameras import Camera
    from ..imageio import linear_to_srgb, write_png
    from ..registration import set_variant
    from ..synth.materials import Material, clay_bsdf_dict
    from ..synth.scene import render_rgba

    out_s, cfg_json, i, threads = job
    out, config = Path(out_s), PairsConfig.from_json(cfg_json)
    if _STATE.variant is None or mi.variant() != _STATE.variant:
        _STATE.variant = set_variant(cfg_json.get("variant", "llvm_ad_rgb"), threads=threads)
    spec = sample_spec(config, i)
    mesh, mesh_file, skipped = _usable_mesh(out, config, spec["mesh"])
    spec["mesh"] = mesh.name
    if skipped:
        spec["meshes_skipped"] = skipped
    env_item = {e.name: e for e in config.envs}[spec["env"]]
    env = replace(_environment(out, env_item), rotation_deg=spec["env_rotation_deg"],
                  strength=spec["env_strength"])
    m = spec["material"]
    material = Material(tuple(m["base_color"]), metallic=m["metallic"], roughness=m["roughness"],
                        specular=m["specular"])
    cam = Camera.look_at(np.array(spec["camera_origin"]), [0, 0, 0], [0, 0, 1],
                         fov_deg=spec["fov_deg"], width=config.res, height=config.res)
    sensor = cam.sensor(near_clip=1e-2, far_clip=100.0)

    def scene(bsdf: dict | None):
        d = {"type": "scene", "light": env.emitter_dict(),
             "integrator": {"type": "path", "max_depth": config.max_depth,
                            "hide_emitters": bsdf is not None}}
        if bsdf is not None:
            # Two-sided: open surfaces and meshes wound inside out (common in Objaverse) would
            # show black back faces in both images.
            d["object"] = {"type": "ply", "filename": str(mesh_file),
                           "bsdf": {"type": "twosided", "bsdf": bsdf},
                           "to_world": mi.ScalarTransform4f(spec["object_to_world"])}
        # Serial: a parallel load of an EXR can deadlock in a worker thread (README troubleshooting).
        return mi.load_dict(d, parallel=False)

    photo, _ = render_rgba(scene(material.bsdf_dict()), sensor, config.spp, spec["seed"])
    clay, _ = render_rgba(scene(clay_bsdf_dict(config.clay_reflectance)), sensor,
                          config.clay_spp, spec["seed"] + 1)
    alpha = photo[:, :, 3:4]
    if spec["background"] == "kept":
        bg, _ = render_rgba(scene(None), sensor, 4, spec["seed"] + 2)
        bg = bg[:, :, :3]
    else:
        bg = np.ones_like(photo[:, :, :3])
    sid = sample_id(i)
    files = {k: f"{k}/{sid}.png" for k in ("photo", "clay", "mask")}
    write_png(out / files["photo"], linear_to_srgb(photo[:, :, :3] * alpha + bg * (1 - alpha)))
    # The clay's coverage is the photo's (same mesh, camera and pixel filter).
    write_png(out / files["clay"], linear_to_srgb(clay[:, :, :3] * alpha + bg * (1 - alpha)))
    write_png(out / files["mask"], alpha)
    record = {"id": sid, "split": "test" if mesh.name in config.test_meshes() else "train",
              "image": files["clay"], "conditioning_image": files["photo"], "text": config.prompt,
              **files, **spec, "mesh_source": mesh.spec, "env_source": env_item.spec,
              "camera": {"transform_matrix": cam.c2w_opengl.tolist(),
                         "camera_angle_x": math.radians(spec["fov_deg"]),
                         "width": config.res, "height": config.res}}
    _write_json(out / "records" / f"{sid}.json", record)
    return record


def _write_json(path: Path, obj: Any, *, lines: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    text = "".join(json.dumps(o) + "\n" for o in obj) if lines else json.dumps(obj, indent=1)
    tmp.write_text(text)
    os.replace(tmp, path)


def finished(out: Path, i: int) -> bool:
    """Sample ``i``'s record and images exist (the record is written last)."""
    sid = sample_id(i)
    return (out / "records" / f"{sid}.json").is_file() and all(
        (out / d / f"{sid}.png").is_file() for d in ("photo", "clay", "mask"))


def prepare(out: str | os.PathLike, config: PairsConfig, *, force: bool = False) -> Path:
    """Checks (or claims) ``out`` for ``config`` and removes what killed jobs left.

    Raises:
        PairsError: ``out`` holds other files or pairs of another configuration, and not
            ``force`` (which removes the earlier pairs).
    """
    import shutil

    out = Path(out)
    rec = out / CONFIG_FILE
    if out.exists() and not out.is_dir():
        raise PairsError(f"--out {str(out)!r} is a file; name a folder")
    if rec.is_file():
        try:
            old = PairsConfig.from_json(json.loads(rec.read_text()))
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise PairsError(f"{rec} is unreadable ({e}); remove the folder or pass --force") from None
        if old.identity() != config.identity() and not force:
            diff = sorted(k for k, v in config.identity().items() if old.identity().get(k) != v)
            raise PairsError(f"--out {str(out)!r} holds pairs of another configuration (differs "
                             f"in {diff}); pass --force to replace them or choose another --out")
    elif out.is_dir() and any(out.iterdir()) and not force:
        raise PairsError(f"--out {str(out)!r} is not empty and holds no {CONFIG_FILE}; choose "
                         f"another folder or pass --force to empty it")
    if force and out.is_dir() and (not rec.is_file() or old.identity() != config.identity()):
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    for d in DIRS:
        for tmp in (out / d).glob("*.tmp*") if (out / d).is_dir() else ():
            tmp.unlink()
        for tmp in (out / d).glob(".*.tmp*") if (out / d).is_dir() else ():
            tmp.unlink()
    _write_json(rec, config.to_json())
    return out


def write_manifests(out: str | os.PathLike, count: int) -> dict[str, int]:
    """``manifest.jsonl`` and the split manifests from the records of samples ``0..count-1``."""
    out = Path(out)
    records = [json.loads((out / "records" / f"{sample_id(i)}.json").read_text())
               for i in range(count) if finished(out, i)]
    _write_json(out / MANIFEST, records, lines=True)
    counts = {}
    for split in ("train", "test"):
        part = [r for r in records if r["split"] == split]
        _write_json(out / SPLIT_MANIFEST.format(split=split), part, lines=True)
        counts[split] = len(part)
    return counts


def generate(out: str | os.PathLike, config: PairsConfig, *, scheduler: str = "dask",
             workers: int = 1, force: bool = False, progress: bool = True,
             variant: str = "llvm_ad_rgb") -> dict[str, Any]:
    """Renders the samples of ``config`` that ``out`` does not hold yet, then the manifests.

    Args:
        out: the output folder (resumed when it holds the same configuration).
        config: the pairs.
        scheduler, workers: where to render (:mod:`mi_claygs.scheduler`).
        force: replace pairs of another configuration.
        progress: a progress bar.
        variant: Mitsuba variant of the renders.

    Returns:
        ``{"rendered", "skipped", "seconds", "pairs_per_second", "train", "test"}``.
    """
    from ..scheduler import run_jobs

    out = prepare(out, config, force=force)
    todo = [i for i in range(config.count) if not finished(out, i)]
    threads = max(1, (os.cpu_count() or 1) // workers) if scheduler == "dask" else None
    cfg = {**config.to_json(), "variant": variant}
    t0 = time.perf_counter()
    run_jobs(render_pair, [(str(out.resolve()), cfg, i, threads) for i in todo], spec=scheduler,
             workers=workers, progress=progress, desc=f"pairs {out.name}", unit="pair",
             initial=config.count - len(todo), total=config.count)
    seconds = time.perf_counter() - t0
    counts = write_manifests(out, config.count)
    return {"rendered": len(todo), "skipped": config.count - len(todo), "seconds": seconds,
            "pairs_per_second": len(todo) / seconds if todo and seconds > 0 else None, **counts}


def contact_sheet(out: str | os.PathLike, path: str | os.PathLike, *, count: int = 8,
                  side: int = 160) -> Path:
    """A picture of the first ``count`` finished pairs: photo above clay, labelled with the mesh,
    material and background; written atomically to ``path`` (PNG)."""
    from ..figures import Panel, grid
    from ..imageio import read_image, resize, write_png

    def thumb(file: Path) -> np.ndarray:
        img = read_image(file, channels=3)
        return resize(img, side, side) if img.shape[1] > side else img

    out = Path(out)
    recs = [json.loads(p.read_text()) for p in sorted((out / "records").glob("*.json"))[:count]]
    if not recs:
        raise PairsError(f"{str(out)!r} holds no finished pair yet")
    cols = []
    for r in recs:
        m = r["material"]
        title = f"{r['id']} {r['mesh']} m{m['metallic']:.0f} r{m['roughness']:.2f}"
        cols.append((Panel(title, thumb(out / r["photo"])),
                     Panel(f"clay ({r['split']}, bg {r['background']})", thumb(out / r["clay"]))))
    rows = [[c[0] for c in cols], [c[1] for c in cols]]
    return write_png(path, grid(rows, side=side, title=f"{len(recs)} pairs of {out.name}"))
