"""Densification and pruning of surfels (the 3DGS/2DGS strategy), gsplat style.

:class:`DensifyStrategy` is a small dataclass; its running statistics live in
a plain dict owned by the caller. The pure operations (:func:`clone`,
:func:`split`, :func:`remove`) resize every per-surfel parameter, and
:func:`apply_index` writes them with their Adam moments and learning rate
(:func:`mi_claygs.train.adam.resize`): Dr.Jit's Adam resets both when a
parameter changes size, which would silently restart the optimisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..parameters import NAMES
from ..rotations import quat_to_matrix
from ..surfels import logit_of, opacity_of
from . import adam
from .config import DensifyConfig


def _np(x: Any) -> np.ndarray:
    return np.array(x, dtype=np.float32)


def apply_index(params: Any, opt: Any, arrays: dict[str, np.ndarray], index: np.ndarray,
                prefix: str = "surfels.") -> None:
    """Writes resized per-surfel arrays to the scene parameters and the optimiser."""
    import mitsuba as mi

    for name, arr in arrays.items():
        key = prefix + name
        if opt is not None and key in opt:
            adam.resize(opt, key, arr, index)
            params[key] = opt[key]
        else:
            params[key] = mi.TensorXf(arr)
    params.update()


def gather_arrays(params: Any, prefix: str = "surfels.") -> dict[str, np.ndarray]:
    """The per-surfel arrays currently in the scene, as NumPy."""
    return {k: _np(params[prefix + k]) for k in NAMES}


def clone(arrays: dict[str, np.ndarray], mask: np.ndarray, rng: np.random.Generator,
          jitter: float = 0.1) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Duplicates the masked surfels, moving each copy by ``jitter`` of its scale in its plane.

    The copies must not coincide: the traversal composites surfels at equal
    distance along a ray as one.
    """
    idx = np.flatnonzero(mask)
    out = {k: np.concatenate([a, a[idx]]) for k, a in arrays.items()}
    R = quat_to_matrix(arrays["quaternions"][idx])
    s = np.exp(arrays["log_scales"][idx])
    uv = rng.normal(size=(len(idx), 2)) * jitter * s
    out["centers"][len(arrays["centers"]):] += (R[:, :, 0] * uv[:, :1] + R[:, :, 1] * uv[:, 1:]).astype(np.float32)
    return out, np.concatenate([np.arange(len(arrays["centers"])), idx])


def split(arrays: dict[str, np.ndarray], mask: np.ndarray, rng: np.random.Generator,
          n: int = 2) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Replaces each masked surfel by ``n`` smaller ones sampled from its Gaussian (scale / 1.6)."""
    keep = np.flatnonzero(~mask)
    idx = np.flatnonzero(mask)
    rep = np.repeat(idx, n)
    out = {k: np.concatenate([a[keep], a[rep]]) for k, a in arrays.items()}
    R = quat_to_matrix(arrays["quaternions"][rep])
    s = np.exp(arrays["log_scales"][rep])
    uv = rng.normal(size=(len(rep), 2)) * s
    start = len(keep)
    out["centers"][start:] += (R[:, :, 0] * uv[:, :1] + R[:, :, 1] * uv[:, 1:]).astype(np.float32)
    out["log_scales"][start:] -= np.float32(np.log(1.6))
    return out, np.concatenate([keep, rep])


def revised_opacity_logits(logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Opacity logits where the ``mask``ed surfels (about to be cloned) get a' = 1 - sqrt(1 - a),
    so that a surfel and its copy at (nearly) the same place composite to the original a
    (Rota Bulo et al. 2024, "Revising densification in Gaussian splatting"). Without it every
    clone makes its pixels suddenly more opaque."""
    out = np.array(logits, dtype=np.float32, copy=True)
    a = opacity_of(out[mask])
    a2 = np.clip(1.0 - np.sqrt(np.maximum(1.0 - a, 0.0)), 1e-6, 1 - 1e-6)
    out[mask] = logit_of(a2).astype(np.float32)
    return out


