"""Initial surfels: the soft visual hull against an analytic sphere."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mi_claygs.data.dataset import Dataset, View
from mi_claygs.train.init import hull_field, hull_mesh

from test_geometry import fibonacci_cameras


def sphere_coverage(cam, r: float = 1.0, sub: int = 8) -> np.ndarray:
    """Exact-ish pixel coverage of the sphere |x| = r: ``sub`` x ``sub`` rays per pixel."""
    u, v = np.meshgrid(np.arange(cam.width * sub) + 0.5, np.arange(cam.height * sub) + 0.5)
    d = cam.ray_directions(np.stack([u.ravel(), v.ravel()], 1) / sub)
    o = cam.center
    b = d @ o
    hit = (b * b - (o @ o - r * r)) > 0
    return hit.reshape(cam.height, sub, cam.width, sub).mean((1, 3)).astype(np.float32)


def sphere_dataset(n_views: int, res: int, masks=None) -> Dataset:
    cams = fibonacci_cameras(n_views, res)
    masks = [sphere_coverage(c) for c in cams] if masks is None else masks
    views = tuple(View("train", f"v{i}", c, Path(f"v{i}.png"),
                       lambda m=m: np.concatenate([np.ones(m.shape + (3,), np.float32), m[..., None]], -1))
                  for i, (c, m) in enumerate(zip(cams, masks)))
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3))
    return Dataset(Path("sphere"), "nerf", views, points=pts / np.linalg.norm(pts, axis=1, keepdims=True))


def test_soft_hull_follows_the_silhouettes_to_a_fraction_of_a_pixel():
    """At 32 x 32 one pixel spans 0.078 units at the sphere; the hull's 0.5 level must not be
    carved inwards by the silhouette's pixels (a nearest-pixel carving at coverage 0.5 loses
    up to half a pixel in every view, and the intersection keeps every view's loss: measured
    here, median radius 0.979 and 5th percentile 0.962; this hull: 0.999 and 0.9945)."""
    ds = sphere_dataset(24, 32)
    mesh = hull_mesh(ds)
    r = np.linalg.norm(mesh.vertices, axis=1)
    print(f"\nhull radius: median {np.median(r):.4f}, 5-95% {np.percentile(r, 5):.4f}-"
          f"{np.percentile(r, 95):.4f}")
    assert mesh.is_watertight
    # Faces wind outwards (as the fused meshes'), so the surfels started on it face out too.
    assert mesh.volume > 0
    assert np.mean(np.einsum("ij,ij->i", mesh.vertex_normals, mesh.vertices) > 0) > 0.99
    from mi_claygs.train.init import initial_surfels
    s = initial_surfels(ds, method="hull", count=500, opacity=0.5, ind_degree=0, seed=0)
    assert np.mean(np.einsum("ij,ij->i", s.normals, s.centers) > 0) > 0.99
    # A visual hull of 24 views bulges out between the silhouette cones; it must not lie inside.
    assert 0.995 < np.median(r) < 1.03
    assert np.percentile(r, 5) > 0.985
    field, origin, voxel = hull_field(ds)
    assert field.dtype == np.float32 and 0.0 <= field.min() and field.max() <= 1.0


def test_hull_of_empty_masks_names_the_fix():
    ds = sphere_dataset(6, 16, masks=[np.zeros((16, 16), np.float32)] * 6)
    with pytest.raises(ValueError, match="carve away everything"):
        hull_mesh(ds)
