"""A mesh from rendered depth: TSDF fusion of depth maps that a callable renders per camera.

The optimiser fuses its surfels' depth seen from the training views (:func:`fuse_rendered`);
benchmarks fuse other renders (the true surface's own depth, for the floor the extraction
leaves) through the same function, so both meet the same grid.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from ..data.cameras import NEAR_CLIP, Camera
from .tsdf import MASK_THRESHOLD, FusionError, TSDFVolume, extract_mesh

#: ``render(camera) -> (depth, alpha)``, each [H, W]: the ray distance from the camera's near
#: plane (0 where nothing is hit) and the coverage.
DepthRender = Callable[[Camera], tuple[np.ndarray, np.ndarray]]


def fuse_rendered(cameras: Sequence[Camera], render: DepthRender, *, center: np.ndarray,
                  radius: float, resolution: int, supersample: int = 1,
                  near_clip: float = NEAR_CLIP, masks: Sequence[np.ndarray] | None = None,
                  advice: str = "", subject: str = "the rendered depth is",
                  refine: Callable[[TSDFVolume], TSDFVolume] | None = None) -> Any:
    """TSDF fusion of the depth that ``render`` gives for each camera, on the bounding cube of
    the scene (1.1 ``radius`` about ``center``, ``resolution`` voxels a side).

    Args:
        cameras: the views to render (at their own resolution).
        render: see :data:`DepthRender`.
        center, radius: the scene's bounding sphere.
        resolution: voxels along the bounding cube's side.
        supersample: render at this multiple of each camera's resolution.
        near_clip: where the rendered ray distances start.
        masks: the views' masks ([H, W] coverage); with them, depth that covers far less than
            the masks (transparent surfels) is told apart from a fusion failure.
        advice: what to tell the user in that case (e.g. the options that make surfels opaque).
        subject: what renders transparent, in that message (``"the surfels render"``).
        refine: changes the fused volume before marching cubes (see
            :func:`~mi_claygs.geometry.tsdf.extract_mesh`).

    Returns:
        A ``trimesh.Trimesh``.

    Raises:
        FusionError: no surface to fuse (saying why where ``masks`` tell).
    """
    depths, alphas, cams = [], [], []
    for cam in cameras:
        cam = cam.resized(cam.width * supersample, cam.height * supersample) if supersample > 1 else cam
        depth, alpha = render(cam)
        depths.append(depth)
        alphas.append(alpha)
        cams.append(cam)
    center = np.asarray(center, np.float64)
    bbox = (center - 1.1 * radius, center + 1.1 * radius)
    try:
        return extract_mesh(depths, alphas, cams, bbox=bbox, voxel_size=2.2 * radius / resolution,
                            near_clip=near_clip, refine=refine)
    except FusionError as e:
        if masks is None:
            raise
        # Depth that renders (nearly) transparent leaves no pixel to fuse as a surface: say so,
        # and what makes it so, rather than leaving the user to suspect the cameras.
        solid = float(np.mean([np.mean(np.asarray(a) >= MASK_THRESHOLD) for a in alphas]))
        inside = float(np.mean([np.mean(np.asarray(m)) for m in masks]))
        if solid >= 0.25 * inside:
            raise
        peak = max(float(np.max(a)) for a in alphas)
        raise FusionError(
            f"no surface to fuse into a mesh: {subject} nearly transparent ({solid:.1%} "
            f"of the pixels reach alpha {MASK_THRESHOLD}, against {inside:.1%} inside the "
            f"views' masks; the most opaque pixel {peak:.2f}). {advice}".rstrip()) from e
