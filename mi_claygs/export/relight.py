"""The exported asset under another environment (``--relight ENV``).

The exported ``scene.xml`` is loaded as it is (so what is rendered is what a user gets), and its
asset is put under the new light by Mitsuba's ``path`` integrator, seen from the scene's sensors
(the dataset's test views, else its first training views). A new environment is given as
``mi-claygs-synth --env`` takes one (``studio``, ``sunsky``, an .exr/.hdr file, a Blender studio
light) and is oriented the same way (Blender's world convention for a Z-up scene), so the renders
compare pixel for pixel with the truth ``mi-claygs-synth --relight-env`` renders.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Callable

import numpy as np

from ..imageio import linear_to_srgb, write_exr, write_png
from ..folders import publish_folder

RELIGHT_DIR = "relight"


def sensors_to_render(scene, views: int = 0) -> list[tuple[str, object]]:
    """``(id, sensor)`` of the scene's test sensors, else of its training sensors (at most
    ``views``; 0: all test sensors, or 4 training sensors)."""
    sensors = [(s.id(), s) for s in scene.sensors()]
    test = [(i, s) for i, s in sensors if i.startswith("test_")]
    chosen = test or sensors[:views or 4]
    return chosen[:views] if views else chosen


def render_under(scene_path: str | os.PathLike, emitter: dict, sensor_ids: list[str] | None = None,
                 *, spp: int = 64, max_depth: int = 8, views: int = 0, seed: int = 0,
                 sensors: dict[str, object] | None = None,
                 on_view: Callable[[], None] | None = None) -> dict[str, np.ndarray]:
    """Renders the asset of an exported ``scene.xml`` under ``emitter`` (a ``mi.load_dict``
    emitter) from its sensors (:func:`sensors_to_render`, those of ``sensor_ids``) or from
    ``sensors`` ``{name: sensor}`` (RGBA films); returns ``{name: straight-alpha linear RGBA
    [H, W, 4]}``."""
    import mitsuba as mi

    exported = mi.load_file(str(scene_path), parallel=False)
    shapes = {f"shape_{i}": s for i, s in enumerate(exported.shapes())}
    scene = mi.load_dict({"type": "scene", **shapes, "light": emitter,
                          "integrator": {"type": "path", "max_depth": int(max_depth),
                                         "hide_emitters": True}})
    if sensors is not None:
        chosen = list(sensors.items())
    else:
        chosen = sensors_to_render(exported, views)
        if sensor_ids is not None:
            chosen = [(i, s) for i, s in chosen if i in sensor_ids]
    out = {}
    for sid, sensor in chosen:
        img = np.array(mi.render(scene, sensor=sensor, spp=spp, seed=seed), np.float32)
        rgb, a = img[..., :3], img[..., 3:4]
        rgb = np.where(a > 1e-4, rgb / np.maximum(a, 1e-4), 0.0)
        out[sid] = np.concatenate([rgb, a], -1).astype(np.float32)
        if on_view is not None:
            on_view()
    return out


def relight(export_dir: str | os.PathLike, env: str, *, spp: int = 64, max_depth: int = 8,
            views: int = 0, strength: float = 1.0, rotation_deg: float = 0.0, force: bool = False,
            on_view: Callable[[], None] | None = None) -> Path:
    """Renders the export in ``export_dir`` under ``env`` into ``export_dir/relight/<name>/``:
    ``<sensor id>.png`` (sRGB, straight alpha) and ``.exr`` (linear), and the environment.

    Raises:
        FileNotFoundError: no ``scene.xml`` in ``export_dir``.
        FileExistsError: ``relight/<name>`` exists and not ``force``.
        ValueError: the environment is unknown (the message lists those found).
    """
    from ..synth.environments import resolve_environment
    from ..synth.relight import relight_name
    from .mitsuba_scene import SCENE_FILE

    export_dir = Path(export_dir)
    scene_path = export_dir / SCENE_FILE
    if not scene_path.is_file():
        raise FileNotFoundError(f"{str(scene_path)!r} does not exist: --relight renders a Mitsuba "
                                f"export (--format mitsuba or all)")
    name = relight_name(env)
    out = export_dir / RELIGHT_DIR / name
    if out.exists() and not force:
        raise FileExistsError(f"{str(out)!r} already holds relit renders; pass --force to render "
                              f"them again")
    tmp = out.with_name(f".{name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        light = resolve_environment(env, out_dir=tmp, strength=strength, rotation_deg=rotation_deg)
        images = render_under(scene_path, light.emitter_dict(), spp=spp, max_depth=max_depth,
                              views=views, on_view=on_view)
        for sid, rgba in images.items():
            write_exr(tmp / f"{sid}.exr", rgba)
            write_png(tmp / f"{sid}.png", np.concatenate([linear_to_srgb(rgba[..., :3]), rgba[..., 3:]], -1))
        publish_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
