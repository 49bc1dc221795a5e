"""Configuration of the clay-guided optimisation: dataclasses by concern, presets, TOML, CLI.

Every field is documented and settable from the command line as
``--<field-name>`` (underscores become dashes; field names are unique across
sections) and from a TOML file with one table per section. The resolved
configuration is written next to the outputs as ``config.toml``.
"""

from __future__ import annotations

import argparse
import tomllib
import warnings
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

#: ``--detach`` choices -> the surfel parameters the RGB loss may not move during the clay phase
#: (the letters of :class:`mi_claygs.render.traversal.MarchOptions`'s ``detach``).
DETACH_SETS = {"none": frozenset(), "p": frozenset("p"), "pts": frozenset("pts"),
               "ptsn": frozenset("ptsn"), "ptso": frozenset("ptso")}


@dataclass
class DataConfig:
    """What to reconstruct."""

    #: Dataset folder (any format ``mi_claygs.data.load_dataset`` reads); empty: the bundled default scene.
    dataset: str = ""
    #: Integer downscale factor of the images (2 halves the resolution).
    res: int = 1
    #: Clay images: ``rendered``, ``folder:PATH``, ``folder+paste:PATH``, ``none`` or an adapter name.
    clay: str = "rendered"
    #: Views used for training (0: all).
    max_views: int = 0


@dataclass
class ModelConfig:
    """The surfels and the environment."""

    #: Initial number of surfels.
    surfels: int = 20000
    #: Initialisation: ``hull`` (visual hull of the masks), ``sphere`` (inside the bounding sphere),
    #: ``points`` (the dataset's sparse points), or ``mesh`` (the ground-truth mesh: for debugging only).
    init: str = "hull"
    #: Thickness of the shell under the visual hull through which ``hull`` spreads half of the
    #: initial surfels (each moved in along its normal by a uniform random depth; the other
    #: half stay on the hull), as a fraction of the bounding radius; 0: all on the hull. The hull
    #: bounds the object from outside, so the true surface lies under it where it spans a
    #: concavity (the chrome sphere's dimples, up to 0.09 radii): surfels started there can be
    #: kept by their opacities instead of travelling.
    #: Measured there (64², 3x early steps, surfel albedo): 0.12 takes the Chamfer from 0.0152 to
    #: 0.0136 at 2400 iterations, the mesh half-way down the dimples (the RGS baseline's 0.0174
    #: to 0.0166, not carving; 1-2% at 600 under either); the surfels it starts where the hull is
    #: right stay opaque and hidden. Off until the scenes with tight hulls are measured with it.
    init_shell: float = 0.0
    #: Carve the visual hull with the clay images before starting the surfels on it: each hull
    #: surfel moves in along its normal, at most this fraction of the bounding radius, to the
    #: depth at which the clay views that see it agree best on its colour (clay is Lambertian, so
    #: views of the true surface agree; :mod:`mi_claygs.train.carve`), or stays where no depth
    #: agrees clearly better. Used where the start is the hull and clay images are given
    #: (``--clay none`` or another ``--init`` start uncarved; :attr:`Config.carve`). 0: off.
    #: Measured (64², 2400 iterations, the default losses; bench/optimiser.md): 0.12 takes the
    #: chrome sphere from 0.0153 to 0.0120 Chamfer, the torus from 0.0061 to 0.0055, the knot
    #: from 0.0081 to 0.0079 (seed 0); the default command (with the paper's clay colour and
    #: λn 0.05) from 0.0148 to 0.0109, normal MAE 5.80° to 4.92°.
    init_carve: float = 0.12
    #: Initial opacity.
    init_opacity: float = 0.5
    #: Degree of the indirect-light SH (0..3).
    ind_degree: int = 1
    #: Cut-off of each Gaussian, in sigmas.
    kappa: float = 3.0
    #: Learned environment map resolution (height; width is twice that).
    env_height: int = 16
    #: Prefiltered levels of the environment.
    env_levels: int = 6
    #: Initial environment radiance (constant).
    env_init: float = 0.5
    #: Learn the per-surfel clay colour (the paper); off keeps it at 0.8 so that only the
    #: geometry can explain the clay images' shading.
    learn_clay: bool = True


