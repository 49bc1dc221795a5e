"""The configuration of the clay-guided optimisation: a schema of dataclasses by concern.

Every field has a one-line help (its ``metadata["help"]``: the ``--help`` line) and, for an
enumerated option, a ``Literal`` type whose values drive both :meth:`Config.validate` and
argparse's ``choices``. Field names are unique across sections: each is settable as
``--<field-name>`` (:mod:`mi_claygs.train.config_io`), from a TOML file with one table per
section, and from Python. Why each default is what it is, with the measurements behind it:
``docs/configuration.md``. Named presets: :mod:`mi_claygs.train.presets`.
"""

from __future__ import annotations

import functools
import math
import typing
from dataclasses import dataclass, field, fields, make_dataclass
from typing import Any, Literal

from ..parameters import CLAY_REFLECTANCE, LEARNED
from ..render.clay_options import ClayShadingOptions


def opt(default: Any, help: str, *, lo: float | None = None, hi: float | None = None,
        lo_open: bool = False, hi_open: bool = False) -> Any:
    """A configuration field: its default, its one-line help and, for a number, the range it
    must lie in (``lo``/``hi``, open with ``lo_open``/``hi_open``; every number must be finite)."""
    return field(default=default, metadata={"help": help, "range": (lo, hi, lo_open, hi_open)})


def check_range(f: Any, value: Any, flag: str) -> None:
    """Raises ``ValueError`` unless the number ``value`` of field ``f`` is finite and in its range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    lo, hi, lo_open, hi_open = f.metadata.get("range", (None, None, False, False))
    bad = not math.isfinite(value)
    bad = bad or (lo is not None and (value <= lo if lo_open else value < lo))
    bad = bad or (hi is not None and (value >= hi if hi_open else value > hi))
    if bad:
        if lo is not None and hi is not None:
            want = f"lie in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        elif lo is not None:
            want = f"be {'>' if lo_open else '>='} {lo:g}"
        elif hi is not None:
            want = f"be {'<' if hi_open else '<='} {hi:g}"
        else:
            want = "be finite"
        raise ValueError(f"config: {f.name}={value!r} must {want} ({flag})")


def help_of(f: Any) -> str:
    """The one-line help of a configuration field."""
    return f.metadata.get("help", f.name.replace("_", " "))


@functools.lru_cache(maxsize=None)
def _hints(section: type) -> dict[str, Any]:
    """A section's resolved field types (its annotations are strings: ``from __future__``)."""
    return typing.get_type_hints(section)


def choices_of(section: type, name: str) -> tuple[str, ...] | None:
    """The values of an enumerated field (its ``Literal`` type), or ``None``."""
    hint = _hints(section)[name]
    return typing.get_args(hint) if typing.get_origin(hint) is Literal else None


Detach = Literal["none", "p", "pts", "ptsn", "ptso"]
#: ``--detach`` choices -> the surfel parameters the RGB loss may not move during the clay phase
#: (the letters of :class:`mi_claygs.render.traversal.MarchOptions`'s ``detach``).
DETACH_SETS: dict[str, frozenset] = {k: frozenset("" if k == "none" else k) for k in typing.get_args(Detach)}


@dataclass
class DataConfig:
    """What to reconstruct."""

    dataset: str = opt("", "dataset folder (NeRF-synthetic, NeRO, DTU, COLMAP, ours); empty: the bundled default scene")
    res: int = opt(1, "integer downscale factor of the images (2 halves the resolution)", lo=1)
    clay: str = opt("rendered", "clay images: rendered, folder:PATH, folder+paste:PATH, none, or an adapter name")
    max_views: int = opt(0, "views used for training (0: all)", lo=0)
    fine_res: int = opt(0, "coarse to fine: the downscale factor from --fine-from on, finer than --res "
                           "(e.g. --res 2 --fine-res 1; 0: --res throughout)", lo=0)
    fine_from: int = opt(0, "iteration from which the training views are at --fine-res", lo=0)

    def res_at(self, it: int) -> int:
        """The downscale factor of the training views at iteration ``it``."""
        return self.fine_res if self.fine_res and it >= self.fine_from else self.res


