"""Building Mitsuba scenes around a :class:`~mi_claygs.surfels.SurfelSet` from Python."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .surfels import SurfelSet


def surfels_shape(surfels: SurfelSet, *, kappa: float = 3.0, proxy: str = "quad") -> Any:
    """A ``surfels`` shape holding ``surfels`` (for ``mi.load_dict`` scene dicts), traced
    through ``proxy`` (``"quad"`` or ``"triangle"``, see the shape's documentation).

    Requires :func:`mi_claygs.register` for the active variant.
    """
    import mitsuba as mi

    shape = mi.load_dict({"type": "surfels", "count": 1, "kappa": kappa, "proxy": proxy})
    shape.set_surfels(surfels)
    return shape


def perspective_sensor(origin: Sequence[float], target: Sequence[float] = (0, 0, 0),
                       up: Sequence[float] = (0, 0, 1), *, fov: float = 40.0,
                       width: int = 64, height: int | None = None,
                       spp: int = 1) -> dict:
    """A ``perspective`` sensor dict with an ``hdrfilm`` and a box filter."""
    import mitsuba as mi

    return {
        "type": "perspective", "fov": fov, "fov_axis": "x",
        "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=list(target), up=list(up)),
        "sampler": {"type": "independent", "sample_count": spp},
        "film": {"type": "hdrfilm", "width": width, "height": height or width,
                 "rfilter": {"type": "box"}, "pixel_format": "rgb"},
    }


def surfel_scene(surfels: SurfelSet | Any, *, integrator: dict | None = None,
                 sensors: Sequence[dict] | None = None, extra: dict | None = None,
                 kappa: float = 3.0) -> Any:
    """A scene with one ``surfels`` shape, an integrator and sensors.

    Args:
        surfels: a :class:`SurfelSet` or an existing ``surfels`` shape.
        integrator: integrator dict (default ``claygs_clay`` with alpha, depth, normal).
        sensors: sensor dicts (default: one 64x64 view from (0, -4, 1.5); ``()``: none).
        extra: further scene entries (emitters, shapes) by name.
    """
    import mitsuba as mi

    shape = surfels_shape(surfels, kappa=kappa) if isinstance(surfels, SurfelSet) else surfels
    d: dict = {"type": "scene", "surfels": shape,
               "integrator": integrator or {"type": "claygs_clay", "aovs": "alpha,depth,normal"}}
    for i, s in enumerate(sensors if sensors is not None else [perspective_sensor((0, -4, 1.5))]):
        d[f"sensor_{i}"] = s
    d.update(extra or {})
    return mi.load_dict(d)


def environment_scene(surfels: SurfelSet, env: np.ndarray, *, integrator: Any,
                      kappa: float = 3.0) -> Any:
    """A scene of ``surfels`` (the shape ``surfels``) lit by the environment map ``env``
    [H, 2H, 3] (linear, an ``envmap`` emitter named ``env``), rendered by ``integrator``
    (a dict or an integrator); no sensors (pass one to ``mi.render``)."""
    import mitsuba as mi

    return surfel_scene(surfels, integrator=integrator, sensors=(), kappa=kappa,
                        extra={"env": {"type": "envmap", "bitmap": mi.Bitmap(env)}})