@dataclass
class RenderConfig:
    """How the two branches are rendered during training."""

    #: Indirect light of the reflective branch: ``sh``, ``traced`` or ``off``.
    indirect: str = "sh"
    #: Visibility of the environment: ``surfels``, ``mesh`` or ``off``.
    visibility: str = "surfels"
    #: Hit budget per ray. A ray that runs out keeps its remaining transmittance: the surfels
    #: look transparent there, and the gradients (which see only the hits within the budget) grow
    #: them further. 32 on the chrome dimpled sphere (a run with lambda_mask = 1): alpha 0.68
    #: inside the mask after 600 iterations, 1.00 when the same surfels are rendered with 128.
    max_hits: int = 128
    #: Samples per pixel per training render.
    spp: int = 1
    #: Background behind masked training views in the losses: ``random`` (a new uniform colour each
    #: iteration, composited behind both the render and the target), ``black`` or ``white``. Over a
    #: fixed black background, transparency is a free way to darken a pixel; a random one makes
    #: every see-through pixel cost (on the chrome sphere the two measured equal within noise).
    background: str = "random"


@dataclass
class LossConfig:
    """Loss weights (the paper's values, except the clay model and the normal consistency: the
    evidence's setting, bench/optimiser.md)."""

    #: Weight of the clay loss during the clay phase (0 with ``init_carve = 0`` gives the RGS
    #: baseline; 0 alone starts it from the hull carved with the clay).
    lambda_clay: float = 1.0
    #: SSIM weight in the RGB loss (1 - l) L1 + l (1 - SSIM).
    dssim_rgb: float = 0.2
    #: SSIM weight in the clay loss.
    dssim_clay: float = 0.8
    #: What predicts the clay image: ``colour`` (the paper: each surfel's learned clay
    #: colour, composited) or ``shaded`` (Lambertian white under the learned environment's
    #: irradiance at the surfel normals, so clay shading constrains the normals; the surfels'
    #: clay colours are then not learned, unless ``clay_albedo="surfels"``). The evidence's
    #: setting (bench/optimiser.md): ``shaded``, forward, surfel albedo; ``colour`` is the paper's.
    clay_branch: str = "shaded"
    #: The light of the shaded clay: ``sh`` (its own learned degree-2 SH irradiance: a
    #: translation model's clay is not lit by the scene's environment) or ``environment``
    #: (the learned environment, shared with the reflective branch: exact for clay
    #: rendered under the same light, and the clay loss then also trains the environment).
    clay_light: str = "sh"
    #: Shade the shaded clay with shadows and one bounce of clay light, traced through the
    #: surfels (one ray per sample; the claygs integrator's ``clay_shadows``): path-traced clay
    #: images of non-convex objects hold both, and unshadowed clay explains them with bent normals.
    clay_shadows: bool = False
    #: Where the shaded clay is shaded: ``deferred`` (once per pixel, at the blended normal) or
    #: ``forward`` (at each surfel's normal, then blended, as a clay image's pixel that straddles
    #: two surfaces holds the blend of their shadings; the claygs integrator's ``clay_shading``).
    #: Used by the shaded clay only.
    clay_shading: str = "forward"
    #: The reflectance of the forward-shaded clay: ``constant`` (the clay's, 0.8, at every surfel)
    #: or ``surfels`` (each surfel's own, the mean of its clay colour, learned from 0.8 in the clay
    #: phase; the claygs integrator's ``clay_albedo``). A clay image's self-shadowing and
    #: inter-reflection are view-independent, like a surfel's reflectance: the surfels can darken
    #: there instead of bending their normals. ``lambda_clay_albedo`` keeps the reflectance near 0.8.
    #: Used by the forward-shaded clay only (:attr:`Config.surfel_clay_albedo`).
    clay_albedo: str = "surfels"
    #: Weight of the prior |rho - 0.8| on the clay render's blended reflectance (mean over the
    #: pixels, alpha-weighted) with ``clay_albedo="surfels"``. The clay L1 term's gradient on a
    #: reflectance is 0.2 x the irradiance (about 0.1), SSIM's on top of it. Measured (knot, torus;
    #: 64², 2400 iterations): 0.2 gave Chamfer 0.0086 / 0.0092 against 0.0090 / 0.0102 at 0.05, at
    #: the same or lower normal MAE (10.63° / 4.85° against 10.62° / 4.99°). At λn 0.5 with
    #: skipped depth edges, 0.8 was worse than 0.2 on the knot and the torus (0.0086 / 0.0062
    #: against 0.0082 / 0.0060) and better only on the chrome sphere (0.0151 against 0.0153).
    lambda_clay_albedo: float = 0.2
    #: Shadow the forward-shaded clay and add one bounce of clay light from a per-surfel
    #: radiance transfer (the claygs integrator's ``clay_transfer``): noise-free, unlike
    #: ``clay_shadows``, and refreshed every ``clay_transfer_every`` iterations and whenever
    #: densification changes the surfels.
    clay_transfer: bool = False
    #: Iterations between refreshes of the clay transfer.
    clay_transfer_every: int = 100
    #: Rays per surfel side of the clay transfer.
    clay_transfer_rays: int = 32
    #: Origin offset of the clay transfer's rays along each surfel's normal, in world units
    #: (0: the integrator's default, 3% of the surfels' bounding radius).
    clay_transfer_offset: float = 0.0
    #: Weight of the 2DGS normal-consistency loss.
    #: 2DGS uses 0.05; 0.5 with ``normal_edges="skip"`` is the evidence's setting
    #: (bench/optimiser.md: at 0.5 keeping every depth edge collapses the gold knot).
    lambda_normal: float = 0.5
    #: Iteration from which the normal-consistency loss is on.
    normal_from: int = 0
    #: Depth normals taken across a depth edge (a strand in front of another, a fold's rim):
    #: ``keep`` them in the normal consistency (2DGS), or ``skip`` them
    #: (:func:`~mi_claygs.train.losses.depth_edge_weight`).
    normal_edges: str = "skip"
    #: The depth whose normals the normal consistency pulls towards: ``expected`` (the
    #: alpha-blended depth; 2DGS's default), or ``median`` (where the transmittance falls
    #: through 0.5: 2DGS's ``depth_ratio 1``, its choice for bounded objects such as DTU's).
    normal_depth: str = "expected"
    #: The depth normals' stencil reaches in pixels, comma-separated: the normal consistency is
    #: the mean of its value with the depth normals taken k pixels apart for each k (2DGS: ``1``).
    #: Wider stencils compare the rendered normals with the depth's slope at a coarser scale, so
    #: their gradient moves depth several pixels away at once (e.g. ``1,2,4``). Measured (64²,
    #: 2400 iterations, λn 0.5, skip; RGS baseline): ``1,2,4`` collapses the gold knot (Chamfer
    #: 0.0311, normal MAE 26.4°, against 0.0122 / 10.6° with ``1``; its tube is a few pixels
    #: wide) and costs the torus 10% (0.0076 against 0.0069), so the default stays ``1``.
    normal_scales: str = "1"
    #: What the normal consistency may not move: ``none`` (2DGS: the rendered normals turn
    #: towards the depth normals and the depth bends towards the rendered normals), or
    #: ``rendered`` (the rendered normals are detached in this term, so they follow the image
    #: losses only and the depth follows them). On the chrome dimpled sphere (2400 iterations,
    #: lambda_normal 0.5, skip) ``rendered`` lowers the share of pixels more than 15 degrees off
    #: but raises the median error, and carves no dimple (bench/optimiser.md).
    normal_detach: str = "none"
    #: Weight of the 2DGS depth-distortion loss (on the render that moves the geometry: the clay
    #: branch's in the clay phase, the reflective branch's after it and without clay).
    lambda_dist: float = 0.0
    #: Iteration from which the distortion loss is on.
    dist_from: int = 0
    #: Weight of the mask loss |alpha - mask| (when masks exist).
    lambda_mask: float = 0.1

    def normal_scales_list(self) -> tuple[int, ...]:
        """``normal_scales`` as distinct stencil reaches, ascending."""
        try:
            ks = tuple(sorted({int(x) for x in self.normal_scales.split(",")}))
        except ValueError:
            ks = ()
        if not ks or ks[0] < 1 or ks[-1] > 16:
            raise ValueError(f"config: normal_scales={self.normal_scales!r}; give comma-separated "
                             f"stencil reaches in pixels from 1 to 16, e.g. 1 (2DGS) or 1,2,4 "
                             f"(--normal-scales)")
        return ks


