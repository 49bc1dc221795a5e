"""The one table of per-surfel parameters.

Every per-surfel quantity of the model is declared once, here: its name (the
:class:`~mi_claygs.surfels.SurfelSet` field, the ``surfels`` shape's
``mi.traverse`` key ``surfels.<name>``, the checkpoint key), its width, its
range, how the stored value becomes the physical one, its default and its
Adam learning rate. The shape, the PLY reader, the densification strategy,
the optimiser's groups, the checkpoints and the configuration's ``lr_*``
fields all derive from :data:`SURFEL_PARAMS`.

=================  =======  ==========  ===========  =======  =======  ============
name               width    range       activation   default  start    lr (field)
=================  =======  ==========  ===========  =======  =======  ============
``centers``        3        any         identity     --       --       1.6e-4 r (lr_centers)
``quaternions``    4        non-zero    normalise    --       --       1e-3
``log_scales``     2        any         exp          --       --       5e-3
``opacity_logits`` 1        any         sigmoid      --       --       0.05 (lr_opacity)
``sh``             K x 3    any         0.5 + SH     --       --       not learned
``albedo``         3        [0, 1]      identity     0.5      0.5      5e-3
``metallic``       1        [0, 1]      identity     0.0      0.5      5e-3
``roughness``      1        [0, 1]      identity     0.5      0.4      5e-3
``clay``           3        [0, 1]      identity     0.8      0.8      5e-3
``ind_sh``         K' x 3   any         0.5 + SH     black    black    2.5e-3 (lr_ind)
=================  =======  ==========  ===========  =======  =======  ============

*default* is the value of a surfel set that does not say (a plain 2DGS PLY, the
``surfels`` plugin's own initialisation): a dielectric of medium roughness, as
Mitsuba's ``principled`` BSDF defaults to. *start* is where the optimiser starts
the reflective attributes (:func:`mi_claygs.train.init.initial_surfels`): half
metallic and a little glossier, so that neither the diffuse nor the specular lobe
is favoured before the images decide. The position learning rate is in scene
radii and decays (:meth:`~mi_claygs.train.config.OptimConfig.center_lr`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .shading.sh import C0

#: The reflectance of the clay material (Blender Principled white clay: metallic 0,
#: roughness 1): the clay images' albedo, the clay colour's default and the shaded clay's rho.
CLAY_REFLECTANCE = 0.8

#: Width of the SH parameters: [N, K, 3], K = (degree + 1)^2.
SH = -1


@dataclass(frozen=True)
class SurfelParam:
    """One per-surfel parameter (a row of :data:`SURFEL_PARAMS`).

    Attributes:
        name: field, ``mi.traverse`` key (``surfels.<name>``) and checkpoint key.
        width: floats per surfel, 1 for a scalar ([N]); :data:`SH` for [N, K, 3].
        doc: what it is, in a few words.
        activation: how the stored value maps to the physical one.
        unit: the value lies in [0, 1] (validated on input, clipped after each step).
        geometry: it moves the surfels (a change rebuilds the ray-tracing proxy).
        default: value where a surfel set does not give it (``None``: required).
        start: the optimiser's initial value where it differs from ``default``.
        lr: Adam learning rate (``None``: not learned).
        lr_name: the configuration field ``lr_<lr_name>`` that holds ``lr``.
    """

    name: str
    width: int
    doc: str
    activation: str = "identity"
    unit: bool = False
    geometry: bool = False
    default: float | None = None
    start: float | None = None
    lr: float | None = None
    lr_name: str = ""

    @property
    def lr_field(self) -> str:
        """The configuration field of the learning rate (``lr_centers``, ``lr_opacity``, ...)."""
        return "lr_" + (self.lr_name or self.name)

    @property
    def initial(self) -> float | None:
        """Where the optimiser starts this parameter (``start``, else ``default``)."""
        return self.default if self.start is None else self.start

    def shape(self, n: int, k: int | None = None) -> tuple[int, ...]:
        """The array shape for ``n`` surfels (``k`` SH coefficients per channel for SH)."""
        if self.width == SH:
            if k is None:
                raise ValueError(f"{self.name}: the shape of an SH parameter needs its K")
            return (n, k, 3)
        return (n,) if self.width == 1 else (n, self.width)


#: Every per-surfel parameter, in the order of :class:`~mi_claygs.surfels.SurfelSet`'s fields.
SURFEL_PARAMS: tuple[SurfelParam, ...] = (
    SurfelParam("centers", 3, "surfel centre p (world space)",
                geometry=True, lr=1.6e-4),
    SurfelParam("quaternions", 4, "rotation (w, x, y, z), normalised on use",
                activation="normalise", geometry=True, lr=1e-3),
    SurfelParam("log_scales", 2, "log s_u, log s_v (the 2DGS convention)",
                activation="exp", geometry=True, lr=5e-3),
    SurfelParam("opacity_logits", 1, "logit of the opacity (the 2DGS convention)",
                activation="sigmoid", lr=0.05, lr_name="opacity"),
    SurfelParam("sh", SH, "radiance SH (2DGS f_dc/f_rest)", activation="sh"),
    SurfelParam("albedo", 3, "base colour (linear)", unit=True, default=0.5, lr=5e-3),
    SurfelParam("metallic", 1, "metallic", unit=True, default=0.0, start=0.5, lr=5e-3),
    SurfelParam("roughness", 1, "roughness", unit=True, default=0.5, start=0.4, lr=5e-3),
    SurfelParam("clay", 3, "view-independent clay colour (linear)", unit=True,
                default=CLAY_REFLECTANCE, lr=5e-3),
    SurfelParam("ind_sh", SH, "indirect-light SH colour l_ind", activation="sh", lr=2.5e-3,
                lr_name="ind"),
)

#: The rows by name.
PARAMS: dict[str, SurfelParam] = {p.name: p for p in SURFEL_PARAMS}
#: Names in table order.
NAMES: tuple[str, ...] = tuple(PARAMS)
#: Parameters that move the surfels.
GEOMETRY: tuple[str, ...] = tuple(p.name for p in SURFEL_PARAMS if p.geometry)
#: Parameters that lie in [0, 1].
UNIT: tuple[str, ...] = tuple(p.name for p in SURFEL_PARAMS if p.unit)
#: Defaults of the attributes a surfel set may leave out.
DEFAULTS: dict[str, float] = {p.name: p.default for p in SURFEL_PARAMS if p.default is not None}
#: The optimiser's start of those attributes.
STARTS: dict[str, float] = {p.name: p.initial for p in SURFEL_PARAMS if p.initial is not None}
#: Parameters with a learning rate.
LEARNED: tuple[SurfelParam, ...] = tuple(p for p in SURFEL_PARAMS if p.lr is not None)


# ------------------------------------------------------------ SH parameters

#: SH basis constant of degree 0 (Y_0^0).
SH_C0 = C0


def sh_coeff_count(degree: int) -> int:
    """Number of SH coefficients per colour channel for ``degree`` (0..3)."""
    if degree not in (0, 1, 2, 3):
        raise ValueError(f"SH degree {degree!r} is not supported: use 0, 1, 2 or 3")
    return (degree + 1) ** 2


def sh_degree_of(count: int, what: str = "SH") -> int:
    """Inverse of :func:`sh_coeff_count`."""
    degree = int(round(math.sqrt(count))) - 1
    if degree < 0 or (degree + 1) ** 2 != count or degree > 3:
        raise ValueError(f"{what}: {count} coefficients per channel is not (d+1)^2 for d in 0..3")
    return degree


def rgb_to_sh_dc(rgb: np.ndarray) -> np.ndarray:
    """SH DC coefficient giving colour ``rgb`` (the 3DGS convention c = 0.5 + C0*f_dc)."""
    return (np.asarray(rgb, dtype=np.float32) - 0.5) / SH_C0


def black_sh(n: int, k: int) -> np.ndarray:
    """[n, k, 3] SH coefficients of colour 0 (max(0.5 + SH, 0) = 0): untrained indirect light is black."""
    sh = np.zeros((n, k, 3), np.float32)
    sh[:, 0, :] = rgb_to_sh_dc(np.zeros(3))
    return sh
