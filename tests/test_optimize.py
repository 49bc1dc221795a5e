"""The clay-guided optimisation: loss decreases, detach policy, resume, CLI errors."""

from __future__ import annotations

import warnings
from dataclasses import fields, replace
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from gradcheck import synthetic_dataset
from mi_claygs.train.config import Config
from mi_claygs.train.presets import preset
from mi_claygs.train.config_io import apply_overrides, load_toml, to_toml


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory, variant):
    """16 + 2 views of a gold dimpled sphere at 32 x 32, with exact clay."""
    return synthetic_dataset(tmp_path_factory.mktemp("tiny") / "scene", views=16, test_views=2, size=32,
                             spp=8, max_depth=3)


def tiny_config(out: Path, **overrides) -> Config:
    c = preset("fast")
    c.data.res = 1
    c.model.surfels = 1500
    c.model.env_height = 8
    c.render.max_hits = 24
    c.schedule.iters = 60
    c.schedule.clay_iters = 30
    c.densify = replace(c.densify, densify_from=20, densify_until=50, densify_every=20, max_surfels=2500)
    c.run.out = str(out)
    c.run.checkpoint_every = 0
    return apply_overrides(c, overrides, source="test")


def _terms_over_views(tr) -> dict[str, float]:
    """Trainer.objective's terms of the clay phase over every training view (black background,
    one seed), so that before and after compare the same images."""
    out: dict[str, float] = {}
    with dr.suspend_grad():
        for v in tr.views:
            for key, value in tr.objective(0, v, 1)[1].items():
                out[key] = out.get(key, 0.0) + float(np.array(value).ravel()[0]) / len(tr.views)
    return out


def test_the_trainer_picks_the_cheaper_proxy(tiny_dataset, tmp_path):
    """auto trains through triangles while the surfels number twice a step's rays and renders the
    results through quads; a fixed proxy stays; the renders are the same under both."""
    from mi_claygs.shape import cheaper_proxy
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, surfels=2200), tiny_dataset, progress=False)
    w, h = tr.views[0].sensor.film().crop_size()
    assert 2 * int(w) * int(h) <= tr.surfel_count and cheaper_proxy(int(w) * int(h), tr.surfel_count) == "triangle"
    assert tr.shape.proxy == "triangle" and tr.shape.face_count() == tr.surfel_count
    tri = tr.render_view(tr.views[0], spp=1)
    assert tr.pick_proxy(outputs=True) == "quad" and tr.shape.face_count() == 2 * tr.surfel_count
    quad = tr.render_view(tr.views[0], spp=1)
    assert tri["alpha"].max() > 0.5
    for key in ("rgb", "alpha", "depth", "normal", "clay"):
        # Equal to rounding, but for a pixel or two: the two proxies' hit distances round
        # differently, so the re-launches start a few ulp apart, and two surfels that close along
        # a ray merge under one proxy and not the other.
        diff = np.abs(tri[key] - quad[key])
        assert (diff > 1e-4).mean() < 0.005 and diff.mean() < 1e-4, (key, (diff > 1e-4).mean(), diff.mean())
    assert cheaper_proxy(65536, 40000) == "quad" and cheaper_proxy(16384, 20000) == "quad"
    fixed = Trainer(tiny_config(tmp_path / "q", proxy="quad"), tiny_dataset, progress=False)
    assert fixed.shape.proxy == "quad" and fixed.pick_proxy() == "quad"


def test_loss_decreases(tiny_dataset, tmp_path):
    """The data terms fall on the same images (every training view): the clay and mask losses
    across the clay phase, the RGB loss across the run. (Not the total: the 2DGS
    normal-consistency term can rise while the clay and mask losses shape the surfels, and at
    weight 0.05 that cancels their gain. Nor the terms of the training iterations themselves: their
    spread over random views and backgrounds, 0.25-0.45 for the clay term, hides a fall of a few
    percent from the soft visual hull, which starts close to the clay term's minimum.)"""
    from mi_claygs.train.trainer import Trainer

    # Densify once, after the clay phase: a densification raises the clay loss for a while
    # (over all views 0.366 -> 0.409 at iteration 20 of this scene, measured).
    tr = Trainer(tiny_config(tmp_path, densify_from=40), tiny_dataset, progress=False)
    seen = [_terms_over_views(tr)]
    center_lrs = []

    def at_the_end_of_the_clay_phase(it, _terms):
        center_lrs.append(float(tr.opt.learning_rate("surfels.centers")))
        if it == tr.config.schedule.clay_iters:
            seen.append(_terms_over_views(tr))
    hist = tr.train(callback=at_the_end_of_the_clay_phase)
    # The position steps the trainer took are the ones `center_reach` sums.
    o, iters = tr.config.optim, tr.config.schedule.iters
    assert len(center_lrs) == iters
    assert center_lrs[-1] == pytest.approx(o.center_lr(iters - 1, iters) * tr.radius, rel=1e-6)
    assert sum(center_lrs) == pytest.approx(o.center_reach(iters) * tr.radius, rel=1e-6)
    seen.append(_terms_over_views(tr))
    (start, clay_end, end) = seen
    print(f"\nover all views: clay {start['clay']:.4f} -> {clay_end['clay']:.4f}, mask "
          f"{start['mask']:.4f} -> {clay_end['mask']:.4f} (clay phase); rgb {start['rgb']:.4f} -> "
          f"{end['rgb']:.4f}; surfels {int(hist[0]['surfels'])} -> {int(hist[-1]['surfels'])}")
    assert clay_end["clay"] < 0.95 * start["clay"]
    assert clay_end["mask"] < 0.99 * start["mask"]
    assert end["rgb"] < 0.85 * start["rgb"]
    assert hist[-1]["surfels"] != hist[0]["surfels"]     # densification ran


@pytest.mark.parametrize("case", ["clay-colour", "clay-shaded", "clay-shaded-shadows", "clay-shaded-forward",
                                  "clay-shaded-transfer", "rgb", "baseline"])
def test_distortion_term_in_every_phase(tiny_dataset, tmp_path, case):
    """--lambda-dist acts on the render that moves the geometry in every phase and branch (it
    had acted only in the clay phase of the colour branch): the term is the mean of the 2DGS
    distortion of the same rays as claygs_clay computes it, and it moves the centres."""
    from mi_claygs.render.differentiable import render
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, lambda_dist=100.0,
                             clay_branch="shaded" if case.startswith("clay-shaded") else "colour",
                             clay_shadows=case == "clay-shaded-shadows",
                             clay_shading="forward" if case in ("clay-shaded-forward", "clay-shaded-transfer")
                             else "deferred", clay_transfer=case == "clay-shaded-transfer",
                             lambda_clay=0.0 if case == "baseline" else 1.0),
                 tiny_dataset, progress=False)
    if case.startswith("clay-shaded"):
        assert tr.clay.clay_shadows == (case == "clay-shaded-shadows")
        assert tr.clay.clay_shading == ("forward" if case in ("clay-shaded-forward", "clay-shaded-transfer")
                                        else "deferred")
        assert tr.clay.clay_transfer == (case == "clay-shaded-transfer")
    it = 5 if case.startswith("clay") else tr.config.schedule.clay_iters
    view, seed = tr.views[2], 7
    loss, terms, _, _ = tr.objective(it, view, seed)
    assert ("clay" in terms) == case.startswith("clay")
    ref_integrator = mi.load_dict({"type": "claygs_clay", "aovs": "distortion",
                                   "max_hits": tr.config.render.max_hits})
    with dr.suspend_grad():
        ref = float(np.mean(np.array(render(tr.scene, tr.params, view.sensor, ref_integrator, seed,
                                            tr.config.render.spp))[..., 3]))
    dist = float(np.array(terms["dist"]).ravel()[0])
    assert ref > 0 and dist == pytest.approx(ref, rel=1e-4), (dist, ref)
    dr.backward(100.0 * terms["dist"])
    assert np.abs(np.array(dr.grad(tr.opt["surfels.centers"]))).max() > 0


