"""Clay sources: spec parsing, registry, folder matching/resizing/pasting, rendered clay."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from mi_claygs import imageio
from mi_claygs.clay import (ClayError, attach_clay, parse_clay_spec, register_clay_source,
                            registered_clay_sources)
from mi_claygs.data import Camera, load_dataset
from mi_claygs.data.nerf import write_transforms

W, H = 24, 16


@pytest.fixture(scope="module")
def llvm():
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    return mi


@pytest.fixture
def nerf_ds(tmp_path):
    """A 3-train / 1-test NeRF dataset; the alpha is 1 in the left half only."""
    root = tmp_path / "ds"
    frames = {"train": [], "test": []}
    rng = np.random.default_rng(0)
    for split, n in (("train", 3), ("test", 1)):
        for i in range(n):
            cam = Camera.look_at([4, i, 1], [0, 0, 0], [0, 0, 1], fov_deg=40, width=W, height=H)
            img = np.concatenate([rng.uniform(size=(H, W, 3)), np.zeros((H, W, 1))], 2)
            img[:, : W // 2, 3] = 1.0
            imageio.write_png(root / split / f"r_{i}.png", img)
            frames[split].append((f"./{split}/r_{i}", cam, {}))
        write_transforms(root / f"transforms_{split}.json", frames[split])
    return load_dataset(root)


def test_specs_and_registry():
    assert {"folder", "rendered"} <= set(registered_clay_sources())
    src = parse_clay_spec("folder+paste:some/dir")
    assert src.paste_foreground and str(src.path) == "some/dir"
    assert parse_clay_spec("rendered:64").spp == 64
    with pytest.raises(ClayError, match=r"unknown clay source 'flux'.*registered: \["):
        parse_clay_spec("flux:x")
    with pytest.raises(ClayError, match="needs a path"):
        parse_clay_spec("folder")
    with pytest.raises(ClayError, match=r"unknown options \['bogus'\]"):
        parse_clay_spec("folder+bogus:x")
    with pytest.raises(ClayError, match="empty"):
        parse_clay_spec("")


def test_adapter_plugs_in(nerf_ds):
    @dataclass(frozen=True)
    class Grey:
        level: float
        name: str = "grey-test"

        def attach(self, ds):
            return ds.replace_views(lambda v: replace(
                v, load_clay=lambda: np.full((v.height, v.width, 3), self.level, np.float32),
                clay_encoding="srgb"))

    register_clay_source("grey-test", lambda arg, opts: Grey(float(arg)), replace=True)
    with pytest.raises(ValueError, match="already registered"):
        register_clay_source("grey-test", lambda arg, opts: Grey(0.0))
    ds = attach_clay(nerf_ds, "grey-test:0.5")
    assert ds.has_clay and ds.train[0].clay(linear=False).mean() == pytest.approx(0.5)


def test_folder_matches_by_name_and_resizes(nerf_ds, tmp_path):
    clay = tmp_path / "clay"
    for i in range(3):
        imageio.write_png(clay / "train" / f"r_{i}.png", np.full((2 * H, 2 * W, 3), 0.25 * i))
    imageio.write_png(clay / "r_0.png", np.full((H, W, 3), 0.9))  # flat fallback, test view
    ds = attach_clay(nerf_ds, f"folder:{clay}")
    for i, v in enumerate(ds.train):
        c = v.clay(linear=False)
        assert c.shape == (H, W, 3) and c.mean() == pytest.approx(0.25 * i, abs=2e-3)
    assert ds.test[0].clay(linear=False).mean() == pytest.approx(0.9, abs=2e-3)
    lin = ds.train[1].clay(linear=True).mean()
    assert lin == pytest.approx(float(imageio.srgb_to_linear(np.float32(0.25))), abs=2e-3)


def test_folder_paste_foreground(nerf_ds, tmp_path):
    clay = tmp_path / "clay"
    for i in range(3):
        imageio.write_png(clay / f"r_{i}.png", np.ones((H, W, 3)))
    ds = attach_clay(nerf_ds, f"folder+paste:{clay}")
    v = ds.train[0]
    c = v.clay(linear=False)
    np.testing.assert_allclose(c[:, : W // 2], 1.0)                        # foreground: clay
    np.testing.assert_allclose(c[:, W // 2:], v.rgb(linear=False)[:, W // 2:], atol=1e-6)


def test_folder_missing_and_wrong_size_named(nerf_ds, tmp_path):
    clay = tmp_path / "clay"
    imageio.write_png(clay / "r_0.png", np.ones((H, W, 3)))
    imageio.write_png(clay / "r_1.png", np.ones((H, W, 3)))
    imageio.write_png(clay / "view_2.png", np.ones((H, W, 3)))
    with pytest.raises(ClayError, match=r"no clay image for 1 of 3 training views: "
                                        r"\['train/r_2'\].*Unmatched files there: \['view_2.png'\]"):
        attach_clay(nerf_ds, f"folder:{clay}")
    imageio.write_png(clay / "r_2.png", np.ones((H, H, 3)))
    with pytest.raises(ClayError, match=r"r_2.png is 16x16, view train/r_2 is 24x16"):
        attach_clay(nerf_ds, f"folder:{clay}")
    with pytest.raises(ClayError, match="does not exist"):
        attach_clay(nerf_ds, f"folder:{tmp_path / 'nope'}")


def test_rendered_needs_mesh_or_files(nerf_ds):
    with pytest.raises(ClayError, match=r"no clay images.*no ground-truth mesh.*folder:PATH"):
        attach_clay(nerf_ds, "rendered")


def test_rendered_uses_synth_files_and_rerenders_them(llvm, tmp_path):
    from mi_claygs.synth import default_scene_config, render_dataset

    cfg = replace(default_scene_config(), mesh="sphere", views=2, test_views=1, width=W,
                  height=H, spp=4, clay_spp=64, seed=5)
    root = render_dataset(cfg, tmp_path / "s", progress=False)
    ds = attach_clay(load_dataset(root), "rendered")
    assert ds.train[0].clay_path == root / "clay" / "train" / "r_0.png"
    files = ds.train[0].clay(linear=True)
    again = attach_clay(load_dataset(root), "rendered+render:64").train[0].clay(linear=True)
    m = ds.train[0].mask() > 0.99
    # Same mesh, light and clay BSDF: agree up to Monte Carlo noise (and 8-bit PNG).
    assert abs(files[m].mean() - again[m].mean()) / files[m].mean() < 0.03
    # Per pixel: two independent 64-spp estimates differ by ~19 % (measured noise floor).
    assert np.abs(files[m] - again[m]).mean() / files[m].mean() < 0.3
