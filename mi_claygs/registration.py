"""Choosing a Mitsuba variant and registering the plugins for it.

Python plugin classes derive from variant-specific bases, so :func:`register` must run again
after every ``mi.set_variant``; :func:`set_variant` does both. This module stands above the
plugins it registers (:mod:`mi_claygs.runtime`, below everything, only finds libLLVM and checks
a variant).
"""

from __future__ import annotations

import importlib

from .runtime import SUPPORTED_VARIANTS, VariantError, check_variant


def set_variant(variant: str = SUPPORTED_VARIANTS[0], *, threads: int | None = None) -> str:
    """Sets the Mitsuba variant, optionally the thread count, and registers plugins.

    Args:
        variant: one of :data:`SUPPORTED_VARIANTS`.
        threads: number of worker threads for the LLVM backend (``None``: all cores).

    Returns:
        The active variant.
    """
    import drjit as dr
    import mitsuba as mi

    if variant not in SUPPORTED_VARIANTS:
        check_variant(variant)  # raises with the list of supported variants
    if variant not in mi.variants():
        raise ValueError(f"mi_claygs: this Mitsuba build has no variant {variant!r}; "
                         f"available: {mi.variants()}")
    try:
        mi.set_variant(variant)
    except ImportError as e:
        if variant.startswith("cuda"):
            raise VariantError(f"mi_claygs: variant {variant!r} needs an NVIDIA GPU with its driver, "
                               f"and none answers here ({str(e).splitlines()[0][:120]}); use "
                               f"llvm_ad_rgb (--variant llvm_ad_rgb)") from None
        raise
    if threads is not None:
        if threads < 1:
            raise ValueError(f"set_variant(): threads={threads} must be >= 1")
        dr.set_thread_count(threads)
    register()
    return variant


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
    variant = check_variant()
    for name in PLUGIN_MODULES:
        importlib.import_module(f"mi_claygs.plugins.{name}").register()
    return variant