def _terms_and_render(tr, view, seed: int):
    """The baseline trainer's loss terms at iteration 0 on ``view`` and the reflective render
    they were taken from (same seed), with its channel map: what a test recomputes a term from."""
    from mi_claygs.render.differentiable import render

    terms = tr.objective(0, view, seed)[1]
    return terms, render(tr.scene, tr.params, view.sensor, tr.refl, seed, tr.config.render.spp), tr.channels


@pytest.mark.parametrize("depth_kind", ["expected", "median"])
def test_normal_edges_skip_weights_the_normal_consistency(tiny_dataset, tmp_path, depth_kind):
    """--normal-edges skip: the trainer's normal term is the normal consistency of its render
    weighted by depth_edge_weight of that render's depth (--normal-depth: the expected or the
    median depth), and on the untrained surfels (whose depth has steps) it differs from 2DGS's
    unweighted term."""
    from mi_claygs.train import regularizers
    from mi_claygs.data.cameras import NEAR_CLIP
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, lambda_clay=0.0, normal_edges="skip", normal_depth=depth_kind),
                 tiny_dataset, progress=False)
    view, seed = tr.views[3], 11
    with dr.suspend_grad():
        terms, img, ch = _terms_and_render(tr, view, seed)
        assert ("median_depth" in ch) == (depth_kind == "median")
        depth = img[:, :, ch["median_depth" if depth_kind == "median" else "depth"]]
        alpha = img[:, :, ch["alpha"]]
        if depth_kind == "median":   # a depth of its own, not the expected one
            assert np.abs(np.array(depth) - np.array(img[:, :, ch["depth"]])).max() > 1e-3
        nrm = img[:, :, ch["normal.X"]:ch["normal.X"] + 3]
        n_depth = regularizers.depth_to_normal(depth, view.camera, near_clip=NEAR_CLIP)
        edges = regularizers.depth_edge_weight(depth, view.camera, near_clip=NEAR_CLIP)
        skip = float(regularizers.normal_consistency(nrm, n_depth, alpha, edges)[0])
        keep = float(regularizers.normal_consistency(nrm, n_depth, alpha)[0])
    assert float(np.array(terms["normal"]).ravel()[0]) == pytest.approx(skip, rel=1e-5)
    w = np.array(edges)
    share = float(np.mean(w[np.array(depth).reshape(w.shape) > 0] < 1))   # of the covered pixels
    assert share > 0.01 and abs(skip - keep) > 1e-4 * keep, (share, skip, keep)


def test_normal_scales_average_the_consistency_over_stencils(tiny_dataset, tmp_path):
    """--normal-scales 1,3: the trainer's normal term is the mean of the normal consistency with
    depth normals (and edge weights) taken 1 and 3 pixels apart, which differs from 2DGS's
    one-pixel term; a malformed list is refused before any work."""
    from mi_claygs.train import regularizers
    from mi_claygs.data.cameras import NEAR_CLIP
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, lambda_clay=0.0, normal_edges="skip", normal_scales="3,1"),
                 tiny_dataset, progress=False)
    view, seed = tr.views[2], 7
    with dr.suspend_grad():
        terms, img, ch = _terms_and_render(tr, view, seed)
        depth, alpha = img[:, :, ch["depth"]], img[:, :, ch["alpha"]]
        nrm = img[:, :, ch["normal.X"]:ch["normal.X"] + 3]
        per_k = [float(regularizers.normal_consistency(
            nrm, regularizers.depth_to_normal(depth, view.camera, near_clip=NEAR_CLIP, step=k), alpha,
            regularizers.depth_edge_weight(depth, view.camera, near_clip=NEAR_CLIP, step=k), step=k)[0])
            for k in (1, 3)]
    got = float(np.array(terms["normal"]).ravel()[0])
    assert got == pytest.approx(sum(per_k) / 2, rel=1e-5), (got, per_k)
    assert abs(per_k[1] - per_k[0]) > 1e-3 * per_k[0], per_k
    for bad in ("0", "1,x", "", "17"):
        with pytest.raises(ValueError, match="normal_scales"):
            tiny_config(tmp_path, normal_scales=bad).validate()


def test_normal_detach_rendered_moves_only_the_depth_side(tiny_dataset, tmp_path):
    """--normal-detach rendered: the trainer's normal term has the same value as 2DGS's, and its
    geometry gradient is exactly the depth side of it, i.e. 2DGS's gradient minus the gradient
    of the same consistency with the *depth* normals detached (computed here from the render)."""
    from mi_claygs.render.differentiable import render
    from mi_claygs.train import regularizers
    from mi_claygs.data.cameras import NEAR_CLIP
    from mi_claygs.train.trainer import Trainer

    keys = ("surfels.centers", "surfels.quaternions", "surfels.log_scales")
    seed = 5

    def grads(tr, term) -> tuple[float, dict[str, np.ndarray]]:
        for k in tr.opt.keys():
            dr.clear_grad(tr.opt[k])
        value = term(tr)
        dr.backward(value)
        return float(np.array(value).ravel()[0]), {k: np.array(dr.grad(tr.opt[k])) for k in keys}

    def trainer_term(tr):
        return tr.objective(0, tr.views[4], seed)[1]["normal"]

    def rendered_side(tr):   # 2DGS's term with the depth normals held still: the rendered side
        v = tr.views[4]
        img = render(tr.scene, tr.params, v.sensor, tr.refl, seed, tr.config.render.spp)
        ch = tr.channels
        n_depth = regularizers.depth_to_normal(img[:, :, ch["depth"]], v.camera, near_clip=NEAR_CLIP)
        return regularizers.normal_consistency(img[:, :, ch["normal.X"]:ch["normal.X"] + 3],
                                         dr.detach(n_depth), img[:, :, ch["alpha"]])

    # 2DGS's term keeps every depth edge (the reference below weights none).
    both = Trainer(tiny_config(tmp_path / "both", lambda_clay=0.0, lambda_normal=0.5, normal_edges="keep"),
                   tiny_dataset, progress=False)
    depth_only = Trainer(tiny_config(tmp_path / "depth", lambda_clay=0.0, lambda_normal=0.5,
                                     normal_edges="keep", normal_detach="rendered"), tiny_dataset,
                         progress=False)
    v_both, g_both = grads(both, trainer_term)
    v_depth, g_depth = grads(depth_only, trainer_term)
    v_side, g_side = grads(both, rendered_side)
    assert v_depth == pytest.approx(v_both, rel=1e-6) and v_side == pytest.approx(v_both, rel=1e-5)
    for k in keys:
        scale = np.abs(g_both[k]).max()
        assert np.abs(g_side[k]).max() > 1e-2 * scale, k   # the rendered side is not negligible
        assert np.abs(g_depth[k] - (g_both[k] - g_side[k])).max() < 1e-3 * scale, k
    with pytest.raises(ValueError, match=r"normal_detach='depth' is not one of none, rendered"):
        apply_overrides(Config(), {"normal_detach": "depth"}, source="t").validate()


