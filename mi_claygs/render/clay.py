"""The ``claygs_clay`` integrator: the clay branch and the geometry AOVs."""

from __future__ import annotations

from typing import Any

import drjit as dr
import mitsuba as mi

from ..shape import find_surfels
from ..variants import per_variant
from .base import backward_outputs, integrator_base, leaves, read_march_options
from .features import (Features, add_distortion_feature, distortion, gather_rows,
                       read_depth_planes, sh_colour)
from .traversal import MarchOptions, MarchResult, march
from ..properties import prop

_DOC = r"""
Clay and geometry AOVs of surfels (:monosp:`claygs_clay`)
---------------------------------------------------------

Renders, in one pass over the ``surfels`` shape, the alpha-blended clay image
(the RGB output) and any of the AOVs below, as extra film channels in the
order given (like Mitsuba's ``aov`` integrator).

.. pluginparameters::

 * - aovs
   - |string|
   - Comma-separated AOV names (Default: ``alpha,depth,normal``):

     * ``clay`` (clay.R/G/B): the blended clay colour (same as RGB);
     * ``alpha``: accumulated opacity 1 - T;
     * ``depth``: expected depth sum w_i t_i / alpha (0 where alpha < 1e-4).
       Depths are distances along the ray from its origin, as Mitsuba's
       ``aov`` integrator measures them; a ``perspective`` sensor starts its
       rays on the near plane (``near_clip``, default 0.01);
     * ``median_depth``: the 2DGS median depth (0 without hits);
     * ``normal`` (normal.X/Y/Z): world-space surfel normals facing the
       camera, alpha-blended (not renormalised);
     * ``albedo`` (albedo.R/G/B), ``metallic``, ``roughness``: blended
       principled attributes;
     * ``color`` (color.R/G/B): the blended 2DGS radiance colour
       max(0.5 + SH(d), 0);
     * ``distortion``: the 2DGS depth-distortion sum_ij w_i w_j (m_i - m_j)^2
       / 2 = alpha M2 - M1^2 over NDC-mapped depths m (see ``near``/``far``).
 * - max_hits
   - |int|
   - Hit budget per ray. (Default: 256)
 * - min_transmittance
   - |float|
   - Early termination: a ray stops once its transmittance is below this. (Default: 1e-3)
 * - alpha_max
   - |float|
   - Clamp of alpha_i. (Default: 0.99)
 * - near, far
   - |float|
   - Planes of the depth mapping m = far/(far-near) (1 - near/t) of the
     distortion term, as 2DGS. (Default: 0.2, 100)

All outputs are differentiable (PRB-style adjoint, see
:mod:`mi_claygs.render.traversal`).

.. code-block:: xml

    <integrator type="claygs_clay">
        <string name="aovs" value="alpha,depth,normal,distortion"/>
    </integrator>
"""

#: AOV name -> film channel names.
AOV_CHANNELS: dict[str, tuple[str, ...]] = {
    "clay": ("clay.R", "clay.G", "clay.B"),
    "alpha": ("alpha",),
    "depth": ("depth",),
    "median_depth": ("median_depth",),
    "normal": ("normal.X", "normal.Y", "normal.Z"),
    "albedo": ("albedo.R", "albedo.G", "albedo.B"),
    "metallic": ("metallic",),
    "roughness": ("roughness",),
    "color": ("color.R", "color.G", "color.B"),
    "distortion": ("distortion",),
}


