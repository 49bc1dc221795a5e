"""Meshes from rendered depth and meshes in Mitsuba: TSDF fusion (``tsdf``, its block traversal
in ``blocks``), fusion of depth a callable renders per camera (``fusion``), the surfels' own
signed distance to refine a fused volume (``surfel_sdf``), marching cubes, cleaning
(``clean``), a trimesh as a Mitsuba mesh and pixel ray casting (``raycast``).

>>> from mi_claygs.geometry import extract_mesh
>>> mesh = extract_mesh(depths, alphas, cameras)   # ray-distance depth [H, W] per view
>>> mesh.export("out/mesh.ply")
"""

from __future__ import annotations

from .clean import clean_mesh, largest_component, remove_degenerate_faces
from .tsdf import FusionError, TSDFVolume, extract_mesh, fuse_tsdf, marching_cubes

__all__ = ["extract_mesh", "fuse_tsdf", "marching_cubes", "TSDFVolume", "FusionError",
           "clean_mesh", "largest_component", "remove_degenerate_faces"]