def test_surfel_clay_albedo_and_its_prior(tiny_dataset, tmp_path):
    """--clay-albedo surfels: the forward-shaded clay's per-surfel reflectance (the surfels' clay
    colours) is learned in the clay phase, and its prior lambda_clay_albedo |rho - 0.8| is the
    alpha-weighted mean over the pixels of the blended reflectance's distance from 0.8 (checked
    against the blended clay colours of a claygs_clay render of the same rays); after the clay
    phase neither acts."""
    from mi_claygs.render.differentiable import render
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, clay_branch="shaded", clay_shading="forward", clay_albedo="surfels",
                             lambda_clay_albedo=0.5), tiny_dataset, progress=False)
    assert tr.clay.clay_albedo == "surfels" and "surfels.clay" in tr.opt
    view, seed = tr.views[2], 7
    with dr.suspend_grad():
        assert float(np.array(tr.objective(5, view, seed)[1]["clay_albedo"]).ravel()[0]) < 1e-6   # all 0.8
    n = tr.surfel_count
    clay = np.random.default_rng(3).uniform(0.3, 1.0, (n, 3)).astype(np.float32)
    tr.opt["surfels.clay"] = mi.TensorXf(clay)
    tr.update_params()
    loss, terms, _, _ = tr.objective(5, view, seed)
    ref_integrator = mi.load_dict({"type": "claygs_clay", "aovs": "alpha",
                                   "max_hits": tr.config.render.max_hits})
    with dr.suspend_grad():
        img = np.array(render(tr.scene, tr.params, view.sensor, ref_integrator, seed, tr.config.render.spp))
    want = float(np.mean(np.abs(img[..., :3].mean(-1) - 0.8 * img[..., 3])))
    got = float(np.array(terms["clay_albedo"]).ravel()[0])
    assert want > 0.01 and got == pytest.approx(want, rel=1e-4), (got, want)
    dr.backward(terms["clay"])
    assert np.abs(np.array(dr.grad(tr.opt["surfels.clay"]))).max() > 0   # the clay moves the reflectance
    for k in tr.opt.keys():
        dr.clear_grad(tr.opt[k])
    before = np.array(tr.opt["surfels.clay"])
    tr.step()
    assert np.abs(np.array(tr.opt["surfels.clay"]) - before).max() > 0
    after = tr.objective(tr.config.schedule.clay_iters, view, seed)[1]
    assert "clay" not in after and "clay_albedo" not in after


@pytest.mark.parametrize("detach", ["none", "p", "pts", "ptsn", "ptso"])
def test_detach_policy(tiny_dataset, tmp_path, detach):
    """The RGB term of Trainer.objective: during the clay phase it moves none of the detached
    geometry (p centres, t rotations as tangents, s scales, n the shading normal, which
    also comes from the rotation, o opacities); after it, it moves all of it."""
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, detach=detach), tiny_dataset, progress=False)
    view = tr.views[0]
    detached = set() if detach == "none" else set(detach)
    names = {"p": "centers", "s": "log_scales", "t": "quaternions", "o": "opacity_logits"}
    for it in (5, tr.config.schedule.clay_iters):
        tr.update_params()
        dr.backward(tr.objective(it, view, 1)[1]["rgb"])
        g = {k: np.abs(np.array(dr.grad(tr.opt[f"surfels.{n}"]))).max() for k, n in names.items()}
        for n in names.values():
            dr.clear_grad(tr.opt[f"surfels.{n}"])
        if it == 5:     # the clay phase
            assert (g["p"] == 0) == ("p" in detached) and (g["s"] == 0) == ("s" in detached), g
            assert (g["o"] == 0) == ("o" in detached), g
            # The rotation is free unless both its roles (tangents, normal) are detached.
            assert (g["t"] == 0) == ("n" in detached), g
        else:
            assert min(g.values()) > 0, g


def test_a_batch_of_views_averages_their_gradients(tiny_dataset, tmp_path):
    """Trainer.backward over a batch (fast path: one accumulating backward pass per view) against
    its slow twin (each view's loss differentiated alone, the gradients averaged), and each
    view's own centre gradient in the densification statistics."""
    from mi_claygs.train.strategy import ndc_gradient
    from mi_claygs.train.trainer import Trainer

    threads = dr.thread_count()
    dr.set_thread_count(1)  # atomics in the adjoint are order-dependent with several threads
    try:
        tr = Trainer(tiny_config(tmp_path, batch_views=3), tiny_dataset, progress=False)
        it = 4
        batch = tr.draw_views()
        assert len({v.name for v, _ in batch}) == 3
        keys = ("centers", "log_scales", "opacity_logits", "clay")
        single, ndc = [], []
        for k, (view, bg) in enumerate(batch):
            tr.update_params()
            loss = tr.objective(it, view, it * 3 + k + 1, bg)[0]
            dr.backward(loss)
            g = {n: np.array(dr.grad(tr.opt[f"surfels.{n}"])) for n in keys}
            single.append(g)
            ndc.append(np.hypot(*ndc_gradient(g["centers"], np.array(tr.opt["surfels.centers"]),
                                              view.camera).T))
            for n in keys:
                dr.clear_grad(tr.opt[f"surfels.{n}"])
        tr.densify_state = tr.strategy.initialize_state(tr.surfel_count)
        tr.update_params()
        terms = tr.backward(it, batch)
    finally:
        dr.set_thread_count(threads)
    assert "clay" in terms and np.isfinite(terms["psnr"])
    for n in keys:
        want = np.mean([g[n] for g in single], axis=0)
        got = np.array(dr.grad(tr.opt[f"surfels.{n}"]))
        assert np.abs(want).max() > 0, n
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6 * np.abs(want).max(), err_msg=n)
    seen = sum((g > 0).astype(int) for g in ndc)
    np.testing.assert_array_equal(tr.densify_state["count"], seen)
    np.testing.assert_allclose(tr.densify_state["grad"], sum(ndc), rtol=1e-3,
                               atol=1e-6 * max(g.max() for g in ndc))


def test_a_batch_larger_than_the_training_views_is_refused(tiny_dataset, tmp_path):
    from mi_claygs.train.errors import TrainingError
    from mi_claygs.train.trainer import Trainer

    with pytest.raises(TrainingError, match="batch_views=17 exceeds the 16 training views"):
        Trainer(tiny_config(tmp_path, batch_views=17), tiny_dataset, progress=False)


@pytest.mark.parametrize("branch,batch", [("colour", 1), ("shaded", 1), ("colour", 2), ("transfer", 1),
                                          ("coarse-to-fine", 1)])
