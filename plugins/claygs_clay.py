"""Registers the ``claygs_clay`` integrator (:mod:`mi_claygs.render.clay`)."""

from __future__ import annotations


def register() -> None:
    """Registers ``claygs_clay`` for the active variant (repeat-safe)."""
    import mitsuba as mi

    from mi_claygs.render.clay import clay_integrator_class

    cls = clay_integrator_class()
    mi.register_integrator("claygs_clay", lambda props: cls(props))