@dataclass
class ScheduleConfig:
    """Iterations and the clay phase."""

    #: Total iterations.
    iters: int = 3000
    #: Training views per iteration (drawn without repetition): their losses are averaged into
    #: one gradient and one Adam step. Less gradient noise per step, at that many renders per
    #: iteration.
    batch_views: int = 1
    #: T_clay: iterations of the clay phase (the paper: 10k of 50k).
    clay_iters: int = 600
    #: Geometry the RGB loss may not move during the clay phase: ``none``, ``p``, ``pts``, ``ptsn``
    #: (the paper's four), or ``ptso``: p, t, s and the opacities, so that only the clay, mask and
    #: normal terms shape the surface then (the RGB loss still trains the shading normals).
    detach: str = "pts"
    #: Blend the split-sum normal as N_smooth = (1 - t/T) sg(N) + (t/T) N during the clay phase.
    smooth_normal: bool = True


@dataclass
class OptimConfig:
    """Adam learning rates per parameter group (positions scale with the scene radius)."""

    #: Initial position learning rate, in scene radii (`center_reach` sums the steps). Measured
    #: (64², 2400 iterations, λn 0.5, skipped edges): 3x with ``lr_centers_final=0.1`` did not
    #: carve the chrome sphere's dimples and drifted every surface about 3x further inward under
    #: both methods (torus: opaque surfels 0.017 radii inside the truth, against 0.006). 3x with
    #: the default's last step (``lr_centers_final=0.003333``), chrome sphere: baseline 0.0174,
    #: surfel albedo 0.0152 (1x: 0.0170, 0.0153), the surfels twice as deep, the dimples not carved;
    #: surfel albedo on the knot 0.0090 and the torus 0.0077 (1x: 0.0081, 0.0061), sunk 0.007 and
    #: 0.013 radii inside the truth: the larger reach goes into inward drift, so 1x stays.
    lr_centers: float = 1.6e-4
    #: Final position learning rate, as a fraction of the initial one (exponential decay).
    lr_centers_final: float = 0.01
    lr_quaternions: float = 1e-3
    lr_log_scales: float = 5e-3
    lr_opacity: float = 0.05
    lr_albedo: float = 5e-3
    lr_metallic: float = 5e-3
    lr_roughness: float = 5e-3
    lr_clay: float = 5e-3
    lr_ind: float = 2.5e-3
    lr_env: float = 1e-2

    def center_lr(self, it: int, iters: int) -> float:
        """The position learning rate at iteration ``it`` of ``iters``, in scene radii:
        ``lr_centers``, decaying exponentially to ``lr_centers * lr_centers_final`` at the end."""
        return self.lr_centers * self.lr_centers_final ** min(it / max(iters, 1), 1.0)

    def center_reach(self, iters: int) -> float:
        """How far, in scene radii, a surfel centre can travel over ``iters`` iterations.

        The sum of the position learning rates: an Adam step is about the learning rate long
        when the gradient keeps its sign, and shorter when it does not. A surface farther than
        this from its start (a concavity below the visual hull, an init far from the object)
        cannot be reached, however good the gradient; give more iterations, a larger
        ``lr_centers`` or a slower decay (``lr_centers_final`` nearer 1); ``python -m
        mi_claygs.optimize`` prints it before the first iteration. The defaults reach
        0.034 radii in the default preset's 1000 iterations, 0.083 in 2400, 1.72 in the paper's 50k.
        """
        return sum(self.center_lr(it, iters) for it in range(max(iters, 0)))


