"""Machinery shared by the surfel integrators (``claygs_clay``, ``claygs``).

The integrators derive from Mitsuba's ``RBIntegrator`` (primal pass, then an
adjoint pass that re-traces the same rays). Mitsuba 3.9.1's
``RBIntegrator.render_backward``/``render_forward`` multiply AOVs by the
RGB ray weight, which makes them ``Color3f`` and breaks ``ImageBlock.put``
for any integrator with AOVs in RGB variants; :func:`integrator_base` fixes
this by treating AOVs exactly as the primal ``render`` does (unweighted).
"""

from __future__ import annotations

import importlib
from dataclasses import replace
from typing import Any

import drjit as dr
import mitsuba as mi

from ..variants import per_variant
from .traversal import MarchOptions, march
from ..properties import prop


def leaves(values: list) -> list:
    """Detached copies of ``values`` with gradients enabled (``None`` entries stay ``None``).

    The deferred part of an integrator (blend -> outputs) is differentiated
    with plain AD from such leaves; their gradients seed the traversal adjoint.
    """
    out = [None if v is None else mi.Float(dr.detach(v)) for v in values]
    dr.enable_grad([v for v in out if v is not None])
    return out


def backward_outputs(δL: Any, L: Any, δaovs: Any, aovs: list) -> None:
    """Back-propagates the adjoint radiance and AOVs through ``L`` and ``aovs`` (plain AD)."""
    loss = dr.sum(δL * L) if δL is not None else mi.Float(0.0)
    for g, a in zip(δaovs or [], aovs):
        loss += g * a
    dr.backward(loss, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)


def aov_channel(integrator: Any, name: str) -> int:
    """Index of the AOV channel ``name`` (e.g. ``"alpha"``, ``"normal.X"``) in the tensor that
    ``mi.render`` returns for ``integrator`` on an RGB film (channels R, G, B, then the AOVs)."""
    names = list(integrator.aov_names())
    if name not in names:
        raise ValueError(f"{type(integrator).__name__} renders no {name!r} channel (its AOVs: "
                         f"{', '.join(names) or 'none'}); add it to the integrator's aovs")
    return 3 + names.index(name)


#: The integrators' default early termination: a ray stops once its transmittance is below this
#: (1e-2 measured 1.22x faster per clay-phase iteration; not the default until its check on the
#: default command, docs/results.md).
MIN_TRANSMITTANCE = 1e-3


def read_march_options(props: mi.Properties, plugin: str, *, median: bool = False) -> MarchOptions:
    """The traversal options shared by every integrator, from its properties."""
    try:
        return MarchOptions(
            max_hits=prop(props, plugin, "max_hits", int, 256),
            min_transmittance=prop(props, plugin, "min_transmittance", float, MIN_TRANSMITTANCE),
            alpha_max=prop(props, plugin, "alpha_max", float, 0.99),
            median=median,
            coherent=True,   # the camera rays come in pixel blocks (block_order)
        )
    except ValueError as e:
        raise ValueError(f"{plugin}: {e}") from None


#: Side of the pixel blocks in which the integrators lay out their camera rays (block_order).
BLOCK = 4

_BLOCK_ORDERS: dict = {}