def fresh_moments(index: np.ndarray) -> np.ndarray:
    """The moment index for :func:`~mi_claygs.train.adam.resize`: -1 (zero moments) for every row whose
    parent row appears more than once (both rows of a clone, all children of a split).

    A split child or a clone sits somewhere its parent did not and (with the revised opacity)
    is less opaque, so the parent's gradient history does not describe it (gsplat also starts
    densified Gaussians at zero moments). Measured on the default scene, 600 iterations:
    PSNR over 12 training views 25.3 dB with fresh moments, 25.0 dB with inherited ones.
    """
    index = np.asarray(index)
    counts = np.bincount(index[index >= 0], minlength=1)
    out = index.copy()
    shared = (index >= 0) & (counts[np.maximum(index, 0)] > 1)
    out[shared] = -1
    return out


def remove(arrays: dict[str, np.ndarray], mask: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Drops the masked surfels."""
    keep = np.flatnonzero(~mask)
    return {k: a[keep] for k, a in arrays.items()}, keep


def ndc_gradient(center_grad: np.ndarray, centers: np.ndarray, camera: Any) -> np.ndarray:
    """The gradient of the loss with respect to each surfel centre's projected position, in
    normalised device coordinates (x and y in [-1, 1] across the image), as 3DGS and 2DGS
    accumulate it for densification: their ``densify_grad_threshold`` (2e-4) means the same here.

    Moving a centre by du pixels at fixed depth z moves it z/f_x * du along the camera's x axis, so
    dL/du = (dL/dp . x_cam) z / f_x, and one NDC unit is W/2 pixels. The component of dL/dp along
    the viewing axis (which no screen motion produces) is left out. Unlike a per-pixel gradient,
    this is independent of the image resolution: a surfel's gradient is a sum over the pixels it
    covers, each weighted 1/(W H) by the mean over the image.

    Args:
        center_grad: [N, 3] dL/dp in world space.
        centers: [N, 3] surfel centres.
        camera: a :class:`~mi_claygs.data.cameras.Camera` (the view rendered).

    Returns:
        [N, 2] dL/d(x_ndc, y_ndc); zero for surfels behind the camera.
    """
    w2c = camera.w2c
    g_cam = np.asarray(center_grad, np.float64) @ w2c[:3, :3].T
    _, z = camera.project(centers)
    z = np.where(z > 0, z, 0.0)
    out = np.stack([g_cam[:, 0] * z / camera.K[0, 0] * (0.5 * camera.width),
                    g_cam[:, 1] * z / camera.K[1, 1] * (0.5 * camera.height)], axis=1)
    return out


@dataclass
class DensifyStrategy:
    """Clone/split by accumulated screen-space (NDC) gradient, split surfels too large for the
    surface's curvature (``flat_tolerance``), prune by opacity and size, reset opacity.

    Args:
        config: the thresholds and schedule.
        scene_radius: radius of the object's bounding sphere (sizes are relative to it).
    """

    config: DensifyConfig
    scene_radius: float

    def initialize_state(self, count: int) -> dict[str, Any]:
        """The running statistics, a plain dict the caller owns (and checkpoints)."""
        return {"grad": np.zeros(count, np.float64), "count": np.zeros(count, np.int64)}

    def step_post_backward(self, state: dict[str, Any], ndc_grad: np.ndarray) -> None:
        """Accumulates the screen-space gradient magnitude of each surfel's centre.

        Args:
            ndc_grad: [N, 2] dL/d(NDC position) of this iteration, from :func:`ndc_gradient`
                (zero rows for surfels this view did not see).
        """
        g = np.hypot(ndc_grad[:, 0], ndc_grad[:, 1])
        seen = g > 0
        state["grad"][seen] += g[seen]
        state["count"][seen] += 1

    def standoff(self, arrays: dict[str, np.ndarray]) -> np.ndarray:
        """How far each surfel's rim at 2 sigma stands off the surface under it (scene units):
        :func:`~mi_claygs.train.flatness.sagitta` of the curvature that
        :func:`~mi_claygs.train.flatness.max_curvature` estimates from the neighbours. Surfels
        fainter than half the median opacity (which keeps out most floaters) are nobody's neighbour."""
        from .flatness import max_curvature, sagitta

        opacity = opacity_of(arrays["opacity_logits"].ravel())
        normals = quat_to_matrix(arrays["quaternions"])[:, :, 2]
        curvature = max_curvature(arrays["centers"], normals, valid=opacity >= 0.5 * np.median(opacity))
        return sagitta(curvature, np.exp(arrays["log_scales"]))

    def step_post_update(self, it: int, state: dict[str, Any], params: Any, opt: Any,
                         rng: np.random.Generator) -> dict[str, int]:
        """Densifies/prunes/resets at the scheduled iterations. Returns what it did."""
        c = self.config
        done = {"cloned": 0, "split": 0, "flat": 0, "pruned": 0, "reset": 0}
        if c.densify_from <= it < c.densify_until and it % c.densify_every == 0 and it > 0:
            arrays = gather_arrays(params)
            n = len(arrays["centers"])
            avg = state["grad"] / np.maximum(state["count"], 1)
            big = np.exp(arrays["log_scales"]).max(1) > c.split_size * self.scene_radius
            hot = avg >= c.grad_threshold
            room = max(c.max_surfels - n, 0)
            hot_idx = np.flatnonzero(hot)
            if len(hot_idx) > room:   # keep the hottest within the budget
                hot = np.zeros(n, bool)
                hot[hot_idx[np.argsort(-avg[hot_idx])[:room]]] = True
            clone_mask, split_mask = hot & ~big, hot & big
            left = room - int(hot.sum())   # room the gradient rule leaves
            if c.flat_tolerance > 0 and left > 0:
                standoff = self.standoff(arrays)
                flat_idx = np.flatnonzero((standoff > c.flat_tolerance * self.scene_radius) & ~hot)
                if len(flat_idx) > left:   # the largest stand-off first
                    flat_idx = flat_idx[np.argsort(-standoff[flat_idx])[:left]]
                flat = np.zeros(n, bool)
                flat[flat_idx] = True
                split_mask = split_mask | flat
                done["flat"] = int(flat.sum())
            if c.revised_opacity:   # both copies get 1 - sqrt(1 - a): the pair composites to a
                arrays["opacity_logits"] = revised_opacity_logits(arrays["opacity_logits"], clone_mask)
            arrays, index = clone(arrays, clone_mask, rng)
            done["cloned"] = int(clone_mask.sum())
            split_mask = np.concatenate([split_mask, np.zeros(len(index) - n, bool)])
            arrays, index2 = split(arrays, split_mask, rng)
            index = index[index2]
            done["split"] = int(split_mask.sum())
            opacity = opacity_of(arrays["opacity_logits"])
            too_big = np.exp(arrays["log_scales"]).max(1) > c.max_size * self.scene_radius
            prune = (opacity < c.min_opacity) | too_big
            if prune.all():
                prune[:] = False
            arrays, keep = remove(arrays, prune)
            index = index[keep]
            done["pruned"] = int(prune.sum())
            apply_index(params, opt, arrays, fresh_moments(index))
            state.update(self.initialize_state(len(index)))
        if c.opacity_reset_every and it > 0 and it % c.opacity_reset_every == 0 and it < c.densify_until:
            import mitsuba as mi

            key = "surfels.opacity_logits"
            logits = np.minimum(_np(params[key]), np.float32(logit_of(0.01)))
            opt[key] = mi.TensorXf(logits)
            adam.reset(opt, key)
            params[key] = opt[key]
            params.update()
            done["reset"] = 1
        return done
