"""The diffusion-model clay adapter end to end on the CPU, with tiny randomly initialised
pipelines the tests build and save in the real on-disk layout (tests/diffusion_models.py): the
real loading (local files only), OminiControl-style sampling, LoRA fine-tuning and loading,
batch translation with its cache, the clay source. Shapes, determinism, layout - not quality."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("diffusers")
pytest.importorskip("peft")

from diffusion_models import build_tiny_flux, build_tiny_img2img  # noqa: E402

from mi_claygs.clay.diffusion import Translator, load_config  # noqa: E402
from mi_claygs.clay.registry import ClayError  # noqa: E402

FAST = {"steps": 2, "resolution": 32, "max_sequence_length": 16}


@pytest.fixture(scope="module")
def flux(tmp_path_factory):
    return build_tiny_flux(tmp_path_factory.mktemp("models") / "flux")


def _photo(h=40, w=48, seed=0):
    return np.random.default_rng(seed).uniform(0, 1, (h, w, 3)).astype(np.float32)


def _translator(path, **kw):
    from dataclasses import replace

    return Translator(replace(load_config(path), **{**FAST, **kw}), device="cpu")


def test_missing_weights_are_named(tmp_path, flux):
    with pytest.raises(ClayError, match="no such folder"):
        load_config(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ClayError, match="no model_index.json.*Nothing is downloaded"):
        load_config(tmp_path / "empty")
    broken = tmp_path / "broken"
    shutil.copytree(flux, broken)
    for f in (broken / "transformer").glob("*.safetensors"):
        f.unlink()
    with pytest.raises(ClayError, match=r"incomplete.*transformer/ \(no weight file\)"):
        load_config(broken)


def test_omini_translation_is_deterministic_per_seed(flux):
    cfg = load_config(flux)
    assert cfg.kind == "omini" and cfg.lora is None
    tr = _translator(flux)
    a, b, c = tr.translate(_photo(), 7), tr.translate(_photo(), 7), tr.translate(_photo(), 8)
    assert a.shape == (40, 48, 3) and a.dtype == np.float32 and 0 <= a.min() <= a.max() <= 1
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # the photo conditions the result
    assert not np.array_equal(a, tr.translate(_photo(seed=1), 7))


def test_generic_img2img_pipeline(tmp_path):
    path = build_tiny_img2img(tmp_path / "sd")
    assert load_config(path).kind == "img2img"
    tr = _translator(path, guidance=1.0)
    a, b = tr.translate(_photo(), 3), tr.translate(_photo(), 3)
    assert a.shape == (40, 48, 3) and np.array_equal(a, b)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    from mi_claygs.clay import pair_sources
    from mi_claygs.clay.pairs import PairsConfig, generate

    out = tmp_path_factory.mktemp("pairs") / "p"
    cfg = PairsConfig(count=3, meshes=tuple(pair_sources.resolve_meshes(["procedural"])),
                      envs=tuple(pair_sources.resolve_envs(["studio"])), res=32, spp=2,
                      clay_spp=2, max_depth=3, test_fraction=0.0)
    generate(out, cfg, scheduler="local", progress=False)
    return out


@pytest.fixture(scope="module")
def lora(flux, pairs, tmp_path_factory):
    from mi_claygs.clay.finetune import FinetuneConfig, finetune

    out = tmp_path_factory.mktemp("lora") / "clay-lora"
    res = finetune(flux, pairs / "manifest.jsonl", out,
                   FinetuneConfig(steps=3, resolution=32, max_sequence_length=16, lr=1e-2),
                   device="cpu", progress=False)
    assert res["steps"] == 3 and res["trainable_parameters"] > 0
    assert np.isfinite([res["loss_first"], res["loss_last"]]).all()
    return out


def test_finetune_writes_a_translator_that_loads_its_lora(flux, lora):
    assert (lora / "pytorch_lora_weights.safetensors").is_file()
    assert len((lora / "train_log.jsonl").read_text().splitlines()) == 3
    cfg = load_config(lora)
    assert cfg.kind == "omini" and cfg.lora and cfg.base == str(flux.resolve())
    from safetensors.numpy import load_file

    keys = load_file(cfg.lora)
    assert any("x_embedder" in k for k in keys) and any("single_transformer_blocks" in k
                                                        for k in keys)
    base, tuned = _translator(flux), _translator(lora)
    assert not np.array_equal(base.translate(_photo(), 1), tuned.translate(_photo(), 1))
    assert base.fingerprint != tuned.fingerprint


def test_clay_source_translates_views_with_a_cache(llvm, lora, tmp_path):
    from gradcheck import synthetic_dataset

    from mi_claygs.clay.translate import DiffusionClay, main, translate_views

    data = synthetic_dataset(tmp_path / "scene", views=3, test_views=1, size=32, spp=4,
                             max_depth=2, clay=False)
    # the translator's own settings, made tiny
    cfg_file = lora / "translator.json"
    cfg = json.loads(cfg_file.read_text())
    cfg_file.write_text(json.dumps({**cfg, **FAST}))
    cache = tmp_path / "cache"
    src = DiffusionClay(lora, paste_foreground=True, cache=cache)
    out = src.attach(data)
    v = out.train[0]
    clay = v.clay(linear=False)
    assert clay.shape == (32, 32, 3)
    m = v.mask() < 0.01   # +paste: the photo's own background
    assert np.allclose(clay[m], v.rgb(linear=False)[m], atol=1e-6)
    cached = sorted(p.name for p in cache.rglob("*.png") if "views" not in p.parts)
    assert len(cached) == 3
    again = translate_views(data, load_config(lora), tmp_path / "again", cache=cache,
                            splits=("train",))
    assert again == {"views": 3, "translated": 0, "cached": 3}
    # the command: the folder layout, both splits, then a refusal without --force
    assert main([str(tmp_path / "scene"), "--model", str(lora), "--out", str(tmp_path / "cli"),
                 "--cache", str(cache), "-q"]) == 0
    assert sorted(p.relative_to(tmp_path / "cli").as_posix()
                  for p in (tmp_path / "cli").rglob("*.png")) == \
        ["test/r_0.png", "train/r_0.png", "train/r_1.png", "train/r_2.png"]
    with pytest.raises(SystemExit):
        main([str(tmp_path / "scene"), "--model", str(lora), "--out", str(tmp_path / "cli"), "-q"])
