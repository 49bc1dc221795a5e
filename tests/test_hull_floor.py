"""The visual-hull floor in the evaluation: the hull of the dataset's full-resolution masks and
a smoothed one, scored with the reconstruction's metrics into ``metrics.json`` (``hull_*``),
even where the training is downscaled; off with ``--no-hull-floor``."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from mi_claygs.evaluate import FACET_KEY, HULL_KEYS, evaluate, facet_floor, format_table, hull_metrics
from mi_claygs.geometry.hull import MAX_RESOLUTION, floor_meshes, floor_resolution, mesh_normal_maps
from mi_claygs.metrics import normal_mae_deg


def _chrome_sphere(tmp_path_factory, name: str, spp: int, *, mesh: str = "sphere", subdivide: int = 0):
    """A chrome sphere, 24 + 3 views at 48², rendered (and its masks) at ``spp``."""
    from mi_claygs.data import load_dataset
    from mi_claygs.synth.materials import resolve_material
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    cfg = replace(default_scene_config(), mesh=mesh, mesh_subdivide=subdivide,
                  material=resolve_material("chrome"), material_name="chrome", views=24,
                  test_views=3, width=48, height=48, spp=spp, clay_spp=2, max_depth=2)
    folder = tmp_path_factory.mktemp("floor") / name
    render_dataset(cfg, folder, progress=False)
    return load_dataset(folder)


@pytest.fixture(scope="module")
def sphere(tmp_path_factory, variant):
    """A chrome sphere, 24 + 3 views at 48² (the hull of a convex object is the object, up to
    the carving's facets and the voxels)."""
    return _chrome_sphere(tmp_path_factory, "sphere", 2)


@pytest.fixture(scope="module")
def coarse(tmp_path_factory, variant):
    """An 80-face icosphere, 24 + 3 views at 48², as it is and Loop-subdivided twice
    (``--subdivide 2``)."""
    import trimesh

    path = tmp_path_factory.mktemp("coarse") / "ico80.ply"
    trimesh.creation.icosphere(subdivisions=1).export(path)
    return {n: _chrome_sphere(tmp_path_factory, f"ico-{n}", 2, mesh=str(path), subdivide=n) for n in (0, 2)}


def _out_with(mesh_path, folder):
    """An output folder holding only ``mesh.ply`` (the evaluation needs no more)."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(mesh_path, folder / "mesh.ply")
    return folder


def test_the_resolution_follows_the_masks_pixels():
    from mi_claygs.data.cameras import Camera

    class Data:   # what floor_resolution reads: the bounding sphere and the training cameras
        def __init__(self, side):
            cam = Camera.look_at([0, 0, 4.0], [0, 0, 0], [0, 1, 0], fov_deg=40, width=side, height=side)
            self.train = [type("V", (), {"camera": cam})()]

        def bounding_sphere(self):
            return np.zeros(3), 1.0

    # 4 tan(20 deg) * 2 / side wide pixels at the centre, 2.2 radii of cube: about 0.75 side.
    assert floor_resolution(Data(128)) == 97
    assert floor_resolution(Data(256)) == 192 == MAX_RESOLUTION
    assert floor_resolution(Data(1024)) == MAX_RESOLUTION and floor_resolution(Data(32)) == 64


def test_normal_maps_of_the_true_mesh_are_the_datasets_true_normals(sphere):
    """The slow, obviously right twin: the synthetic dataset's normal maps were rendered from
    its mesh by Mitsuba's AOV integrator; the floor's renderer must give the same."""
    import trimesh

    gt = trimesh.load(sphere.mesh_path, force="mesh", process=False)
    maps = mesh_normal_maps(gt, [v.camera for v in sphere.test])
    for n, v in zip(maps, sphere.test):
        # 1.34 deg measured: both average random positions in pixels 3.5 deg of the sphere wide
        # (the truth at 2 spp); a mirrored or an inward normal is off by tens of degrees.
        assert normal_mae_deg(n, v.normals(), v.mask() > 0.5) < 2.0
        assert np.mean((np.linalg.norm(n, axis=-1) > 0.5) != (v.mask() > 0.5)) < 0.02


def test_the_floor_is_scored_beside_the_method(sphere, tmp_path):
    out = _out_with(sphere.mesh_path, tmp_path / "truth")   # a perfect "reconstruction"
    m = evaluate(out, sphere, check_run=False)
    assert set(HULL_KEYS) <= set(m) and all(isinstance(m[k], float) for k in HULL_KEYS)
    assert m["chamfer"] < 0.002 and m["hull_resolution"] == floor_resolution(sphere) == 64
    # The hull of a sphere from 24 views is near it, but not as near as the sphere itself.
    assert m["chamfer"] < m["hull_chamfer"] < 0.03
    # Smoothing rounds off the carving's facets: better normals on a convex object.
    assert m["hull_smooth_normal_mae_deg"] < m["hull_normal_mae_deg"] < 20
    # The run's mesh is scored as the floor's are: the true mesh's normals are the true normals.
    assert isinstance(m["mesh_normal_mae_deg"], float) and m["mesh_normal_mae_deg"] < 2.0
    assert m["mesh_normal_mae_deg"] < m["hull_smooth_normal_mae_deg"]
    assert 0 < m["hull_seconds"] < 120
    assert json.loads((out / "metrics.json").read_text())["hull_chamfer"] == m["hull_chamfer"]
    table = format_table(m)
    assert "hull_smooth_normal_mae_deg" in table and "hull_chamfer" in table
    assert "mesh_normal_mae_deg" in table
    # Off: no floor computed, and no key written by this evaluation.
    off = evaluate(_out_with(sphere.mesh_path, tmp_path / "off"), sphere, check_run=False, hull=False)
    assert not set(HULL_KEYS) & set(off)


def _first_faces(mesh, origin, dirs):
    """The first face each ray from ``origin`` meets (-1: none), every ray against every face
    (Moller-Trumbore)."""
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    s = origin - tri[:, 0]
    q = np.cross(s, e1)
    out = np.full(len(dirs), -1)
    for i, d in enumerate(dirs):
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.einsum("ij,ij->i", s, p) / det
            v = (q @ d) / det
            t = np.einsum("ij,ij->i", e2, q) / det
        t = np.where((np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0), t, np.inf)
        if np.isfinite(t.min()):
            out[i] = int(np.argmin(t))
    return out


def test_the_true_meshs_own_faces_are_scored_against_its_smooth_normals(coarse, tmp_path):
    """The facet floor: the true mesh flat-shaded. Its slow twin casts rays through 16 points of
    every pixel at the true mesh (no Mitsuba) and averages the normals of the faces they hit.
    A Loop-subdivided mesh's faces lie nearer its shading."""
    import trimesh

    sphere = coarse[0]
    gt = trimesh.load(sphere.mesh_path, force="mesh", process=False)
    assert len(gt.faces) == 80 and len(trimesh.load(coarse[2].mesh_path, force="mesh").faces) == 80 * 16
    twin = []
    for v in sphere.test:
        cam, mask = v.camera, v.mask() > 0.5
        ys, xs = np.nonzero(mask)
        flat = np.zeros((len(xs), 3))
        for dx in (0.125, 0.375, 0.625, 0.875):   # a 4 x 4 grid in each pixel, box-filtered
            for dy in (0.125, 0.375, 0.625, 0.875):
                faces = _first_faces(gt, cam.c2w[:3, 3], cam.ray_directions(np.stack([xs + dx, ys + dy], 1)))
                flat += np.where(faces[:, None] >= 0, gt.face_normals[np.maximum(faces, 0)], 0.0)
        hit = np.linalg.norm(flat, axis=1) > 1e-6
        twin.append(normal_mae_deg(flat[hit], v.normals()[ys, xs][hit], None))
    floor = facet_floor(sphere)
    # Pixel centres against the renderer's samples spread over each pixel.
    assert floor == pytest.approx(float(np.mean(twin)), abs=0.3)
    m = evaluate(_out_with(sphere.mesh_path, tmp_path / "truth"), sphere, check_run=False, hull=False)
    # The same mesh smooth-shaded is the truth itself; its faces are degrees off the truth.
    assert m[FACET_KEY] == floor and m["mesh_normal_mae_deg"] + 5.0 < floor < 30.0
    assert FACET_KEY in format_table(m)
    assert facet_floor(coarse[2]) < floor / 3


def test_no_masks_leaves_the_floor_empty_with_a_note(sphere):
    opaque = sphere.replace_views(lambda v: replace(v, load_rgba=lambda v=v: np.concatenate(
        [v.rgba()[..., :3], np.ones_like(v.rgba()[..., 3:])], -1)))
    with pytest.raises(ValueError, match="no masks"):
        floor_meshes(opaque)
    m = hull_metrics(opaque)
    assert all(m[k] is None for k in HULL_KEYS) and "no masks" in m["hull_note"]
    # Nothing to score against (no true mesh, no normal maps): no carving at all.
    bare = replace(sphere.replace_views(lambda v: replace(v, normal_path=None)), mesh_path=None)
    m = hull_metrics(bare)
    assert all(m[k] is None for k in HULL_KEYS) and "nothing to score" in m["hull_note"]


def test_a_downscaled_run_is_floored_at_the_datasets_resolution(sphere, tmp_path):
    from mi_claygs.train import apply_overrides, preset
    from mi_claygs.train.outputs import write_outputs
    from mi_claygs.train.trainer import Trainer

    c = preset("fast")
    c.data.res = 2   # trains at 24², the floor stays at 48²
    c.model.surfels, c.model.env_height, c.render.max_hits = 600, 8, 24
    c.schedule.iters, c.schedule.clay_iters = 2, 1
    c.densify = replace(c.densify, densify_from=100, densify_until=100)
    c.run.out, c.run.mesh_resolution = str(tmp_path / "run"), 48
    from mi_claygs.clay import attach_clay

    tr = Trainer(apply_overrides(c, {}, source="test"), attach_clay(sphere, "rendered"), progress=False)
    assert tr.views[0].camera.width == 24
    tr.train()
    m = write_outputs(tr, tmp_path / "run", wall_seconds=1.0)
    assert m["hull_resolution"] == floor_resolution(sphere)
    assert m["hull_chamfer"] == pytest.approx(hull_metrics(sphere)["hull_chamfer"])
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["hull_chamfer"] == m["hull_chamfer"]


def test_the_command_line_switch(sphere, tmp_path, capsys):
    from mi_claygs.evaluate import main

    out = _out_with(sphere.mesh_path, tmp_path / "cli")
    assert main([str(out), str(sphere.root), "--no-hull-floor"]) == 0
    assert "hull_chamfer" not in capsys.readouterr().out
    assert "hull_chamfer" not in json.loads((out / "metrics.json").read_text())
    assert main([str(out), str(sphere.root)]) == 0
    printed = capsys.readouterr().out
    assert "hull_chamfer" in printed and "hull_smooth_normal_mae_deg" in printed


@pytest.fixture(scope="module")
def clean_sphere(tmp_path_factory, variant):
    """The sphere of :func:`sphere` with anti-aliased masks (16 spp, as a renderer's alpha is;
    at 2 spp a silhouette pixel's coverage is 0, 0.5 or 1, and the hull of such masks cuts
    into the object by up to a pixel, as it would with binary masks)."""
    return _chrome_sphere(tmp_path_factory, "clean_sphere", 16)


def test_carving_removes_only_what_stands_outside_the_silhouettes(clean_sphere):
    """A fused volume of the true sphere plus a blob beside it that no mask shows: carving by the
    masks removes the blob, leaves every voxel inside the hull as it was, and the mesh then
    scores as the sphere alone does; a voxel outside takes the hull's distance, (0.5 - coverage)
    footprints, and the footprint is a mask pixel's width at the object."""
    import trimesh

    sphere = clean_sphere

    from mi_claygs.geometry.hull import carve_volume, mask_footprint, mask_hull_values
    from mi_claygs.geometry.tsdf import TSDFVolume, marching_cubes
    from mi_claygs.metrics import chamfer_nero

    center, radius = sphere.bounding_sphere()
    gt = trimesh.load(sphere.mesh_path, force="mesh")
    n, trunc = 64, 3 * 2.2 * radius / 64
    voxel = 2.2 * radius / n
    origin = center - 1.1 * radius
    g = np.arange(n) * voxel
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + origin
    true_r = float(np.linalg.norm(gt.vertices - gt.centroid, axis=1).mean())
    d_sphere = np.linalg.norm(pts - gt.centroid, axis=1) - true_r
    # A blob between the sphere and the grid's edge, along the diagonal (outside every silhouette
    # of a view that sees it from the side).
    room = 1.1 * radius * np.sqrt(3) - true_r
    blob = gt.centroid + np.ones(3) / np.sqrt(3) * (true_r + 0.5 * room)
    d_blob = np.linalg.norm(pts - blob, axis=1) - 0.15 * room
    tsdf = np.clip(np.minimum(d_sphere, d_blob) / trunc, -1, 1).astype(np.float32).reshape(n, n, n)
    volume = TSDFVolume(tsdf, np.ones_like(tsdf), origin, voxel, trunc)

    footprint = mask_footprint(sphere)
    cam = sphere.train[0].camera
    assert footprint == pytest.approx(min(np.linalg.norm(center - v.camera.center) / v.camera.K[0, 0]
                                          for v in sphere.train))
    assert 0.5 * voxel < footprint < 4 * voxel and cam.width == 48
    carved, share = carve_volume(volume, sphere.train, footprint=footprint)
    assert volume.tsdf is tsdf and carved.tsdf is not tsdf   # the input is left as it was
    values = mask_hull_values(pts, sphere.train).reshape(n, n, n)
    inside = values >= 0.5
    np.testing.assert_array_equal(carved.tsdf[inside], tsdf[inside])
    out = ~inside & (tsdf < 1)
    assert 0 < share < 1 and np.all(carved.tsdf[out] >= tsdf[out]) and np.all(carved.tsdf[out] > 0)
    expect = np.clip((0.5 - values[out]) * footprint / trunc, -1, 1)
    np.testing.assert_allclose(carved.tsdf[out], np.maximum(tsdf[out], expect), rtol=1e-6)
    # The blob's centre is empty now; the sphere's surface is still there.
    ib = np.round((blob - origin) / voxel).astype(int)
    assert tsdf[tuple(ib)] < 0 < carved.tsdf[tuple(ib)]
    cams = [v.camera for v in sphere.test]
    cd = {name: chamfer_nero(marching_cubes(v), gt, cams).chamfer
          for name, v in (("fused", volume), ("carved", carved))}
    alone = TSDFVolume(np.clip(d_sphere / trunc, -1, 1).astype(np.float32).reshape(n, n, n),
                       np.ones_like(tsdf), origin, voxel, trunc)
    cd["sphere alone"] = chamfer_nero(marching_cubes(alone), gt, cams).chamfer
    cd["hull"] = chamfer_nero(floor_meshes(sphere)["hull"], gt, cams).chamfer
    print(f"\nChamfer: {cd}")
    # The blob is gone; what is left of the error is the masks' own (the carving follows the
    # silhouettes to a fraction of a 48² pixel), less than the hull of those masks has.
    assert cd["carved"] < 0.6 * cd["fused"]
    assert cd["sphere alone"] < cd["carved"] < 0.5 * cd["hull"]
    with pytest.raises(ValueError, match="footprint=0"):
        carve_volume(volume, sphere.train, footprint=0)