@dataclass
class DensifyConfig:
    """Densification and pruning (the 3DGS/2DGS strategy)."""

    #: Densify between these iterations, every ``densify_every``.
    densify_from: int = 200
    densify_until: int = 2000
    densify_every: int = 100
    #: Densify a surfel whose screen-space centre gradient |dL/dx_ndc|, averaged over the views
    #: that saw it since the last densification, reaches this. NDC units as in 3DGS/2DGS
    #: (x, y in [-1, 1] across the image; their default is 2e-4), so the value does not
    #: depend on the training resolution.
    grad_threshold: float = 2e-4
    #: Surfels larger than this fraction of the scene radius are split, smaller ones cloned.
    split_size: float = 0.01
    #: Split surfels too large for the curvature under them: those whose rim at 2 sigma stands
    #: off the local surface (curvature from the neighbours' normals, ``train.flatness``) by
    #: more than this fraction of the scene radius, 2 c s^2 > flat_tolerance (0: off). Fills the
    #: room under ``max_surfels`` that the gradient rule leaves, largest stand-off first.
    flat_tolerance: float = 0.0
    #: Prune surfels with opacity below this.
    min_opacity: float = 0.005
    #: Prune surfels larger than this fraction of the scene radius.
    max_size: float = 0.1
    #: Reset opacities every this many iterations (0: never).
    opacity_reset_every: int = 1000
    #: Never grow beyond this many surfels.
    max_surfels: int = 200000
    #: Give a cloned surfel and its copy the opacity 1 - sqrt(1 - a), so that the pair composites
    #: to the original a (Rota Bulo et al. 2024); off: both keep a (3DGS). Splits keep a.
    revised_opacity: bool = True


