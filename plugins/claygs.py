"""Registers the ``claygs`` reflective integrator (:mod:`mi_claygs.render.reflective`)."""

from __future__ import annotations


def register() -> None:
    """Registers ``claygs`` for the active variant (repeat-safe)."""
    import mitsuba as mi

    from mi_claygs.render.reflective import reflective_integrator_class

    cls = reflective_integrator_class()
    mi.register_integrator("claygs", lambda props: cls(props))