def parse_aovs(text: str) -> list[str]:
    """Parses the ``aovs`` property.

    Raises:
        ValueError: unknown or repeated names, listing the known ones.
    """
    names = [a.strip() for a in text.split(",") if a.strip()]
    for a in names:
        if a not in AOV_CHANNELS:
            raise ValueError(f"claygs_clay: unknown AOV {a!r} in aovs={text!r}; "
                             f"known AOVs: {', '.join(AOV_CHANNELS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"claygs_clay: aovs={text!r} names an AOV twice")
    return names


def standard_features(names: list[str], *, near: float, far: float) -> Features:
    """The feature channels needed by the AOVs ``names`` (clay always included)."""
    f = Features()
    f.add("clay", 3, lambda h: gather_rows(h.shape.clay, h.index, 3, h.valid))
    for name in names:
        if name in ("alpha", "depth", "distortion"):
            f.add("one", 1, lambda h: [mi.Float(1.0)])
        if name == "depth":
            f.add("t", 1, lambda h: [h.t])
        if name == "normal":
            f.add("normal", 3, lambda h: [h.normal.x, h.normal.y, h.normal.z])
        if name in ("albedo", "clay"):
            f.add(name, 3, lambda h, n=name: gather_rows(getattr(h.shape, n), h.index, 3, h.valid))
        if name in ("metallic", "roughness"):
            f.add(name, 1, lambda h, n=name: gather_rows(getattr(h.shape, n), h.index, 1, h.valid))
        if name == "color":
            f.add("color", 3, lambda h: sh_colour(h.shape.sh, h, h.d))
        if name == "distortion":
            add_distortion_feature(f, near, far)
    return f


def clay_outputs(features: Features, names: list[str], blend: list,
                 median_t: mi.Float | None) -> tuple[mi.Color3f, list]:
    """RGB (clay) and AOV channels from the blend (differentiable in ``blend``)."""
    clay = features.slice(blend, "clay")
    aovs: list = []
    for name in names:
        if name in ("clay", "albedo", "normal", "color", "metallic", "roughness"):
            aovs.extend(features.slice(blend, "clay" if name == "clay" else name))
        elif name == "alpha":
            aovs.extend(features.slice(blend, "one"))
        elif name == "depth":
            (alpha,), (bt,) = features.slice(blend, "one"), features.slice(blend, "t")
            aovs.append(dr.select(alpha > 1e-4, bt / dr.maximum(alpha, 1e-4), 0.0))
        elif name == "median_depth":
            aovs.append(median_t)
        elif name == "distortion":
            aovs.append(distortion(features, blend))
    return mi.Color3f(*clay), aovs


@per_variant
def clay_integrator_class() -> type:
    """The ``claygs_clay`` integrator class for the active variant."""
    class ClayIntegrator(integrator_base()):
        __doc__ = _DOC

        def __init__(self, props: mi.Properties) -> None:
            super().__init__(props)
            self.names = parse_aovs(prop(props, "claygs_clay", "aovs", str, "alpha,depth,normal"))
            self.near, self.far = read_depth_planes(props, "claygs_clay")
            self.options = read_march_options(props, "claygs_clay",
                                              median="median_depth" in self.names)
            self.features = standard_features(self.names, near=self.near, far=self.far)
            self.channels = [c for n in self.names for c in AOV_CHANNELS[n]]

        def aov_names(self) -> list[str]:
            return list(self.channels)

        # The split of ``sample`` that :mod:`mi_claygs.render.fused` shares one march with.

        def primary(self, scene: mi.Scene) -> tuple[Any, Features, MarchOptions]:
            """(The surfels shape, the camera rays' features, their traversal options)."""
            return find_surfels(scene), self.features, self.options

        def finish_primal(self, scene: mi.Scene, shape: Any, sampler: mi.Sampler, ray: mi.Ray3f,
                          active: mi.Bool, res: MarchResult):
            """(L, valid, aovs, state) from the camera rays' march ``res``."""
            L, aovs = clay_outputs(self.features, self.names, res.blend, res.median_t)
            return L, res.transmittance < 1.0, aovs, res

        def adjoint_seeds(self, scene: mi.Scene, ray: mi.Ray3f, state: MarchResult, δL: Any,
                          δaovs: Any):
            """The adjoints of the blend and of the median depth (and no secondary rays')."""
            with dr.resume_grad():
                *blend, med = leaves(list(state.blend) + [state.median_t])
                L, aovs = clay_outputs(self.features, self.names, blend, med)
                backward_outputs(δL, L, δaovs, aovs)
                return [dr.grad(b) for b in blend], (dr.grad(med) if med is not None else None), None

        def finish_adjoint(self, scene: mi.Scene, shape: Any, ray: mi.Ray3f, active: mi.Bool,
                           state: MarchResult, extra: Any) -> None:
            """Nothing: the clay branch traces no secondary rays."""

        def sample(self, mode: dr.ADMode, scene: mi.Scene, sampler: mi.Sampler,
                   ray: mi.Ray3f, δL: Any = None, δaovs: Any = None, state_in: Any = None,
                   active: mi.Bool = True, **kwargs: Any):
            shape, f, options = self.primary(scene)
            if mode == dr.ADMode.Primal:
                res = march(mode, scene, shape, ray, mi.Bool(active), f, f.count, options=options)
                return self.finish_primal(scene, shape, sampler, ray, mi.Bool(active), res)

            res: MarchResult = state_in
            if mode == dr.ADMode.Backward:
                grad_blend, grad_med, _ = self.adjoint_seeds(scene, ray, res, δL, δaovs)
                march(mode, scene, shape, ray, mi.Bool(active), f, f.count, options=options,
                      primal=res, grad_blend=grad_blend, grad_median=grad_med)
                return mi.Color3f(0.0), res.transmittance < 1.0, [mi.Float(0.0)] * len(self.channels), None

            # Forward mode: tangents of the blend, then through the outputs.
            names = self.names
            d_blend, d_med = march(mode, scene, shape, ray, mi.Bool(active), f, f.count,
                                   options=options, primal=res)
            with dr.resume_grad():
                *blend, med = leaves(list(res.blend) + [res.median_t])
                L, aovs = clay_outputs(f, names, blend, med)
                for b, db in zip(blend + [med], list(d_blend) + [d_med]):
                    if b is not None:
                        dr.set_grad(b, db)
                # Outputs may be the blend variables themselves: clear nothing.
                outs = dr.forward_to(L, *aovs, flags=dr.ADFlag.ClearNone)
            δL_out, δaovs_out = outs[0], list(outs[1:])
            return δL_out, res.transmittance < 1.0, δaovs_out, None

        def to_string(self) -> str:
            return f"ClayIntegrator[aovs={','.join(self.names)}, options={self.options}]"

    return ClayIntegrator