@dataclass
class RunConfig:
    """Where and how the run happens."""

    #: Output folder.
    out: str = "out/default"
    #: Mitsuba variant (``llvm_ad_rgb`` or ``cuda_ad_rgb``).
    variant: str = "llvm_ad_rgb"
    #: Random seed (view order, initialisation).
    seed: int = 0
    #: Write a checkpoint every this many iterations (0: only at the end and on Ctrl-C).
    checkpoint_every: int = 500
    #: Log losses every this many iterations.
    log_every: int = 10
    #: Extract a mesh for ``visibility = "mesh"`` every this many iterations.
    mesh_every: int = 500
    #: Resolution of the TSDF grid for the output mesh (voxels along the longest side).
    mesh_resolution: int = 192
    #: Depth fused into the output mesh: ``median`` (2DGS's median depth, its choice for
    #: bounded objects) or ``mean`` (the alpha-normalised expected depth).
    mesh_depth: str = "median"
    #: Render the depth for the output mesh at this multiple of the training resolution
    #: (surfels are continuous, so finer depth is free detail); 0: automatic,
    #: round(1.5 * mesh_resolution / image side), between 1 and 4.
    mesh_supersample: int = 0


@dataclass
class Config:
    """The whole configuration."""

    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def validate(self) -> "Config":
        """Checks values and combinations; raises ``ValueError`` naming the field and the fix."""
        choices = {
            ("model", "init"): ("hull", "sphere", "points", "mesh"),
            ("render", "indirect"): ("sh", "traced", "off"),
            ("render", "visibility"): ("surfels", "mesh", "off"),
            ("render", "background"): ("random", "black", "white"),
            ("loss", "clay_branch"): ("colour", "shaded"),
            ("loss", "clay_light"): ("sh", "environment"),
            ("loss", "clay_shading"): ("deferred", "forward"),
            ("loss", "clay_albedo"): ("constant", "surfels"),
            ("loss", "normal_edges"): ("keep", "skip"),
            ("loss", "normal_depth"): ("expected", "median"),
            ("loss", "normal_detach"): ("none", "rendered"),
            ("schedule", "detach"): tuple(DETACH_SETS),
            ("run", "variant"): ("llvm_ad_rgb", "cuda_ad_rgb"),
            ("run", "mesh_depth"): ("median", "mean"),
        }
        for (section, name), allowed in choices.items():
            value = getattr(getattr(self, section), name)
            if value not in allowed:
                raise ValueError(f"config: {name}={value!r} is not one of {', '.join(allowed)} "
                                 f"(--{name.replace('_', '-')})")
        positive = [("data", "res"), ("model", "surfels"), ("schedule", "iters"),
                ("schedule", "batch_views"), ("render", "spp"),
                    ("render", "max_hits"), ("model", "env_height"), ("run", "mesh_resolution")]
        for section, name in positive:
            if getattr(getattr(self, section), name) < 1:
                raise ValueError(f"config: {name} must be >= 1 (--{name.replace('_', '-')})")
        if not 0 <= self.schedule.clay_iters <= self.schedule.iters:
            raise ValueError(f"config: clay_iters={self.schedule.clay_iters} must lie in [0, iters="
                             f"{self.schedule.iters}] (--clay-iters)")
        for section in (self.loss, self.optim):
            for f in fields(section):
                v = getattr(section, f.name)
                if isinstance(v, float) and not v >= 0:
                    raise ValueError(f"config: {f.name}={v} must be >= 0 (--{f.name.replace('_', '-')})")
        if not self.densify.flat_tolerance >= 0:
            raise ValueError(f"config: flat_tolerance={self.densify.flat_tolerance} must be >= 0 "
                             f"(0: off) (--flat-tolerance)")
        if not 0 <= self.run.mesh_supersample <= 8:
            raise ValueError(f"config: mesh_supersample={self.run.mesh_supersample} must be 0 "
                             f"(automatic) or 1..8 (--mesh-supersample)")
        if self.model.ind_degree not in (0, 1, 2, 3):
            raise ValueError(f"config: ind_degree={self.model.ind_degree} must be 0..3 (--ind-degree)")
        check_init_shell(self.model.init_shell, self.model.init)
        self._check_carve()
        if not 0 < self.model.init_opacity < 1:
            raise ValueError(f"config: init_opacity={self.model.init_opacity} must lie in (0, 1)")
        if self.loss.clay_shadows and self.loss.clay_branch != "shaded":
            raise ValueError("config: clay_shadows shadows the shaded clay; add --clay-branch shaded "
                             "(the clay colour learns its shadows) or drop --clay-shadows")
        if self.loss.clay_transfer and (self.loss.clay_branch, self.loss.clay_shading) != ("shaded", "forward"):
            raise ValueError("config: clay_transfer shadows the forward-shaded clay; drop --clay-branch colour "
                             "and --clay-shading deferred (the defaults are shaded, forward) or drop "
                             "--clay-transfer")
        if self.surfel_clay_albedo and self.loss.clay_shadows:
            raise ValueError("config: clay_albedo='surfels' (the default) and clay_shadows do not combine; "
                             "add --clay-albedo constant or drop --clay-shadows (--clay-transfer shadows "
                             "the forward-shaded clay)")
        if self.loss.clay_transfer and self.loss.clay_shadows:
            raise ValueError("config: clay_transfer and clay_shadows both shadow the clay; drop one of "
                             "--clay-transfer and --clay-shadows")
        for name in ("clay_transfer_every", "clay_transfer_rays"):
            if getattr(self.loss, name) < 1:
                raise ValueError(f"config: {name} must be >= 1 (--{name.replace('_', '-')})")
        self.loss.normal_scales_list()   # raises on a malformed list
        if self.loss.lambda_normal == 0:   # the choices of how the normal consistency is taken, without it
            for name in ("normal_edges", "normal_depth", "normal_detach", "normal_scales"):
                if getattr(self.loss, name) != getattr(LossConfig, name):   # the field's default
                    raise ValueError(f"config: {name}={getattr(self.loss, name)!r} chooses how the normal "
                                     f"consistency is taken, and lambda_normal=0 turns it off; give "
                                     f"--lambda-normal > 0 or drop --{name.replace('_', '-')}")
        return self

    def _check_carve(self) -> None:
        """``init_carve`` in range; set away from its default where it cannot act, an error."""
        m = self.model
        check_init_carve(m.init_carve, "hull")
        if m.init_carve != ModelConfig.init_carve and m.init_carve > 0 and not self.carve:
            why = (f"the start is --init {m.init}, not the hull" if m.init != "hull"
                   else "--clay is none: there are no clay images to carve with")
            raise ValueError(f"config: init_carve={m.init_carve} carves the visual hull with the clay "
                             f"images, but {why}; drop --init-carve or use --init hull with a clay source")

    @property
    def carve(self) -> float:
        """The carving depth the start uses (``init_carve`` where the start is the hull and clay
        images are given, else 0)."""
        m = self.model
        return m.init_carve if m.init == "hull" and self.data.clay != "none" else 0.0

    @property
    def start(self) -> str:
        """Where the surfels start, in words: ``"on the visual hull carved by the clay"``, ``"on
        the visual hull"``, ``"in the bounding sphere"``, ... (the start line's, the bench's)."""
        label = START_LABELS.get(self.model.init, self.model.init)
        return label + " carved by the clay" if self.carve else label

    @property
    def surfel_clay_albedo(self) -> bool:
        """Whether each surfel has its own clay reflectance (``clay_albedo="surfels"`` with the
        forward-shaded clay; the other clay branches ignore ``clay_albedo``)."""
        return (self.loss.clay_branch, self.loss.clay_shading, self.loss.clay_albedo) == (
            "shaded", "forward", "surfels")

    @property
    def clay_enabled(self) -> bool:
        """Whether the clay branch is trained at all."""
        return self.data.clay != "none" and self.loss.lambda_clay > 0 and self.schedule.clay_iters > 0

    @property
    def needs_clay(self) -> bool:
        """Whether the run reads clay images: to train the clay branch, or to carve its start
        (``init_carve``, also without the clay branch, e.g. an RGS baseline from the same start)."""
        return self.clay_enabled or self.carve > 0