@dataclass
class ModelConfig:
    """The surfels and the environment."""

    method: Literal["default", "paper", "rgs"] = opt(
        "default", "the model trained (sets the fields it names; other options override single ones): "
                   "default (ours), paper (the paper's: clay colour, normal consistency 0.05, no "
                   "carving) or rgs (the RGS baseline, no clay); see docs/configuration.md")
    surfels: int = opt(20000, "initial number of surfels", lo=1)
    init: Literal["hull", "sphere", "points", "mesh"] = opt(
        "hull", "where the surfels start: the masks' visual hull, the bounding sphere, the sparse points, "
                "or the true mesh (debugging)")
    init_shell: float = opt(0.0, "spread half of the hull's surfels through a shell this thick under it "
                                 "(bounding radii; 0: off)")
    init_hull_resolution: int = opt(0, "voxels along the side of the visual hull the surfels start on (0: "
                                       "automatic, about one mask pixel a voxel, the floor's grid)", lo=0)
    init_carve: float = opt(0.12, "carve the hull with the clay images, at most this deep (bounding radii; 0: off)")
    init_opacity: float = opt(0.5, "initial opacity, in (0, 1)", lo=0, hi=1, lo_open=True, hi_open=True)
    ind_degree: int = opt(1, "degree of the indirect-light SH (0..3)", lo=0, hi=3)
    kappa: float = opt(3.0, "cut-off of each Gaussian, in sigmas", lo=0.5, lo_open=True)
    env_height: int = opt(16, "height of the learned environment map (its width is twice that)", lo=1)
    env_levels: int = opt(6, "prefiltered levels of the environment", lo=2)
    env_init: float = opt(0.5, "initial environment radiance (constant)", lo=0)
    learn_clay: bool = opt(True, "learn the per-surfel clay colour (the paper); off keeps it at 0.8")


@dataclass
class RenderConfig:
    """How the two branches are rendered during training."""

    indirect: Literal["sh", "traced", "off"] = opt("sh", "indirect light of the reflective branch")
    visibility: Literal["surfels", "mesh", "off"] = opt("surfels", "visibility of the environment along reflected rays")
    max_hits: int = opt(128, "hit budget per ray (too few: surfels look transparent)", lo=1)
    min_transmittance: float = opt(
        1e-3, "a ray stops compositing once its transmittance is below this", lo=0, hi=0.5)
    proxy: Literal["auto", "triangle", "quad"] = opt(
        "auto", "the surfels' ray-tracing proxy (renders equal to rounding; auto: the cheaper one)")
    spp: int = opt(1, "samples per pixel per training render", lo=1)
    background: Literal["random", "black", "white"] = opt(
        "random", "background behind masked training views in the losses")


