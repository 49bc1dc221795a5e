"""Input that used to pass silently or fail deep inside: each now gets a clear error of ours (or
a stated conversion, or a warning for legal but suspicious input)."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest

from mi_claygs.surfels import SurfelFileError, SurfelSet
from mi_claygs.train.config import Config
from mi_claygs.train.config_io import apply_overrides


@pytest.mark.parametrize("override, message", [
    ({"lr_centers": math.inf}, r"lr_centers=inf must be >= 0 \(--lr-centers\)"),
    ({"lambda_mask": math.nan}, r"lambda_mask=nan must be >= 0"),
    ({"max_views": -1}, r"max_views=-1 must be >= 0 \(--max-views\)"),
    ({"min_opacity": 2.0}, r"min_opacity=2.0 must lie in \[0, 1\) \(--min-opacity\)"),
    ({"log_every": 0}, r"log_every=0 must be >= 1 \(--log-every\)"),
    ({"densify_every": 0}, r"densify_every=0 must be >= 1"),
    ({"dssim_rgb": 1.5}, r"dssim_rgb=1.5 must lie in \[0, 1\]"),
    ({"kappa": 0.2}, r"kappa=0.2 must be > 0.5"),
    ({"seed": -3}, r"seed=-3 must be >= 0"),
    ({"init_opacity": 1.0}, r"init_opacity=1.0 must lie in \(0, 1\)"),
    ({"mesh_supersample": 9}, r"mesh_supersample=9 must lie in \[0, 8\]"),
])
def test_config_numbers_are_finite_and_in_range(override, message):
    with pytest.raises(ValueError, match=message):
        apply_overrides(Config(), override, source="t").validate()


def test_the_clay_colour_with_the_transfer_names_the_branch():
    with pytest.raises(ValueError, match="--clay-transfer shadows the shaded clay; add --clay-branch shaded"):
        apply_overrides(Config(), {"clay_branch": "colour", "clay_transfer": True}, source="t").validate()


def _write_ply(path, cols: dict[str, np.ndarray]) -> None:
    from plyfile import PlyData, PlyElement

    n = len(next(iter(cols.values())))
    data = np.empty(n, dtype=[(k, "f4") for k in cols])
    for k, v in cols.items():
        data[k] = v
    PlyData([PlyElement.describe(data, "vertex")]).write(str(path))


def _gaussians(n: int, scale_2: np.ndarray | None, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    cols = {**{a: rng.uniform(-1, 1, n) for a in "xyz"}, **{f"f_dc_{i}": np.zeros(n) for i in range(3)},
            "opacity": np.zeros(n), "scale_0": np.log(rng.uniform(0.02, 0.05, n)),
            "scale_1": np.log(rng.uniform(0.02, 0.05, n)), **{f"rot_{i}": q[:, i] for i in range(4)}}
    if scale_2 is not None:
        cols["scale_2"] = scale_2
    return cols


def test_a_3dgs_model_is_flattened_along_its_shortest_axis(tmp_path):
    from mi_claygs.rotations import quat_to_matrix

    cols = _gaussians(40, np.log(np.full(40, 0.1)))   # the third axis the longest: a normal moves
    _write_ply(tmp_path / "g.ply", cols)
    with pytest.warns(UserWarning, match="3DGS model .* its shortest axis the normal"):
        s = SurfelSet.load_ply(tmp_path / "g.ply")
    three = np.stack([cols["scale_0"], cols["scale_1"], cols["scale_2"]], 1)
    np.testing.assert_allclose(np.sort(s.log_scales, 1), np.sort(three, 1)[:, 1:], rtol=1e-5)
    q = np.stack([cols[f"rot_{i}"] for i in range(4)], 1)
    R = quat_to_matrix(q)
    shortest = R[np.arange(40), :, np.argmin(three, 1)]
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", s.normals, shortest)), 1.0, atol=1e-5)


def test_our_flat_scale_files_load_without_a_word(tmp_path):
    s = SurfelSet.in_sphere(30, seed=1)
    s.save_ply(tmp_path / "flat.ply", flat_scale=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = SurfelSet.load_ply(tmp_path / "flat.ply")
    np.testing.assert_array_equal(t.quaternions, s.quaternions)
    np.testing.assert_array_equal(t.log_scales, s.log_scales)


def test_empty_extreme_and_suspicious_surfel_files(tmp_path):
    _write_ply(tmp_path / "empty.ply", {k: v[:0] for k, v in _gaussians(1, None).items()})
    with pytest.raises(SurfelFileError, match="holds no surfels"):
        SurfelSet.load_ply(tmp_path / "empty.ply")
    for bad in (200.0, -1e30):
        cols = _gaussians(5, None)
        cols["scale_0"][2] = bad
        _write_ply(tmp_path / "big.ply", cols)
        with pytest.raises(SurfelFileError, match=r"log_scales must lie in \[-40, 40\].* at surfel 2"):
            SurfelSet.load_ply(tmp_path / "big.ply")
    cols = _gaussians(5, None)
    cols["f_dc_1"][0] = 1e30
    _write_ply(tmp_path / "bright.ply", cols)
    with pytest.warns(UserWarning, match="radiance SH coefficients up to 1e\\+30"):
        SurfelSet.load_ply(tmp_path / "bright.ply")


def test_an_empty_surfel_set_is_refused_by_the_shape(variant):
    from mi_claygs.scene import surfels_shape

    with pytest.raises(ValueError, match="surfels: the surfel set is empty"):
        surfels_shape(SurfelSet.in_sphere(3).subset(np.zeros(3, bool)))


def test_a_cuda_variant_without_a_gpu_is_named():
    import drjit as dr

    import mi_claygs

    if dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("this machine has a GPU")
    try:
        with pytest.raises(mi_claygs.runtime.VariantError, match="needs an NVIDIA GPU.*--variant llvm_ad_rgb"):
            mi_claygs.set_variant("cuda_ad_rgb")
    finally:
        mi_claygs.set_variant("llvm_ad_rgb")


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory, variant):
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    out = tmp_path_factory.mktemp("rel") / "s"
    render_dataset(replace(default_scene_config(), views=3, test_views=1, width=32, height=32, spp=2,
                           clay_spp=2, max_depth=1), out, progress=False)
    return load_dataset(out)


def test_res_is_a_downscale_factor(small_dataset):
    from mi_claygs.train.errors import TrainingError
    from mi_claygs.train.views import prepare_views

    with pytest.raises(TrainingError, match=r"--res 33 is a downscale factor .* between 1 and 32"):
        prepare_views(small_dataset, "train", 33, with_clay=False)
    with pytest.warns(UserWarning, match="trains on 8x8 images"):
        prepare_views(small_dataset, "train", 4, with_clay=False)


def test_few_training_views_are_warned_about(small_dataset, tmp_path):
    from mi_claygs.train import Trainer, preset

    c = preset("fast")
    c.data.clay, c.model.surfels, c.model.init, c.run.out = "none", 200, "sphere", str(tmp_path)
    with pytest.warns(UserWarning, match="3 training views: multi-view reconstruction needs views"):
        Trainer(c, small_dataset, progress=False)


def test_deterministic_runs_and_resumes_give_the_same_bits(small_dataset, tmp_path):
    """--deterministic: two runs of one seed, and a run stopped, checkpointed and resumed, end
    with identical surfels, environment and losses (several threads' gradient sums differ in
    their last bits from run to run)."""
    import drjit as dr

    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.train import Trainer, preset

    data = attach_clay(small_dataset, "rendered")

    def config(out):
        c = preset("fast")
        c.data.res, c.model.surfels, c.model.env_height, c.render.max_hits = 1, 400, 8, 16
        c.schedule.iters, c.schedule.clay_iters = 10, 5
        c.densify = replace(c.densify, densify_from=4, densify_until=8, densify_every=4)
        c.run.out, c.run.checkpoint_every, c.run.deterministic = str(out), 0, True
        return c

    threads = dr.thread_count()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # three views
            runs = [Trainer(config(tmp_path / k), data, progress=False) for k in "ab"]
            assert dr.thread_count() == 1
            for t in runs:
                t.train()
            half = Trainer(config(tmp_path / "c"), data, progress=False)
            while half.iteration < 6:
                half.step()
            half.save_checkpoint(tmp_path / "c" / "checkpoint.npz")
            resumed = Trainer(config(tmp_path / "c"), data, progress=False)
            resumed.load_checkpoint(tmp_path / "c" / "checkpoint.npz")
            resumed.train()
    finally:
        dr.set_thread_count(threads)
    for other in (runs[1], resumed):
        for name, arr in runs[0].surfels().as_dict().items():
            np.testing.assert_array_equal(getattr(other.surfels(), name), arr, err_msg=name)
        np.testing.assert_array_equal(other.environment(), runs[0].environment())
    losses = [h["loss"] for h in runs[0].history]
    assert [h["loss"] for h in runs[1].history] == losses
    assert [h["loss"] for h in resumed.history] == losses[6:]   # steps by hand leave no history


@pytest.mark.parametrize("content", [b"", b"garbage", b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n"])
def test_evaluate_names_an_empty_or_broken_mesh(tmp_path, content):
    from mi_claygs.evaluate import EvaluationError, _load_mesh

    (tmp_path / "mesh.ply").write_bytes(content)
    with pytest.raises(EvaluationError, match=r"mesh\.ply' (is not a readable mesh|has no triangles)"):
        _load_mesh(tmp_path / "mesh.ply", "mesh")
