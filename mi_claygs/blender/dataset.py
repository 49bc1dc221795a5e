"""``mi-claygs-synth --renderer blender``: a synthetic dataset rendered by Cycles instead of
Mitsuba, in the same layout with the same ``scene.json`` (its ``renderer`` says Blender), so a
reconstruction can be measured on data our own renderer did not make.

The test views carry what the field's Blender datasets carry, found by name by the NeRF
loader (:mod:`mi_claygs.data.blender_maps`), with no ``normal_path`` keys: ``r_<i>_normal.exr``
(world-space normals, Z up, 0 off the object) and ``r_<i>_depth.exr`` (planar camera z, Blender's
Z-pass convention, 0 off the object).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np

from ..data.nerf import write_transforms
from ..imageio import write_exr, write_png
from . import compare as cmp
from . import conventions as cv
from . import runner
from .scene import Environment, Material, Object, Scene, write_job
from ..folders import publish_folder

#: Samples of the normal and depth pass renders (exact but for the edges).
PASS_SPP = 16


def _scene_for(config, folder: Path) -> tuple[Scene, dict, object]:
    from ..synth.environments import resolve_environment
    from ..synth.meshes import write_ply

    mesh, mesh_info = config.load_mesh()   # turned and normalised as Mitsuba's dataset has it
    write_ply(folder / "mesh_gt.ply", mesh)
    env = resolve_environment(config.env, out_dir=folder, strength=config.env_strength,
                              rotation_deg=config.env_rotation_deg, asset_dirs=config.asset_dirs)
    if env.kind == "sunsky":
        raise ValueError("--renderer blender: Mitsuba's procedural sunsky has no Blender twin; "
                         "use an --env map (studio, courtyard, a file)")
    m = config.material
    if m.anisotropic > 0:
        raise ValueError(f"--renderer blender: anisotropic materials (anisotropic="
                         f"{m.anisotropic}) have no Blender twin here; choose an isotropic one")
    material = Material(principled=cv.Principled(tuple(m.base_color), m.metallic, m.roughness,
                                                 m.specular))
    environment = (Environment("constant", strength=env.strength) if env.kind == "constant" else
                   Environment("envmap", env.path, env.strength, env.rotation_deg))
    obj = Object(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                 np.asarray(mesh.vertex_normals), material, "mesh_gt")
    return Scene((obj,), environment, (), max_depth=config.max_depth, source="synth",
                 kind="built"), mesh_info, env


def render_dataset_blender(config, out: str | os.PathLike, *, blender: runner.Blender,
                           force: bool = False, progress: bool = True,
                           threads: int | None = None) -> Path:
    """Renders the synthetic scene ``config`` (a :class:`mi_claygs.synth.SceneConfig`) with
    Cycles into ``out``, atomically (a temporary folder renamed at the end).

    Raises:
        mi_claygs.synth.DatasetExistsError: ``out`` holds something and not ``force``.
        ValueError: the scene has no Blender twin (sunsky, anisotropic material).
        runner.BlenderError: Cycles failed.
    """
    from dataclasses import replace

    from tqdm import tqdm

    from ..synth.scene import DatasetExistsError, SCENE_FILE, encode_rgba

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise DatasetExistsError(f"{str(out)!r} already exists and is not empty; pass --force "
                                 f"to replace it, or choose another --out.")
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    t0 = time.time()
    try:
        scene, mesh_info, env = _scene_for(config, tmp)
        rng = np.random.default_rng(config.seed)
        res = (config.width, config.height)
        cams = {"train": config.rig.cameras(config.views, res, rng),
                "test": config.rig.cameras(config.test_views, res, rng)}
        all_cams = cams["train"] + cams["test"]
        scene = replace(scene, cameras=tuple(all_cams))
        renders, k = [], 0
        work = tmp / ".cycles"
        for split, split_cams in cams.items():
            for i, _ in enumerate(split_cams):
                seed = config.seed * 1_000_003 + (0 if split == "train" else 500_000) + i
                base = {"camera": k, "seed": seed}
                renders.append({**base, "material": "object", "spp": config.spp,
                                "out": str(work / f"{split}_{i}_object.exr")})
                renders.append({**base, "material": "clay", "spp": config.clay_spp,
                                "out": str(work / f"{split}_{i}_clay.exr")})
                if split == "test":
                    for p in ("normal", "depth"):
                        renders.append({**base, "material": p, "spp": PASS_SPP,
                                        "out": str(work / f"{split}_{i}_{p}.exr")})
                k += 1
        job = write_job(scene, work, renders, spp=config.spp, threads=threads)
        bar = tqdm(total=len(renders), desc=f"synth {out.name} (Cycles)", unit="render",
                   disable=not progress)
        runner.run_job(blender, job, on_render=lambda _: bar.update(1))
        bar.close()
        frames: dict[str, list] = {"train": [], "test": []}
        for split, split_cams in cams.items():
            for i, cam in enumerate(split_cams):
                def read(what: str) -> np.ndarray:
                    return runner.read_render(work / f"{split}_{i}_{what}.exr")
                for what, folder in (("object", tmp / split), ("clay", tmp / "clay" / split)):
                    rgba = read(what)
                    a = rgba[..., 3:4]
                    rgb = np.where(a > 1e-4, rgba[..., :3] / np.maximum(a, 1e-4), 0.0)
                    write_png(folder / f"r_{i}.png", encode_rgba(np.concatenate([rgb, a], -1)))
                if split == "test":
                    r = cmp.from_blender(read("object"), cam, normal=read("normal"),
                                         depth=read("depth"))
                    write_exr(tmp / split / f"r_{i}_normal.exr", r.normal.astype(np.float32))
                    planar = cv.ray_distance_to_planar(r.depth, cam)
                    write_exr(tmp / split / f"r_{i}_depth.exr", planar.astype(np.float32))
                frames[split].append((f"./{split}/r_{i}", cam, {}))
        shutil.rmtree(work)
        for split, fr in frames.items():
            if fr:
                write_transforms(tmp / f"transforms_{split}.json", fr)
            else:
                (tmp / f"transforms_{split}.json").write_text(json.dumps(
                    {"camera_angle_x": math.radians(config.rig.fov_deg), "frames": []}))
        record = {"config": config.to_json(), "mesh": mesh_info, "environment": env.to_json(),
                  "renderer": {"blender": blender.version, "engine": "CYCLES",
                               "cycles_settings": cv.CYCLES_SETTINGS,
                               "max_bounces": cv.cycles_bounces(config.max_depth),
                               "clay_material": cv.BLENDER_CLAY.blender(),
                               "normal_maps": "r_<i>_normal.exr: world space, Z up",
                               "depth_maps": "r_<i>_depth.exr: planar camera z"},
                  "seconds": round(time.time() - t0, 2)}
        record["environment"]["path"] = Path(env.path).name if env.path else None
        (tmp / SCENE_FILE).write_text(json.dumps(record, indent=2))
        publish_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