#: Each ``init`` start in words (:attr:`Config.start`).
START_LABELS = {"hull": "on the visual hull", "sphere": "in the bounding sphere",
                "points": "at the dataset's points", "mesh": "on the true surface"}


def _check_hull_fraction(field: str, value: float, init: str, does: str) -> None:
    """A start option that moves surfels under the visual hull by a fraction of the bounding
    radius: in [0, 1), and only with ``--init hull``."""
    flag = "--" + field.replace("_", "-")
    if not 0 <= value < 1:
        raise ValueError(f"{field}={value} must lie in [0, 1) (a fraction of the bounding "
                         f"radius; {flag})")
    if value > 0 and init != "hull":
        raise ValueError(f"{field}={value} {does}, so it needs --init hull (got {init!r}); "
                         f"or drop {flag}")


def check_init_shell(shell: float, init: str) -> None:
    """The one check of ``init_shell`` (the config's and :func:`~mi_claygs.train.init.initial_surfels`'s).

    Raises:
        ValueError: ``shell`` outside [0, 1), or a shell with another start than ``hull``.
    """
    _check_hull_fraction("init_shell", shell, init, "spreads the surfels under the visual hull")


def check_init_carve(carve: float, init: str) -> None:
    """The one check of ``init_carve``'s range and start (the config's and
    :func:`~mi_claygs.train.init.initial_surfels`'s; the config also lets a default carving
    fall away where it cannot act, :attr:`Config.carve`).

    Raises:
        ValueError: ``carve`` outside [0, 1), or carving with another start than ``hull``.
    """
    _check_hull_fraction("init_carve", carve, init, "carves the visual hull")


