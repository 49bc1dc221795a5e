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

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..data.cameras import Camera
from ..data.dataset import Dataset
from .config import DETACH_SETS, Config
from .strategy import SURFEL_KEYS, DensifyStrategy, ndc_gradient

#: Parameter groups that must stay in [0, 1].
UNIT_PARAMS = ("albedo", "metallic", "roughness", "clay")

CHECKPOINT = "checkpoint.npz"
#: Version of what a checkpoint holds. 2: the densification statistics are screen-space
#: gradients in NDC units (``strategy.ndc_gradient``); format 1 (no ``format`` key) held them
#: per pixel, so resuming one would densify by the wrong measure.
CHECKPOINT_FORMAT = 2

#: Iterations between checks that rays do not run out of the hit budget.
BUDGET_CHECK_EVERY = 100

#: Near clipping distance of the training sensors: rendered depths start there.
NEAR_CLIP = 1e-2


class TrainingError(RuntimeError):
    """The optimisation cannot start or continue (bad data, diverged, ...)."""


def _unreadable(path: Path, e: Exception) -> TrainingError:
    return TrainingError(f"checkpoint {str(path)!r} is unreadable ({e}); delete it or start "
                         f"without --resume")


def checkpoint_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The metadata of a checkpoint written by :meth:`Trainer.save_checkpoint` (reads only that
    entry, so ``--resume`` can check it before any work); raises :class:`TrainingError` naming
    the fix when the file is missing, unreadable or of another format."""
    path = Path(path)
    if not path.is_file():
        raise TrainingError(f"checkpoint {str(path)!r} does not exist; start without --resume")
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
    except Exception as e:
        raise _unreadable(path, e) from None
    fmt = meta.get("format", 1)
    if fmt != CHECKPOINT_FORMAT:
        raise TrainingError(
            f"checkpoint {str(path)!r} has format {fmt}; this mi_claygs reads format "
            f"{CHECKPOINT_FORMAT} (format 1 accumulated the densification gradient per pixel, "
            f"format 2 in NDC units): start the run afresh (--force) instead of --resume")
    return meta


#: Target values at or above this (8-bit 255) are saturated: the true value may be brighter.
SATURATED = 254.5 / 255.0


def _encode_srgb(x: Any) -> Any:
    """The sRGB transfer curve of non-negative linear values (not clipped above 1)."""
    import drjit as dr

    return dr.select(x <= 0.0031308, 12.92 * x, 1.055 * dr.power(dr.maximum(x, 1e-8), 1.0 / 2.4) - 0.055)


def srgb(x: Any) -> Any:
    """Linear -> sRGB encoding clipped to [0, 1], differentiable (Dr.Jit arrays or tensors)."""
    import drjit as dr

    return _encode_srgb(dr.clip(x, 0.0, 1.0))


def srgb_for_loss(x: Any, target: Any) -> Any:
    """Linear -> sRGB for a loss against an 8-bit ``target``, clipped only where the target is.

    Clipping the render at 1 everywhere gives over-exposed pixels a zero gradient, so
    whatever made them too bright (environment texels, albedo) is never pulled back
    (measured with the clipped loss: after 1000 iterations 19% of the default scene's
    object pixels were over-exposed and carried 44% of its L1 error). Where the target
    itself is saturated it only bounds the true value from below, so there a brighter
    render costs nothing.
    """
    import drjit as dr

    enc = _encode_srgb(dr.maximum(x, 0.0))
    return dr.select(target >= SATURATED, dr.minimum(enc, 1.0), enc)


def _over(image: Any, background: Any | None, alpha: int = 3) -> Any:
    """The linear RGB of a render [H, W, 3 + k] (alpha in channel ``alpha``) over ``background``."""
    if background is None:
        return image[:, :, 0:3]
    return image[:, :, 0:3] + (1.0 - image[:, :, alpha:alpha + 1]) * background


@dataclass
class TrainView:
    """A training or test view, ready for rendering.

    Only the linear targets are stored (premultiplied by the mask, clipped to [0, 1]); the
    sRGB ones are encoded when asked for, which halves the image memory of a run.
    """

    name: str
    camera: Camera
    sensor: Any
    mask: Any         # mi.TensorXf [H, W, 1]
    has_mask: bool
    rgb_linear: Any          # mi.TensorXf [H, W, 3], linear, premultiplied by the mask
    clay_linear: Any | None  # the same for the clay image, or None

    @property
    def rgb(self) -> Any:
        """The sRGB target over black (mi.TensorXf [H, W, 3])."""
        return srgb(self.rgb_linear)

    @property
    def clay(self) -> Any | None:
        """The sRGB clay target over black, or ``None`` without clay."""
        return None if self.clay_linear is None else srgb(self.clay_linear)

    def target(self, which: str, background: Any | None) -> Any:
        """The sRGB target of ``which`` (``"rgb"`` or ``"clay"``) over ``background``
        (a [1, 1, 3] linear colour tensor; ``None``: black, i.e. the stored image)."""
        lin = self.rgb_linear if which == "rgb" else self.clay_linear
        if background is None or not self.has_mask:
            return srgb(lin)
        return srgb(lin + (1.0 - self.mask) * background)


def _resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    import cv2

    if image.shape[1] == width and image.shape[0] == height:
        return image
    out = cv2.resize(image.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
    return out if out.ndim == image.ndim else out[..., None]


def prepare_views(dataset: Dataset, split: str, res: int, *, with_clay: bool,
                  max_views: int = 0) -> list[TrainView]:
    """Loads and downsamples the images of ``split`` into Dr.Jit tensors."""
    import mitsuba as mi

    views = list(dataset.views(split))
    if max_views:
        views = views[:: max(1, len(views) // max_views)][:max_views]
    out = []
    for v in views:
        w, h = max(1, v.width // res), max(1, v.height // res)
        cam = v.camera.resized(w, h)
        # Premultiply in linear at full resolution, then area-filter (straight-alpha images).
        full_mask = v.mask()
        lin = _resize(v.rgb(linear=True) * full_mask[..., None], w, h)
        mask = _resize(full_mask, w, h)
        has_mask = bool(mask.min() < 1.0)
        clay_lin = None
        if with_clay:
            if not v.has_clay:
                raise TrainingError(f"view {v.name!r} has no clay image; use --clay rendered, "
                                    f"--clay folder:PATH or --clay none")
            c = _resize(v.clay(linear=True) * full_mask[..., None], w, h)
            clay_lin = mi.TensorXf(np.clip(c, 0.0, 1.0).astype(np.float32))
        for arr, what in ((lin, "image"), (mask, "mask")):
            if not np.isfinite(arr).all():
                raise TrainingError(f"view {v.name!r}: the {what} has NaN/inf values ({v.image_path})")
        sensor = cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP)
        out.append(TrainView(v.name, cam, sensor, mi.TensorXf(mask[..., None].astype(np.float32)),
                             has_mask, mi.TensorXf(np.clip(lin, 0.0, 1.0).astype(np.float32)),
                             clay_lin))
    return out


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
        self.views = prepare_views(dataset, "train", c.data.res, with_clay=c.clay_enabled,
                                   max_views=c.data.max_views)
        if c.schedule.batch_views > len(self.views):
            raise TrainingError(f"batch_views={c.schedule.batch_views} exceeds the {len(self.views)} "
                                f"training views; lower --batch-views (or --max-views=0 for all views)")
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

        from ..render.base import aov_channel
        from ..scene import surfels_shape
        from .init import initial_surfels

        c = self.config
        surfels = initial_surfels(self.dataset, method=c.model.init, count=c.model.surfels,
                                  opacity=c.model.init_opacity, ind_degree=c.model.ind_degree,
                                  seed=c.run.seed, shell=c.model.init_shell,
                                  carve=c.carve)
        h = c.model.env_height
        env = np.full((h, 2 * h, 3), c.model.env_init, np.float32)
        # The geometry AOVs every branch renders (and the distortion with its term), so that
        # the regularisers act on whichever render moves the geometry in each phase.
        geometry = "alpha,depth,normal" + (",distortion" if c.loss.lambda_dist > 0 else "")
        geometry += ",median_depth" if c.loss.normal_depth == "median" else ""
        # The shaded clay's blended per-surfel reflectance, for its prior (the reflective
        # render lays out the same AOVs: there it is the material's albedo, unused).
        surfel_albedo = c.surfel_clay_albedo and c.clay_enabled   # the RGS baseline renders none
        geometry += ",albedo" if surfel_albedo else ""
        self.refl = mi.load_dict({"type": "claygs", "aovs": geometry,
                                  "indirect": c.render.indirect,
                                  "visibility": "off" if c.render.visibility == "mesh" else c.render.visibility,
                                  "max_hits": c.render.max_hits, "env_levels": c.model.env_levels})
        if c.loss.clay_branch == "shaded":
            from ..synth.materials import CLAY_REFLECTANCE

            self.clay = mi.load_dict({"type": "claygs", "aovs": geometry,
                                      "indirect": "off", "visibility": "off",
                                      "clay_reflectance": CLAY_REFLECTANCE,
                                      "clay_light": c.loss.clay_light,
                                      "clay_light_init": c.model.env_init,
                                      "clay_shadows": c.loss.clay_shadows,
                                      "clay_shading": c.loss.clay_shading,
                                      "clay_albedo": "surfels" if surfel_albedo else "constant",
                                      "clay_transfer": c.loss.clay_transfer,
                                      "clay_transfer_rays": c.loss.clay_transfer_rays,
                                      **({"clay_transfer_offset": c.loss.clay_transfer_offset}
                                         if c.loss.clay_transfer_offset > 0 else {}),
                                      "max_hits": c.render.max_hits, "env_levels": c.model.env_levels})
        else:
            self.clay = mi.load_dict({"type": "claygs_clay", "aovs": geometry,
                                      "max_hits": c.render.max_hits})
        # Where the geometry AOVs lie in each branch's render (the same in both).
        self.channels = {name: aov_channel(self.refl, name) for name in self.refl.aov_names()}
        if self.clay.aov_names() != self.refl.aov_names():
            raise RuntimeError(f"the clay and reflective renders lay out their AOVs differently: "
                               f"{self.clay.aov_names()} against {self.refl.aov_names()}")
        self.scene = mi.load_dict({"type": "scene", "surfels": surfels_shape(surfels, kappa=c.model.kappa),
                                   "env": {"type": "envmap", "bitmap": mi.Bitmap(env)},
                                   "integrator": self.refl})
        self.params = mi.traverse(self.scene)
        # The clay integrator's own parameters (the shaded clay's SH light), if any.
        self.clay_params = mi.traverse(self.clay)
        o = c.optim
        lrs = {"surfels.centers": o.center_lr(0, c.schedule.iters) * self.radius, "surfels.quaternions": o.lr_quaternions,
               "surfels.log_scales": o.lr_log_scales, "surfels.opacity_logits": o.lr_opacity,
               "surfels.albedo": o.lr_albedo, "surfels.metallic": o.lr_metallic,
               "surfels.roughness": o.lr_roughness, "surfels.ind_sh": o.lr_ind, "env.data": o.lr_env}
        if c.clay_enabled and c.model.learn_clay and (c.loss.clay_branch == "colour" or surfel_albedo):
            lrs["surfels.clay"] = o.lr_clay
        if c.clay_enabled and "clay_light_sh" in self.clay_params:
            lrs["clay_light_sh"] = o.lr_env
        self.opt = mi.ad.Adam(lr=1e-3)
        for key, lr in lrs.items():
            self.opt[key] = (self.clay_params if key in self.clay_params else self.params)[key]
        self.opt.set_learning_rate(lrs)
        self.update_params()

    def update_params(self) -> None:
        """Writes the optimiser's values into the scene and the clay integrator."""
        self.params.update(self.opt)
        self.clay_params.update(self.opt)

    @property
    def shape(self) -> Any:
        from ..shape import find_surfels

        return find_surfels(self.scene)

    @property
    def surfel_count(self) -> int:
        return self.shape.surfel_count()

    # -------------------------------------------------------------- one step

    def phase(self, it: int) -> tuple[bool, float, frozenset]:
        """(clay phase?, lambda of N_smooth, detached geometry) at iteration ``it``."""
        c = self.config
        in_clay = c.clay_enabled and it < c.schedule.clay_iters
        if not in_clay:
            return False, 1.0, frozenset()
        lam = it / c.schedule.clay_iters if c.schedule.smooth_normal else 1.0
        return True, lam, DETACH_SETS[c.schedule.detach]

    def _set_phase(self, it: int) -> tuple[bool, float, frozenset]:
        from dataclasses import replace

        in_clay, lam, detach = self.phase(it)
        self.refl.smooth_normal = lam
        if self.refl.options.detach != detach:
            self.refl.options = replace(self.refl.options, detach=detach)
        return in_clay, lam, detach

    def objective(self, it: int, view: TrainView, seed: int,
                  background: Any | None = None) -> tuple[Any, dict[str, Any], Any, Any]:
        """The training loss of iteration ``it`` on ``view``: (loss, its terms, rgb, target).

        Renders with ``seed`` through :func:`mi_claygs.render.differentiable.render`, so
        ``dr.backward(loss)`` gives the gradient of exactly this loss (tests compare it with
        finite differences). Sets the phase of ``it`` (detach set, N_smooth weight) first.
        """
        import drjit as dr

        from ..render.differentiable import render
        from . import losses

        c = self.config
        in_clay, _, _ = self._set_phase(it)
        bg = background if view.has_mask else None
        # Not mi.render: its adjoint pass re-jitters the rays (see render.differentiable).
        img = render(self.scene, self.params, view.sensor, self.refl, seed, c.render.spp)
        target = view.target("rgb", bg)
        ch = self.channels
        rgb = srgb_for_loss(_over(img, bg, ch["alpha"]), target)
        loss_rgb = losses.dssim_l1(rgb, target, c.loss.dssim_rgb)
        loss = loss_rgb
        terms = {"rgb": loss_rgb}
        geo = img  # the render whose geometry gradients are not detached
        if in_clay:
            cimg = render(self.scene, self.params, view.sensor, self.clay, seed, c.render.spp)
            ctarget = view.target("clay", bg)
            loss_clay = losses.dssim_l1(srgb_for_loss(_over(cimg, bg, ch["alpha"]), ctarget), ctarget,
                                        c.loss.dssim_clay)
            loss = loss + c.loss.lambda_clay * loss_clay
            terms["clay"] = loss_clay
            geo = cimg
            if "albedo.R" in ch and c.loss.lambda_clay_albedo > 0:   # clay_albedo="surfels"
                from ..synth.materials import CLAY_REFLECTANCE

                a = ch["albedo.R"]
                loss_alb = dr.mean(dr.abs(cimg[:, :, a:a + 1] - CLAY_REFLECTANCE * cimg[:, :, ch["alpha"]:ch["alpha"] + 1]),
                                   axis=None)
                loss = loss + c.loss.lambda_clay_albedo * loss_alb
                terms["clay_albedo"] = loss_alb
        alpha = geo[:, :, ch["alpha"]:ch["alpha"] + 1]
        if view.has_mask and c.loss.lambda_mask > 0:
            loss_mask = dr.mean(dr.abs(alpha - view.mask), axis=None)
            loss = loss + c.loss.lambda_mask * loss_mask
            terms["mask"] = loss_mask
        if c.loss.lambda_normal > 0 and it >= c.loss.normal_from:
            depth = geo[:, :, ch["median_depth" if c.loss.normal_depth == "median" else "depth"]]
            n_rendered = geo[:, :, ch["normal.X"]:ch["normal.X"] + 3]
            if c.loss.normal_detach == "rendered":
                n_rendered = dr.detach(n_rendered)
            scales = c.loss.normal_scales_list()
            loss_n = 0.0
            for k in scales:   # the mean over the stencil reaches (one: 2DGS's term)
                n_depth = losses.depth_to_normal(depth, view.camera, near_clip=NEAR_CLIP, step=k)
                edges = (losses.depth_edge_weight(depth, view.camera, near_clip=NEAR_CLIP, step=k)
                         if c.loss.normal_edges == "skip" else None)
                loss_n = loss_n + losses.normal_consistency(n_rendered, n_depth, geo[:, :, ch["alpha"]],
                                                            edges, step=k)
            if len(scales) > 1:
                loss_n = loss_n / len(scales)
            loss = loss + c.loss.lambda_normal * loss_n
            terms["normal"] = loss_n
        if c.loss.lambda_dist > 0 and it >= c.loss.dist_from:
            loss_d = dr.mean(geo[:, :, ch["distortion"]], axis=None)
            loss = loss + c.loss.lambda_dist * loss_d
            terms["dist"] = loss_d
        return loss, terms, rgb, target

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

        c, it = self.config, self.iteration
        if self._transfer_due(it):
            self.clay.update_clay_transfer(self.scene, seed=it)
        out = self.backward(it, self.draw_views())
        in_clay = "clay" in out

        self._schedule_lr(it)
        self.opt.step()
        for name in UNIT_PARAMS:
            key = f"surfels.{name}"
            if key in self.opt:
                self.opt[key] = dr.clip(self.opt[key], 0.0, 1.0)
        self.opt["env.data"] = dr.maximum(self.opt["env.data"], 0.0)
        self.update_params()
        done = self.strategy.step_post_update(it + 1, self.densify_state, self.params, self.opt, self.rng)
        if done["cloned"] or done["split"] or done["pruned"]:
            self.densify_state = self.strategy.initialize_state(self.surfel_count)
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
            hits = self.config.render.max_hits
            self._budget_integrators = [mi.load_dict({"type": "claygs_clay", "aovs": "alpha", "max_hits": h})
                                        for h in (hits, 4 * hits)]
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
        c = self.config
        self.opt.set_learning_rate({"surfels.centers": c.optim.center_lr(it, c.schedule.iters) * self.radius})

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
            while self.iteration < c.schedule.iters:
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
        except KeyboardInterrupt:
            if ckpt is not None:
                self.save_checkpoint(ckpt / CHECKPOINT)
                bar.write(f"interrupted at iteration {self.iteration}: checkpoint written to "
                          f"{ckpt / CHECKPOINT}; continue with --resume")
            raise
        finally:
            bar.close()
        return self.history

    def _transfer_due(self, it: int) -> bool:
        """Whether iteration ``it`` refreshes the clay transfer (a change of the surfel count
        refreshes it anyway, inside the integrator)."""
        c = self.config
        return (c.loss.clay_transfer and c.clay_enabled and it < c.schedule.clay_iters
                and it % c.loss.clay_transfer_every == 0)

    # --------------------------------------------------------- checkpoints

    def state_arrays(self) -> dict[str, np.ndarray]:
        """Everything needed to continue bit for bit, as NumPy arrays."""
        arrays: dict[str, np.ndarray] = {}
        for key, (value, _, lr, extra) in self.opt.state.items():
            t, m, v, _ = extra
            arrays[f"value/{key}"] = np.array(value)
            arrays[f"m/{key}"] = np.array(m)
            arrays[f"v/{key}"] = np.array(v)
            arrays[f"t/{key}"] = np.array(t)
            arrays[f"lr/{key}"] = np.array(np.nan if lr is None else float(np.array(lr).ravel()[0]))
        for name in SURFEL_KEYS:   # also the per-surfel arrays the optimiser does not own
            arrays[f"param/surfels.{name}"] = np.array(self.params[f"surfels.{name}"])
        for k, v in self.densify_state.items():
            arrays[f"densify/{k}"] = np.asarray(v)
        if getattr(self.clay, "clay_transfer", False) and self.clay._transfer is not None:
            arrays["clay_transfer"] = np.array(self.clay._transfer)
        meta = {"format": CHECKPOINT_FORMAT, "iteration": self.iteration,
                "rng": self.rng.bit_generator.state, "history": self.history}
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        return arrays

    def save_checkpoint(self, path: str | os.PathLike) -> Path:
        """Writes a checkpoint atomically (temporary file, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **self.state_arrays())
        os.replace(tmp, path)
        return path

    def load_checkpoint(self, path: str | os.PathLike) -> None:
        """Restores a checkpoint written by :meth:`save_checkpoint`."""
        import mitsuba as mi

        path = Path(path)
        meta = checkpoint_meta(path)
        try:
            data = dict(np.load(path))
        except Exception as e:
            raise _unreadable(path, e) from None
        del data["meta"]
        keys = [k[len("value/"):] for k in data if k.startswith("value/")]
        missing = set(self.opt.state) - set(keys)
        if missing:
            raise TrainingError(f"checkpoint {str(path)!r} lacks {sorted(missing)}: it was written by a "
                                f"different configuration")
        for name in SURFEL_KEYS:
            key = f"param/surfels.{name}"
            if key not in data:
                raise TrainingError(f"checkpoint {str(path)!r} lacks {key[6:]}; it is not a "
                                    f"mi_claygs checkpoint")
            self.params[key[6:]] = mi.TensorXf(data[key])
        for key in keys:
            value = mi.TensorXf(data[f"value/{key}"])
            self.opt[key] = value
            _, promoted, lr, _ = self.opt.state[key]
            lr_val = float(data[f"lr/{key}"])
            # Adam's state: a UInt32 step count and flat moment arrays.
            self.opt.state[key] = (self.opt.state[key][0], promoted, lr, (
                mi.UInt32(int(np.asarray(data[f"t/{key}"]).ravel()[0])),
                mi.Float(data[f"m/{key}"].ravel()), mi.Float(data[f"v/{key}"].ravel()), None))
            if not math.isnan(lr_val):
                self.opt.set_learning_rate({key: lr_val})
        self.update_params()
        self.densify_state = {k[len("densify/"):]: data[k].copy() for k in data if k.startswith("densify/")}
        if "clay_transfer" in data and getattr(self.clay, "clay_transfer", False):
            # The shading constant of the checkpoint's surfels (recomputing it would not continue
            # bit for bit: it was computed for the geometry of its last refresh).
            self.clay._transfer = mi.Float(data["clay_transfer"])
            self.clay._transfer_count = self.surfel_count
        self.iteration = int(meta["iteration"])
        self.rng.bit_generator.state = meta["rng"]
        self.history = list(meta["history"])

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
        from ..shading.envlight import texel_directions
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


