"""Named models: ``--method default`` (ours, the evidence's setting), ``paper`` (the paper's
model) and ``rgs`` (the Reflective Gaussian Splatting baseline, no clay).

A method is the model a run trains -- which clay branch, how strong the normal consistency, whether
the start is carved with the clay -- and is orthogonal to the preset (``--preset``: how long and how
large the schedule is; no preset sets a method's field). Each method is the fields it sets, by
section, as a config file would hold them; the name itself is recorded in ``model.method`` of the
run's ``config.toml``. The order of resolution: the preset, then the config file (with its own
method, if it names one), then ``--method``, then the other options, which override single fields
(:func:`deviations` lists them, and the start line says so).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from .config import Config, ModelConfig, choices_of

#: Each method's fields, by section, over the schema's defaults (which are ``default``'s).
#: ``paper``: the clay branch is each surfel's learned clay colour, composited (the paper's
#: Î_clay), the 2DGS normal consistency at its weight 0.05 across depth edges, the start the
#: uncarved visual hull (docs/experiments/optimiser.md: "The paper's model is ..."; the paper's
#: λ_clay 1, λ_dssim 0.8, detaching p, t, s with N_smooth are also the schema's defaults).
#: ``rgs``: no clay read at all (no clay loss, no carving).
METHODS: dict[str, dict[str, dict[str, Any]]] = {
    "default": {},
    "paper": {"loss": {"clay_branch": "colour", "lambda_normal": 0.05, "normal_edges": "keep"},
              "model": {"init_carve": 0.0}},
    "rgs": {"loss": {"lambda_clay": 0.0}, "model": {"init_carve": 0.0}},
}

def _check(name: str) -> None:
    allowed = choices_of(ModelConfig, "method")
    if name not in METHODS or name not in allowed:
        raise ValueError(f"config: unknown method {name!r}; choose one of {', '.join(allowed)} "
                         f"(--method)")


def _touched() -> set[tuple[str, str]]:
    """(section, field) pairs that some method sets."""
    return {(s, k) for m in METHODS.values() for s, fields_ in m.items() for k in fields_}


def method_fields(name: str) -> dict[str, Any]:
    """The flat ``field -> value`` a method sets (``model.method`` included)."""
    _check(name)
    flat = {k: v for section in METHODS[name].values() for k, v in section.items()}
    return {"method": name, **flat}


def apply_method(config: Config, name: str) -> Config:
    """Sets ``config``'s fields to the method's: its own values where it sets them, the schema's
    defaults where another method would have set them (so a second method replaces the first,
    whatever came before), and ``model.method``. Returns ``config``.

    Raises:
        ValueError: an unknown method (names the known ones).
    """
    _check(name)
    fresh = Config()
    for section, key in _touched():
        value = METHODS[name].get(section, {}).get(key, getattr(getattr(fresh, section), key))
        setattr(config, section, replace(getattr(config, section), **{key: value}))
    config.model = replace(config.model, method=name)
    return config


def deviations(config: Config) -> list[str]:
    """The fields where ``config`` differs from its method (``"lambda_normal 0.5 (paper: 0.05)"``):
    options given after ``--method``. Empty when the run is the method as named."""
    name = config.model.method
    _check(name)
    probe = apply_method(Config(), name)
    out = []
    for section, key in sorted(_touched()):
        want, have = getattr(getattr(probe, section), key), getattr(getattr(config, section), key)
        if want != have:
            out.append(f"{key} {have!r} ({name}: {want!r})")
    return out