def test_resume_matches_an_uninterrupted_run(tiny_dataset, tmp_path, branch, batch):
    """... also with the clay transfer refreshed every 4 iterations: stopped at 6, the checkpoint
    carries the transfer of iteration 4 (recomputed on resume, it would differ); and coarse to
    fine, stopped after the switch to full resolution (the resumed run must not go back)."""
    from mi_claygs.train.trainer import Trainer

    extra = {"clay_branch": branch}
    if branch == "coarse-to-fine":
        extra = {"res": 2, "fine_res": 1, "fine_from": 10}
    if branch == "transfer":
        extra = {"clay_branch": "shaded", "clay_shading": "forward", "clay_transfer": True,
                 "clay_transfer_every": 4, "clay_transfer_rays": 8, "clay_transfer_offset": 0.05}
    threads = dr.thread_count()
    dr.set_thread_count(1)  # atomics in the adjoint are order-dependent with several threads
    try:
        cfg = tiny_config(tmp_path / "a", iters=24, clay_iters=12, densify_from=8, densify_every=8,
                          densify_until=20, batch_views=batch, **extra)
        full = Trainer(cfg, tiny_dataset, progress=False)
        if branch == "transfer":
            assert full.clay.clay_transfer_offset == 0.05
        full.train()
        half_cfg = tiny_config(tmp_path / "b", iters=24, clay_iters=12, densify_from=8, densify_every=8,
                               densify_until=20, batch_views=batch, **extra)
        a = Trainer(half_cfg, tiny_dataset, progress=False)
        # Shaded clay: stop inside the clay phase, whose SH light the checkpoint must carry.
        while a.iteration < (6 if branch in ("shaded", "transfer") else 13):
            a.step()
        a.save_checkpoint(tmp_path / "b" / "checkpoint.npz")
        b = Trainer(half_cfg, tiny_dataset, progress=False)
        b.load_checkpoint(tmp_path / "b" / "checkpoint.npz")
        if branch == "coarse-to-fine":
            assert b.views_res == 1 and b.views[0].camera.width == 32
        b.train()
    finally:
        dr.set_thread_count(threads)
    s_full, s_res = full.surfels(), b.surfels()
    assert len(s_full) == len(s_res)
    for name, arr in s_full.as_dict().items():
        np.testing.assert_allclose(getattr(s_res, name), arr, rtol=0, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(full.environment(), b.environment(), atol=1e-6)
    if branch in ("shaded", "transfer"):
        np.testing.assert_allclose(np.array(full.clay_params["clay_light_sh"]),
                                   np.array(b.clay_params["clay_light_sh"]), atol=1e-6)


def test_coarse_to_fine_trains_on_the_finer_views_from_fine_from(tiny_dataset, tmp_path):
    """``--res 2 --fine-res 1 --fine-from 6``: iterations 0-5 render 16² views, from 6 on the
    32² ones, whose targets are those a ``--res 1`` run trains on; the views drawn are the same
    as without the switch (one random stream), and the outputs are made at the finer size."""
    from mi_claygs.train.trainer import Trainer
    from mi_claygs.train.views import prepare_views

    cfg = tiny_config(tmp_path, res=2, fine_res=1, fine_from=6, iters=10, clay_iters=4)
    tr = Trainer(cfg, tiny_dataset, progress=False)
    plain = Trainer(tiny_config(tmp_path / "plain", res=2, iters=10, clay_iters=4), tiny_dataset,
                    progress=False)
    sizes, drawn, plain_drawn = [], [], []
    for _ in range(10):
        state = tr.rng.bit_generator.state
        drawn.append(tr.views.index(tr.draw_views()[0][0]))
        tr.rng.bit_generator.state = state   # the step draws the same again
        plain_drawn.append(plain.views.index(plain.draw_views()[0][0]))
        tr.step()
        sizes.append(tuple(int(x) for x in tr.views[0].sensor.film().crop_size()))
    assert sizes == [(16, 16)] * 6 + [(32, 32)] * 4   # the views after iteration k
    assert drawn == plain_drawn
    full = prepare_views(tiny_dataset, "train", 1, with_clay=True)
    for v, w in zip(tr.views, full):
        assert v.name == w.name
        np.testing.assert_array_equal(np.array(v.rgb_linear), np.array(w.rgb_linear))
        np.testing.assert_array_equal(np.array(v.clay_linear), np.array(w.clay_linear))
    from mi_claygs.train.outputs import mesh_supersample

    assert mesh_supersample(tr, 48) == 2   # from the 32² views: round(1.5 * 48 / 32)


def test_checkpoint_of_another_format_is_refused(tiny_dataset, tmp_path):
    """A checkpoint without the current format (format 1 held per-pixel densification
    gradients) is refused with the fix, not resumed with statistics in the wrong units."""
    import json

    from mi_claygs.train.checkpoint import CHECKPOINT_FORMAT
    from mi_claygs.train.errors import TrainingError
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path), tiny_dataset, progress=False)
    path = tr.save_checkpoint(tmp_path / "checkpoint.npz")
    tr.load_checkpoint(path)      # the current format reads back
    data = dict(np.load(path))
    meta = json.loads(bytes(data["meta"]).decode())
    assert meta.pop("format") == CHECKPOINT_FORMAT
    data["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "old.npz", **data)
    with pytest.raises(TrainingError, match=r"has format 1; .*per pixel.*--force"):
        tr.load_checkpoint(tmp_path / "old.npz")


def test_center_reach_sums_the_decaying_position_steps():
    o = preset("paper").optim   # the schema's rates, 2DGS's
    assert o.center_lr(0, 2400) == o.lr_centers
    assert o.center_lr(2400, 2400) == pytest.approx(o.lr_centers * o.lr_centers_final)
    # The geometric series in closed form: lr (1 - f) / (1 - f^(1/T)).
    f = o.lr_centers_final
    for iters in (1, 300, 2400, 50000):
        assert o.center_reach(iters) == pytest.approx(
            o.lr_centers * (1 - f) / (1 - f ** (1 / iters)), rel=1e-9)
    assert o.center_reach(0) == 0.0
    # 2DGS's rates cannot reach 0.1 radii below the visual hull in 2400 iterations; the default
    # preset's, a third as large, reach about 0.011 radii in its 1000.
    assert o.center_reach(2400) == pytest.approx(0.0826, abs=1e-4)
    d = preset("default")
    assert (d.optim.lr_centers, d.optim.lr_quaternions) == (5e-5, 3e-4)
    assert d.optim.center_reach(d.schedule.iters) == pytest.approx(0.0108, abs=1e-4)


def test_config_round_trip_and_errors(tmp_path):
    c = preset("paper")
    assert (c.schedule.iters, c.schedule.clay_iters) == (50000, 10000)
    (tmp_path / "c.toml").write_text(to_toml(c))
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # a file this mi_claygs wrote loads without a warning
        d = load_toml(tmp_path / "c.toml")
    assert to_toml(d) == to_toml(c)
    # A resolved file from before the format number: grad_threshold may be in per-pixel units.
    old = "\n".join(line for line in to_toml(c).splitlines() if not line.startswith("format"))
    (tmp_path / "old.toml").write_text(old)
    with pytest.warns(UserWarning, match="grad_threshold without a format key.*half the training image width"):
        assert to_toml(load_toml(tmp_path / "old.toml")) == to_toml(c)
    (tmp_path / "flat.toml").write_text("grad_threshold = 1e-3\n")
    with pytest.warns(UserWarning, match="grad_threshold without a format key"):
        assert load_toml(tmp_path / "flat.toml").densify.grad_threshold == 1e-3
    (tmp_path / "f1.toml").write_text("format = 1\n[schedule]\niters = 5\n")
    with pytest.raises(ValueError, match="has format 1; this mi_claygs reads format 2"):
        load_toml(tmp_path / "f1.toml")
    (tmp_path / "bad.toml").write_text("[schedule]\nitres = 5\n")
    with pytest.raises(ValueError, match="unknown option 'itres'"):
        load_toml(tmp_path / "bad.toml")
    with pytest.raises(ValueError, match="detach='xyz' is not one of none, p, pts, ptsn, ptso"):
        apply_overrides(Config(), {"detach": "xyz"}, source="t").validate()
    with pytest.raises(ValueError, match="clay_iters=20 must lie in"):
        apply_overrides(Config(), {"iters": 10, "clay_iters": 20}, source="t").validate()
    with pytest.raises(ValueError, match="clay_branch='grey' is not one of colour, shaded"):
        apply_overrides(Config(), {"clay_branch": "grey"}, source="t").validate()
    with pytest.raises(ValueError, match="clay_light='sun' is not one of sh, environment"):
        apply_overrides(Config(), {"clay_light": "sun"}, source="t").validate()
    with pytest.raises(ValueError, match="--clay-shadows shadows the shaded clay; add --clay-branch shaded"):
        apply_overrides(Config(), {"clay_branch": "colour", "clay_shadows": True}, source="t").validate()
    # The default clay is forward-shaded with surfel albedo; the paper's clay colour and the
    # deferred shading ignore what they do not use.
    c = Config().validate()
    assert (c.loss.clay_branch, c.loss.clay_shading, c.loss.clay_albedo) == ("shaded", "forward", "surfels")
    assert c.surfel_clay_albedo
    for other in ({"clay_branch": "colour"}, {"clay_shading": "deferred"}):
        assert not apply_overrides(Config(), other, source="t").validate().surfel_clay_albedo
    with pytest.raises(ValueError, match=r'--clay-transfer shadows the forward-shaded clay; set --clay-shading="forward" \(and keep --clay-branch shaded\)'):
        apply_overrides(Config(), {"clay_shading": "deferred", "clay_transfer": True}, source="t").validate()
    with pytest.raises(ValueError, match="--clay-transfer and --clay-shadows both shadow the clay"):
        apply_overrides(Config(), {"clay_albedo": "constant", "clay_transfer": True,
                                   "clay_shadows": True}, source="t").validate()
    with pytest.raises(ValueError, match=r'--clay-albedo="surfels" and --clay-shadows do not combine; set '
                                         r'--clay-albedo="constant" or drop --clay-shadows.*the defaults: '):
        apply_overrides(Config(), {"clay_shadows": True}, source="t").validate()
    with pytest.raises(ValueError, match="clay_albedo='grey' is not one of constant, surfels"):
        apply_overrides(Config(), {"clay_albedo": "grey"}, source="t").validate()
    with pytest.raises(ValueError, match=r"lambda_clay_albedo=-1.0 must be >= 0"):
        apply_overrides(Config(), {"lambda_clay_albedo": -1.0}, source="t").validate()
    with pytest.raises(ValueError, match=r"clay_transfer_rays=0 must be >= 1 \(--clay-transfer-rays\)"):
        apply_overrides(Config(), {"clay_transfer_rays": 0}, source="t").validate()
    with pytest.raises(ValueError, match=r"clay_transfer_offset=-0.1 must be >= 0 \(--clay-transfer-offset\)"):
        apply_overrides(Config(), {"clay_transfer_offset": -0.1}, source="t").validate()
    with pytest.raises(ValueError, match="clay_shading='late' is not one of deferred, forward"):
        apply_overrides(Config(), {"clay_branch": "shaded", "clay_shading": "late"}, source="t").validate()
    with pytest.raises(ValueError, match=r"normal_edges='drop' is not one of keep, skip \(--normal-edges\)"):
        apply_overrides(Config(), {"normal_edges": "drop"}, source="t").validate()
    with pytest.raises(ValueError, match=r"normal_depth='mean' is not one of expected, median"):
        apply_overrides(Config(), {"normal_depth": "mean"}, source="t").validate()
    for name, value in (("normal_edges", "keep"), ("normal_depth", "median"),
                        ("normal_detach", "rendered")):   # no-op without the term
        with pytest.raises(ValueError, match=rf"{name}='{value}' .* lambda_normal=0 turns it off; give "
                                             rf"--lambda-normal > 0 or drop --{name.replace('_', '-')}"):
            apply_overrides(Config(), {name: value, "lambda_normal": 0.0}, source="t").validate()
    with pytest.raises(ValueError, match="unknown preset"):
        preset("quick")
    for bad in ({"res": 1, "fine_res": 2, "fine_from": 10}, {"res": 2, "fine_res": 1, "fine_from": 1000}):
        with pytest.raises(ValueError, match=r"fine_res=\d from fine_from=\d+ never refines the training "
                                             r"views .*: give --fine-res at most --res and --fine-from "
                                             r"below --iters, or --fine-res 0"):
            apply_overrides(preset("default"), bad, source="t").validate()
    with pytest.raises(ValueError, match=r"fine_from=500 does nothing without fine_res; give --fine-res"):
        apply_overrides(preset("default"), {"fine_from": 500}, source="t").validate()


def test_start_line_states_the_run_and_the_centres_reach(tiny_dataset, tmp_path):
    """The optimiser's first line: iterations, clay phase, views, surfels, and the centres' reach
    (the sum of the position learning rates, in scene radii)."""
    from mi_claygs.optimize import start_line
    from mi_claygs.train.trainer import Trainer

    c = tiny_config(tmp_path)
    line = start_line(c, Trainer(c, tiny_dataset, progress=False))
    reach = c.optim.center_reach(60)
    assert 0.001 < reach < 0.01
    assert line.startswith("training: 60 iterations, clay for the first 30, 16 views at full resolution, "
                           "1500 surfels on the visual hull carved by the clay (up to 0.12 radii, "
                           "--init-carve);")
    assert f"at most about {reach:.3g} scene radii" in line
    c = tiny_config(tmp_path, lambda_clay=0.0, lr_centers_final=1.0, init_carve=0.0)
    line = start_line(c, Trainer(c, tiny_dataset, progress=False))
    assert ", no clay, " in line and f"at most about {60 * 1.6e-4:.3g} scene radii" in line
    assert "1500 surfels on the visual hull;" in line
    c = tiny_config(tmp_path, clay="none")
    line = start_line(c, Trainer(c, tiny_dataset, progress=False))
    assert ", no clay, " in line and "surfels on the visual hull, not carved (no clay images);" in line
    for res, fine, views in ((2, 0, "16 views at 1/2 resolution, "),
                             (4, 2, "16 views at 1/4 resolution, at 1/2 resolution from iteration 30 (--fine-res), "),
                             (2, 1, "16 views at 1/2 resolution, at full resolution from iteration 30 (--fine-res), ")):
        c = tiny_config(tmp_path, res=res, fine_res=fine, fine_from=30 if fine else 0)
        assert views in start_line(c, Trainer(c, tiny_dataset, progress=False))


def test_cli_help_lists_every_option(capsys, monkeypatch):
    """``--help`` prints (argparse %-formats help texts, so a field's doc that says "3% of"
    once made it crash), names every configuration field's flag and gives the defaults a
    plain run uses."""
    from mi_claygs.optimize import main
    from mi_claygs.train.config_io import field_index

    monkeypatch.setenv("COLUMNS", "1000")   # no line breaks inside a flag's name

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in field_index(Config()):
        assert "--" + name.replace("_", "-") in out, name
    # What a plain run uses, not what argparse holds (None: not given).
    flat = " ".join(out.split())
    assert "(default: None)" not in flat
    assert "initial number of surfels (default: 10000)" in flat   # the default preset's
    assert "--learn-clay, --no-learn-clay" in flat


def test_cli_rejects_bad_input_before_work(tmp_path, capsys):
    from mi_claygs.optimize import main

    with pytest.raises(SystemExit):
        main(["--detach", "everything", "--out", str(tmp_path / "o")])
    assert "--detach: invalid choice: 'everything'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--iters", "abc"])
    assert "invalid int value" in capsys.readouterr().err
    rc = main([str(tmp_path / "missing"), "--out", str(tmp_path / "o2")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "readme.txt").write_text("no dataset here")
    rc = main([str(tmp_path / "junk"), "--out", str(tmp_path / "o3")])
    assert rc == 2 and "junk" in capsys.readouterr().err
    (tmp_path / "done").mkdir()
    (tmp_path / "done" / "surfels.ply").write_text("x")
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "done")])
    assert "already holds results" in capsys.readouterr().err
    # --resume from an old-format checkpoint fails before the dataset is read and before the
    # folder's config.toml is rewritten.
    import json

    (tmp_path / "done" / "config.toml").write_text("# the user's")
    meta = np.frombuffer(json.dumps({"iteration": 3}).encode(), dtype=np.uint8)
    np.savez(tmp_path / "done" / "checkpoint.npz", meta=meta)
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing"), "--out", str(tmp_path / "done"), "--resume"])
    err = capsys.readouterr().err
    assert "--resume: checkpoint" in err and "has format 1" in err
    assert (tmp_path / "done" / "config.toml").read_text() == "# the user's"


