"""The surfels' own signed distance (mi_claygs.geometry.surfel_sdf): the fast IMLS against its
slow twin, and a fused TSDF whose depth is biased moved back onto the surfels' planes."""

from __future__ import annotations

import numpy as np
import pytest
from test_geometry import fibonacci_cameras, sphere_depth

from mi_claygs.geometry import FusionError, extract_mesh, fuse_tsdf
from mi_claygs.geometry.surfel_sdf import plane_sdf, plane_sdf_reference, refine_volume

VOXEL = 2.4 / 96


def sphere_surfels(n: int, *, seed: int = 0):
    """``n`` surfels on the unit sphere: centres, normals pointing in or out at random (surfels
    are two-sided), scales about the spacing, opacities in [0.6, 1]."""
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(n, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    normals = c * rng.choice([-1.0, 1.0], size=(n, 1))
    spacing = np.sqrt(4 * np.pi / n)
    scales = np.full((n, 2), 0.6 * spacing)
    return c, normals, scales, rng.uniform(0.6, 1.0, n)


def test_fast_plane_sdf_matches_its_slow_twin():
    rng = np.random.default_rng(1)
    c, n, s, a = sphere_surfels(200)
    widths = np.sqrt(np.prod(s, 1)) * rng.uniform(0.5, 2.0, len(c))
    pts = rng.uniform(-1.3, 1.3, size=(300, 3))
    fast, fast_d = plane_sdf(pts, c, n, widths, a, neighbours=len(c))
    slow, slow_d = plane_sdf_reference(pts, c, n, widths, a)
    np.testing.assert_allclose(fast_d, slow_d, rtol=1e-12)
    np.testing.assert_allclose(fast, slow, rtol=1e-7, atol=1e-9)
    # Fewer neighbours: the nearest carry the weight, so near the surface the answer stays.
    c, _, s, a = sphere_surfels(3000)
    near = pts[np.abs(np.linalg.norm(pts, axis=1) - 1) < 0.05]
    k16 = plane_sdf(near, c, c, np.sqrt(np.prod(s, 1)), a)[0]   # outward normals
    assert np.abs(k16 - (np.linalg.norm(near, axis=1) - 1)).max() < 0.01


def test_a_biased_fusion_moves_onto_the_surfels():
    """Depth of a sphere 4% too large (as median depth sits in front of overlapping surfels)
    fuses a sphere of radius 1.04; refined with surfels on the unit sphere (half of them facing
    inwards) it comes back to radius 1 within a fraction of a voxel, still closed."""
    cams = fibonacci_cameras(20, 48)
    depths, alphas = zip(*[sphere_depth(cam, r=1.04) for cam in cams])
    volume = fuse_tsdf(list(depths), list(alphas), cams, voxel_size=VOXEL)
    c, n, s, a = sphere_surfels(6000)
    refined, moved = refine_volume(volume, c, n, s, a)
    assert moved > 0.6   # band voxels within a truncation distance of a centre move
    assert refined.tsdf is not volume.tsdf and np.array_equal(volume.tsdf, fuse_tsdf(
        list(depths), list(alphas), cams, voxel_size=VOXEL).tsdf)   # the input stays as it was
    plain = extract_mesh(list(depths), list(alphas), cams, voxel_size=VOXEL)
    mesh = extract_mesh(list(depths), list(alphas), cams, voxel_size=VOXEL,
                        refine=lambda v: refine_volume(v, c, n, s, a)[0])
    r0, r1 = (np.linalg.norm(m.vertices, axis=1) for m in (plain, mesh))
    print(f"\nradius: fused {r0.mean():.4f}, refined {r1.mean():.4f} +- {r1.std():.4f}")
    assert abs(r0.mean() - 1.04) < 0.3 * VOXEL
    assert abs(r1.mean() - 1.0) < 0.2 * VOXEL and np.abs(r1 - 1).max() < 0.8 * VOXEL
    assert mesh.is_watertight and mesh.euler_number == 2


def test_transparent_surfels_leave_the_volume_and_bad_input_is_named():
    cams = fibonacci_cameras(12, 32)
    depths, alphas = zip(*[sphere_depth(cam) for cam in cams])
    volume = fuse_tsdf(list(depths), list(alphas), cams, voxel_size=2 * VOXEL)
    c, n, s, a = sphere_surfels(500)
    same, moved = refine_volume(volume, c, n, s, 0.1 * a)   # none reaches min_opacity 0.2
    assert same is volume and moved == 0.0
    with pytest.raises(FusionError, match="500 centres, 499 normals"):
        refine_volume(volume, c, n[:-1], s, a)
    bad = c.copy()
    bad[3, 1] = np.nan
    with pytest.raises(FusionError, match="centres hold NaN or inf; the model diverged"):
        refine_volume(volume, bad, n, s, a)
    with pytest.raises(FusionError, match="bandwidth=0"):
        refine_volume(volume, c, n, s, a, bandwidth=0)
