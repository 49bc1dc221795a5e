"""Registers the ``surfels`` shape (:mod:`mi_claygs.shape`)."""

from __future__ import annotations


def register() -> None:
    """Registers ``surfels`` for the active variant (repeat-safe)."""
    import mitsuba as mi

    from mi_claygs.shape import surfels_class

    cls = surfels_class()
    mi.register_shape("surfels", lambda props: cls(props))