def test_only_a_trained_surfel_albedo_is_rendered(tiny_dataset, tmp_path):
    """The default clay renders each surfel's reflectance for its prior; the RGS baseline, which
    trains no clay, renders none (an AOV it would never read)."""
    from mi_claygs.train.trainer import Trainer

    clay = Trainer(tiny_config(tmp_path / "c"), tiny_dataset, progress=False)
    assert "albedo.R" in clay.channels and clay.clay.clay_albedo == "surfels"
    base = Trainer(tiny_config(tmp_path / "b", lambda_clay=0.0), tiny_dataset, progress=False)
    assert "albedo.R" not in base.channels and base.clay.clay_albedo == "constant"


def test_a_baseline_without_clay_is_told_the_carving_reads_it(tmp_path, variant):
    """--lambda-clay 0 on a dataset with neither clay images nor a mesh to render them from: the
    error says the clay is read for the default carving and how to start from the plain hull."""
    import shutil

    from mi_claygs.train.inputs import load_data
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    root = render_dataset(replace(default_scene_config(), views=3, test_views=1, width=16, height=16,
                                  spp=2, clay_spp=2, max_depth=1), tmp_path / "s", progress=False)
    (Path(root) / "mesh_gt.ply").unlink()
    for clay in Path(root).rglob("*clay*"):
        shutil.rmtree(clay) if clay.is_dir() else clay.unlink()
    c = preset("fast")
    c.data.dataset, c.loss.lambda_clay, c.run.variant = str(root), 0.0, variant
    with pytest.raises(ValueError, match="no clay images.*carve the hull start.*--init-carve 0 or --clay none"):
        load_data(c, progress=False)
    c.model.init_carve = 0.0
    assert not load_data(c, progress=False).has_clay


