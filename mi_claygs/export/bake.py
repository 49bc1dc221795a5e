"""Sampling the surfels' learned materials at points of a surface.

Two samplers, one result (:class:`SurfaceMaterials`):

- ``gbuffer`` (the default): the alpha-blended G-buffer (albedo, metallic, roughness) that
  ``claygs_clay`` renders from the *training views*, projected onto the surface. A point takes
  the views that see it (a shadow ray from the point to the camera, traced against the surface
  itself), each weighted by cos θ between its normal and the view and by the view's coverage α;
  the blended attributes are averaged. This is the quantity the training supervised: the shading
  of a pixel uses the *blend* of the attributes along its ray, not any one surfel's, so single
  surfels may hold values that only make sense in their blend (a half-transparent surfel in front
  of another), while the blend is what the photos constrained.
- ``nearest``: the opacity- and Gaussian-weighted mean over the nearest surfels. View-free, so it
  also reaches what no training view sees; :func:`bake_points` uses it there (and everywhere
  with ``sampling="nearest"``).

Blended AOVs are premultiplied by coverage (Σ w_i a_i), so a view contributes
``cos θ · premultiplied`` over ``cos θ · α``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Literal, Sequence

import numpy as np

from ..data.cameras import NEAR_CLIP, Camera
from ..imageio import sample_bilinear
from ..surfels import SurfelSet

#: The samplers of :func:`bake_points`.
SAMPLINGS = ("gbuffer", "nearest")
#: Channels of a material sample: albedo R, G, B, metallic, roughness.
CHANNELS = 5
#: The blended attributes a G-buffer view renders (``claygs_clay`` AOVs), after the coverage.
GBUFFER_AOVS = "alpha,albedo,metallic,roughness"
#: Views more grazing than this (cos θ) are not used: their pixels smear the surface.
MIN_COS = 0.2


@dataclass
class SurfaceMaterials:
    """Materials at N surface points.

    Attributes:
        albedo: [N, 3] linear base colour in [0, 1].
        metallic: [N] in [0, 1].
        roughness: [N] in [0, 1] (perceptual: GGX α = roughness²).
        seen: [N] whether a training view saw the point (``gbuffer``); all true for ``nearest``.
    """

    albedo: np.ndarray
    metallic: np.ndarray
    roughness: np.ndarray
    seen: np.ndarray

    @classmethod
    def from_stack(cls, values: np.ndarray, seen: np.ndarray) -> "SurfaceMaterials":
        v = np.clip(np.asarray(values, np.float32), 0.0, 1.0)
        return cls(albedo=v[:, :3], metallic=v[:, 3], roughness=v[:, 4], seen=np.asarray(seen, bool))

    def stack(self) -> np.ndarray:
        """[N, 5]: albedo, metallic, roughness."""
        return np.concatenate([self.albedo, self.metallic[:, None], self.roughness[:, None]], 1)


@dataclass
class GBufferView:
    """One training view's blended materials.

    Attributes:
        camera: the view.
        premultiplied: [H, W, 5] Σ w_i (albedo, metallic, roughness)_i.
        alpha: [H, W] coverage Σ w_i.
    """

    camera: Camera
    premultiplied: np.ndarray
    alpha: np.ndarray


def render_gbuffers(surfels: SurfelSet, cameras: Sequence[Camera], *, max_hits: int = 128,
                    kappa: float = 3.0, spp: int = 2,
                    on_view: Callable[[], None] | None = None) -> list[GBufferView]:
    """Renders the blended materials of ``surfels`` from each camera (``claygs_clay``)."""
    import mitsuba as mi

    from ..render.clay import AOV_CHANNELS
    from ..scene import surfel_scene

    integrator = mi.load_dict({"type": "claygs_clay", "aovs": GBUFFER_AOVS, "max_hits": int(max_hits)})
    scene = surfel_scene(surfels, integrator=integrator, sensors=(), kappa=kappa)
    first = 3 + len(AOV_CHANNELS["alpha"])   # after the clay RGB and the coverage
    out = []
    for cam in cameras:
        img = np.array(mi.render(scene, sensor=cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP),
                                 spp=spp), dtype=np.float32)
        out.append(GBufferView(camera=cam, premultiplied=img[..., first:first + CHANNELS],
                               alpha=img[..., 3]))
        if on_view is not None:
            on_view()
    return out


def _visible(scene: Any, points: np.ndarray, normals: np.ndarray, center: np.ndarray,
             offset: float) -> np.ndarray:
    """Whether nothing of ``scene`` lies between each point (lifted by ``offset`` along its
    normal) and ``center``."""
    import mitsuba as mi

    o = points + offset * normals
    d = center[None, :] - o
    dist = np.linalg.norm(d, axis=1)
    d /= np.maximum(dist[:, None], 1e-12)
    f = [mi.Float(np.ascontiguousarray(a, np.float32)) for a in (*o.T, *d.T)]
    ray = mi.Ray3f(mi.Point3f(*f[:3]), mi.Vector3f(*f[3:]), mi.Float(dist.astype(np.float32)))
    return ~np.array(scene.ray_test(ray), bool)


def sample_gbuffer(points: np.ndarray, normals: np.ndarray, views: Sequence[GBufferView],
                   surface: Any, *, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """The views' blended materials at ``points`` [N, 3] with unit ``normals`` [N, 3].

    Args:
        points, normals: where to sample.
        views: :func:`render_gbuffers`.
        surface: the surface as a Mitsuba ``Mesh`` (occludes the points from the cameras).
        offset: shadow rays start this far off the surface (world units).

    Returns:
        ``(values [N, 5], weight [N])``: the weighted mean (0 where ``weight`` is 0) and the
        summed weight cos θ · α of the views that see each point.
    """
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "surface": surface})
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    num = np.zeros((len(points), CHANNELS))
    den = np.zeros(len(points))
    for view in views:
        cam = view.camera
        to_cam = cam.center[None, :] - points
        cos = (normals * to_cam).sum(1) / np.maximum(np.linalg.norm(to_cam, axis=1), 1e-12)
        uv, z = cam.project(points)
        ok = (cos > MIN_COS) & (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) \
            & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            continue
        idx = idx[_visible(scene, points[idx], normals[idx], cam.center, offset)]
        w = cos[idx]
        num[idx] += w[:, None] * sample_bilinear(view.premultiplied, uv[idx])
        den[idx] += w * sample_bilinear(view.alpha, uv[idx])
    values = np.where(den[:, None] > 1e-6, num / np.maximum(den[:, None], 1e-6), 0.0)
    return values.astype(np.float32), den.astype(np.float32)


def surfel_values(surfels: SurfelSet) -> np.ndarray:
    """[N, 5] each surfel's albedo, metallic, roughness."""
    return np.concatenate([surfels.albedo, surfels.metallic[:, None], surfels.roughness[:, None]], 1)


