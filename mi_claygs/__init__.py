"""mi_claygs: clay-guided reconstruction of reflective objects with 2D Gaussian surfels.

Importing the package makes sure Dr.Jit will find a usable libLLVM (see
:mod:`mi_claygs.runtime`). Plugins are registered for the active Mitsuba
variant by :func:`register`; call it again after every ``mi.set_variant``::

    import mitsuba as mi
    import mi_claygs

    mi.set_variant("llvm_ad_rgb")
    mi_claygs.register()
    scene = mi.load_file("scenes/clay_sphere.xml")
"""

from __future__ import annotations

from .runtime import ensure_llvm as _ensure_llvm

_ensure_llvm()

from .runtime import SUPPORTED_VARIANTS, check_variant, set_variant  # noqa: E402

__version__ = "0.1.0"

#: Plugin modules under ``mi_claygs.plugins``; each has a ``register()``.
PLUGIN_MODULES: tuple[str, ...] = ("surfels", "claygs_clay", "claygs")


def register() -> str:
    """Registers every mi_claygs plugin for the active Mitsuba variant.

    Safe to call repeatedly; must be called again after ``mi.set_variant``
    because Python plugin classes derive from variant-specific base classes.

    Returns:
        The variant the plugins were registered for.

    Raises:
        ValueError: no variant set, or a scalar / non-AD / non-RGB variant.
    """
    import importlib

    variant = check_variant()
    for name in PLUGIN_MODULES:
        importlib.import_module(f"mi_claygs.plugins.{name}").register()
    return variant


__all__ = ["register", "set_variant", "check_variant", "SUPPORTED_VARIANTS", "__version__"]
