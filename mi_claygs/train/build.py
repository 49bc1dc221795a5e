"""What a run is made of, from its configuration: the two branches' integrators, the scene
of the surfels under the learned environment, and the optimiser's parameter groups."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np

from ..parameters import LEARNED
from ..render.clay_options import property_name
from ..surfels import SurfelSet
from .config import Config
from .schedule import position_lr


def geometry_aovs(config: Config) -> str:
    """The AOVs both branches render: the geometry the regularisers need (alpha, depth, normal;
    the distortion with its term, the median depth for its normals) and, for the shaded clay's
    prior, the blended per-surfel reflectance (``albedo``; in the reflective render the same
    channels hold the material's albedo, unused)."""
    c = config
    aovs = "alpha,depth,normal" + (",distortion" if c.loss.lambda_dist > 0 else "")
    aovs += ",median_depth" if c.loss.normal_depth == "median" else ""
    # The RGS baseline renders none: only a trained surfel albedo needs its prior.
    aovs += ",albedo" if c.surfel_clay_albedo and c.clay_enabled else ""
    return aovs


def march_properties(config: Config) -> dict[str, Any]:
    """The march's properties (hit budget, early termination) that every integrator of a run
    shares: its training branches and the renders its outputs are made from."""
    return {"max_hits": config.render.max_hits, "min_transmittance": config.render.min_transmittance}


def reflective_integrator(config: Config) -> Any:
    """The reflective branch (``claygs``) of a run."""
    import mitsuba as mi

    c = config
    return mi.load_dict({"type": "claygs", "aovs": geometry_aovs(c), "indirect": c.render.indirect,
                         "visibility": "off" if c.render.visibility == "mesh" else c.render.visibility,
                         **march_properties(c), "env_levels": c.model.env_levels})


def clay_integrator(config: Config) -> Any:
    """The clay branch of a run: the shaded clay (``claygs`` with a clay reflectance) or the
    paper's clay colour (``claygs_clay``)."""
    import mitsuba as mi

    c = config
    aovs = geometry_aovs(c)
    if c.loss.clay_branch != "shaded":
        return mi.load_dict({"type": "claygs_clay", "aovs": aovs, **march_properties(c)})
    options = c.clay_shading_options(surfel_albedo=c.surfel_clay_albedo and c.clay_enabled)
    clay = {property_name(f.name): getattr(options, f.name) for f in fields(options)
            if getattr(options, f.name) is not None}
    return mi.load_dict({"type": "claygs", "aovs": aovs, "indirect": "off", "visibility": "off", **clay,
                         **march_properties(c), "env_levels": c.model.env_levels})


def training_scene(config: Config, surfels: SurfelSet, integrator: Any) -> Any:
    """The scene a run optimises: ``surfels`` under a constant learned environment map
    (``env``, ``model.env_height`` rows at ``model.env_init``)."""
    from ..scene import environment_scene

    h = config.model.env_height
    env = np.full((h, 2 * h, 3), config.model.env_init, np.float32)
    return environment_scene(surfels, env, integrator=integrator, kappa=config.model.kappa)


def learning_rates(config: Config, radius: float, clay_params: Any) -> dict[str, float]:
    """The optimiser's groups and their learning rates: every learned row of
    :data:`~mi_claygs.parameters.SURFEL_PARAMS` (positions in scene radii, at their first
    step; the clay colour only where the clay branch trains it), the environment, and the
    shaded clay's own light (a key of ``clay_params``) when it has one."""
    c, o = config, config.optim
    learns_clay = c.clay_enabled and c.model.learn_clay and (
        c.loss.clay_branch == "colour" or c.surfel_clay_albedo)
    lrs: dict[str, float] = {}
    for p in LEARNED:
        if p.name == "clay" and not learns_clay:
            continue
        lrs[f"surfels.{p.name}"] = position_lr(c, 0, radius) if p.name == "centers" else getattr(o, p.lr_field)
    lrs["env.data"] = o.lr_env
    if c.clay_enabled and "clay_light_sh" in clay_params:
        lrs["clay_light_sh"] = o.lr_env
    return lrs


def optimizer(config: Config, params: Any, clay_params: Any, radius: float) -> Any:
    """A ``mi.ad.Adam`` over the run's groups (:func:`learning_rates`), each with its own rate."""
    import mitsuba as mi

    lrs = learning_rates(config, radius, clay_params)
    opt = mi.ad.Adam(lr=1e-3)
    for key in lrs:
        opt[key] = (clay_params if key in clay_params else params)[key]
    opt.set_learning_rate(lrs)
    return opt
