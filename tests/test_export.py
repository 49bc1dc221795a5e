"""The relightable export: the bake (a constant material stays constant, a varying one lands where
it belongs), the Mitsuba scene loads and renders, the glTF round-trips through trimesh with its
textures, a sphere with its true material relights like the truth, and a run without learned
materials is refused by name."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("xatlas")
pytest.importorskip("fast_simplification")

TEX = 48   # texture side asked for: tiny, xatlas may enlarge it


def sphere_surfels(mesh, albedo, metallic, roughness, count=3000):
    """Opaque surfels on ``mesh`` with the given materials (arrays [N, 3], [N], [N] or
    callables of the surfel centres)."""
    from mi_claygs.surfels import SurfelSet

    s = SurfelSet.on_mesh(mesh, count, seed=1, opacities=0.95)
    n = len(s)

    def value(v, width):
        v = v(s.centers) if callable(v) else v
        return np.broadcast_to(np.asarray(v, np.float32), (n, width) if width > 1 else (n,)).copy()

    return replace(s, albedo=value(albedo, 3), metallic=value(metallic, 1), roughness=value(roughness, 1))


def ring_cameras(count=8, res=32):
    from mi_claygs.synth.scene import CameraRig

    return CameraRig().cameras(count, (res, res), np.random.default_rng(0))


@pytest.fixture(scope="module")
def sphere():
    import trimesh

    return trimesh.creation.icosphere(subdivisions=3, radius=0.8)


def test_a_constant_material_bakes_to_constant_textures(variant, sphere):
    from mi_claygs.export.asset import bake_asset

    surfels = sphere_surfels(sphere, (0.7, 0.3, 0.2), 0.8, 0.3)
    for sampling in ("gbuffer", "nearest"):
        asset = bake_asset(sphere, surfels, ring_cameras(), texture_res=TEX, sampling=sampling)
        t = asset.textures
        assert t["albedo"].shape[:2] == t["metallic"].shape == (asset.mesh.height, asset.mesh.width)
        np.testing.assert_allclose(np.median(t["albedo"].reshape(-1, 3), 0), [0.7, 0.3, 0.2], atol=0.01)
        for name, truth in (("albedo", [0.7, 0.3, 0.2]), ("metallic", 0.8), ("roughness", 0.3)):
            err = np.abs(t[name] - np.asarray(truth, np.float32))
            assert np.quantile(err, 0.99) < 0.02, (sampling, name, float(err.max()))
        assert asset.stats["sampling"] == sampling
        # The study's material error sees the same: next to nothing.
        from mi_claygs.export.study import texel_errors
        from mi_claygs.synth.materials import Material

        errors = texel_errors(asset, Material((0.7, 0.3, 0.2), metallic=0.8, roughness=0.3))
        assert max(errors.values()) < 0.01, errors
    # The views see most of the sphere (the ring leaves the poles to the nearest surfels).
    assert asset.stats["texels_seen"] == 1.0   # nearest: every texel counts as reached


def varying_albedo(p):
    """A smooth albedo that differs across the sphere: x -> red, z -> blue."""
    return np.stack([0.5 + 0.45 * p[:, 0] / 0.8, np.full(len(p), 0.4), 0.5 + 0.45 * p[:, 2] / 0.8], 1).clip(0, 1)


def test_a_varying_material_lands_where_it_belongs_in_mitsuba(variant, sphere, tmp_path):
    """The baked texture, read by Mitsuba through the mesh's UVs at ray hits, holds the surfels'
    albedo at that point (a flipped or shifted UV convention would not), and so do the
    per-vertex attributes."""
    import drjit as dr
    import mitsuba as mi

    from mi_claygs.export.asset import bake_asset
    from mi_claygs.export.mitsuba_scene import MESH_ATTRIBUTES, write_mitsuba
    from mi_claygs.imageio import write_exr

    cams = ring_cameras()
    surfels = sphere_surfels(sphere, varying_albedo, lambda p: 0.5 + 0.4 * p[:, 1] / 0.8, 0.3)
    asset = bake_asset(sphere, surfels, cams, texture_res=TEX)
    assert asset.stats["texels_seen"] > 0.8
    write_exr(tmp_path / "env_in.exr", np.full((8, 16, 3), 0.5, np.float32))
    scene_path = write_mitsuba(tmp_path / "x", asset, tmp_path / "env_in.exr", cams)
    scene = mi.load_file(str(scene_path), parallel=False)
    assert [s.id() for s in scene.sensors()] == [f"train_{i}" for i in range(len(cams))]
    shape = scene.shapes()[0]
    cam = cams[0]
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    d = cam.ray_directions(np.stack([u.ravel(), v.ravel()], 1))
    ray = mi.Ray3f(mi.Point3f(*[float(x) for x in cam.center]),
                   mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)]))
    si = scene.ray_intersect(ray)
    attr = shape.eval_attribute_3(MESH_ATTRIBUTES["albedo"], si)
    p = np.stack([np.array(si.p[i]) for i in range(3)], 1)
    hit = np.array(si.is_valid())
    dr.eval(attr)
    truth = varying_albedo(p[hit])
    per_vertex = np.stack([np.array(attr[i]) for i in range(3)], 1)[hit]
    assert np.median(np.abs(per_vertex - truth)) < 0.02
    # The base colour texture through the mesh's UVs (Mitsuba's bitmap lookup of si.uv).
    from mi_claygs.imageio import read_image, sample_bilinear, srgb_to_linear

    image = srgb_to_linear(read_image(tmp_path / "x" / "albedo.png", channels=3))
    uv = np.stack([np.array(si.uv[0]), np.array(si.uv[1])], 1)[hit]
    textured = sample_bilinear(image, uv * [image.shape[1], image.shape[0]])
    assert np.median(np.abs(textured - truth)) < 0.02
    assert np.median(np.abs(textured - np.flip(truth, 0))) > 0.05   # the test can tell


def test_the_gltf_round_trips_through_trimesh_with_its_textures(variant, sphere, tmp_path):
    import trimesh

    from mi_claygs.export.asset import bake_asset
    from mi_claygs.export.gltf import Z_UP_TO_Y_UP, write_glb
    from mi_claygs.imageio import linear_to_srgb

    surfels = sphere_surfels(sphere, varying_albedo, lambda p: 0.5 + 0.4 * p[:, 1] / 0.8,
                             lambda p: 0.5 - 0.4 * p[:, 2] / 0.8)
    asset = bake_asset(sphere, surfels, ring_cameras(), texture_res=TEX)
    path = write_glb(tmp_path, asset)
    loaded = trimesh.load(path)
    (mesh,) = loaded.geometry.values()
    np.testing.assert_allclose(mesh.vertices, asset.mesh.vertices @ Z_UP_TO_Y_UP.T, atol=1e-6)
    material = mesh.visual.material
    assert material.baseColorTexture.size == (asset.mesh.width, asset.mesh.height)
    colour = trimesh.visual.color.uv_to_color(mesh.visual.uv, material.baseColorTexture)[:, :3] / 255.0
    truth = linear_to_srgb(varying_albedo(asset.mesh.vertices))
    assert np.median(np.abs(colour - truth)) < 0.03
    mr = trimesh.visual.color.uv_to_color(mesh.visual.uv, material.metallicRoughnessTexture) / 255.0
    assert np.median(np.abs(mr[:, 2] - (0.5 + 0.4 * asset.mesh.vertices[:, 1] / 0.8))) < 0.03   # B: metallic
    assert np.median(np.abs(mr[:, 1] - (0.5 - 0.4 * asset.mesh.vertices[:, 2] / 0.8))) < 0.03   # G: roughness
    assert float(material.metallicFactor) == 1.0 and float(material.roughnessFactor) == 1.0


def test_a_sphere_with_its_true_material_relights_like_the_truth(variant, tmp_path):
    """A synthetic sphere (``mi-claygs-synth --relight-env``) and surfels holding its exact
    material: the export, relit under the unseen light, matches the relit truth."""
    import trimesh

    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.export.asset import bake_asset
    from mi_claygs.export.mitsuba_scene import write_mitsuba
    from mi_claygs.export.relight import render_under
    from mi_claygs.imageio import linear_to_srgb, read_image
    from mi_claygs.metrics import psnr
    from mi_claygs.synth.__main__ import main as synth
    from mi_claygs.synth.environments import resolve_environment
    from mi_claygs.synth.relight import relit_views

    data = tmp_path / "sphere"
    assert synth(["--mesh", "sphere", "--base-color", "0.8,0.5,0.3", "--metallic", "0.7", "--roughness",
                  "0.35", "--views", "6", "--test-views", "2", "--res", "32", "--spp", "16",
                  "--clay-spp", "2", "--max-depth", "3", "--relight-env", "sunsky", "--out", str(data),
                  "-q"]) == 0
    truth_files = relit_views(data, "sunsky")
    assert len(truth_files) == 2
    ds = load_dataset(data)
    gt = trimesh.load(data / "mesh_gt.ply", force="mesh")
    surfels = sphere_surfels(gt, (0.8, 0.5, 0.3), 0.7, 0.35, count=4000)
    asset = bake_asset(gt, surfels, [v.camera for v in ds.train], texture_res=TEX)
    scene = write_mitsuba(tmp_path / "x", asset, data / "env_studio.exr", [v.camera for v in ds.train],
                          [v.camera for v in ds.test])
    light = resolve_environment("sunsky", out_dir=tmp_path)
    relit = render_under(scene, light.emitter_dict(), spp=16, max_depth=3)
    assert sorted(relit) == ["test_0", "test_1"]
    original = read_image(ds.test[0].image_path, channels=4)
    for i, f in enumerate(truth_files):
        truth = read_image(f, channels=4)
        mine = relit[f"test_{i}"]
        mine = np.concatenate([linear_to_srgb(mine[..., :3]), mine[..., 3:]], -1)
        over = lambda x: x[..., :3] * x[..., 3:]   # noqa: E731
        score = psnr(over(mine), over(truth))
        assert score > 28, score
        if i == 0:   # the unseen light is really another light
            assert psnr(over(original), over(truth)) < score - 5


def test_synth_relight_env_adds_to_an_existing_dataset(variant, tmp_path, capsys):
    from mi_claygs.synth.__main__ import main as synth
    from mi_claygs.synth.relight import relit_views

    args = ["--mesh", "sphere", "--views", "2", "--test-views", "1", "--res", "16", "--spp", "2",
            "--clay-spp", "2", "--max-depth", "2", "--out", str(tmp_path / "d"), "-q"]
    assert synth(args) == 0
    photo = tmp_path / "d" / "train" / "r_0.png"
    before = photo.stat().st_mtime_ns
    assert synth(args + ["--relight-env", "sunsky"]) == 0
    assert photo.stat().st_mtime_ns == before   # the dataset was kept, the relit views added
    assert len(relit_views(tmp_path / "d", "sunsky")) == 1
    info = json.loads((tmp_path / "d" / "relight" / "sunsky" / "relight.json").read_text())
    assert info["environment"]["kind"] == "sunsky" and info["views"] == 1
    assert synth(args + ["--relight-env", "sunsky"]) == 2
    assert "already holds relit views; pass --force" in capsys.readouterr().err


# ------------------------------------------------------------------ the command on a real run

@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, variant):
    """A real (3-iteration) run of mi-claygs-optimize on a tiny synthetic scene."""
    from mi_claygs.optimize import main as optimize
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    root = tmp_path_factory.mktemp("export")
    render_dataset(replace(default_scene_config(), views=6, test_views=1, width=24, height=24, spp=4,
                           clay_spp=4, max_depth=2), root / "data", progress=False)
    out = root / "run"
    assert optimize([str(root / "data"), "--out", str(out), "--preset", "fast", "--iters", "3",
                     "--clay-iters", "2", "--surfels", "400", "--env-height", "8", "--max-hits", "16",
                     "--densify-from", "100", "--densify-until", "100", "--mesh-resolution", "32",
                     "-q"]) == 0
    return out


def test_the_command_exports_a_run_and_relights_it(tiny_run, tmp_path, capsys):
    import mitsuba as mi

    from mi_claygs.export.__main__ import main

    out = tmp_path / "asset"
    assert main([str(tiny_run), "--out", str(out), "--format", "mitsuba,gltf", "--texture-res", str(TEX),
                 "--faces", "800", "--relight", "sunsky", "--relight-spp", "4", "-q"]) == 0
    record = json.loads((out / "bake.json").read_text())
    assert record["formats"] == ["mitsuba", "gltf"]
    for name in record["files"]:
        assert (out / name).is_file(), name
    assert record["bake"]["faces"] <= 800 and record["bake"]["views"] == 6
    scene = mi.load_file(str(out / "scene.xml"), spp=4, parallel=False)
    assert [s.id() for s in scene.sensors()] == [f"train_{i}" for i in range(6)] + ["test_0"]
    image = np.array(mi.render(scene, sensor=scene.sensors()[-1]))
    assert image.shape == (24, 24, 4) and np.isfinite(image).all()
    assert 0.05 < image[..., 3].mean() < 0.95 and image[..., :3].max() > 0.02   # the object, lit
    assert (out / "relight" / "sunsky" / "test_0.png").is_file()
    # Never over an earlier export without --force.
    with pytest.raises(SystemExit) as e:
        main([str(tiny_run), "--out", str(out), "--format", "gltf", "-q"])
    assert e.value.code == 2
    assert "already holds an export" in capsys.readouterr().err


def test_a_run_without_learned_materials_is_refused_by_name(tiny_run, tmp_path, capsys):
    """A clay-only model (the optimiser's start materials) and a 2DGS model (no material columns)."""
    from mi_claygs.export.__main__ import main
    from mi_claygs.parameters import DEFAULTS, STARTS
    from mi_claygs.surfels import SurfelSet

    for table, words in ((STARTS, "reflective branch never trained"), (DEFAULTS, "carry no learned materials")):
        run = tmp_path / f"run_{len(words)}"
        shutil.copytree(tiny_run, run)
        s = SurfelSet.load_ply(run / "surfels.ply")
        n = len(s)
        s = replace(s, albedo=np.full((n, 3), table["albedo"], np.float32),
                    metallic=np.full(n, table["metallic"], np.float32),
                    roughness=np.full(n, table["roughness"], np.float32))
        s.save_ply(run / "surfels.ply")
        with pytest.raises(SystemExit) as e:
            main([str(run), "-q"])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err and "surfels.ply" in err
        assert not (run / "export").exists()


def test_per_vertex_materials_render_without_an_atlas(variant, sphere, tmp_path):
    """``--texture-res 0``: no xatlas, the BSDF reads the vertex attributes; the render matches
    the textured export's."""
    import mitsuba as mi

    from mi_claygs.export.asset import bake_asset
    from mi_claygs.export.mitsuba_scene import write_mitsuba
    from mi_claygs.imageio import write_exr
    from mi_claygs.metrics import psnr

    cams = ring_cameras(4)
    surfels = sphere_surfels(sphere, varying_albedo, 0.2, 0.5)
    write_exr(tmp_path / "env.exr", np.full((8, 16, 3), 0.8, np.float32))
    images = []
    for res in (0, TEX):
        asset = bake_asset(sphere, surfels, cams, texture_res=res)
        assert asset.textured == bool(res)
        scene = mi.load_file(str(write_mitsuba(tmp_path / f"x{res}", asset, tmp_path / "env.exr", cams)),
                             spp=8, max_depth=2, parallel=False)
        images.append(np.array(mi.render(scene, sensor=scene.sensors()[0], seed=1))[..., :3])
    assert not (tmp_path / "x0" / "albedo.png").exists()
    # glTF without textures: the albedo as COLOR_0, the mean metallic and roughness as factors.
    import struct

    from mi_claygs.export.gltf import write_glb

    data = write_glb(tmp_path / "g", bake_asset(sphere, surfels, cams, texture_res=0)).read_bytes()
    header = json.loads(data[20:20 + struct.unpack("<I", data[12:16])[0]])
    assert "COLOR_0" in header["meshes"][0]["primitives"][0]["attributes"]
    pbr = header["materials"][0]["pbrMetallicRoughness"]
    assert pbr["metallicFactor"] == pytest.approx(0.2, abs=0.01) and pbr["roughnessFactor"] == pytest.approx(0.5, abs=0.01)
    assert images[0].max() > 0.1 and psnr(images[0], images[1], data_range=float(images[1].max())) > 25


def test_blend_export_needs_blender_and_says_so(tiny_run, tmp_path, capsys, monkeypatch):
    """With a Blender, ``asset.blend`` is written; without one, --format blend fails before the
    bake, naming how to get Blender and the formats that need none."""
    from mi_claygs.export import blend
    from mi_claygs.export.__main__ import main

    found = blend.blender_or_none()
    if found is not None:
        assert main([str(tiny_run), "--out", str(tmp_path / "b"), "--format", "blend", "--texture-res", "32",
                     "--faces", "800", "-q"]) == 0
        data = (tmp_path / "b" / "asset.blend").read_bytes()
        assert data[:7] == b"BLENDER" or data[:4] == b"\x28\xb5\x2f\xfd" or data[:2] == b"\x1f\x8b"
    import mi_claygs.blender.runner as runner

    def none(spec="auto"):
        raise runner.BlenderError("no Blender found (tried the test's nothing)")

    monkeypatch.setattr(runner, "find_blender", none)
    with pytest.raises(SystemExit) as e:
        main([str(tiny_run), "--out", str(tmp_path / "c"), "--format", "blend", "-q"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--format blend needs Blender" in err and "--format mitsuba,gltf" in err
    assert not (tmp_path / "c").exists()
