"""Named configurations: ``fast`` (a few minutes on 2 CPU cores), ``default`` (what a plain
``python -m mi_claygs.optimize`` runs) and ``paper`` (the paper's schedule).

Each is the fields it sets over the schema's defaults, by section, as a config file would
hold them (``--preset NAME`` is applied first, then ``--config FILE``, then the options)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from .config import Config

#: Each preset's fields, by section, over :class:`~mi_claygs.train.config.Config`'s defaults.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "fast": {
        "data": {"res": 2},
        # max_hits 32 ran out on chrome: alpha 0.68 inside the mask, holes (measured).
        "model": {"surfels": 6000, "env_height": 8}, "render": {"max_hits": 128},
        "schedule": {"iters": 300, "clay_iters": 100},
        "densify": {"densify_from": 60, "densify_until": 240, "densify_every": 60,
                    "opacity_reset_every": 0, "max_surfels": 30000},
        "run": {"checkpoint_every": 100, "mesh_every": 100, "mesh_resolution": 128},
    },
    # Sized so that `python -m mi_claygs.optimize` (dataset build included) stays within 15
    # minutes on 2 CPU cores: 64 x 64 training renders of the 128 x 128 default scene.
    "default": {
        "data": {"res": 2}, "model": {"surfels": 10000}, "render": {"max_hits": 128},
        "schedule": {"iters": 1000, "clay_iters": 350},
        "densify": {"densify_from": 100, "densify_until": 800, "densify_every": 100,
                    "opacity_reset_every": 0, "max_surfels": 40000},
        # The geometry at a third of 2DGS's rates: the carved start is already near the surface
        # and the short schedule's steps went into inward drift (chosen on the development set,
        # two seeds: docs/protocol.md, "Slower geometry as the default").
        "optim": {"lr_centers": 5e-5, "lr_quaternions": 3e-4},
        "run": {"mesh_resolution": 160},
    },
    # The paper's 50k iterations, clay for the first 10k.
    "paper": {
        "model": {"surfels": 100000, "env_height": 64}, "render": {"max_hits": 128},
        "schedule": {"iters": 50000, "clay_iters": 10000},
        "densify": {"densify_from": 500, "densify_until": 15000, "densify_every": 100,
                    "opacity_reset_every": 3000, "max_surfels": 1000000},
        "optim": {"lr_centers_final": 0.01},
        "run": {"checkpoint_every": 5000, "mesh_every": 2000, "mesh_resolution": 512},
    },
}


def preset(name: str) -> Config:
    """A fresh configuration of the named preset."""
    if name not in PRESETS:
        raise ValueError(f"config: unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    c = Config()
    for section, values in PRESETS[name].items():
        setattr(c, section, replace(getattr(c, section), **values))
    return c
