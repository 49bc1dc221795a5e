"""Clay images: the image-to-clay step as a pluggable source (see :mod:`.registry`).

>>> from mi_claygs.clay import attach_clay
>>> ds = attach_clay(load_dataset("data/default"), "rendered")        # exact clay
>>> ds = attach_clay(load_dataset("DTU/scan65"), "folder+paste:clay/scan65")
>>> ds = attach_clay(load_dataset("data/default"), "rendered+degrade")  # a translator's fidelity
>>> ds = attach_clay(load_dataset("DTU/scan65"), "diffusion+paste:models/clay-lora")  # torch
>>> ds = attach_clay(load_dataset("photos/cup"), "translate")   # the shipped compact model
"""

from __future__ import annotations

from . import compact, folder, rendered, translate
from .degrade import degradable
from .registry import (ClayError, ClaySource, attach_clay, parse_clay_spec,
                       register_clay_source, registered_clay_sources)

# The sources of exact clay or an external model's take +degrade[=LEVEL] (clay at about a
# translator's fidelity, mi_claygs.clay.degrade).
register_clay_source("rendered", degradable("rendered", rendered.factory))
register_clay_source("folder", degradable("folder", folder.factory))
register_clay_source("diffusion", translate.factory)
register_clay_source("translate", compact.factory)

__all__ = ["ClayError", "ClaySource", "attach_clay", "parse_clay_spec", "register_clay_source",
           "registered_clay_sources"]
