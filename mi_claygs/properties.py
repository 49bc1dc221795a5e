"""Reading a plugin's properties: the one place that converts them, so that a wrong type names
the property and how to write it (``kappa="big"``: ``surfels: property "kappa" = 'big' must be a
number, e.g. <float name="kappa" value="3.0"/>``), never Python's bare ``could not convert``."""

from __future__ import annotations

import math
from typing import Any

#: How each kind is written in a Mitsuba XML scene: (tag, what it is, an example value).
_XML = {float: ("float", "a number", "1.0"), int: ("integer", "an integer", "1"),
        bool: ("boolean", "true or false", "true"), str: ("string", "a string", "...")}

_REQUIRED = object()


def prop(props: Any, plugin: str, name: str, kind: type, default: Any = _REQUIRED) -> Any:
    """Property ``name`` of a plugin's ``mi.Properties`` as ``kind`` (float, int, bool or str),
    or ``default`` where it is not given.

    Floats must be finite; ints are not read from non-integral numbers; bools only from
    booleans (a string "false" is not false).

    Raises:
        ValueError: the property is missing (and has no default) or of another type, naming the
            plugin, the property and how to write it.
    """
    tag, what, example = _XML[kind]
    if name not in props:
        if default is _REQUIRED:
            raise ValueError(f'{plugin}: property "{name}" is required, e.g. <{tag} name="{name}" '
                             f'value="{example}"/>')
        return default
    value = props[name]
    ok = False
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool) or (
            isinstance(value, float) and value.is_integer())
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    elif kind is str:
        ok = isinstance(value, str)
    if not ok:
        raise ValueError(f'{plugin}: property "{name}" = {value!r} must be {what}, e.g. <{tag} '
                         f'name="{name}" value="{example}"/>')
    return kind(value)


def plugin_error_message(exc: BaseException) -> str:
    """The one line a user needs from an error raised while Mitsuba loads a scene.

    Mitsuba wraps an exception raised in a Python plugin's constructor in a ``RuntimeError``
    whose text holds the whole Python traceback (15-20 lines); the plugin's own message is its
    last line (``ValueError: claygs: property ...``). Returns that message without the type, or
    the exception's first line for any other error.
    """
    text = str(exc)
    if "Traceback (most recent call last)" in text:
        last = [line for line in text.strip().splitlines() if line.strip()][-1].strip()
        kind, sep, message = last.partition(": ")
        return message if sep and kind.replace(".", "").isidentifier() else last
    return text.strip().splitlines()[0] if text.strip() else type(exc).__name__
