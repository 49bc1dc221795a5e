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


def test_shell_spreads_half_of_the_hulls_surfels_under_it():
    """``shell`` moves half of the surfels in along their normals by a uniform depth in
    [0, shell x radius) and leaves the other half on the hull; their orientation is kept."""
    from mi_claygs.train.init import initial_surfels
    ds = sphere_dataset(24, 32)
    radius = ds.bounding_sphere()[1]
    on = initial_surfels(ds, method="hull", count=4000, opacity=0.5, ind_degree=0, seed=3)
    sh = initial_surfels(ds, method="hull", count=4000, opacity=0.5, ind_degree=0, seed=3, shell=0.2)
    depth = np.einsum("ij,ij->i", on.centers - sh.centers, on.normals / np.linalg.norm(on.normals, axis=1,
                                                                                             keepdims=True))
    lateral = np.linalg.norm((on.centers - sh.centers) - depth[:, None] * on.normals
                             / np.linalg.norm(on.normals, axis=1, keepdims=True), axis=1)
    moved = depth > 1e-6
    assert 0.45 < moved.mean() < 0.55
    assert np.all(np.abs(depth[~moved]) < 1e-6) and lateral.max() < 1e-5
    assert depth.max() < 0.2 * radius
    # uniform over the shell: its quartiles at a quarter, a half and three quarters of it
    q = np.percentile(depth[moved] / (0.2 * radius), [25, 50, 75])
    assert np.allclose(q, [0.25, 0.5, 0.75], atol=0.04), q
    assert np.allclose(np.einsum("ij,ij->i", on.normals, sh.normals) /
                       (np.linalg.norm(on.normals, axis=1) * np.linalg.norm(sh.normals, axis=1)), 1, atol=1e-5)


@pytest.mark.parametrize("kwargs, match", [(dict(method="sphere", shell=0.1), "needs --init hull"),
                                           (dict(method="hull", shell=1.5), r"must lie in \[0, 1\)")])
def test_shell_outside_the_hull_or_out_of_range_names_the_fix(kwargs, match):
    from mi_claygs.train.init import initial_surfels
    with pytest.raises(ValueError, match=match):
        initial_surfels(sphere_dataset(6, 16), count=100, opacity=0.5, ind_degree=0, seed=0, **kwargs)


def test_hull_start_is_carved_on_the_floors_grid_and_finer_is_closer():
    """``hull_resolution`` 0 (the config's default) carves the start's hull on the floor's
    grid (:func:`~mi_claygs.geometry.hull.floor_resolution`, about one mask pixel a voxel): the
    very hull the run is scored against. Its surfels lie closer to the sphere, and face it
    better, than on a grid of a quarter of the voxels."""
    from mi_claygs.geometry.hull import floor_resolution
    from mi_claygs.surfels import SurfelSet
    from mi_claygs.train.init import initial_surfels

    ds = sphere_dataset(24, 64)
    res = floor_resolution(ds)
    auto = initial_surfels(ds, method="hull", count=3000, opacity=0.5, ind_degree=0, seed=1)
    same = SurfelSet.on_mesh(hull_mesh(ds, resolution=res), 3000, seed=1)
    assert np.array_equal(auto.centers, same.centers)
    coarse = initial_surfels(ds, method="hull", count=3000, opacity=0.5, ind_degree=0, seed=1,
                             hull_resolution=res // 4)

    def errors(s):
        r = np.linalg.norm(s.centers, axis=1)
        n = s.normals / np.linalg.norm(s.normals, axis=1, keepdims=True)
        angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, s.centers) / r, -1, 1)))
        return np.abs(r - 1).mean(), angle.mean()

    (d_auto, a_auto), (d_coarse, a_coarse) = errors(auto), errors(coarse)
    print(f"\ngrid {res}: |r - 1| {d_auto:.4f}, angle {a_auto:.2f} deg; grid {res // 4}: "
          f"{d_coarse:.4f}, {a_coarse:.2f} deg")
    assert d_auto < 0.8 * d_coarse and a_auto < 0.8 * a_coarse


def test_the_same_hull_is_carved_once_and_handed_out_as_copies(monkeypatch):
    """The start and the floor ask for the same hull of the same dataset: the second call
    carves nothing and returns an equal mesh of its own (changing it changes no other); another
    grid or another dataset carves anew."""
    import mi_claygs.geometry.hull as H

    ds = sphere_dataset(12, 32)
    first = H.hull_mesh(ds, resolution=40)
    carved = []
    monkeypatch.setattr(H, "hull_field", lambda *a, **k: carved.append(1) or (_ for _ in ()).throw(
        AssertionError("carved again")))
    again = H.hull_mesh(ds, resolution=40)
    assert not carved and again is not first
    np.testing.assert_array_equal(again.vertices, first.vertices)
    np.testing.assert_array_equal(again.faces, first.faces)
    again.vertices[:] += 1.0
    np.testing.assert_array_equal(H.hull_mesh(ds, resolution=40).vertices, first.vertices)
    with pytest.raises(AssertionError, match="carved again"):
        H.hull_mesh(ds, resolution=48)
    with pytest.raises(AssertionError, match="carved again"):
        H.hull_mesh(sphere_dataset(12, 32), resolution=40)
