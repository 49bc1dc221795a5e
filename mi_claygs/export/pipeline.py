"""A run's folder exported: the bake once, then each format's files, and ``bake.json``.

The export folder (``RUN/export`` by default)::

    scene.xml  mesh.ply  albedo.png  metallic.png  roughness.png  env.exr    --format mitsuba
    asset.glb                                                                 --format gltf
    asset.blend                                                               --format blend
    bake.json       what was baked, how (sampler, coverage, texture size), and the files
    relight/<name>/<sensor>.png, .exr                                         --relight NAME
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from .asset import DEFAULT_FACES, BakedAsset, bake_asset
from .blend import BLEND_FILE
from .gltf import GLB_FILE, write_glb
from .mitsuba_scene import ENV_FILE, MESH_FILE, SCENE_FILE, TEXTURE_FILES, write_mitsuba
from .run import ExportError, RunAssets

#: The formats ``--format`` takes (``all``: every one that can be written here).
FORMATS = ("mitsuba", "gltf", "blend")
BAKE_FILE = "bake.json"
#: Everything an export writes (``--force`` removes these first).
EXPORT_FILES = (SCENE_FILE, MESH_FILE, *TEXTURE_FILES.values(), ENV_FILE, GLB_FILE, BLEND_FILE,
                BAKE_FILE, "relight")


def resolve_formats(spec: str) -> list[str]:
    """``mitsuba``, ``gltf``, ``blend``, comma-separated, or ``all`` (``blend`` only where a
    Blender is found)."""
    if spec == "all":
        from .blend import blender_or_none

        return ["mitsuba", "gltf"] + (["blend"] if blender_or_none() is not None else [])
    names = [s.strip() for s in spec.split(",") if s.strip()]
    bad = [n for n in names if n not in FORMATS]
    if bad or not names:
        raise ExportError(f"--format {spec!r}: use mitsuba, gltf, blend (comma-separated) or all")
    return names


def check_out(out: Path, force: bool) -> None:
    """Refuses an export folder that holds an earlier export, unless ``force`` (which removes
    that export's files, so the new files never stand beside old ones)."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {str(out)!r} is a file; give a folder")
    held = [n for n in EXPORT_FILES if (out / n).exists()]
    if held and not force:
        raise ExportError(f"{str(out)!r} already holds an export ({', '.join(held[:4])}"
                          f"{', ...' if len(held) > 4 else ''}); pass --force to replace it, or "
                          f"choose another --out")
    for n in held:
        p = out / n
        shutil.rmtree(p) if p.is_dir() else p.unlink()


def export_run(assets: RunAssets, out: str | os.PathLike, formats: Sequence[str], *,
               texture_res: int = 1024, faces: int = DEFAULT_FACES, sampling: str = "gbuffer",
               force: bool = False, stage: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Bakes ``assets`` and writes ``formats`` into ``out``; returns what ``bake.json`` holds.

    Raises:
        ExportError: ``out`` holds an earlier export and not ``force``; a format cannot be
            written (``blend`` without Blender).
    """
    out = Path(out)
    formats = list(dict.fromkeys(formats))
    if "blend" in formats:
        from .blend import find_blender_for_export

        blender = find_blender_for_export()   # fail before the bake, not after it
    check_out(out, force)
    out.mkdir(parents=True, exist_ok=True)
    say = stage or (lambda _name: None)
    t0 = time.time()
    asset: BakedAsset = bake_asset(assets.mesh, assets.surfels, assets.cameras, texture_res=texture_res,
                                   faces=faces, sampling=sampling, max_hits=assets.max_hits,
                                   kappa=assets.kappa, stage=say)
    files: list[str] = []
    if "mitsuba" in formats or "blend" in formats:
        say("Mitsuba scene")
        write_mitsuba(out, asset, assets.env_path, assets.cameras, assets.test_cameras)
        files += [SCENE_FILE, MESH_FILE, ENV_FILE] + (list(TEXTURE_FILES.values()) if asset.textured else [])
    if "gltf" in formats or "blend" in formats:
        say("glTF")
        write_glb(out, asset)
        files.append(GLB_FILE)
    if "blend" in formats:
        from .blend import write_blend

        say("Blender file")
        write_blend(blender, out)
        files.append(BLEND_FILE)
    record = {"run": str(assets.folder.resolve()),
              "dataset": str(assets.dataset.resolve()) if assets.dataset else None,
              "formats": formats, "files": files, "bake": asset.stats,
              "notes": assets.notes, "seconds": round(time.time() - t0, 1)}
    tmp = out / f"{BAKE_FILE}.tmp{os.getpid()}"
    tmp.write_text(json.dumps(record, indent=2))
    os.replace(tmp, out / BAKE_FILE)
    return record
