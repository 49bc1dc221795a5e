"""Relightable export: a run's mesh with its learned materials, for Mitsuba, glTF and Blender.

==================  ==================================================================
``run``             what an export reads from a run's folder; the learned-materials check
``atlas``           the mesh's UV atlas (xatlas), its texels as surface points
``bake``            the materials at surface points: the training views' G-buffer, or the
                    nearest surfels
``asset``           the whole bake: :class:`BakedAsset` (textures and per-vertex materials)
``mitsuba_scene``   ``scene.xml`` with ``mesh.ply``, the textures and ``env.exr``
``gltf``            ``asset.glb`` (metallic-roughness PBR, Y-up)
``blend``           ``asset.blend`` through Blender (:mod:`mi_claygs.blender.runner`)
``pipeline``        :func:`export_run`: the bake, then each format, and ``bake.json``
``relight``         the exported asset rendered under another environment
``study``           relighting and material accuracy against a synthetic scene's truth
==================  ==================================================================
"""

from .asset import BakedAsset, bake_asset
from .pipeline import FORMATS, export_run
from .run import ExportError, NoMaterialsError, RunAssets, load_run

__all__ = ["BakedAsset", "bake_asset", "FORMATS", "export_run", "ExportError", "NoMaterialsError",
           "RunAssets", "load_run"]
