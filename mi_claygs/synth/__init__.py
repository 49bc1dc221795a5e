"""Synthetic reflective test scenes: ``python -m mi_claygs.synth --out DIR``.

>>> import mitsuba as mi; mi.set_variant("llvm_ad_rgb")
>>> from mi_claygs.synth import build_default_dataset
>>> path = build_default_dataset("data/default")    # rendered once, then cached
"""

from __future__ import annotations

from .environments import BUILTIN as BUILTIN_ENVIRONMENTS, Environment, studio_map
from .materials import CLAY_REFLECTANCE, PRESETS as MATERIAL_PRESETS, Material
from .meshes import PROCEDURAL as PROCEDURAL_MESHES, load_mesh
from .scene import (CameraRig, DatasetExistsError, SceneConfig, build_default_dataset,
                    default_scene_config, render_dataset)

__all__ = ["BUILTIN_ENVIRONMENTS", "CLAY_REFLECTANCE", "CameraRig", "DatasetExistsError",
           "Environment", "MATERIAL_PRESETS", "Material", "PROCEDURAL_MESHES", "SceneConfig",
           "build_default_dataset", "default_scene_config", "load_mesh", "render_dataset",
           "studio_map"]