def sample_nearest(points: np.ndarray, surfels: SurfelSet, *, k: int = 8,
                   min_opacity: float = 0.05) -> np.ndarray:
    """[N, 5]: at each point, the mean of its ``k`` nearest surfels' materials, weighted by
    opacity · exp(-d² / 2s²) (s: the surfel's larger scale; the nearest always counts)."""
    from scipy.spatial import cKDTree

    keep = surfels.opacities >= min_opacity
    if keep.sum() == 0:
        keep = np.ones(len(surfels), bool)
    s = surfels.subset(np.flatnonzero(keep))
    k = int(min(k, len(s)))
    d, i = cKDTree(s.centers).query(np.asarray(points, np.float64), k=k)
    d, i = d.reshape(len(points), k), i.reshape(len(points), k)
    scale = s.scales.max(1)[i]
    w = s.opacities[i] * np.exp(-0.5 * (d / np.maximum(scale, 1e-12)) ** 2)
    w[:, 0] = np.maximum(w[:, 0], 1e-12)
    values = surfel_values(s)[i]
    return ((w[:, :, None] * values).sum(1) / w.sum(1)[:, None]).astype(np.float32)


def bake_points(points: np.ndarray, normals: np.ndarray, surfels: SurfelSet, *,
                sampling: Literal["gbuffer", "nearest"] = "gbuffer",
                views: Sequence[GBufferView] = (), surface: Any = None,
                offset: float = 1e-3) -> SurfaceMaterials:
    """The learned materials at ``points`` (see the module doc): ``gbuffer`` where a training
    view sees a point, ``nearest`` elsewhere (and everywhere with ``sampling="nearest"``)."""
    if sampling not in SAMPLINGS:
        raise ValueError(f"bake_points(): sampling {sampling!r} is not one of {SAMPLINGS}")
    n = len(points)
    if sampling == "nearest" or not views:
        return SurfaceMaterials.from_stack(sample_nearest(points, surfels), np.ones(n, bool))
    if surface is None:
        raise ValueError("bake_points(): the gbuffer sampler needs the surface (a Mitsuba Mesh) "
                         "to test which views see each point")
    values, weight = sample_gbuffer(points, normals, views, surface, offset=offset)
    seen = weight > 1e-3
    if not seen.all():
        values[~seen] = sample_nearest(np.asarray(points)[~seen], surfels)
    return SurfaceMaterials.from_stack(values, seen)