def _preset_fast() -> Config:
    c = Config()
    c.data.res = 2
    c.model.surfels = 6000
    c.model.env_height = 8
    c.render.max_hits = 128   # 32 ran out on chrome: alpha 0.68 inside the mask, holes (measured)
    c.schedule.iters = 300
    c.schedule.clay_iters = 100
    c.densify = replace(c.densify, densify_from=60, densify_until=240, densify_every=60,
                        opacity_reset_every=0, max_surfels=30000)
    c.run.checkpoint_every = 100
    c.run.mesh_every = 100
    c.run.mesh_resolution = 128
    return c


def _preset_paper() -> Config:
    c = Config()
    c.model.surfels = 100000
    c.model.env_height = 64
    c.render.max_hits = 128
    c.schedule.iters = 50000
    c.schedule.clay_iters = 10000
    c.densify = replace(c.densify, densify_from=500, densify_until=15000, densify_every=100,
                        opacity_reset_every=3000, max_surfels=1000000)
    c.optim.lr_centers_final = 0.01
    c.run.checkpoint_every = 5000
    c.run.mesh_every = 2000
    c.run.mesh_resolution = 512
    return c


def _preset_default() -> Config:
    # Sized so that `python -m mi_claygs.optimize` (dataset build included) stays within
    # 15 minutes on 2 CPU cores: 64 x 64 training renders of the 128 x 128 default scene.
    c = Config()
    c.data.res = 2
    c.model.surfels = 10000
    c.render.max_hits = 128
    c.schedule.iters = 1000
    c.schedule.clay_iters = 350
    c.densify = replace(c.densify, densify_from=100, densify_until=800, densify_every=100,
                        opacity_reset_every=0, max_surfels=40000)
    c.run.mesh_resolution = 160
    return c


#: Named presets: ``fast`` (a few minutes on 2 CPU cores), ``default`` (10-15 minutes),
#: ``paper`` (the paper's 50k iterations, clay for the first 10k).
PRESETS = {"fast": _preset_fast, "default": _preset_default, "paper": _preset_paper}


