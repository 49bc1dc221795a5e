"""Translation fidelity (mi_claygs.fidelity, `evaluate clay`): identical folders, a known
perturbation against a direct computation, and multi-view consistency telling a consistent clay
set from an inconsistent one."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from mi_claygs import evaluate, fidelity
from mi_claygs.imageio import read_image, write_png


def _folder(root, images: dict[str, np.ndarray]):
    for name, img in images.items():
        write_png(root / f"{name}.png", img)
    return root


@pytest.fixture
def clay_set(tmp_path):
    rng = np.random.default_rng(3)
    imgs = {}
    for i in range(3):
        rgb = np.clip(rng.uniform(0.3, 0.9, (40, 48, 1)) + np.zeros((1, 1, 3)), 0, 1)
        alpha = np.zeros((40, 48, 1))
        alpha[8:32, 10:40] = 1.0
        imgs[f"train/r_{i}"] = np.concatenate([rgb, alpha], 2)
    return _folder(tmp_path / "true", imgs), imgs


def test_identical_folders_are_perfect(clay_set, tmp_path, capsys):
    true, _ = clay_set
    out = tmp_path / "report.json"
    assert evaluate.main(["clay", str(true), str(true), "--json", str(out), "-q",
                          "--no-lpips"]) == 0
    mean = json.loads(out.read_text())["mean"]
    assert mean["n_images"] == 3
    assert math.isinf(mean["psnr"]) and math.isinf(mean["psnr_masked"])
    assert mean["ssim"] == pytest.approx(1.0) and mean["ssim_masked"] == pytest.approx(1.0)
    # --json never overwrites without --force
    with pytest.raises(SystemExit) as e:
        evaluate.main(["clay", str(true), str(true), "--json", str(out), "-q"])
    assert e.value.code == 2 and "--force" in capsys.readouterr().err


def test_known_perturbation_matches_direct_computation(clay_set, tmp_path):
    true_dir, imgs = clay_set
    rng = np.random.default_rng(5)
    pred = {k: np.concatenate([np.clip(v[:, :, :3] + rng.normal(0, 0.05, v[:, :, :3].shape), 0, 1),
                               v[:, :, 3:]], 2) for k, v in imgs.items()}
    pred_dir = _folder(tmp_path / "pred", pred)
    rep = fidelity.folder_fidelity(pred_dir, true_dir, lpips=False)
    psnrs, ssims, mpsnrs = [], [], []
    for k in imgs:   # the direct computation: files as written (8 bit), white background
        t = read_image(true_dir / f"{k}.png")
        p = read_image(pred_dir / f"{k}.png")
        tc = t[:, :, :3] * t[:, :, 3:] + (1 - t[:, :, 3:])
        pc = p[:, :, :3] * p[:, :, 3:] + (1 - p[:, :, 3:])
        err = (pc.astype(np.float64) - tc) ** 2
        psnrs.append(10 * np.log10(1 / err.mean()))
        m = t[:, :, 3] > 0.5
        mpsnrs.append(10 * np.log10(1 / err[m].mean()))
        ssims.append(structural_similarity(pc.astype(np.float64), tc.astype(np.float64),
                                           gaussian_weights=True, sigma=1.5, data_range=1.0,
                                           use_sample_covariance=False, channel_axis=-1))
    mean = rep.means()
    assert mean["psnr"] == pytest.approx(np.mean(psnrs), abs=1e-6)
    assert mean["psnr_masked"] == pytest.approx(np.mean(mpsnrs), abs=1e-6)
    assert mean["ssim"] == pytest.approx(np.mean(ssims), abs=1e-6)
    assert 20 < mean["psnr_masked"] < 30 and mean["ssim_masked"] < 0.99
    # outside the mask the images agree, so the whole-image PSNR is higher than the masked one
    assert mean["psnr"] > mean["psnr_masked"]


def test_missing_predictions_are_named(clay_set, tmp_path, capsys):
    true_dir, imgs = clay_set
    pred_dir = _folder(tmp_path / "pred", {"train/r_0": imgs["train/r_0"]})
    with pytest.raises(SystemExit) as e:
        evaluate.main(["clay", str(pred_dir), str(true_dir), "-q"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "no image for 2 of 3" in err and "train/r_1" in err


def test_lpips_is_skipped_with_a_note_when_unavailable(clay_set):
    true_dir, _ = clay_set
    rep = fidelity.folder_fidelity(true_dir, true_dir, lpips=True)
    metric = fidelity.Lpips()
    if metric.model is None:
        assert rep.means()["lpips"] is None and any("LPIPS skipped" in n for n in rep.notes)
    else:
        assert rep.means()["lpips"] == pytest.approx(0.0, abs=1e-6)


def test_consistency_tells_consistent_from_inconsistent_clay(llvm, tmp_path):
    from gradcheck import synthetic_dataset

    data = synthetic_dataset(tmp_path / "scene", views=6, test_views=0, size=48, spp=16,
                             max_depth=3, clay=False)
    exact = tmp_path / "scene" / "clay"
    rng = np.random.default_rng(0)
    bad = {}
    for v in data.train:   # each view's clay brightened or darkened: not view-independent
        img = read_image(exact / "train" / f"{v.name}.png")
        gain = rng.choice([0.6, 1.4])
        bad[f"train/{v.name}"] = np.concatenate([np.clip(img[:, :, :3] * gain, 0, 1),
                                                 img[:, :, 3:]], 2)
    bad_dir = _folder(tmp_path / "bad", bad)
    good = fidelity.dataset_consistency(exact, data, n_points=4000)
    worse = fidelity.dataset_consistency(bad_dir, data, n_points=4000)
    assert good["views"] == 6 and good["points"] > 500 and good["views_per_point"] >= 2
    assert good["spread"] < 0.05   # render noise at 16 spp and resampling
    assert worse["spread"] > 3 * good["spread"]
    # the command prints both sets when given the dataset
    out = tmp_path / "c.json"
    assert evaluate.main(["clay", str(bad_dir), str(exact), "--dataset",
                          str(tmp_path / "scene"), "--json", str(out), "-q", "--no-lpips"]) == 0
    rep = json.loads(out.read_text())
    assert rep["consistency"]["pred"]["spread"] > rep["consistency"]["true"]["spread"]
