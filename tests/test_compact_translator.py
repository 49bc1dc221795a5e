"""The compact image-to-clay translator: framing, the shipped weights on OpenCV (base install),
the ``translate`` clay source, and (with torch) training, resuming, ONNX export equal to torch."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mi_claygs.clay.compact import (DEFAULT_MODEL, CompactTranslator, Frame, crop, frame_of,
                                    is_compact_model, uncrop)
from mi_claygs.clay.registry import ClayError, attach_clay

ROOT = Path(__file__).resolve().parents[1]


def test_frame_is_a_square_around_the_mask_and_uncrop_inverts_crop():
    mask = np.zeros((40, 60), np.float32)
    mask[10:20, 30:50] = 1.0
    f = frame_of(mask, 0.25)
    assert f.side == 30 and (f.x0, f.y0) == (25, 0)
    img = np.random.default_rng(0).uniform(0, 1, (40, 60, 3)).astype(np.float32)
    same = uncrop(crop(img, f, f.side), f, 40, 60)          # no resampling at size = side
    np.testing.assert_array_equal(same[0:30, 25:55], img[0:30, 25:55])
    assert not same[:, :25].any() and not same[30:].any()
    # overhanging the image: zero padding in, nothing written outside
    f2 = Frame(-10, -10, 20)
    c = crop(img, f2, 20)
    assert not c[:10].any() and np.array_equal(c[10:, 10:], img[:10, :10])
    assert frame_of(np.zeros((8, 12)), 0.1).side >= 12       # empty mask: the whole image


def test_shipped_model_is_found_and_described():
    assert is_compact_model(DEFAULT_MODEL)
    meta = json.loads((DEFAULT_MODEL / "model.json").read_text())
    t = meta["training"]
    assert meta["parameters"] < 5_000_000 and (DEFAULT_MODEL / "model.onnx").stat().st_size < 8e6
    assert t["train_pairs"] >= 500 and t["val_pairs"] > 0
    held_out_meshes = {"procedural_dimpled", "procedural_knot", "cgal_armadillo", "cgal_bunny00"}
    assert not held_out_meshes & set(t["train_meshes"])
    assert not {"studio", "forest", "courtyard", "sunsky"} & set(t["train_envs"])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A rendered view of a held-out mesh (the dimpled sphere) and light (the generated studio)."""
    import mi_claygs
    from mi_claygs.data.loaders import load_dataset

    mi_claygs.set_variant("llvm_ad_rgb")
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    cfg = replace(default_scene_config(), views=2, test_views=0, width=96, height=96, spp=32,
                  clay_spp=64)
    root = render_dataset(cfg, tmp_path_factory.mktemp("held_out") / "s", progress=False)
    return load_dataset(root)


def _psnr(a, b, m):
    return float(10 * np.log10(1.0 / np.mean((a[m] - b[m]) ** 2)))


def test_shipped_weights_beat_the_greyscale_baseline(scene):
    from mi_claygs.clay.baselines import _grey

    exact = attach_clay(scene, "rendered")
    ours = attach_clay(scene, "translate")
    for v_exact, v_ours in zip(exact.train, ours.train):
        truth = v_exact.clay(linear=False)
        photo = v_exact.rgb(linear=False, background=scene.background)
        m = v_exact.mask() > 0.5
        pred = v_ours.clay(linear=False)
        assert pred.shape == truth.shape and np.isfinite(pred).all()
        np.testing.assert_allclose(pred[~(v_exact.mask() > 0)], photo[~(v_exact.mask() > 0)])
        assert _psnr(pred, truth, m) > _psnr(_grey(photo), truth, m) + 1.0