@dataclass
class LossConfig:
    """Loss weights (the paper's values, except the clay model and the normal consistency: the
    evidence's setting, docs/experiments/optimiser.md)."""

    lambda_clay: float = opt(1.0, "weight of the clay loss in the clay phase (0 with --init-carve 0: the RGS baseline)", lo=0)
    dssim_rgb: float = opt(0.2, "SSIM weight l of the RGB loss (1 - l) L1 + l (1 - SSIM)", lo=0, hi=1)
    dssim_clay: float = opt(0.8, "SSIM weight of the clay loss", lo=0, hi=1)
    clay_branch: Literal["colour", "shaded"] = opt(
        "shaded", "what predicts the clay image: the surfels' clay colour (the paper) or shaded white clay")
    clay_light: Literal["sh", "environment"] = opt(
        "sh", "light of the shaded clay: its own learned SH, or the learned environment")
    clay_shadows: bool = opt(False, "shadow the shaded clay and add one bounce, ray traced per sample")
    clay_shading: Literal["deferred", "forward"] = opt(
        "forward", "shade the clay once per pixel (deferred) or at each surfel's normal (forward)")
    clay_albedo: Literal["constant", "surfels"] = opt(
        "surfels", "reflectance of the forward-shaded clay: 0.8 everywhere, or each surfel's own")
    lambda_clay_albedo: float = opt(0.2, "weight of the prior |rho - 0.8| on the surfels' clay reflectance", lo=0)
    clay_transfer: bool = opt(False, "shadow the forward-shaded clay with a per-surfel radiance transfer")
    clay_transfer_every: int = opt(100, "iterations between refreshes of the clay transfer", lo=1)
    clay_transfer_rays: int = opt(32, "rays per surfel side of the clay transfer", lo=1)
    clay_transfer_offset: float = opt(0.0, "origin offset of the transfer's rays (world units; 0: 3% of the radius)", lo=0)
    lambda_normal: float = opt(0.5, "weight of the 2DGS normal-consistency loss (2DGS: 0.05)", lo=0)
    normal_from: int = opt(0, "iteration from which the normal consistency is on", lo=0)
    normal_edges: Literal["keep", "skip"] = opt("skip", "depth normals across depth edges: keep (2DGS) or skip")
    normal_depth: Literal["expected", "median"] = opt(
        "expected", "the depth whose normals the normal consistency pulls towards")
    normal_scales: str = opt("1", "the depth normals' stencil reaches in pixels, comma-separated (2DGS: 1)")
    normal_detach: Literal["none", "rendered"] = opt(
        "none", "detach the rendered normals in the normal consistency (rendered) or not (none, 2DGS)")
    lambda_dist: float = opt(0.0, "weight of the 2DGS depth-distortion loss", lo=0)
    dist_from: int = opt(0, "iteration from which the distortion loss is on", lo=0)
    lambda_mask: float = opt(0.1, "weight of the mask loss |alpha - mask| (when masks exist)", lo=0)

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

    iters: int = opt(3000, "total iterations", lo=1)
    batch_views: int = opt(1, "training views per iteration, their losses averaged into one step", lo=1)
    clay_iters: int = opt(600, "T_clay: iterations of the clay phase (the paper: 10k of 50k)", lo=0)
    detach: Detach = opt("pts", "geometry the RGB loss may not move in the clay phase (p, t, s, n, o)")
    smooth_normal: bool = opt(True, "blend the split-sum normal N_smooth = (1 - t/T) sg(N) + (t/T) N in the clay phase")


class _PositionSchedule:
    """The position learning rate's schedule (a base of :class:`OptimConfig`)."""

    lr_centers: float
    lr_centers_final: float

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
        mi_claygs.optimize`` prints it before the first iteration. The schema's rates (2DGS's)
        reach 0.034 radii in 1000 iterations, 0.083 in 2400, 1.72 in the paper's 50k; the default
        preset's, a third as large, 0.011 in its 1000.
        """
        return sum(self.center_lr(it, iters) for it in range(max(iters, 0)))


def _optim_fields() -> list[tuple[str, type, Any]]:
    """OptimConfig's fields: one learning rate per learned row of the parameter table
    (:data:`mi_claygs.parameters.SURFEL_PARAMS`), the position decay, the environment's."""
    out: list[tuple[str, type, Any]] = []
    for p in LEARNED:
        unit = ", in scene radii" if p.name == "centers" else ""
        out.append((p.lr_field, float, opt(p.lr, f"Adam learning rate of the surfels' {p.name}{unit}", lo=0)))
        if p.name == "centers":
            out.append(("lr_centers_final", float,
                        opt(0.01, "final position learning rate, a fraction of the first (exponential decay)",
                            lo=0)))
    out.append(("lr_env", float, opt(1e-2, "Adam learning rate of the environment (and the clay light)", lo=0)))
    return out


