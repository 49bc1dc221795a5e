"""mi_claygs: clay-guided reconstruction of reflective objects with 2D Gaussian surfels.

Importing the package makes sure Dr.Jit will find a usable libLLVM (see
:mod:`mi_claygs.runtime`). Plugins are registered for the active Mitsuba
variant by :func:`register`; call it again after every ``mi.set_variant``::

    import mitsuba as mi
    import mi_claygs

    mi.set_variant("llvm_ad_rgb")
    mi_claygs.register()
    scene = mi.load_file(str(mi_claygs.resources.scene_path("clay_sphere")))

In a source checkout the top-level ``plugins/`` is ``mi_claygs.plugins``, as in a wheel
(:func:`mi_claygs.resources.map_source_plugins`).
"""

from __future__ import annotations

from .runtime import ensure_llvm as _ensure_llvm

_ensure_llvm()

from . import resources  # noqa: E402

resources.map_source_plugins()

from .registration import PLUGIN_MODULES, register, set_variant  # noqa: E402
from .runtime import SUPPORTED_VARIANTS, check_variant  # noqa: E402

__version__ = "0.1.0"

__all__ = ["resources", "register", "set_variant", "check_variant", "SUPPORTED_VARIANTS", "PLUGIN_MODULES", "__version__"]
