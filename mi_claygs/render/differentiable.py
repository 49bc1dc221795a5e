"""Differentiable rendering with the *same* rays in the primal and the adjoint pass.

``mi.render`` traces the adjoint pass with a second seed, decorrelated from
the primal one. For Monte-Carlo light transport that keeps the gradient
unbiased; for the surfel integrators of this package it is the wrong choice.
They are deterministic functions of the camera rays, and the only randomness
is the sub-pixel position of each ray. With decorrelated seeds the adjoint of
a pixel (computed from the primal ray's colour) is applied to a *different*
ray in that pixel, so a surfel that the primal ray never met can receive that
pixel's whole gradient. Measured on the default scene after 1000 iterations
(64 x 64, one sample per pixel): the directional derivative of L_rgb along
-sign(dL/dp) was 45.6 from ``mi.render`` and 0.5 to 1.1 by finite differences.
The surfels with the largest gradients changed no pixel at all when removed.

:func:`render` is ``mi.render`` with the adjoint pass re-tracing the primal
rays, so that ``dr.backward`` gives the exact gradient of the rendered image.
The pixel jitter still changes from call to call with ``seed``.
"""

from __future__ import annotations

from typing import Any

import drjit as dr
import mitsuba as mi


class _SameRaysRender(dr.CustomOp):
    """``dr.custom`` operation: primal render, adjoint with the primal seed."""

    def eval(self, scene, sensor, detached_params, params, integrator, seed, spp):
        self.scene, self.sensor, self.params = scene, sensor, params
        self.integrator, self.seed, self.spp = integrator, seed, spp
        # The package's integrators keep their primal state (computed in the image's kernel)
        # for the adjoint, which then does not re-trace the primal rays.
        self.state = None
        with dr.suspend_grad():
            if hasattr(integrator, "render_primal"):
                image, self.state = integrator.render_primal(scene, sensor, seed, spp)
            else:
                image = integrator.render(scene=scene, sensor=sensor, seed=seed, spp=spp,
                                          develop=True, evaluate=False)
            sensor.sampler().seed(0, 1)   # as mi.render: do not keep the loop's sampler state
            return image

    def _state(self) -> dict:
        return {} if self.state is None else {"state": self.state}

    def forward(self):
        self.set_grad_out(self.integrator.render_forward(
            self.scene, self.params, self.sensor, self.seed, self.spp, **self._state()))

    def backward(self):
        self.integrator.render_backward(self.scene, self.params, self.grad_out(),
                                        self.sensor, self.seed, self.spp, **self._state())

    def name(self):
        return "mi_claygs.render"


def render(scene: mi.Scene, params: Any = None, sensor: Any = 0, integrator: Any = None,
           seed: int = 0, spp: int = 0) -> mi.TensorXf:
    """Like ``mi.render``, but the adjoint pass traces the primal pass's rays.

    Args:
        scene: the scene.
        params: the ``mi.SceneParameters`` whose gradients are wanted (as ``mi.render``).
        sensor: a sensor or the index of one of the scene's sensors.
        integrator: the integrator (default: the scene's).
        seed: seed of the pixel jitter, shared by both passes.
        spp: samples per pixel (0: the sensor's sampler).
    """
    if integrator is None:
        integrator = scene.integrator()
    if integrator is None:
        raise ValueError("render(): the scene has no integrator; pass integrator=")
    if isinstance(sensor, int):
        if not scene.sensors():
            raise ValueError("render(): the scene has no sensor; pass sensor=")
        sensor = scene.sensors()[sensor]
    if not isinstance(sensor, mi.Sensor):
        raise TypeError(f"render(): sensor must be a mi.Sensor or an index, not {type(sensor).__name__}")
    if params is not None and not isinstance(params, mi.SceneParameters):
        raise TypeError("render(): params must be the mi.SceneParameters of the scene (mi.traverse)")
    # The dict lets dr.custom see the attached inputs; the SceneParameters object is passed too
    # because dr.custom does not detach it (the same arrangement as mi.render).
    detached = dict(params) if params is not None else {}
    return dr.custom(_SameRaysRender, scene, sensor, detached, params, integrator, int(seed), int(spp))