def preset(name: str) -> Config:
    """A fresh copy of a named preset."""
    if name not in PRESETS:
        raise ValueError(f"config: unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]()


def _sections(config: Config):
    for f in fields(config):
        yield f.name, getattr(config, f.name)


def field_index(config: Config) -> dict[str, tuple[str, Any]]:
    """Field name -> (section name, dataclass field), over all sections."""
    out: dict[str, tuple[str, Any]] = {}
    for sname, section in _sections(config):
        for f in fields(section):
            if f.name in out:
                raise RuntimeError(f"config: field name {f.name!r} is used by two sections")
            out[f.name] = (sname, f)
    return out


def apply_overrides(config: Config, values: dict[str, Any], *, source: str) -> Config:
    """Sets fields by name (flat) or by section (nested dicts, as from TOML)."""
    index = field_index(config)
    for key, value in values.items():
        if isinstance(value, dict):
            section = getattr(config, key, None)
            if section is None or key not in dict(_sections(config)):
                raise ValueError(f"{source}: unknown section [{key}]; sections: "
                                 f"{', '.join(n for n, _ in _sections(config))}")
            apply_overrides(config, {k: v for k, v in value.items()}, source=f"{source} [{key}]")
            continue
        if key not in index:
            raise ValueError(f"{source}: unknown option {key!r}")
        sname, f = index[key]
        section = getattr(config, sname)
        current = getattr(section, key)
        setattr(section, key, _coerce(value, type(current), f"{source}: {key}"))
    return config


def _coerce(value: Any, kind: type, what: str) -> Any:
    if kind is bool:
        if isinstance(value, bool):
            return value
        if str(value).lower() in ("1", "true", "yes", "on"):
            return True
        if str(value).lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{what}: {value!r} is not a boolean")
    try:
        if kind is int and isinstance(value, float) and not value.is_integer():
            raise ValueError
        return kind(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: {value!r} is not a valid {kind.__name__}") from None


#: Format of the configuration files :func:`to_toml` writes. 2: ``grad_threshold`` in NDC units.
#: Files without the number may hold it either way: those resolved before densification moved to
#: NDC units held it per pixel (W/2 times smaller), later ones in NDC units.
CONFIG_FORMAT = 2


def load_toml(path: str | Path, config: Config | None = None) -> Config:
    """Applies a TOML file (one table per section, or flat keys) to ``config``.

    A file of another ``format`` than :data:`CONFIG_FORMAT` is refused. One without the key
    (hand-written, or resolved by an mi_claygs older than the number) that sets
    ``grad_threshold`` gets a warning naming the units, since the oldest resolved files held it
    per pixel."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"config file {str(path)!r} is not valid TOML: {e}") from None
    fmt = data.pop("format", None)
    if fmt is not None and fmt != CONFIG_FORMAT:
        raise ValueError(f"config file {str(path)!r} has format {fmt!r}; this mi_claygs reads "
                         f"format {CONFIG_FORMAT}: remove the key, check the options against "
                         f"`python -m mi_claygs.optimize --help`, and set format = {CONFIG_FORMAT}")
    if fmt is None and any(k == "grad_threshold" or isinstance(v, dict) and "grad_threshold" in v
                           for k, v in data.items()):
        warnings.warn(f"config file {str(path)!r} sets grad_threshold without a format key: it is "
                      f"read in NDC units (3DGS's, default 2e-4). A config.toml resolved by an "
                      f"mi_claygs from before densification moved to NDC units held it per pixel: "
                      f"multiply such a value by half the training image width. Add "
                      f"`format = {CONFIG_FORMAT}` to the file's top to silence this.", stacklevel=2)
    base = preset(data.pop("preset", "default")) if config is None else config
    return apply_overrides(base, data, source=f"config file {str(path)!r}")


def to_toml(config: Config) -> str:
    """The configuration as TOML (one table per section)."""
    lines = ["# mi_claygs resolved configuration", f"format = {CONFIG_FORMAT}"]
    for sname, section in _sections(config):
        lines.append(f"\n[{sname}]")
        for key, value in asdict(section).items():
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds ``--<field-name>`` for every field (defaults None: only given ones override). Each
    help text ends with the field's default and, where the ``default`` preset (the one a plain
    ``python -m mi_claygs.optimize`` runs) sets it otherwise, that preset's value."""
    index = field_index(Config())
    base = preset("default")
    for name, (sname, f) in index.items():
        default = f.default if f.default is not MISSING else None
        used = getattr(getattr(base, sname), name)
        # argparse %-formats help texts: a doc's "3% of" must not read as a format.
        value = (f"default {default!r}" + ("" if used == default else f", the default preset {used!r}")
                 ).replace("%", "%%")
        flag = "--" + name.replace("_", "-")
        doc = _field_doc(sname, name).replace("%", "%%")
        if isinstance(default, bool):
            off = "--no-" + name.replace("_", "-")
            parser.add_argument(flag, dest=name, action="store_true", default=None,
                                help=f"{doc} [{sname}; {value}; {off} turns it off]")
            parser.add_argument(off, dest=name, action="store_false",
                                default=None, help=argparse.SUPPRESS)
        else:
            parser.add_argument(flag, dest=name, type=type(default) if default is not None else str,
                                default=None, metavar=type(default).__name__.upper(),
                                help=f"{doc} [{sname}; {value}]")


def _field_doc(section: str, name: str) -> str:
    """The ``#:`` comment above a field in this module (for --help)."""
    import inspect

    cls = {n: type(s) for n, s in _sections(Config())}[section]
    src = inspect.getsource(cls).splitlines()
    doc: list[str] = []
    for line in src:
        s = line.strip()
        if s.startswith("#:"):
            doc.append(s[2:].strip())
        elif s.startswith(f"{name}:"):
            return " ".join(doc) or name.replace("_", " ")
        elif s and not s.startswith("#"):
            doc = []
    return name.replace("_", " ")
