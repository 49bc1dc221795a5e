"""The ``.blend`` export: Blender itself imports ``asset.glb`` (its glTF importer turns glTF's
Y-up back into Z-up and builds a Principled BSDF from the PBR material), lights it with the
learned ``env.exr`` as the world (rotated so that Blender shows it as Mitsuba's ``envmap`` did in
the run: :func:`mi_claygs.blender.conventions.blender_world_euler`), and saves ``asset.blend``
with the textures packed. Blender is found and run by :mod:`mi_claygs.blender.runner`
(``bash setup.sh --with blender``); it runs :mod:`.blend_script` in a subprocess.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .run import ExportError

SCRIPT = Path(__file__).with_name("blend_script.py")
BLEND_FILE = "asset.blend"


def blender_or_none():
    """The Blender :func:`mi_claygs.blender.runner.find_blender` finds, or ``None``."""
    try:
        from ..blender.runner import BlenderError, find_blender
    except ImportError:
        return None
    try:
        return find_blender("auto")
    except BlenderError:
        return None


def find_blender_for_export():
    """The Blender to write ``asset.blend`` with.

    Raises:
        ExportError: none is installed (how to install one; the other formats need none).
    """
    try:
        from ..blender.runner import BlenderError, find_blender
    except ImportError:
        raise ExportError("--format blend needs mi_claygs.blender, which this installation lacks; "
                          "use --format mitsuba,gltf (Blender opens asset.glb: File > Import > glTF)") from None
    try:
        return find_blender("auto")
    except BlenderError as e:
        raise ExportError(f"--format blend needs Blender: {e}; or use --format mitsuba,gltf "
                          f"(Blender opens asset.glb: File > Import > glTF 2.0)") from None


def write_blend(blender, folder: str | os.PathLike, *, timeout: float = 600.0) -> Path:
    """Writes ``folder/asset.blend`` from ``folder/asset.glb`` and ``folder/env.exr``."""
    from ..blender.conventions import blender_world_euler, envmap_for_cycles
    from ..imageio import read_image, write_exr
    from .gltf import GLB_FILE
    from .mitsuba_scene import ENV_FILE

    folder = Path(folder).resolve()
    target = folder / BLEND_FILE
    tmp = folder / f"asset.tmp{os.getpid()}.blend"
    # Cycles samples a map's rows elsewhere than Mitsuba: a small learned map is resampled so that
    # Blender shows what the run saw (the Mitsuba scene keeps env.exr as it is).
    env = Path(tempfile.mkdtemp()) / "env_cycles.exr"
    write_exr(env, envmap_for_cycles(read_image(folder / ENV_FILE, channels=3)))
    job = {"glb": str(folder / GLB_FILE), "env": str(env),
           "rotation_euler": blender_world_euler(np.eye(4)), "blend": str(tmp)}
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(job, f)
    try:
        if blender.kind == "python":
            cmd = [blender.path, str(SCRIPT), f.name]
        else:
            cmd = [blender.path, "-b", "--factory-startup", "--python", str(SCRIPT), "--", f.name]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        errors = [line.split(None, 1)[-1] for line in res.stdout.splitlines()
                  if line.startswith("MI_CLAYGS_ERROR")]
        if res.returncode != 0 or errors or not tmp.is_file():
            tail = " | ".join((res.stderr.strip().splitlines() or res.stdout.strip().splitlines())[-3:])
            raise ExportError(f"Blender ({blender.path}) could not write {BLEND_FILE}: "
                              f"{errors[0] if errors else tail}")
        os.replace(tmp, target)
    except subprocess.TimeoutExpired:
        raise ExportError(f"Blender ran past {timeout:.0f} s writing {BLEND_FILE}") from None
    finally:
        os.unlink(f.name)
        tmp.unlink(missing_ok=True)
        shutil.rmtree(env.parent, ignore_errors=True)   # packed into the .blend
    return target
