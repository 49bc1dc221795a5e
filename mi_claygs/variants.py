"""One class per Mitsuba variant: the factory behind every plugin class of the package.

Python plugin classes derive from variant-specific bases (``mi.Mesh``, Mitsuba's
``RBIntegrator``, ...), which exist only once a variant is set and differ from one variant to
the next. So each plugin class is built by a function, once per variant, and cached::

    @per_variant
    def surfels_class() -> type:
        class Surfels(mi.Mesh):
            ...
        return Surfels

    cls = surfels_class()       # built on the first call in this variant, then the same class
    surfels_class.built()       # every variant's class built so far (for isinstance tests)
"""

from __future__ import annotations

import functools
from typing import Callable

import mitsuba as mi


class PerVariant:
    """A class factory cached per Mitsuba variant (see :func:`per_variant`).

    Calling it returns the class that ``make`` built for ``mi.variant()``, building it on the
    first call in that variant.
    """

    def __init__(self, make: Callable[[], type]) -> None:
        self._make = make
        self._classes: dict[str, type] = {}
        functools.update_wrapper(self, make)

    def __call__(self) -> type:
        variant = mi.variant()
        if variant not in self._classes:
            self._classes[variant] = self._make()
        return self._classes[variant]

    def built(self) -> tuple[type, ...]:
        """The classes built so far, one per variant that asked for one (a tuple, as
        ``isinstance`` takes it)."""
        return tuple(self._classes.values())


def per_variant(make: Callable[[], type]) -> PerVariant:
    """Decorator: ``make`` (no arguments, returning a class) becomes a factory that builds the
    class once per Mitsuba variant and returns the cached one afterwards.

    Args:
        make: builds the class for the active variant; its name and docstring become the
            factory's.

    Returns:
        The factory: call it for the active variant's class; :meth:`PerVariant.built` lists
        every variant's class built so far.
    """
    return PerVariant(make)