def test_resume_refuses_settings_other_than_the_runs(tmp_path, capsys):
    """A run resumed under other settings (e.g. defaults changed since it began) is refused,
    naming what changed and how to go on as it began; where it writes and how often it
    reports may change."""
    import json

    from mi_claygs.optimize import main, resume_changes
    from mi_claygs.train.checkpoint import CHECKPOINT_FORMAT

    out = tmp_path / "run"
    out.mkdir()
    began = preset("default")
    began.loss.lambda_normal, began.loss.normal_edges, began.run.out = 0.05, "keep", "elsewhere"
    began.run.log_every, began.data.dataset = 7, str(tmp_path / "missing")
    (out / "config.toml").write_text(to_toml(began))
    now = preset("default")
    now.data.dataset = began.data.dataset
    assert resume_changes(now, out / "config.toml") == ["loss.lambda_normal 0.05 -> 0.5",
                                                         "loss.normal_edges 'keep' -> 'skip'"]
    assert resume_changes(began, out / "config.toml") == []
    assert resume_changes(now, out / "absent.toml") == []
    meta = np.frombuffer(json.dumps({"format": CHECKPOINT_FORMAT, "iteration": 3}).encode(), dtype=np.uint8)
    np.savez(out / "checkpoint.npz", meta=meta)
    before = (out / "config.toml").read_text()
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing"), "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    assert "began this run with other settings (loss.lambda_normal 0.05 -> 0.5;" in err
    assert f"add --config {str(out / 'config.toml')!r}" in err
    assert (out / "config.toml").read_text() == before
    # Given the run's own config, the settings agree, and the resume goes on to read the data.
    rc = main([str(tmp_path / "missing"), "--out", str(out), "--resume", "--config", str(out / "config.toml")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err


def test_targets_are_premultiplied_in_linear_and_take_the_background(tiny_dataset):
    """prepare_views premultiplies straight-alpha images in linear before the area filter; the
    per-iteration target shows the background colour where the mask is 0 and the image where it
    is 1, as the render composited over the same colour does."""
    import cv2

    from mi_claygs.imageio import linear_to_srgb
    from mi_claygs.imageio import over_background as _over
    from mi_claygs.train.views import prepare_views

    views = prepare_views(tiny_dataset, "train", 2, with_clay=True, max_views=2)
    src = tiny_dataset.train[0]
    a = src.mask()
    expect = cv2.resize(src.rgb(linear=True) * a[..., None], (16, 16), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(np.array(views[0].rgb_linear), np.clip(expect, 0, 1), atol=1e-6)
    np.testing.assert_allclose(np.array(views[0].rgb), linear_to_srgb(np.clip(expect, 0, 1)), atol=1e-6)
    # Only the linear targets are kept; the sRGB ones are encoded from them when asked for.
    assert {f.name for f in fields(views[0])}.isdisjoint({"rgb", "clay"})

    colour = np.array([0.2, 0.5, 0.9], np.float32)
    bg = mi.TensorXf(colour.reshape(1, 1, 3))
    m = np.array(views[0].mask)[..., 0]
    assert (m == 0).any() and (m == 1).any()
    for which in ("rgb", "clay"):
        t = np.array(views[0].target(which, bg))
        np.testing.assert_allclose(t[m == 0], np.broadcast_to(linear_to_srgb(colour), t[m == 0].shape),
                                   atol=1e-5)
        stored = np.array(views[0].rgb if which == "rgb" else views[0].clay)
        np.testing.assert_allclose(t[m == 1], stored[m == 1], atol=1e-5)
    np.testing.assert_array_equal(np.array(views[0].target("rgb", None)), np.array(views[0].rgb))
    # A render with alpha 0 shows exactly the background; with alpha 1, itself.
    img = np.zeros((2, 1, 4), np.float32)
    img[1] = [0.3, 0.3, 0.3, 1.0]
    out = np.array(_over(mi.TensorXf(img), bg))
    np.testing.assert_allclose(out[0, 0], colour, atol=1e-7)
    np.testing.assert_allclose(out[1, 0], 0.3, atol=1e-7)

    with pytest.raises(ValueError, match="background='green' is not one of random, black, white"):
        apply_overrides(preset("fast"), {"background": "green"}, source="test").validate()


def test_renders_without_a_test_split_compare_against_the_training_image(tiny_dataset, tmp_path):
    """With no test views, write_renders uses four training views; the ground-truth panel of the
    comparison is the training image over the dataset's background (sRGB once, not twice)."""
    from mi_claygs.train.outputs import write_renders
    from mi_claygs.train.report import compare_panels, evaluation_views, render_result
    from mi_claygs.train.trainer import Trainer

    ds = replace(tiny_dataset, test=())
    tr = Trainer(tiny_config(tmp_path, iters=1, clay_iters=0), ds, progress=False)
    assert write_renders(tr, tmp_path) == 4
    assert (tmp_path / "renders" / "test_3_compare.png").is_file()
    r = render_result(tr, *evaluation_views(tr)[0])
    panel = compare_panels(r)[0][0]
    assert panel.title == "ground truth" and panel.image is r.gt
    expect = tiny_dataset.train[0].rgb(linear=False, background=tiny_dataset.background)
    assert np.abs(r.gt - expect).mean() < 0.01, np.abs(r.gt - expect).mean()


def test_warns_when_rays_run_out_of_the_hit_budget(tiny_dataset, tmp_path):
    """A budget of 2 hits leaves the surfels see-through inside the mask: the trainer says so
    and names the option; the presets' budget does not warn."""
    from mi_claygs.train.trainer import Trainer

    msgs: list[str] = []
    low = Trainer(tiny_config(tmp_path, max_hits=2), tiny_dataset, progress=False)
    low._warn_hit_budget(msgs.append)
    assert len(msgs) == 1 and "max_hits=2" in msgs[0] and "--max-hits" in msgs[0], msgs
    budget, more = low.check_hit_budget()
    assert more > budget + 0.02
    ok = Trainer(tiny_config(tmp_path, max_hits=128), tiny_dataset, progress=False)
    ok._warn_hit_budget(msgs.append)
    assert len(msgs) == 1, msgs


@pytest.mark.parametrize("phase", ["clay", "rgb", "clay-shaded", "clay-shaded-env", "clay-shaded-forward"])
def test_training_gradient_matches_finite_differences(tiny_dataset, tmp_path, monkeypatch, phase):
    """dr.backward of Trainer.objective is the gradient of that loss (same seed, 1 spp) in
    both phases (of its non-detached terms in the clay phase); with mi.render's re-jittered
    adjoint rays in the trainer's place it is not."""
    import mi_claygs.render.differentiable as rd
    from gradcheck import central_differences
    from mi_claygs.train.trainer import Trainer

    # Within the hit budget: at tiny_config's 24 hits 40% of the rays run out of it, and
    # which surfel is the last one composited jumps under any step (measured), so finite
    # differences see a different function than the gradient. Without the normal-consistency
    # term: it differences depth between pixels, so each surfel's cut-off at kappa sigma
    # (where its G drops from e^-4.5 to 0) is amplified by 1/pixel; with it, 4-7 of the 12
    # largest centre gradients sit within a 1e-3 step of such a jump (measured; the jump
    # where a neighbour's alpha crosses the depth threshold is gone, see test_losses).
    branch = "shaded" if phase.startswith("clay-shaded") else "colour"
    light = "environment" if phase == "clay-shaded-env" else "sh"
    shading = "forward" if phase == "clay-shaded-forward" else "deferred"
    tr = Trainer(tiny_config(tmp_path, spp=1, max_hits=128, lambda_normal=0.0, clay_branch=branch,
                             clay_light=light, clay_shading=shading), tiny_dataset, progress=False)
    it = tr.config.schedule.clay_iters if phase == "rgb" else 5
    view, seed, key = tr.views[3], 11, "surfels.centers"

    def grad() -> np.ndarray:
        tr.update_params()
        loss = tr.objective(it, view, seed)[0]
        dr.backward(loss)
        g = np.array(dr.grad(tr.opt[key])).ravel()
        dr.clear_grad(tr.opt[key])
        return g

    def loss() -> float:
        total, terms, _, _ = tr.objective(it, view, seed)
        if phase != "rgb":   # the RGB term moves no centre then (detach "pts"), by design
            total = total - terms["rgb"]
        return float(np.array(total).ravel()[0])

    if phase != "rgb":   # the trainer wires the chosen clay branch and light
        tr.update_params()
        dr.backward(tr.objective(it, view, seed)[1]["clay"])
        g_env = np.abs(np.array(dr.grad(tr.opt["env.data"]))).max()
        g_sh = np.abs(np.array(dr.grad(tr.opt["clay_light_sh"]))).max() if "clay_light_sh" in tr.opt else 0
        for k in tr.opt.keys():
            dr.clear_grad(tr.opt[k])
        # Only shaded clay sees a light: the environment, or its own SH.
        assert (g_env > 0) == (phase == "clay-shaded-env"), g_env
        assert (g_sh > 0) == (phase in ("clay-shaded", "clay-shaded-forward")), g_sh

    g = grad()
    # The largest component of each of the 12 surfels with the largest gradients: one entry per
    # surfel, so that a surfel sitting on a kink (where a hit's order or cut-off changes under
    # the step: its three coordinates' one-sided differences disagree even at 1e-4, measured)
    # takes one of the allowed outliers, not three.
    per = np.abs(g).reshape(-1, 3)
    surfels = np.argsort(-per.max(1))[:12]
    picks = surfels * 3 + per[surfels].argmax(1)
    fd = central_differences(tr.params, key, picks, 1e-3, loss)
    errs = np.sort(np.abs(fd - g[picks]) / np.abs(fd).max())
    # As in test_differentiable: a few entries sit within the step of a discontinuity.
    assert errs[8] < 0.05, (errs, fd, g[picks])

    # (In the clay phase the trainer renders both branches from one march, render_fused: one
    # render per branch, each through the patched render, shows what mi.render would give.)
    import mi_claygs.render.fused as fused
    monkeypatch.setattr(fused, "can_fuse", lambda integrators: False)
    monkeypatch.setattr(rd, "render", lambda scene, params, sensor, integ, sd, spp:
                        mi.render(scene, params, sensor=sensor, integrator=integ, seed=sd, spp=spp))
    g_mi = grad()
    errs_mi = np.sort(np.abs(fd - g_mi[picks]) / np.abs(fd).max())
    print(f"\n{phase} phase, median relative error of the 12 largest: trainer {errs[6]:.1e}, "
          f"with mi.render {errs_mi[6]:.1e}")
    assert errs_mi[6] > 3 * max(errs[6], 1e-3)


def test_fused_mesh_renders_finer_median_depth(tiny_dataset, tmp_path, monkeypatch):
    """The output mesh fuses depth rendered at a multiple of the training resolution, median
    (default) or mean; mean depth at 1x is exactly the trainer's clay depth render, and the
    finer median depth of surfels on the true surface gives a closer mesh."""
    import trimesh

    import mi_claygs.geometry.fusion as fusion
    from mi_claygs.metrics import chamfer_nero
    from mi_claygs.train.outputs import fuse_mesh, mesh_supersample
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, init="mesh", surfels=3000, max_hits=64), tiny_dataset,
                 progress=False)
    seen = {}
    real = fusion.extract_mesh

    def spy(depths, alphas, cams, **kw):
        seen.update(depths=depths, cams=cams)
        return real(depths, alphas, cams, **kw)

    monkeypatch.setattr(fusion, "extract_mesh", spy)
    gt = trimesh.load(tiny_dataset.mesh_path, force="mesh")
    cams = [v.camera for v in tiny_dataset.test]
    cd = {}
    for k, depth in ((1, "mean"), (1, "median"), (3, "median")):
        # Uncut (carve=False): the masks' hull would take off the coarse depth's bloat too.
        mesh = fuse_mesh(tr, resolution=96, supersample=k, depth=depth, carve=False)
        assert seen["depths"][0].shape == (32 * k, 32 * k)
        assert seen["cams"][0].width == 32 * k
        cd[k, depth] = chamfer_nero(mesh, gt, cams).chamfer
        if (k, depth) == (1, "mean"):
            ref = tr.render_view(tr.views[5], spp=1)["clay_depth"]
            np.testing.assert_allclose(seen["depths"][5], ref, atol=1e-6)
    print(f"\nChamfer of the fused mesh: {cd}")
    assert cd[3, "median"] < cd[1, "mean"]
    assert mesh_supersample(tr, 96) == 4 and mesh_supersample(tr, 24) == 1   # automatic: clipped
    with pytest.raises(ValueError, match="mesh_depth='z' is not one of median, mean"):
        tiny_config(tmp_path, mesh_depth="z").validate()
    with pytest.raises(ValueError, match="mesh_supersample=9"):
        tiny_config(tmp_path, mesh_supersample=9).validate()


def test_mesh_refined_onto_the_surfels_is_closer_to_the_truth(tiny_dataset, tmp_path):
    """Surfels placed on the true surface: the mesh moved onto their planes (run.mesh_refine
    'surfels', the default) lies closer to the truth than the fused depth's own surface
    ('none'), in Chamfer and in the mesh's normals; an unknown choice is named."""
    import trimesh

    from mi_claygs.evaluate import mesh_normal_mae
    from mi_claygs.metrics import chamfer_nero
    from mi_claygs.train.outputs import fuse_mesh
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, init="mesh", surfels=3000, max_hits=64), tiny_dataset,
                 progress=False)
    assert tr.config.run.mesh_refine == "surfels"
    gt = trimesh.load(tiny_dataset.mesh_path, force="mesh")
    cams = [v.camera for v in tiny_dataset.test]
    got = {}
    for refine in ("none", "surfels"):
        mesh = fuse_mesh(tr, resolution=96, supersample=3, refine=refine)
        got[refine] = chamfer_nero(mesh, gt, cams).chamfer, mesh_normal_mae(mesh, tiny_dataset)
    print(f"\n(Chamfer, mesh normal MAE): {got}")
    assert got["surfels"][0] < 0.9 * got["none"][0]
    assert got["surfels"][1] < got["none"][1]
    with pytest.raises(ValueError, match="mesh_refine='imls' is not one of surfels, none"):
        tiny_config(tmp_path, mesh_refine="imls").validate()
    with pytest.raises(ValueError, match="refine='imls' is not one of surfels, none"):
        fuse_mesh(tr, resolution=96, refine="imls")