def block_order(width: int, height: int, spp: int, block: int = BLOCK) -> Any:
    """The lanes of a ``width`` x ``height`` image at ``spp`` samples per pixel (lane ``i`` is
    pixel ``i // spp`` in row-major order, as Mitsuba samples them) reordered block by block:
    ``block`` x ``block`` pixels after each other, row-major inside a block, a pixel's samples
    together. A UInt32 permutation (new lane -> old lane), kept per size.

    Neighbouring lanes then trace neighbouring rays: Embree's packet traversal (one packet is
    a SIMD vector of lanes) visits far fewer BVH nodes per ray than over a strip of one row
    (bench/README.md). The samples themselves (position and jitter) do not change, only their
    lanes."""
    key = (int(width), int(height), int(spp), int(block), mi.variant())
    perm = _BLOCK_ORDERS.get(key)
    if perm is None:
        import numpy as np

        x, y = np.meshgrid(np.arange(width), np.arange(height))
        blocks_x = -(-int(width) // block)
        pixel_key = ((y // block) * blocks_x + x // block) * (block * block) + (y % block) * block + x % block
        pixels = np.argsort(pixel_key.ravel(), kind="stable")
        lanes = (pixels[:, None] * spp + np.arange(spp)[None, :]).ravel()
        perm = mi.UInt32(lanes.astype(np.uint32))
        if len(_BLOCK_ORDERS) > 32:
            _BLOCK_ORDERS.clear()
        _BLOCK_ORDERS[key] = perm
    return perm


@per_variant
def integrator_base() -> type:
    """The shared integrator base class for the active variant."""
    # Mitsuba re-creates this module for each variant; take the current one.
    common = importlib.import_module("mitsuba.python.ad.integrators.common")
    RBIntegrator = common.RBIntegrator
    splat = common.ADIntegrator._splat_to_block

    class SurfelIntegratorBase(RBIntegrator):
        """RBIntegrator with AOV-correct forward and backward passes."""

        #: Side of the pixel blocks of the camera rays' lanes (:func:`block_order`; 1: Mitsuba's
        #: row-major lanes).
        ray_block: int = BLOCK

        def _setup(self, scene: mi.Scene, sensor: Any, seed: Any, spp: int):
            if isinstance(sensor, int):
                sensor = scene.sensors()[sensor]
            film = sensor.film()
            sampler, spp = self.prepare(sensor, seed, spp, self.aov_names())
            ray, weight, pos = self.sample_rays(scene, sensor, sampler)
            return film, sampler, spp, ray, weight, pos

        def sample_rays(self, scene: mi.Scene, sensor: Any, sampler: Any):
            """Mitsuba's camera rays, laid out in pixel blocks (:func:`block_order`): the same
            samples (ray, weight, splatting position), in other lanes."""
            ray, weight, pos = super().sample_rays(scene, sensor, sampler)
            if self.ray_block <= 1:
                return ray, weight, pos
            film = sensor.film()
            size = film.crop_size()
            if film.sample_border():
                size += 2 * film.rfilter().border_size()
            spp = sampler.sample_count()
            if int(size[0]) * int(size[1]) * spp != dr.width(ray):
                return ray, weight, pos   # not Mitsuba's row-major grid: leave it as it is
            perm = block_order(int(size[0]), int(size[1]), spp, self.ray_block)
            return (dr.gather(type(ray), ray, perm), dr.gather(type(weight), weight, perm),
                    dr.gather(type(pos), pos, perm))

        def _primal(self, scene: mi.Scene, sampler: Any, ray: mi.Ray3f):
            """``sample``'s primal pass, its camera rays' march recording the hits that the
            adjoint replays (``MarchOptions.record``): (L, valid, aovs, state). An integrator
            of one's own that implements only ``sample`` (no ``primary``/``finish_primal``
            split) gets its own primal pass, and its adjoint traces the rays again."""
            if not (hasattr(self, "primary") and hasattr(self, "finish_primal")):
                return self.sample(mode=dr.ADMode.Primal, scene=scene, sampler=sampler, ray=ray,
                                   depth=mi.UInt32(0), δL=None, δaovs=None, state_in=None,
                                   active=mi.Bool(True))
            shape, features, options = self.primary(scene)
            active = mi.Bool(True)
            res = march(dr.ADMode.Primal, scene, shape, ray, active, features, features.count,
                        options=replace(options, record=True))
            return self.finish_primal(scene, shape, sampler, ray, active, res)

        def splat_adjoint(self, film: Any, spp: int, ray: mi.Ray3f, weight: Any, pos: Any,
                          grad_in: mi.TensorXf) -> tuple[Any, list]:
            """The adjoint of splatting and the weight division: per-sample δL and δaovs from
            the image's adjoint ``grad_in`` (``film`` prepared for this integrator's AOVs)."""
            with dr.resume_grad():
                L = dr.full(mi.Spectrum, 1.0, dr.width(ray))
                aovs = [dr.ones(mi.Float, dr.width(ray)) for _ in self.aov_names()]
                dr.enable_grad(L, aovs)
                block = film.create_block()
                block.set_coalesce(block.coalesce() and spp >= 4)
                splat(block, film, pos, value=L * weight, weight=1.0, alpha=1.0,
                      aovs=aovs, wavelengths=ray.wavelengths)
                film.put_block(block)
                image = film.develop()
                dr.set_grad(image, grad_in)
                dr.enqueue(dr.ADMode.Backward, image)
                dr.traverse(dr.ADMode.Backward)
                δL, δaovs = dr.grad(L), [dr.grad(a) for a in aovs]
            film.clear()
            return δL, δaovs

        def splat_primal(self, film: Any, spp: int, ray: mi.Ray3f, weight: Any, pos: Any,
                         L: Any, valid: Any, aovs: list) -> mi.TensorXf:
            """The image of samples (L, valid, aovs) as ``render`` splats and develops it
            (``film`` prepared for this integrator's AOVs; develop() evaluates)."""
            block = film.create_block()
            block.set_coalesce(block.coalesce() and spp >= 4)
            splat(block, film, pos, value=L * weight, weight=1.0,
                  alpha=dr.select(valid, mi.Float(1), mi.Float(0)), aovs=aovs,
                  wavelengths=ray.wavelengths)
            film.put_block(block)
            return film.develop()

        def render_primal(self, scene: mi.Scene, sensor: Any = 0, seed: Any = 0,
                          spp: int = 0) -> tuple[mi.TensorXf, Any]:
            """The image of :meth:`render` and the primal state that its adjoint needs.

            The state (the march's blends, transmittance, hit counts, median depth, the
            recorded hits, the secondary rays') is scheduled, so the kernel that computes the
            image stores it too; :meth:`render_backward` and :meth:`render_forward` given it
            skip the primal re-trace, and the backward pass replays the recorded hits instead
            of tracing the rays again. It holds only while the scene's parameters are
            unchanged."""
            with dr.suspend_grad():
                film, sampler, spp, ray, weight, pos = self._setup(scene, sensor, seed, spp)
                L, valid, aovs, state = self._primal(scene, sampler, ray)
                dr.schedule(state)   # film.develop() evaluates: in the image's kernel
                return self.splat_primal(film, spp, ray, weight, pos, L, valid, aovs), state

        def render_backward(self, scene: mi.Scene, params: Any, grad_in: mi.TensorXf,
                            sensor: Any = 0, seed: Any = 0, spp: int = 0,
                            state: Any = None) -> None:
            """Mitsuba's adjoint pass; ``state`` (from :meth:`render_primal` with the same
            sensor, seed and spp) replaces the primal re-trace."""
            with dr.suspend_grad():
                film, sampler, spp, ray, weight, pos = self._setup(scene, sensor, seed, spp)
                δL, δaovs = self.splat_adjoint(film, spp, ray, weight, pos, grad_in)
                if state is None:
                    _, _, _, state = self._primal(scene, sampler.clone(), ray)
                self.sample(mode=dr.ADMode.Backward, scene=scene, sampler=sampler, ray=ray,
                            depth=mi.UInt32(0), δL=δL, δaovs=δaovs, state_in=state,
                            active=mi.Bool(True))
                del state, δL, δaovs, ray, weight, pos, sampler
                dr.eval()

        def render_forward(self, scene: mi.Scene, params: Any, sensor: Any = 0,
                           seed: Any = 0, spp: int = 0, state: Any = None) -> mi.TensorXf:
            """Mitsuba's forward-mode pass; ``state`` as for :meth:`render_backward`."""
            with dr.suspend_grad():
                film, sampler, spp, ray, weight, pos = self._setup(scene, sensor, seed, spp)
                if state is None:
                    _, _, _, state = self._primal(scene, sampler.clone(), ray)
                δL, valid, δaovs, _ = self.sample(
                    mode=dr.ADMode.Forward, scene=scene, sampler=sampler, ray=ray,
                    depth=mi.UInt32(0), δL=None, δaovs=None, state_in=state,
                    active=mi.Bool(True))
                block = film.create_block()
                block.set_coalesce(block.coalesce() and spp >= 4)
                splat(block, film, pos, value=δL * weight, weight=1.0,
                      alpha=dr.select(valid, mi.Float(1), mi.Float(0)),
                      aovs=list(δaovs), wavelengths=ray.wavelengths)
                film.put_block(block)
                return film.develop()

    return SurfelIntegratorBase
