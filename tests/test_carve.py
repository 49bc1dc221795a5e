"""Carving the visual hull with the clay images (``--init-carve``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest


def _rendered(tmp_path_factory, mesh: str):
    """A rendered scene of ``mesh`` at 48², 24 views, with clay images.

    The clay needs its samples: at 32 per pixel its noise hides the dimples' shading at 48²
    (carving then gains nothing), at 256 it shows them."""
    import mi_claygs
    from mi_claygs.clay import attach_clay
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    mi_claygs.set_variant("llvm_ad_rgb")
    cfg = replace(default_scene_config(), mesh=mesh, views=24, test_views=1, width=48,
                  height=48, spp=2, clay_spp=256)
    path = render_dataset(cfg, tmp_path_factory.mktemp("carve") / mesh, progress=False)
    return attach_clay(load_dataset(path), "rendered")


@pytest.fixture(scope="module")
def dimpled(tmp_path_factory):
    """The dimpled sphere: its dimples are what no silhouette shows."""
    return _rendered(tmp_path_factory, "dimpled")


def _gap_and_depth(dataset, carve: float, count: int = 3000):
    """(how far the truth lies under each hull surfel, how far carving moved it in) [count]."""
    import trimesh

    from mi_claygs.train.init import initial_surfels

    kw = dict(method="hull", count=count, opacity=0.5, ind_degree=0, seed=1)
    on = initial_surfels(dataset, **kw)
    cut = initial_surfels(dataset, **kw, carve=carve)
    n = on.normals / np.linalg.norm(on.normals, axis=1, keepdims=True)
    depth = np.einsum("ij,ij->i", on.centers - cut.centers, n)
    lateral = np.linalg.norm(on.centers - cut.centers - depth[:, None] * n, axis=1)
    from scipy.spatial import cKDTree

    truth = trimesh.load(dataset.mesh_path, force="mesh")
    pts, face = trimesh.sample.sample_surface(truth, 300_000, seed=0)
    _, i = cKDTree(pts).query(on.centers)   # signed along the nearest sample's outward normal
    gap = np.einsum("ij,ij->i", on.centers - pts[i], truth.face_normals[face[i]])
    return gap, depth, lateral


def test_carving_moves_surfels_down_the_dimples_and_leaves_the_tight_hull(dimpled):
    """The clay carves the hull where it spans a dimple (nearly half-way there, at this size)
    and leaves it where it lies on the truth; the mean distance from the truth falls (measured
    0.0197 -> 0.0166 radii at 48², 24 views; 0.0121 -> 0.0078 on the bench's 64² sphere)."""
    radius = dimpled.bounding_sphere()[1]
    gap, depth, lateral = _gap_and_depth(dimpled, 0.12)
    assert lateral.max() < 1e-5 and depth.min() > -1e-6 and depth.max() <= 0.12 * radius + 1e-6
    deep = gap > 0.04 * radius
    tight = gap < 0.005 * radius
    assert deep.sum() > 50 and tight.sum() > 1000, (deep.sum(), tight.sum())
    assert np.median(depth[deep] / gap[deep]) > 0.4, np.median(depth[deep] / gap[deep])
    assert (depth[tight] < 0.01 * radius).mean() > 0.95, (depth[tight] < 0.01 * radius).mean()
    before, after = np.abs(gap).mean(), np.abs(gap - depth).mean()
    assert after < 0.9 * before, (before, after)


def test_carving_leaves_a_tight_hull_that_hides_itself(tmp_path_factory):
    """On the knot the hull lies on the truth, and its loops hide parts of it from most views:
    only the views that see a point may vote on its depth (counting every view facing it
    carves 3% of it, and the mean distance from the truth rises 17%; measured)."""
    knot = _rendered(tmp_path_factory, "knot")
    radius = knot.bounding_sphere()[1]
    gap, depth, _ = _gap_and_depth(knot, 0.12)
    tight = gap < 0.005 * radius   # on the truth or (a hull from 48² masks) a little inside
    assert tight.sum() > 1000 and (depth[tight] < 0.01 * radius).mean() > 0.985
    assert np.abs(gap - depth).mean() < 1.05 * np.abs(gap).mean()


def test_carving_needs_clay_and_the_hull_and_names_the_fix(dimpled):
    from mi_claygs.data.dataset import View
    from mi_claygs.train.carve import CarveError
    from mi_claygs.train.config import Config
    from mi_claygs.train.init import initial_surfels

    bare = dimpled.replace_views(lambda v: replace(v, clay_path=None, load_clay=None))
    assert isinstance(bare.train[0], View) and not bare.has_clay
    with pytest.raises(CarveError, match="needs clay images.*--clay rendered"):
        initial_surfels(bare, method="hull", count=100, opacity=0.5, ind_degree=0, seed=0, carve=0.1)
    with pytest.raises(ValueError, match="needs --init hull"):
        initial_surfels(dimpled, method="sphere", count=100, opacity=0.5, ind_degree=0, seed=0, carve=0.1)
    c = Config()
    c.model.init_carve = 1.5
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\)"):
        c.validate()
    # The default carving falls away where it cannot act; asked for there, it is an error.
    for field, value, match in (("init", "sphere", "the start is --init sphere"),
                                ("clay", "none", "--clay is none")):
        c = Config()
        setattr(c.model if field == "init" else c.data, field, value)
        assert c.model.init_carve > 0 and c.carve == 0 and c.validate()
        c.model.init_carve = 0.2
        with pytest.raises(ValueError, match=match + ".*drop --init-carve"):
            c.validate()
    c = Config()
    assert c.carve == c.model.init_carve == 0.12 and c.needs_clay
    # An RGS baseline from the carved start reads the clay for the start alone.
    c.loss.lambda_clay = 0.0
    assert not c.clay_enabled and c.needs_clay
    c.model.init_carve = 0.0
    assert not c.needs_clay


def test_mesh_offsets_must_be_one_finite_depth_per_surfel():
    import trimesh

    from mi_claygs.surfels import SurfelSet

    sphere = trimesh.creation.icosphere(subdivisions=3)
    s = SurfelSet.on_mesh(sphere, 200, offset=lambda p, n: np.full(len(p), 0.1))
    assert np.allclose(np.linalg.norm(s.centers, axis=1), 0.9, atol=0.02)
    for bad in (lambda p, n: np.zeros(len(p) - 1), lambda p, n: np.full(len(p), np.nan)):
        with pytest.raises(ValueError, match="offset must give 200 finite depths"):
            SurfelSet.on_mesh(sphere, 200, offset=bad)
