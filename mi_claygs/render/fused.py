"""Several surfel integrators rendered with one march: the clay phase's two branches.

During the clay phase the optimiser renders every training view twice with the same rays,
once with the reflective branch (``claygs``) and once with the clay branch (``claygs_clay``,
or ``claygs`` shading clay). Both march the same surfels: :func:`render_fused` marches them
once, blending both integrators' per-hit features with the same weights
(:func:`~mi_claygs.render.traversal.march_groups`), then lets each integrator finish its own
image (secondary rays, shading, AOVs); its adjoint re-traces the rays once for both, each
integrator's gradient reaching the surfels through its own ``detach`` set.

The result equals one :func:`~mi_claygs.render.differentiable.render` per integrator: the
images bit for bit, the gradients to the rounding of their sum (tests compare them). The
integrators stay separate, user-facing plugins; they take part through the split of their
``sample`` (``primary``, ``finish_primal``, ``adjoint_seeds``, ``finish_adjoint``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Sequence

import drjit as dr
import mitsuba as mi

from .traversal import FeatureGroup, MarchOptions, march_groups

#: The methods an integrator needs to share a march (the package's surfel integrators have them).
SPLIT = ("primary", "finish_primal", "adjoint_seeds", "finish_adjoint", "splat_primal", "splat_adjoint")


def _common_options(options: Sequence[MarchOptions]) -> MarchOptions | None:
    """One traversal's options for all integrators (median depth if any wants it), or None if
    they march differently (hit budget, transmittance cut-off, alpha clamp, re-launching)."""
    base = [replace(o, detach=frozenset(), median=False) for o in options]
    if any(b != base[0] for b in base[1:]):
        return None
    return replace(base[0], median=any(o.median for o in options))


def can_fuse(integrators: Sequence[Any]) -> bool:
    """Whether :func:`render_fused` can render ``integrators`` with one march."""
    if len(integrators) < 2 or not all(all(hasattr(i, m) for m in SPLIT) for i in integrators):
        return False
    return _common_options([i.options for i in integrators]) is not None


def _groups(scene: mi.Scene, integrators: Sequence[Any]) -> tuple[Any, list, MarchOptions]:
    """The shared march: (the surfels shape, one feature group per integrator, the options)."""
    shape, groups, options = None, [], []
    for integ in integrators:
        shape, features, opts = integ.primary(scene)
        groups.append(FeatureGroup(features, features.count, opts.detach))
        options.append(opts)
    common = _common_options(options)
    if common is None:
        raise ValueError("render_fused(): the integrators march with different options (max_hits, "
                         "min_transmittance, alpha_max); render them one by one (check can_fuse())")
    return shape, groups, common


def _per_group(results: list, integrators: Sequence[Any]) -> list:
    """Each integrator's share of the march, without the median depth it did not ask for."""
    return [r if i.options.median else replace(r, median_t=None, median_k=None)
            for r, i in zip(results, integrators)]


class _FusedRender(dr.CustomOp):
    """``dr.custom`` operation: one primal march for all images, one adjoint march."""

    def eval(self, scene, sensor, detached_params, params, integrators, seed, spp):
        self.scene, self.sensor, self.params = scene, sensor, params
        self.integrators, self.seed, self.spp = integrators, seed, spp
        with dr.suspend_grad():
            # Each integrator's own set-up (sampler and film), as its own render would have it;
            # the rays are the same for all (same sensor, seed and spp).
            setups = [integ._setup(scene, sensor, seed, spp) for integ in integrators]
            film, _, _, ray, _, _ = setups[0]
            shape, groups, options = _groups(scene, integrators)
            active = mi.Bool(True)
            whole = march_groups(dr.ADMode.Primal, scene, shape, ray, active, groups,
                                 options=replace(options, record=True))   # replayed by backward()
            outs = [integ.finish_primal(scene, shape, setup[1], ray, active, res)
                    for integ, setup, res in zip(integrators, setups, _per_group(whole, integrators))]
            # All states and the later images' samples come out of the first develop()'s kernel.
            dr.schedule([o[3] for o in outs], [o[:3] for o in outs[1:]])
            images = []
            for integ, setup, (L, valid, aovs, _) in zip(integrators, setups, outs):
                film.prepare(integ.aov_names())
                _, _, spp_k, _, weight, pos = setup
                images.append(integ.splat_primal(film, spp_k, ray, weight, pos, L, valid, aovs))
            self.whole, self.states = whole, [o[3] for o in outs]
            sensor.sampler().seed(0, 1)   # as mi.render: do not keep the loop's sampler state
            return tuple(images)

    def forward(self):
        raise NotImplementedError("render_fused(): forward-mode derivatives are not implemented; "
                                  "use dr.backward (reverse mode)")

    def backward(self):
        scene, integrators = self.scene, self.integrators
        grads = self.grad_out()
        with dr.suspend_grad():
            seeds, ray = [], None
            for integ, state, grad in zip(integrators, self.states, grads):
                film, _, spp, ray_k, weight, pos = integ._setup(scene, self.sensor, self.seed, self.spp)
                ray = ray if ray is not None else ray_k
                δL, δaovs = integ.splat_adjoint(film, spp, ray_k, weight, pos, grad)
                seeds.append(integ.adjoint_seeds(scene, ray, state, δL, δaovs))
            shape, groups, options = _groups(scene, integrators)
            active = mi.Bool(True)
            march_groups(dr.ADMode.Backward, scene, shape, ray, active, groups, options=options,
                         primal=self.whole, grad_blend=[s[0] for s in seeds],
                         grad_median=[s[1] for s in seeds])
            for integ, state, seed in zip(integrators, self.states, seeds):
                integ.finish_adjoint(scene, shape, ray, active, state, seed[2])
            dr.eval()

    def name(self):
        return "mi_claygs.render_fused"


def render_fused(scene: mi.Scene, params: Any, sensor: Any, integrators: Sequence[Any],
                 seed: int = 0, spp: int = 0) -> tuple[mi.TensorXf, ...]:
    """One image per integrator, as :func:`~mi_claygs.render.differentiable.render` would give
    each with the same ``sensor``, ``seed`` and ``spp``, from one march of the surfels.

    Args:
        scene: the scene (its ``surfels`` shape).
        params: the ``mi.SceneParameters`` whose gradients are wanted.
        sensor: a sensor or the index of one of the scene's sensors.
        integrators: two or more of the package's surfel integrators with equal traversal
            options (:func:`can_fuse`); their detach sets may differ.
        seed: seed of the pixel jitter.
        spp: samples per pixel (0: the sensor's sampler).
    """
    if not can_fuse(integrators):
        raise ValueError("render_fused(): these integrators cannot share a march (they need the "
                         "package's surfel integrators with equal max_hits, min_transmittance and "
                         "alpha_max); render them one by one with mi_claygs.render.differentiable.render")
    if isinstance(sensor, int):
        sensor = scene.sensors()[sensor]
    detached = dict(params) if params is not None else {}
    return dr.custom(_FusedRender, scene, sensor, detached, params, tuple(integrators), int(seed), int(spp))
