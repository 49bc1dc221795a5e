"""The clay-guided joint optimisation loop (usable from Python and by ``mi_claygs.optimize``).

One iteration: pick a training view (or ``batch_views`` of them, whose losses
are averaged into one gradient), render the reflective branch (``claygs``)
and, during the clay phase, the clay branch (``claygs_clay``) of the same
surfels; L = L_rgb + lambda_clay L_clay (+ mask, normal-consistency and
distortion regularisers); ``dr.backward``; Adam; constraints; the
densification strategy. During the clay phase the RGB render treats the
geometry in ``--detach`` as constants (see
:class:`~mi_claygs.render.traversal.MarchOptions`), so only the clay branch
moves it; opacity learns from both; the split-sum normal is
N_smooth = (1 - t/T) sg(N) + (t/T) N.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..data.dataset import Dataset
from ..parameters import UNIT
from . import build, checkpoint
from .checkpoint import CHECKPOINT
from .config import Config
from .errors import TrainingError
from .interrupts import interrupts_between_steps
from .losses import Renders, training_loss
from .schedule import Phase, phase_at, position_lr
from .strategy import DensifyStrategy, ndc_gradient
from .views import TrainView, prepare_views

#: Fewer training views than this get a warning.
FEW_VIEWS = 8

#: Iterations between checks that rays do not run out of the hit budget.
BUDGET_CHECK_EVERY = 100


class Trainer:
    """Runs the optimisation described by a :class:`Config` on a dataset.

    Args:
        config: the (validated) configuration.
        dataset: the dataset (with clay images attached if the clay branch is on).
        progress: show a progress bar.
    """

    def __init__(self, config: Config, dataset: Dataset, *, progress: bool = True) -> None:
        import mi_claygs

        self.config = config.validate()
        self.dataset = dataset
        self.progress = progress
        mi_claygs.set_variant(config.run.variant)
        c = config
        self.center, self.radius = dataset.bounding_sphere()
        self.views_res = c.data.res_at(0)   # the downscale factor of self.views
        self.views = self._train_views(self.views_res)
        if len(self.views) < FEW_VIEWS:
            warnings.warn(f"{len(self.views)} training view{'s' if len(self.views) > 1 else ''}: "
                          f"multi-view reconstruction needs views from many sides (the field's "
                          f"datasets have 50-100); expect a poor surface"
                          + (" (--max-views limits them)" if c.data.max_views else ""), stacklevel=2)
        if c.schedule.batch_views > len(self.views):
            raise TrainingError(f"batch_views={c.schedule.batch_views} exceeds the {len(self.views)} "
                                f"training views; lower --batch-views (or --max-views=0 for all views)")
        if c.run.deterministic:
            # The adjoint's gradient sums (atomic adds) are order-dependent with several threads.
            import drjit as dr

            dr.set_thread_count(1)
        self.rng = np.random.default_rng(c.run.seed)
        self.iteration = 0
        self.history: list[dict[str, float]] = []
        self._build_scene()
        self._budget_integrators: list | None = None   # of check_hit_budget
        self.strategy = DensifyStrategy(c.densify, self.radius)
        self.densify_state = self.strategy.initialize_state(self.surfel_count)

    # ----------------------------------------------------------------- set-up

    def _build_scene(self) -> None:
        import mitsuba as mi

        from ..proxy import own_bvh_pays
        from ..render.base import aov_channel
        from .init import initial_surfels

        c = self.config
        surfels = initial_surfels(self.dataset, method=c.model.init, count=c.model.surfels,
                                  opacity=c.model.init_opacity, ind_degree=c.model.ind_degree,
                                  seed=c.run.seed, shell=c.model.init_shell,
                                  hull_resolution=c.model.init_hull_resolution,
                                  carve=c.carve)
        self.refl = build.reflective_integrator(c)
        self.clay = build.clay_integrator(c)
        for integ in (self.refl, self.clay):   # no host sync inside an iteration: its loss is checked
            integ.validate_texels = False
        # Where the geometry AOVs lie in each branch's render (the same in both).
        self.channels = {name: aov_channel(self.refl, name) for name in self.refl.aov_names()}
        if self.clay.aov_names() != self.refl.aov_names():
            raise RuntimeError(f"the clay and reflective renders lay out their AOVs differently: "
                               f"{self.clay.aov_names()} against {self.refl.aov_names()}")
        self.scene = build.training_scene(c, surfels, self.refl)
        self.shape.set_own_bvh(own_bvh_pays())   # Embree's scene BVH rebuilds slowly on CPUs
        self.params = mi.traverse(self.scene)
        # The clay integrator's own parameters (the shaded clay's SH light), if any.
        self.clay_params = mi.traverse(self.clay)
        self.opt = build.optimizer(c, self.params, self.clay_params, self.radius)
        self.update_params()
        self.pick_proxy()

    def update_params(self) -> None:
        """Writes the optimiser's values into the scene and the clay integrator."""
        self.params.update(self.opt)
        self.clay_params.update(self.opt)

    def pick_proxy(self, *, outputs: bool = False) -> str:
        """Traces the surfels through the proxy of ``render.proxy`` and returns it. ``auto``: the
        cheaper one for a training step (:func:`mi_claygs.shape.cheaper_proxy` of its rays and the
        surfels), or with ``outputs`` for the result renders (many full-size renders, no rebuild
        between them: the quad). Changes no render, only its cost."""
        from ..shape import cheaper_proxy

        c = self.config
        want = c.render.proxy
        if want == "auto":
            w, h = self.views[0].sensor.film().crop_size()
            rays = int(w) * int(h) * c.render.spp * c.schedule.batch_views
            want = "quad" if outputs else cheaper_proxy(rays, self.surfel_count)
        shape = self.shape
        if shape.proxy != want:
            shape.set_proxy(want)
            self.params.set_dirty("surfels.centers")   # the scene rebuilds its BVH
            self.params.update()
        return want

    def _train_views(self, res: int) -> list[TrainView]:
        """The training views at downscale ``res``."""
        c = self.config
        return prepare_views(self.dataset, "train", res, with_clay=c.clay_enabled, max_views=c.data.max_views)

    def sync_views(self) -> None:
        """Loads the training views again if the current iteration trains at another resolution
        (``--fine-res`` from ``--fine-from``); the draws of views do not change."""
        res = self.config.data.res_at(self.iteration)
        if res != self.views_res:
            self.views, self.views_res = self._train_views(res), res
            self.pick_proxy()   # for the new ray count

    @property
    def shape(self) -> Any:
        from ..shape import find_surfels

        return find_surfels(self.scene)

    @property
    def surfel_count(self) -> int:
        return self.shape.surfel_count()

    # -------------------------------------------------------------- one step

    def phase(self, it: int) -> Phase:
        """What iteration ``it`` trains (:func:`~mi_claygs.train.schedule.phase_at`)."""
        return phase_at(self.config, it)

    def _set_phase(self, it: int) -> Phase:
        """Gives the reflective branch iteration ``it``'s N_smooth weight and detach set."""
        p = self.phase(it)
        self.refl.smooth_normal = p.smooth_normal
        if self.refl.options.detach != p.detach:
            self.refl.options = replace(self.refl.options, detach=p.detach)
        return p

    def objective(self, it: int, view: TrainView, seed: int,
                  background: Any | None = None) -> tuple[Any, dict[str, Any], Any, Any]:
        """The training loss of iteration ``it`` on ``view``: (loss, its terms, rgb, target).

        Renders with ``seed`` through :func:`mi_claygs.render.differentiable.render`, so
        ``dr.backward(loss)`` gives the gradient of exactly this loss (tests compare it with
        finite differences). Sets the phase of ``it`` (detach set, N_smooth weight) first.
        """
        from ..render.differentiable import render
        from ..render.fused import can_fuse, render_fused

        c = self.config
        in_clay = self._set_phase(it).clay
        # Not mi.render: its adjoint pass re-jitters the rays (see render.differentiable).
        if in_clay and can_fuse([self.refl, self.clay]):   # both branches from one march
            img, cimg = render_fused(self.scene, self.params, view.sensor, [self.refl, self.clay],
                                     seed, c.render.spp)
        else:
            img = render(self.scene, self.params, view.sensor, self.refl, seed, c.render.spp)
            cimg = render(self.scene, self.params, view.sensor, self.clay, seed, c.render.spp) if in_clay else None
        return training_loss(c, view, Renders(img, cimg, self.channels), it=it, background=background)

    def draw_views(self) -> list[tuple[TrainView, Any | None]]:
        """This iteration's training views (``batch_views`` distinct ones) and, for each, the
        background of its losses (None: black). Draws from the run's random generator, so a
        resumed run draws the same."""
        b = self.config.schedule.batch_views
        if b == 1:   # one draw, as before batching existed: runs and checkpoints stay comparable
            picks = [int(self.rng.integers(len(self.views)))]
        else:
            picks = [int(i) for i in self.rng.choice(len(self.views), size=b, replace=False)]
        return [(self.views[i], self._background() if self.views[i].has_mask else None) for i in picks]

    def backward(self, it: int, batch: list[tuple[TrainView, Any | None]]) -> dict[str, float]:
        """Accumulates the gradient of iteration ``it``'s loss, the mean over ``batch`` (from
        :meth:`draw_views`), into the optimiser's parameters, and each view's screen-space centre
        gradient into the densification statistics. View k renders with seed ``it * len(batch) +
        k + 1``. Returns the loss terms and PSNR, each averaged over the views that have it."""
        import drjit as dr

        n = len(batch)
        out: dict[str, float] = {}
        counts: dict[str, int] = {}
        centers = np.array(self.opt["surfels.centers"])
        before = np.zeros_like(centers)
        for k, (view, bg) in enumerate(batch):
            loss, terms, rgb, target = self.objective(it, view, it * n + k + 1, bg)
            dr.backward(loss / n)   # x / 1 is exact: batch 1 trains as before batching existed
            dr.sync_thread()   # measured: the optimiser step must not race the backward pass
            grad_p = np.array(dr.grad(self.opt["surfels.centers"]))
            # This view's own gradient of its loss (the accumulated one is the batch mean), so the
            # densification threshold means the same at any batch size.
            own = (grad_p - before) * n
            before = grad_p
            self.strategy.step_post_backward(self.densify_state, ndc_gradient(own, centers, view.camera))
            mse = float(np.mean((np.clip(np.array(rgb), 0.0, 1.0) - np.array(target)) ** 2))
            values = {key: float(np.array(v).ravel()[0]) for key, v in terms.items()}
            values["loss"] = float(np.array(loss).ravel()[0])
            values["psnr"] = -10.0 * math.log10(max(mse, 1e-12))
            for key, v in values.items():
                out[key] = out.get(key, 0.0) + v
                counts[key] = counts.get(key, 0) + 1
        # Each term over the views that have it (a view without a mask has no mask term).
        return {key: v / counts[key] for key, v in out.items()}

    def step(self) -> dict[str, float]:
        """Runs one iteration; returns its loss terms (averaged over the iteration's views)."""
        import drjit as dr

        self.sync_views()
        c, it = self.config, self.iteration
        if self._transfer_due(it):
            self.clay.update_clay_transfer(self.scene, seed=it)
        out = self.backward(it, self.draw_views())
        in_clay = "clay" in out

        self._schedule_lr(it)
        self.opt.step()
        for name in UNIT:
            key = f"surfels.{name}"
            if key in self.opt:
                self.opt[key] = dr.clip(self.opt[key], 0.0, 1.0)
        self.opt["env.data"] = dr.maximum(self.opt["env.data"], 0.0)
        self.update_params()
        done = self.strategy.step_post_update(it + 1, self.densify_state, self.params, self.opt, self.rng)
        if done["cloned"] or done["split"] or done["pruned"]:
            self.densify_state = self.strategy.initialize_state(self.surfel_count)
            self.pick_proxy()
        if c.render.visibility == "mesh" and (it + 1) % max(c.run.mesh_every, 1) == 0:
            self.update_visibility_mesh()

        out["surfels"] = float(self.surfel_count)
        out["phase"] = 1.0 if in_clay else 0.0
        if not math.isfinite(out["loss"]):
            raise TrainingError(f"iteration {it}: the loss is {out['loss']}; lower the learning "
                                f"rates (e.g. --lr-centers) or check the input images")
        self.iteration += 1
        return out

    def _background(self) -> Any | None:
        """This iteration's background colour ([1, 1, 3] linear), or None for black."""
        import mitsuba as mi

        kind = self.config.render.background
        if kind == "black":
            return None
        rgb = self.rng.random(3) if kind == "random" else np.ones(3)
        return mi.TensorXf(rgb.reshape(1, 1, 3).astype(np.float32))

    def check_hit_budget(self, view: TrainView | None = None) -> tuple[float, float]:
        """Mean alpha inside the mask of a view with the training hit budget and with four times
        that budget (clay branch, no gradients). A clear gap means rays run out of hits."""
        import mitsuba as mi

        view = view if view is not None else next((v for v in self.views if v.has_mask), self.views[0])
        inside = np.array(view.mask)[..., 0] > 0.5
        if not inside.any():
            return 1.0, 1.0
        if self._budget_integrators is None:   # built once, not at every check
            march = build.march_properties(self.config)
            self._budget_integrators = [mi.load_dict({"type": "claygs_clay", "aovs": "alpha", **march, "max_hits": h})
                                        for h in (march["max_hits"], 4 * march["max_hits"])]
        out = []
        for integ in self._budget_integrators:
            img = np.array(mi.render(self.scene, sensor=view.sensor, integrator=integ, spp=1, seed=1))
            out.append(float(img[..., 3][inside].mean()))
        return out[0], out[1]

    def _warn_hit_budget(self, write: Callable[[str], None]) -> None:
        budget, more = self.check_hit_budget()
        if more - budget > 0.02:
            write(f"warning: rays run out of the hit budget (max_hits={self.config.render.max_hits}): "
                  f"mean alpha inside the mask {budget:.2f}, {more:.2f} with 4x the budget; the "
                  f"surfels look transparent where it runs out. Raise --max-hits.")

    def update_visibility_mesh(self) -> None:
        """Extracts a mesh from the current surfels and traces visibility against it (as the paper)."""
        from .outputs import fuse_mesh

        # Coarse and fast: during training it only decides visibility.
        mesh = fuse_mesh(self, resolution=min(self.config.run.mesh_resolution, 128), supersample=1)
        self.refl.set_visibility_mesh(mesh)
        self.refl.visibility = "mesh"

    def _schedule_lr(self, it: int) -> None:
        self.opt.set_learning_rate({"surfels.centers": position_lr(self.config, it, self.radius)})

    # ------------------------------------------------------------- the loop

    def train(self, *, checkpoint_dir: str | os.PathLike | None = None,
              callback: Callable[[int, dict], None] | None = None) -> list[dict[str, float]]:
        """Runs to ``config.schedule.iters``; Ctrl-C writes a checkpoint, then re-raises."""
        from tqdm.auto import tqdm

        c = self.config
        ckpt = Path(checkpoint_dir) if checkpoint_dir is not None else None
        bar = tqdm(total=c.schedule.iters, initial=self.iteration, disable=not self.progress,
                   desc="mi_claygs", unit="it", dynamic_ncols=True)
        t0 = time.perf_counter()
        try:
            with interrupts_between_steps() as interrupted:
                while self.iteration < c.schedule.iters:
                    self._train_step(t0, callback, bar, ckpt)
                    if interrupted():
                        raise KeyboardInterrupt
        except KeyboardInterrupt:
            if ckpt is not None:
                self.save_checkpoint(ckpt / CHECKPOINT)
                bar.write(f"interrupted at iteration {self.iteration}: checkpoint written to "
                          f"{ckpt / CHECKPOINT}; continue with --resume", file=sys.stderr)
            raise
        finally:
            bar.close()
        return self.history

    def _train_step(self, t0: float, callback: Any, bar: Any, ckpt: Path | None) -> dict:
        """One iteration of :meth:`train` with its history, progress bar and checkpoint."""
        c = self.config
        terms = self.step()
        terms["it"] = float(self.iteration)
        terms["seconds"] = time.perf_counter() - t0
        self.history.append(terms)
        if callback is not None:
            callback(self.iteration, terms)
        bar.update(1)
        if self.iteration % c.run.log_every == 0 or self.iteration == c.schedule.iters:
            post = {k: f"{terms[k]:.4f}" for k in ("rgb", "clay", "mask", "normal") if k in terms}
            post.update(psnr=f"{terms['psnr']:.2f}", N=int(terms["surfels"]),
                        phase="clay" if terms["phase"] else "rgb")
            bar.set_postfix(post, refresh=False)
        if self.iteration % BUDGET_CHECK_EVERY == 0:
            self._warn_hit_budget(bar.write)
        if ckpt is not None and c.run.checkpoint_every and self.iteration % c.run.checkpoint_every == 0:
            self.save_checkpoint(ckpt / CHECKPOINT)
        return terms

    def _transfer_due(self, it: int) -> bool:
        """Whether iteration ``it`` refreshes the clay transfer (a change of the surfel count
        refreshes it anyway, inside the integrator)."""
        c = self.config
        return (c.loss.clay_transfer and c.clay_enabled and it < c.schedule.clay_iters
                and it % c.loss.clay_transfer_every == 0)

    # --------------------------------------------------------- checkpoints

    def state_arrays(self) -> dict[str, np.ndarray]:
        """Everything needed to continue bit for bit, as NumPy arrays (:mod:`.checkpoint`)."""
        return checkpoint.state_arrays(self)

    def save_checkpoint(self, path: str | os.PathLike) -> Path:
        """Writes a checkpoint atomically (:func:`.checkpoint.save_checkpoint`)."""
        return checkpoint.save_checkpoint(self, path)

    def load_checkpoint(self, path: str | os.PathLike) -> None:
        """Restores a checkpoint written by :meth:`save_checkpoint`."""
        checkpoint.load_checkpoint(self, path)
        self.sync_views()   # the restored iteration's resolution
        self.pick_proxy()   # for the restored surfel count

    # ----------------------------------------------------------- results

    def surfels(self):
        """The current surfels as a :class:`~mi_claygs.surfels.SurfelSet`."""
        return self.shape.surfels()

    def environment(self) -> np.ndarray:
        """The learned environment map [H, W, 3] (without Mitsuba's padding columns)."""
        data = np.array(self.params["env.data"])
        h = data.shape[0]
        return data[:, : 2 * h, :3]

    def clay_light(self, height: int | None = None) -> np.ndarray | None:
        """The shaded clay's learned SH light as a picture: E/pi (what white clay of albedo 1
        reflects) towards every direction of a latitude-longitude map [H, 2H, 3] laid out like
        :meth:`environment` (``height``: the environment's by default). ``None`` unless the
        clay branch is shaded with its own SH light (``--clay-branch shaded --clay-light sh``)."""
        from ..shading.prefilter import texel_directions
        from ..shading.sh import sh_eval_rgb

        if "clay_light_sh" not in self.clay_params:
            return None
        # Its [9, 3] shape is checked by the integrator whenever it changes.
        coeffs = np.array(self.clay_params["clay_light_sh"], dtype=np.float64).reshape(-1)
        h = height or self.config.model.env_height
        d = texel_directions(h, 2 * h)
        rgb = sh_eval_rgb(list(coeffs), 2, d[..., 0], d[..., 1], d[..., 2])
        return np.maximum(np.stack(rgb, axis=-1), 0.0).astype(np.float32)

    def render_view(self, view: TrainView, *, spp: int = 4) -> dict[str, np.ndarray]:
        """RGB (linear), alpha, depth, normal and clay renders of a view, as NumPy."""
        import mitsuba as mi

        self._set_phase(self.config.schedule.iters)
        img = np.array(mi.render(self.scene, sensor=view.sensor, integrator=self.refl, spp=spp))
        cimg = np.array(mi.render(self.scene, sensor=view.sensor, integrator=self.clay, spp=spp))
        return {"rgb": img[..., :3], "alpha": img[..., 3], "depth": img[..., 4],
                "normal": img[..., 5:8], "clay": cimg[..., :3], "clay_alpha": cimg[..., 3],
                "clay_depth": cimg[..., 4], "clay_normal": cimg[..., 5:8]}