def test_the_output_mesh_is_cut_back_to_the_full_resolution_masks(tiny_dataset, tmp_path, monkeypatch):
    """run.mesh_carve (the default) cuts the fused surfels' volume back to the visual hull of the
    dataset's own masks, at their full resolution where the training is downscaled: what stood
    outside the silhouettes goes, and the mesh is no further from the truth."""
    import trimesh

    import mi_claygs.geometry.hull as hull
    from mi_claygs.metrics import chamfer_nero
    from mi_claygs.train.outputs import fuse_mesh
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, init="mesh", surfels=3000, max_hits=64, res=2), tiny_dataset,
                 progress=False)
    assert tr.config.run.mesh_carve and tr.views[0].camera.width == 16
    seen = {}
    real = hull.carve_volume

    def spy(volume, views, *, footprint, level=0.5):
        seen.update(widths={v.camera.width for v in views}, n=len(views), footprint=footprint)
        return real(volume, views, footprint=footprint, level=level)

    monkeypatch.setattr(hull, "carve_volume", spy)
    gt = trimesh.load(tiny_dataset.mesh_path, force="mesh")
    cams = [v.camera for v in tiny_dataset.test]
    plain = fuse_mesh(tr, resolution=96, supersample=2, carve=False)
    assert not seen
    carved = fuse_mesh(tr, resolution=96, supersample=2)
    assert seen == {"widths": {32}, "n": len(tiny_dataset.train), "footprint": hull.mask_footprint(tiny_dataset)}
    outside = {name: float(np.mean(hull.mask_hull_values(m.vertices, tiny_dataset.train) < 0.25))
               for name, m in (("plain", plain), ("carved", carved))}
    cd = {name: chamfer_nero(m, gt, cams).chamfer for name, m in (("plain", plain), ("carved", carved))}
    print(f"\nvertices outside the hull: {outside}; Chamfer: {cd}")
    assert outside["carved"] < 0.5 * outside["plain"] and outside["carved"] < 0.01
    assert cd["carved"] <= 1.02 * cd["plain"]


