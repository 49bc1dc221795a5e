"""Mesh extraction from rendered depth: TSDF fusion, marching cubes, cleaning.

>>> from mi_claygs.geometry import extract_mesh
>>> mesh = extract_mesh(depths, alphas, cameras)   # ray-distance depth [H, W] per view
>>> mesh.export("out/mesh.ply")
"""

from __future__ import annotations

from .clean import clean_mesh, largest_component, remove_degenerate_faces
from .tsdf import FusionError, TSDFVolume, extract_mesh, fuse_tsdf, marching_cubes

__all__ = ["extract_mesh", "fuse_tsdf", "marching_cubes", "TSDFVolume", "FusionError",
           "clean_mesh", "largest_component", "remove_degenerate_faces"]
