"""The configuration's files and command line: TOML in and out, ``--<field-name>`` options.

The schema itself (sections, fields, their help and choices) is :mod:`mi_claygs.train.config`.
"""

from __future__ import annotations

import argparse
import tomllib
import warnings
from dataclasses import MISSING, asdict, fields
from pathlib import Path
from typing import Any

from .config import Config, choices_of, help_of
from .presets import preset


def field_index(config: Config) -> dict[str, tuple[str, Any]]:
    """Field name -> (section name, dataclass field), over all sections."""
    out: dict[str, tuple[str, Any]] = {}
    for sname, section in config.sections():
        for f in fields(section):
            if f.name in out:
                raise RuntimeError(f"config: field name {f.name!r} is used by two sections")
            out[f.name] = (sname, f)
    return out


def apply_overrides(config: Config, values: dict[str, Any], *, source: str) -> Config:
    """Sets fields by name (flat) or by section (nested dicts, as from TOML)."""
    index = field_index(config)
    for key, value in values.items():
        if isinstance(value, dict):
            section = getattr(config, key, None)
            if section is None or key not in dict(config.sections()):
                raise ValueError(f"{source}: unknown section [{key}]; sections: "
                                 f"{', '.join(n for n, _ in config.sections())}")
            apply_overrides(config, {k: v for k, v in value.items()}, source=f"{source} [{key}]")
            continue
        if key not in index:
            raise ValueError(f"{source}: unknown option {key!r}")
        sname, f = index[key]
        section = getattr(config, sname)
        current = getattr(section, key)
        setattr(section, key, _coerce(value, type(current), f"{source}: {key}"))
    return config


def _coerce(value: Any, kind: type, what: str) -> Any:
    if kind is bool:
        if isinstance(value, bool):
            return value
        if str(value).lower() in ("1", "true", "yes", "on"):
            return True
        if str(value).lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{what}: {value!r} is not a boolean")
    try:
        if kind is int and isinstance(value, float) and not value.is_integer():
            raise ValueError
        return kind(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: {value!r} is not a valid {kind.__name__}") from None


#: Format of the configuration files :func:`to_toml` writes. 2: ``grad_threshold`` in NDC units.
#: Files without the number may hold it either way: those resolved before densification moved to
#: NDC units held it per pixel (W/2 times smaller), later ones in NDC units.
CONFIG_FORMAT = 2


def load_toml(path: str | Path, config: Config | None = None) -> Config:
    """Applies a TOML file (one table per section, or flat keys) to ``config``.

    A file of another ``format`` than :data:`CONFIG_FORMAT` is refused. One without the key
    (hand-written, or resolved by an mi_claygs older than the number) that sets
    ``grad_threshold`` gets a warning naming the units, since the oldest resolved files held it
    per pixel."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"config file {str(path)!r} is not valid TOML: {e}") from None
    fmt = data.pop("format", None)
    if fmt is not None and fmt != CONFIG_FORMAT:
        raise ValueError(f"config file {str(path)!r} has format {fmt!r}; this mi_claygs reads "
                         f"format {CONFIG_FORMAT}: remove the key, check the options against "
                         f"`python -m mi_claygs.optimize --help`, and set format = {CONFIG_FORMAT}")
    if fmt is None and any(k == "grad_threshold" or isinstance(v, dict) and "grad_threshold" in v
                           for k, v in data.items()):
        warnings.warn(f"config file {str(path)!r} sets grad_threshold without a format key: it is "
                      f"read in NDC units (3DGS's, default 2e-4). A config.toml resolved by an "
                      f"mi_claygs from before densification moved to NDC units held it per pixel: "
                      f"multiply such a value by half the training image width. Add "
                      f"`format = {CONFIG_FORMAT}` to the file's top to silence this.", stacklevel=2)
    base = preset(data.pop("preset", "default")) if config is None else config
    model = data.get("model")
    method = data.get("method", model.get("method") if isinstance(model, dict) else None)
    if method is not None:   # the method's fields first, so the file's own override them
        from .method import apply_method

        apply_method(base, str(method))
    return apply_overrides(base, data, source=f"config file {str(path)!r}")


def to_toml(config: Config) -> str:
    """The configuration as TOML (one table per section)."""
    lines = ["# mi_claygs resolved configuration", f"format = {CONFIG_FORMAT}"]
    for sname, section in config.sections():
        lines.append(f"\n[{sname}]")
        for key, value in asdict(section).items():
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


#: Metavars of the free-form text fields (the enumerated ones show their choices instead).
METAVARS = {"dataset": "DIR", "clay": "SOURCE", "normal_scales": "LIST", "out": "DIR"}


def section_title(section: type) -> str:
    """A section's argument-group description: the first sentence of its docstring, without
    its remarks in parentheses."""
    import re

    text = " ".join((section.__doc__ or "").split())
    first = text.split(". ")[0].rstrip(".")
    return re.sub(r"\s*\([^()]*\)", "", first).strip()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds ``--<field-name>`` for every field, in one argument group per section (defaults None:
    only given ones override). Enumerated fields list their ``choices``, a boolean field is
    ``--<name>`` / ``--no-<name>``, and each help line ends with the value a plain ``python -m
    mi_claygs.optimize`` uses (the ``default`` preset's)."""
    base = preset("default")
    groups: dict[str, argparse._ArgumentGroup] = {}
    for name, (sname, f) in field_index(Config()).items():
        section = getattr(base, sname)
        if sname not in groups:
            groups[sname] = parser.add_argument_group(sname, section_title(type(section)))
        group = groups[sname]
        # argparse %-formats help texts: a help's "3% of" must not read as a format.
        doc = help_of(f).replace("%", "%%")
        used = getattr(section, name)
        shown = ("on" if used else "off") if isinstance(used, bool) else (repr(used) if used == "" else used)
        text = f"{doc} (default: {str(shown).replace('%', '%%')})"
        flag = "--" + name.replace("_", "-")
        if isinstance(used, bool):
            group.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, default=None,
                               help=text)
            continue
        choices = choices_of(type(section), name)
        kind = type(f.default) if f.default is not MISSING else type(used)
        group.add_argument(flag, dest=name, type=kind, default=None, choices=choices,
                           metavar=None if choices else METAVARS.get(name, kind.__name__.upper()),
                           help=text)
