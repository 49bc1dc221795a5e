"""Named configurations: ``fast`` (a few minutes on 2 CPU cores), ``default`` (what a plain
``python -m mi_claygs.optimize`` runs) and ``paper`` (the paper's schedule)."""

from __future__ import annotations

from dataclasses import replace

from .config import Config


def _preset_fast() -> Config:
    c = Config()
    c.data.res = 2
    c.model.surfels = 6000
    c.model.env_height = 8
    c.render.max_hits = 128   # 32 ran out on chrome: alpha 0.68 inside the mask, holes (measured)
    c.schedule.iters = 300
    c.schedule.clay_iters = 100
    c.densify = replace(c.densify, densify_from=60, densify_until=240, densify_every=60,
                        opacity_reset_every=0, max_surfels=30000)
    c.run.checkpoint_every = 100
    c.run.mesh_every = 100
    c.run.mesh_resolution = 128
    return c


def _preset_paper() -> Config:
    c = Config()
    c.model.surfels = 100000
    c.model.env_height = 64
    c.render.max_hits = 128
    c.schedule.iters = 50000
    c.schedule.clay_iters = 10000
    c.densify = replace(c.densify, densify_from=500, densify_until=15000, densify_every=100,
                        opacity_reset_every=3000, max_surfels=1000000)
    c.optim.lr_centers_final = 0.01
    c.run.checkpoint_every = 5000
    c.run.mesh_every = 2000
    c.run.mesh_resolution = 512
    return c


def _preset_default() -> Config:
    # Sized so that `python -m mi_claygs.optimize` (dataset build included) stays within
    # 15 minutes on 2 CPU cores: 64 x 64 training renders of the 128 x 128 default scene.
    c = Config()
    c.data.res = 2
    c.model.surfels = 10000
    c.render.max_hits = 128
    c.schedule.iters = 1000
    c.schedule.clay_iters = 350
    c.densify = replace(c.densify, densify_from=100, densify_until=800, densify_every=100,
                        opacity_reset_every=0, max_surfels=40000)
    c.run.mesh_resolution = 160
    return c


#: Named presets: ``fast`` (a few minutes on 2 CPU cores), ``default`` (10-15 minutes),
#: ``paper`` (the paper's 50k iterations, clay for the first 10k).
PRESETS = {"fast": _preset_fast, "default": _preset_default, "paper": _preset_paper}


def preset(name: str) -> Config:
    """A fresh copy of a named preset."""
    if name not in PRESETS:
        raise ValueError(f"config: unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]()