#: Adam learning rates per parameter group (positions scale with the scene radius): derived from
#: the parameter table, so a parameter added there gets its ``lr_<name>`` field here.
OptimConfig = make_dataclass("OptimConfig", _optim_fields(), bases=(_PositionSchedule,),
                             namespace={"__module__": __name__, "__doc__": "Adam learning rates per "
                                        "parameter group (positions scale with the scene radius)."})


@dataclass
class DensifyConfig:
    """Densification and pruning (the 3DGS/2DGS strategy)."""

    densify_from: int = opt(200, "first iteration that densifies", lo=0)
    densify_until: int = opt(2000, "iteration after which nothing is densified", lo=0)
    densify_every: int = opt(100, "iterations between densifications", lo=1)
    grad_threshold: float = opt(2e-4, "densify surfels whose mean screen-space centre gradient reaches this (NDC units)", lo=0)
    split_size: float = opt(0.01, "split surfels larger than this fraction of the scene radius, clone smaller ones", lo=0)
    flat_tolerance: float = opt(0.0, "also split surfels whose rim stands off the curved surface by this "
                                     "fraction of the radius (0: off)", lo=0)
    min_opacity: float = opt(0.005, "prune surfels with opacity below this", lo=0, hi=1, hi_open=True)
    max_size: float = opt(0.1, "prune surfels larger than this fraction of the scene radius", lo=0, lo_open=True)
    opacity_reset_every: int = opt(1000, "reset opacities every this many iterations (0: never)", lo=0)
    max_surfels: int = opt(200000, "never grow beyond this many surfels", lo=1)
    revised_opacity: bool = opt(True, "give a clone and its copy the opacity 1 - sqrt(1 - a) (Rota Bulo et al. 2024)")