def test_any_image_size_and_bad_input():
    tr = CompactTranslator()
    rng = np.random.default_rng(1)
    for h, w in ((37, 53), (300, 200)):
        mask = np.zeros((h, w), np.float32)
        mask[h // 4:3 * h // 4, w // 3:2 * w // 3] = 1
        out = tr.translate(rng.uniform(0, 1, (h, w, 3)), mask)
        assert out.shape == (h, w, 3) and 0 <= out.min() and out.max() <= 1
    with pytest.raises(ClayError, match="NaN"):
        tr.translate(np.full((8, 8, 3), np.nan))
    with pytest.raises(ClayError, match="mask is 4x4"):
        tr.translate(np.zeros((8, 8, 3)), np.zeros((4, 4)))


def test_clay_spec_errors_name_the_fix(tmp_path):
    from mi_claygs.clay.registry import parse_clay_spec

    with pytest.raises(ClayError, match="not a folder"):
        parse_clay_spec(f"translate:{tmp_path / 'nope'}")
    with pytest.raises(ClayError, match="has no model.json"):
        parse_clay_spec(f"translate:{tmp_path}")
    with pytest.raises(ClayError, match="unknown options"):
        parse_clay_spec("translate+sharp")
    (tmp_path / "model.json").write_text("{}")
    (tmp_path / "model.onnx").write_text("")
    with pytest.raises(ClayError, match="not a compact translator"):
        parse_clay_spec(f"translate:{tmp_path}")


def test_translate_command_writes_a_folder_clay_reads(scene, tmp_path):
    out = tmp_path / "clay"
    r = subprocess.run([sys.executable, "-m", "mi_claygs.translate", str(scene.root), "--out",
                        str(out), "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ds = attach_clay(scene, f"folder:{out}")
    assert ds.train[0].clay(linear=False).shape == (96, 96, 3)
    again = subprocess.run([sys.executable, "-m", "mi_claygs.translate", str(scene.root), "--out",
                            str(out)], capture_output=True, text=True)
    assert again.returncode == 2 and "not empty" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1


# --------------------------------------------------------------------------------------------
#  Training (torch)
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    pytest.importorskip("torch")
    from mi_claygs.clay import pair_sources
    from mi_claygs.clay.pairs import PairsConfig, generate

    cfg = PairsConfig(count=8, meshes=tuple(pair_sources.resolve_meshes(["procedural"])),
                      envs=tuple(pair_sources.resolve_envs(["studio"])), res=32, spp=2,
                      clay_spp=2, max_depth=3, test_fraction=0.25)
    out = tmp_path_factory.mktemp("pairs") / "p"
    generate(out, cfg, scheduler="local", progress=False)
    return out


def _settings(**kw):
    from mi_claygs.clay.compact_train import TrainSettings

    return TrainSettings(**{"epochs": 2, "batch": 2, "res": 32, "crop": 24, "widths": (4, 8),
                            "lr": 1e-2, **kw})


def test_training_resumes_to_the_same_weights_and_onnx_equals_torch(pairs, tmp_path):
    import torch

    from mi_claygs.clay.compact_train import CHECKPOINT, train
    from mi_claygs.clay.unet import ClayUNet

    whole = tmp_path / "whole"
    info = train(pairs, whole, _settings(), progress=False)
    assert info["steps"] > 0 and info["val_meshes"] and not set(info["val_meshes"]) & set(info["train_meshes"])
    part = tmp_path / "part"
    per_epoch = info["steps"] // 2
    stopped = train(pairs, part, _settings(), progress=False, max_steps=per_epoch + 1)
    assert stopped["stopped"] and not (part / "model.onnx").exists()
    with pytest.raises(ClayError, match="already holds a model"):
        train(pairs, part, _settings(), progress=False)
    with pytest.raises(ClayError, match="other settings"):
        train(pairs, part, _settings(lr=0.5), resume=True, progress=False)
    train(pairs, part, _settings(), resume=True, progress=False)
    a = torch.load(whole / CHECKPOINT, weights_only=False)["model"]
    b = torch.load(part / CHECKPOINT, weights_only=False)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)

    # the ONNX network on OpenCV equals the torch network on the same weights
    net = ClayUNet((4, 8))
    net.load_state_dict(a)
    net.eval()
    x = np.random.default_rng(2).uniform(0, 1, (3, 4, 32, 32)).astype(np.float32)
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).numpy()
    tr = CompactTranslator(whole, flip=False)
    np.testing.assert_allclose(tr.predict(x), ref, atol=1e-5)
    tr_flip = CompactTranslator(whole)
    with torch.no_grad():
        ref_flip = 0.5 * (ref + net(torch.from_numpy(x[..., ::-1].copy())).numpy()[..., ::-1])
    np.testing.assert_allclose(tr_flip.predict(x), ref_flip, atol=1e-5)
    assert is_compact_model(whole)


def test_train_command_errors_are_one_line(pairs, tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "mi_claygs.translate", "train", *args],
                              capture_output=True, text=True)
    r = run("--pairs", str(tmp_path / "none"), "--out", str(tmp_path / "m"))
    assert r.returncode == 2 and "no manifest_train.jsonl" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = run("--pairs", str(pairs), "--out", str(tmp_path / "m"), "--res", "30")
    assert r.returncode == 2 and "multiple of" in r.stderr


def test_a_dataset_without_clay_names_the_sources_and_translate(scene, tmp_path):
    import shutil

    from mi_claygs.data.loaders import load_dataset

    photos = tmp_path / "photos"
    shutil.copytree(scene.root, photos, ignore=shutil.ignore_patterns("clay", "mesh_gt.ply"))
    with pytest.raises(ClayError, match=r"--clay translate.*'translate'"):
        attach_clay(load_dataset(photos), "rendered")
    assert attach_clay(load_dataset(photos), "translate").train[0].has_clay
