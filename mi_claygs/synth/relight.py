"""The ground truth of a synthetic dataset under other, unseen environments (``--relight-env``).

For each environment, the dataset's test views of its true mesh and material rendered again by
Mitsuba's ``path`` integrator, exactly as the photos were but under that light; the reference a
relightable export (``mi-claygs-export --relight``) is compared with::

    out/relight/<name>/test/r_<i>.png     RGBA, sRGB colour, straight alpha (like test/r_<i>.png)
    out/relight/<name>/test/r_<i>.exr     the same, linear (straight alpha)
    out/relight/<name>/env_<name>.exr     the environment (oriented as the dataset's own)
    out/relight/<name>/relight.json       the environment and how it was rendered

``<name>`` is the environment's name as given (``sunsky``, ``forest``, a file's stem).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path


from ..imageio import write_exr, write_png
from .environments import resolve_environment
from ..folders import publish_folder

RELIGHT_DIR = "relight"


def relight_name(spec: str) -> str:
    """The folder name of an environment given as ``spec`` (a name, or a file's stem)."""
    return Path(spec).stem if Path(spec).suffix else spec


def relit_views(dataset: str | os.PathLike, name: str) -> list[Path]:
    """The relit test images of ``dataset`` under the environment ``name`` (PNG, in order)."""
    folder = Path(dataset) / RELIGHT_DIR / name / "test"
    return sorted(folder.glob("r_*.png"), key=lambda p: int(p.stem.split("_")[1]))


def holds_scene(dataset: str | os.PathLike, config) -> bool:
    """Whether ``dataset`` already holds the synthetic scene ``config`` (its ``scene.json``)."""
    from .scene import SCENE_FILE

    record = Path(dataset) / SCENE_FILE
    try:
        return json.loads(record.read_text())["config"] == json.loads(json.dumps(config.to_json()))
    except (OSError, KeyError, json.JSONDecodeError):
        return False


def render_relit(dataset: str | os.PathLike, env: str, *, strength: float = 1.0,
                 rotation_deg: float = 0.0, spp: int | None = None, force: bool = False,
                 progress: bool = True) -> Path:
    """Renders the test views of a synthetic ``dataset`` (written by :func:`render_dataset`)
    under the environment ``env`` into ``dataset/relight/<name>/`` (see the module doc).

    Args:
        dataset: the dataset's folder (its ``scene.json``, ``mesh_gt.ply``, test cameras).
        env: as ``--env``: ``studio``, ``sunsky``, an .exr/.hdr file, a Blender studio light.
        strength, rotation_deg: the environment's scale and rotation about Z.
        spp: samples per pixel (default: the dataset's).
        force: replace an existing ``relight/<name>``.
        progress: a progress bar.

    Raises:
        ValueError: not a synthetic dataset, or the environment is unknown.
        FileExistsError: ``relight/<name>`` exists and not ``force``.
    """
    import mitsuba as mi
    from tqdm import tqdm

    from ..data.loaders import load_dataset
    from .scene import SCENE_FILE, SceneConfig, encode_rgba, render_rgba, scene_dict

    dataset = Path(dataset)
    record = dataset / SCENE_FILE
    if not record.is_file() or not (dataset / "mesh_gt.ply").is_file():
        raise ValueError(f"{str(dataset)!r} is not a dataset of mi-claygs-synth (no {SCENE_FILE} "
                         f"and mesh_gt.ply): only a synthetic scene can be rendered under another light")
    config = SceneConfig.from_json(json.loads(record.read_text())["config"])
    name = relight_name(env)
    out = dataset / RELIGHT_DIR / name
    if out.exists() and not force:
        raise FileExistsError(f"{str(out)!r} already holds relit views; pass --force to render "
                              f"them again")
    cameras = [v.camera for v in load_dataset(dataset).test]
    if not cameras:
        raise ValueError(f"{str(dataset)!r} has no test views to relight; render it with --test-views N")
    tmp = out.with_name(f".{name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        light = resolve_environment(env, out_dir=tmp, strength=strength, rotation_deg=rotation_deg,
                                    asset_dirs=config.asset_dirs)
        scene = mi.load_dict(scene_dict(dataset / "mesh_gt.ply", config.material.bsdf_dict(), light,
                                        config.max_depth))
        spp = int(spp or config.spp)
        for i, cam in enumerate(tqdm(cameras, desc=f"relight {name}", unit="view", disable=not progress)):
            seed = config.seed * 1_000_003 + 700_000 + i
            rgba, _ = render_rgba(scene, cam.sensor(near_clip=1e-2, far_clip=100.0), spp, seed)
            write_png(tmp / "test" / f"r_{i}.png", encode_rgba(rgba))
            write_exr(tmp / "test" / f"r_{i}.exr", rgba)
        info = {"environment": {**light.to_json(), "path": Path(light.path).name if light.path else None},
                "spp": spp, "max_depth": config.max_depth, "views": len(cameras),
                "renderer": {"mitsuba": mi.__version__, "variant": mi.variant(), "integrator": "path"}}
        (tmp / "relight.json").write_text(json.dumps(info, indent=2))
        publish_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