@dataclass
class RunConfig:
    """Where and how the run happens."""

    out: str = opt("out/default", "output folder")
    variant: Literal["llvm_ad_rgb", "cuda_ad_rgb"] = opt("llvm_ad_rgb", "Mitsuba variant")
    seed: int = opt(0, "random seed (view order, initialisation)", lo=0)
    deterministic: bool = opt(False, "train on one thread: the same seed, and a resumed run, give the "
                                     "same bits (slower; see docs/configuration.md)")
    checkpoint_every: int = opt(500, "write a checkpoint every this many iterations (0: at the end and on Ctrl-C)", lo=0)
    log_every: int = opt(10, "log losses every this many iterations", lo=1)
    mesh_every: int = opt(500, "extract a mesh for --visibility mesh every this many iterations", lo=1)
    mesh_resolution: int = opt(192, "voxels along the longest side of the output mesh's TSDF grid", lo=8)
    mesh_depth: Literal["median", "mean"] = opt("median", "depth fused into the output mesh")
    mesh_refine: Literal["surfels", "none"] = opt("surfels", "move the fused mesh onto the surfels' own planes "
                                                            "(surfels) or keep the fused depth's surface (none)")
    mesh_carve: bool = opt(True, "cut the output mesh back to the visual hull of the dataset's masks at "
                                 "their full resolution (nothing outside any silhouette)")
    mesh_smooth: int = opt(0, "Taubin smoothing steps of the fused meshes: the output's, and --visibility "
                              "mesh's (0: none)", lo=0)
    mesh_supersample: int = opt(0, "render the mesh's depth at this multiple of the training resolution "
                                   "(0: automatic)", lo=0, hi=8)
    hull_floor: bool = opt(True, "score the visual hull of the dataset's full-resolution masks, and a "
                                 "smoothed one, beside the run in metrics.json (hull_*; seconds)")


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

    def sections(self) -> list[tuple[str, Any]]:
        """(name, section) pairs in order."""
        return [(f.name, getattr(self, f.name)) for f in fields(self)]

    def validate(self) -> "Config":
        """Checks values and combinations; raises ``ValueError`` naming the field and the fix."""
        for _, section in self.sections():
            for f in fields(section):
                allowed = choices_of(type(section), f.name)
                value = getattr(section, f.name)
                flag = "--" + f.name.replace("_", "-")
                if allowed is not None and value not in allowed:
                    raise ValueError(f"config: {f.name}={value!r} is not one of {', '.join(allowed)} ({flag})")
                check_range(f, value, flag)
        d = self.data
        if d.fine_res and not (d.fine_res <= d.res and d.fine_from < self.schedule.iters):
            raise ValueError(f"config: fine_res={d.fine_res} from fine_from={d.fine_from} never refines the "
                             f"training views (--res {d.res}, {self.schedule.iters} iterations): give "
                             f"--fine-res at most --res and --fine-from below --iters, or --fine-res 0")
        if d.fine_from and not d.fine_res:
            raise ValueError(f"config: fine_from={d.fine_from} does nothing without fine_res; give --fine-res "
                             f"(e.g. 1: full resolution from that iteration) or drop --fine-from")
        if not self.schedule.clay_iters <= self.schedule.iters:
            raise ValueError(f"config: clay_iters={self.schedule.clay_iters} must lie in [0, iters="
                             f"{self.schedule.iters}] (--clay-iters)")
        check_init_shell(self.model.init_shell, self.model.init)
        self._check_carve()
        shaded = self.loss.clay_branch == "shaded"
        try:   # which clay options combine: the plugin's rules, in this command line's words
            self.clay_shading_options().validate(
                _CLAY_FLAGS.__getitem__, prefix="config",
                enable="keep --clay-branch shaded" if shaded else "add --clay-branch shaded")
        except ValueError as e:
            hint = ""
            if "--clay-albedo" in str(e) or "--clay-shading" in str(e):
                hint = " (the defaults: --clay-branch shaded, --clay-shading forward, --clay-albedo surfels)"
            raise ValueError(f"{e}{hint}") from None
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

    def clay_shading_options(self, *, surfel_albedo: bool | None = None) -> ClayShadingOptions:
        """The shaded clay's options as the clay branch's ``claygs`` integrator gets them
        (:func:`mi_claygs.train.build.clay_integrator`) and :meth:`validate` checks them.

        Under the clay colour (``clay_branch="colour"``) the reflectance is 0 and only the
        shadowing options reach the integrator's rules (the others are ignored there).
        ``surfel_albedo`` overrides :attr:`surfel_clay_albedo` (the trainer gives a surfel
        albedo only to a clay branch that trains)."""
        l = self.loss
        if l.clay_branch != "shaded":
            return ClayShadingOptions(shadows=l.clay_shadows, transfer=l.clay_transfer,
                                      transfer_rays=l.clay_transfer_rays)
        albedo = self.surfel_clay_albedo if surfel_albedo is None else surfel_albedo
        return ClayShadingOptions(
            reflectance=CLAY_REFLECTANCE, light=l.clay_light, light_init=self.model.env_init,
            shading=l.clay_shading, albedo="surfels" if albedo else "constant",
            shadows=l.clay_shadows, transfer=l.clay_transfer, transfer_rays=l.clay_transfer_rays,
            transfer_offset=l.clay_transfer_offset if l.clay_transfer_offset > 0 else None)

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


#: The command-line flag of each :class:`~mi_claygs.render.clay_options.ClayShadingOptions`
#: field, for the plugin's messages about which clay options combine.
_CLAY_FLAGS = {"reflectance": "--clay-branch shaded", "light": "--clay-light", "light_init": "--env-init",
               "shading": "--clay-shading", "albedo": "--clay-albedo", "shadows": "--clay-shadows",
               "transfer": "--clay-transfer", "transfer_rays": "--clay-transfer-rays",
               "transfer_offset": "--clay-transfer-offset"}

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