@pytest.mark.parametrize("clay_branch", ["shaded", "colour"])
def test_the_early_termination_reaches_every_integrator_of_a_run(tiny_dataset, tmp_path, clay_branch):
    """--min-transmittance: both training branches (whichever plugin the clay branch is) and the
    hit-budget check march with it."""
    from mi_claygs.train.trainer import Trainer

    cfg = tiny_config(tmp_path, init="mesh", surfels=1000)
    cfg.render.min_transmittance, cfg.loss.clay_branch = 0.02, clay_branch
    tr = Trainer(cfg, tiny_dataset, progress=False)
    assert tr.refl.options.min_transmittance == tr.clay.options.min_transmittance == 0.02
    tr.check_hit_budget()
    assert {i.options.min_transmittance for i in tr._budget_integrators} == {0.02}


def test_the_output_mesh_takes_the_configured_taubin_steps(tiny_dataset, tmp_path):
    """run.mesh_smooth: the fused mesh after that many Taubin steps (the same mesh as
    smoothing the unsmoothed one), its volume about kept; 0 leaves it as fused."""
    from mi_claygs.geometry.clean import taubin_smooth
    from mi_claygs.train.outputs import fuse_mesh
    from mi_claygs.train.trainer import Trainer

    cfg = tiny_config(tmp_path, init="mesh", surfels=3000, max_hits=64)
    cfg.run.mesh_smooth = 10
    tr = Trainer(cfg, tiny_dataset, progress=False)
    raw = fuse_mesh(tr, resolution=64, supersample=1, smooth=0)
    smooth = fuse_mesh(tr, resolution=64, supersample=1)
    assert np.allclose(smooth.vertices, taubin_smooth(raw, 10).vertices)
    assert not np.allclose(smooth.vertices, raw.vertices)
    assert abs(smooth.volume / raw.volume - 1) < 0.02


def test_transparent_surfels_fail_the_mesh_with_the_cause(tiny_dataset, tmp_path):
    """Surfels too transparent to show a surface (an opacity reset not recovered, rays out of
    hits) make the mesh's fusion fail with what it saw and what to change, not with a hint at
    the cameras."""
    from mi_claygs.geometry.tsdf import FusionError
    from mi_claygs.train.outputs import fuse_mesh
    from mi_claygs.train.trainer import Trainer

    tr = Trainer(tiny_config(tmp_path, init="mesh", surfels=1500, init_opacity=0.02), tiny_dataset,
                 progress=False)
    with pytest.raises(FusionError, match=r"render nearly transparent \(0\.0% of the pixels reach "
                                          r"alpha 0\.5, against \d+\.\d% inside.*--max-hits \(now 24\)"):
        fuse_mesh(tr, resolution=64, supersample=1)


@pytest.mark.parametrize("branch", ["shaded", "colour"])
def test_write_outputs_writes_every_result_file(tiny_dataset, tmp_path, branch):
    """Every result file the README lists, from a short run; with the shaded clay's SH light also
    clay_light.exr, which must be the light the clay integrator shades with (its own
    clay_irradiance at the map's directions), and a later run without that light removes it."""
    import drjit as dr
    import mitsuba as mi

    from mi_claygs.imageio import read_image
    from mi_claygs.shading.prefilter import texel_directions
    from mi_claygs.train.outputs import write_outputs
    from mi_claygs.train.trainer import Trainer

    out = tmp_path / "out"
    out.mkdir()
    (out / "clay_light.exr").write_bytes(b"stale")   # as from an earlier run in this folder
    tr = Trainer(tiny_config(out, iters=8, clay_iters=8, clay_branch=branch), tiny_dataset,
                 progress=False)
    tr.train()
    metrics = write_outputs(tr, out, wall_seconds=1.0)
    for name in ("surfels.ply", "env.exr", "mesh.ply", "curves.png", "metrics.json"):
        assert (out / name).is_file(), name
    assert (out / "renders" / "test_0_compare.png").is_file()
    assert {"psnr", "ssim", "normal_mae_deg", "chamfer", "iterations", "surfels",
            "wall_seconds"} <= set(metrics)
    if branch == "colour":
        assert tr.clay_light() is None and not (out / "clay_light.exr").exists()
        return
    light = read_image(out / "clay_light.exr", channels=3)
    h = tr.environment().shape[0]
    assert light.shape == (h, 2 * h, 3)
    d = texel_directions(h, 2 * h).reshape(-1, 3)
    n = mi.Vector3f(*(mi.Float(d[:, k].astype(np.float32)) for k in range(3)))
    expect = np.array(tr.clay.clay_irradiance(None, n)).T.reshape(h, 2 * h, 3)
    assert np.abs(light[..., :3] - expect).max() < 1e-4
    # The layout is Mitsuba's envmap's, pinned without texel_directions: under a light that
    # varies strongly along x and y, Mitsuba's own envmap of the picture gives back the light
    # the clay integrator shades with, looked up along +-x, +-y, +-z.
    coeffs = np.zeros((9, 3), np.float32)
    coeffs[0], coeffs[1], coeffs[3] = 1.5, 0.8, 0.5   # DC, Y_1,-1 (y) and Y_1,1 (x) terms
    tr.clay_params["clay_light_sh"] = mi.TensorXf(coeffs)
    tr.clay_params.update()
    emitter = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(tr.clay_light(64))})
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32)
    d = mi.Vector3f(*(mi.Float(axes[:, k]) for k in range(3)))
    si = dr.zeros(mi.SurfaceInteraction3f, len(axes))
    si.wi = -d
    looked_up = np.array(emitter.eval(si)).T
    shaded = np.array(tr.clay.clay_irradiance(None, d)).T
    assert np.ptp(shaded[:, 0]) > 0.5   # the six directions tell the axes apart
    assert np.abs(looked_up - shaded).max() < 0.01, (looked_up, shaded)
    tr.update_params()   # back to the trained light
    assert np.ptp(light) > 1e-3   # trained: no longer the constant light it starts as


def test_the_true_depth_refined_onto_surfels_on_the_true_mesh_beats_the_fusion_alone(tiny_dataset, tmp_path):
    """fuse_mesh(refine_surfels=): the true surface's depth refined onto the planes of surfels
    sampled on the true mesh (the bench's floor of the extraction) has better normals than the
    same depth fused alone; without refine_surfels, rendered depth is never refined."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from common import fused_truth_mesh, perfect_surfel_mesh, truth_depth

    from mi_claygs.evaluate import mesh_normal_mae
    from mi_claygs.train.outputs import fuse_mesh
    from mi_claygs.train.trainer import Trainer

    cfg = tiny_config(tmp_path, init="mesh", surfels=3000, max_hits=64)
    cfg.run.mesh_resolution = 64
    tr = Trainer(cfg, tiny_dataset, progress=False)
    fused = fused_truth_mesh(tr, tiny_dataset.mesh_path)
    unrefined = fuse_mesh(tr, render=truth_depth(tiny_dataset.mesh_path), refine="surfels")
    assert np.allclose(unrefined.vertices, fused.vertices)
    perfect = perfect_surfel_mesh(tr, tiny_dataset.mesh_path, 3000)
    got = mesh_normal_mae(fused, tiny_dataset), mesh_normal_mae(perfect, tiny_dataset)
    print(f"\n(fused alone, refined onto true surfels) normal MAE: {got}")
    assert got[1] < got[0]
