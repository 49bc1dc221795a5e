"""What the benchmarks share: the evidence scenes and methods, one training run's settings and
options, the reference a run is scored against, and writing results (one markdown table and
one JSON file per bench run, in ``bench/results/``).

The benches use the package's public API (``mi_claygs.train``, ``mi_claygs.metrics``, ...);
this module holds only what is bench-specific. Import it from a bench as ``import common``
(the bench folder is the script's own).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"

#: (name, mesh, material, environment) of the evidence scenes. The last one has reflections
#: that mislead (a detailed courtyard in a mirror); it needs Blender's CC0 maps (see
#: mi_claygs.synth.assets) and is skipped, with the command to get them, when they are absent.
SCENES = (("gold-knot", "knot", "gold", "studio"), ("chrome-dimpled", "dimpled", "chrome", "studio"),
          ("ceramic-torus", "torus", "dark-ceramic", "studio"),
          ("chrome-dimpled-courtyard", "dimpled", "chrome", "courtyard"))

#: Test views of every generated scene (beside ``--views`` training views).
TEST_VIEWS = 6

#: The compared methods: (run folder, overrides of the common settings). ``clay-guided`` is
#: the product's defaults (forward-shaded clay with a reflectance per surfel, the start carved
#: with the clay); the RGS baseline reads no clay at all (no clay phase, the hull uncarved);
#: the others change one thing of the clay guidance.
METHODS = {"clay-guided": ("clay-guided", {}),
           "RGS baseline": ("RGS", {"lambda_clay": 0.0, "init_carve": 0.0}),
           "RGS baseline, carved start": ("RGS-carved", {"lambda_clay": 0.0}),
           "clay-guided, hull start": ("hull-start", {"init_carve": 0.0}),
           "clay-guided (clay colour)": ("colour", {"clay_branch": "colour"}),
           "clay-guided (shaded clay)": ("shaded", {"clay_shading": "deferred"}),
           "clay-guided (shaded clay, environment light)": (
               "shaded-env", {"clay_shading": "deferred", "clay_light": "environment"}),
           "clay-guided (shaded clay, shadows)": (
               "shaded-shadows", {"clay_shading": "deferred", "clay_shadows": True}),
           "clay-guided (forward-shaded clay)": ("shaded-forward", {"clay_albedo": "constant"}),
           "clay-guided (forward-shaded clay, transfer)": (
               "shaded-transfer", {"clay_albedo": "constant", "clay_transfer": True})}

#: The paper's ablation rows: (label, detach, N_smooth).
ABLATION = (("none", "none", True), ("p", "p", True), ("p,t,s w/o N_smooth", "pts", False),
            ("p,t,s", "pts", True), ("p,t,s,N", "ptsn", True))


def build_scene(name: str, mesh: str, material: str, env: str, *, res: int, views: int,
                spp: int) -> Path:
    from mi_claygs.synth.materials import resolve_material
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    # Noise-free clay (16x the colour samples), as an image-to-clay model's outputs are. The
    # folder name holds everything that defines the data, so a cached build is never stale.
    out = RESULTS / "data" / f"{name}-{res}px-{views}v-{spp}spp"
    if (out / "scene.json").is_file():
        return out
    cfg = replace(default_scene_config(), mesh=mesh, material=resolve_material(material),
                  material_name=material, views=views, test_views=TEST_VIEWS, width=res, height=res,
                  spp=spp, clay_spp=16 * spp, seed=7, env=env)
    return render_dataset(cfg, out, progress=True)


def build_named_scene(parser: argparse.ArgumentParser, name: str, *, res: int, views: int,
                      spp: int) -> Path:
    """:func:`build_scene` for a scene named on a command line; a missing asset (the
    courtyard needs Blender's maps) is a parser error that says how to get it."""
    spec = next(s for s in SCENES if s[0] == name)
    try:
        return build_scene(*spec, res=res, views=views, spp=spp)
    except FileNotFoundError as e:
        parser.error(f"--scene {name}: {e}")


def run_config(out: Path | None, *, iters: int, clay_iters: int, surfels: int, **overrides):
    """The configuration of one run: the fast preset at full resolution with these settings."""
    from mi_claygs.train import apply_overrides, preset

    c = preset("fast")
    c.data.res = 1
    c.model.surfels = surfels
    c.schedule.iters, c.schedule.clay_iters = iters, clay_iters
    c.densify = replace(c.densify, densify_from=iters // 10, densify_until=int(iters * 0.8),
                        densify_every=max(iters // 10, 1), max_surfels=4 * surfels)
    if out is not None:
        c.run.out = str(out)
    c.run.checkpoint_every = 0
    return apply_overrides(c, overrides, source="bench")


def make_trainer(dataset_path: Path, out: Path | None, **settings):
    """The trainer of one run (:func:`run_config`; ``out``: the run's folder, ``None`` for a
    trainer that is only looked at)."""
    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.train import Trainer

    c = run_config(out, **settings)
    ds = load_dataset(dataset_path)
    if c.needs_clay:
        ds = attach_clay(ds, "rendered")
    return Trainer(c, ds, progress=False)


def run(dataset_path: Path, out: Path, **settings) -> dict:
    from mi_claygs.train import write_outputs

    t0 = time.perf_counter()
    trainer = make_trainer(dataset_path, out, **settings)
    trainer.train()
    metrics = write_outputs(trainer, out, wall_seconds=time.perf_counter() - t0)
    return {k: metrics.get(k) for k in ("chamfer", "normal_mae_deg", "psnr", "ssim", "surfels",
                                         "wall_seconds")}


class Reference:
    """What every row of one scene is scored against, loaded once: the dataset, the true mesh,
    the visual hull (what ``--init hull`` starts from) and dense point samples of both surfaces.

    Each surface is represented by ``samples`` points for the distances of
    :meth:`surfel_distances` (on these scenes about 0.0025 radii apart).
    """

    def __init__(self, dataset_path: Path, *, samples: int = 2_000_000):
        import trimesh

        from mi_claygs.data.loaders import load_dataset
        from mi_claygs.train import hull_mesh

        self.path = dataset_path
        self.dataset = load_dataset(dataset_path)
        self._surfaces(trimesh.load(dataset_path / "mesh_gt.ply", force="mesh"), hull_mesh(self.dataset),
                       float(self.dataset.bounding_sphere()[1]), samples)

    def _surfaces(self, truth, hull, radius: float, samples: int) -> None:
        self.truth, self.hull, self.radius, self.samples = truth, hull, float(radius), samples
        self._trees: dict = {}

    def chamfer(self, mesh) -> float:
        """Chamfer (NeRO protocol) of ``mesh`` on the test views."""
        from mi_claygs.metrics import chamfer_nero

        return chamfer_nero(mesh, self.truth, [v.camera for v in self.dataset.test]).chamfer

    def _tree(self, which: str):
        """(samples, KD-tree, the samples' outward face normals) of the ``"hull"`` or ``"truth"``
        surface, built once."""
        if which not in self._trees:
            import trimesh
            from scipy.spatial import cKDTree

            mesh = getattr(self, which)
            pts, faces = trimesh.sample.sample_surface(mesh, self.samples, seed=0)
            self._trees[which] = (pts, cKDTree(pts), mesh.face_normals[faces])
        return self._trees[which]

    @classmethod
    def from_meshes(cls, truth, hull, radius: float, *, samples: int = 2_000_000) -> "Reference":
        """A reference of two given surfaces (``trimesh.Trimesh``, faces wound outwards) and
        the scene's bounding radius, without a dataset: its distances work, :meth:`chamfer` does not."""
        ref = cls.__new__(cls)
        ref.path = ref.dataset = None
        ref._surfaces(truth, hull, radius, samples)
        return ref

    def signed_offsets(self, points, which: str = "truth"):
        """(signed distance of each of ``points`` from the ``which`` surface (``"truth"`` or
        ``"hull"``) in bounding radii, the outward normal there): the offset along the outward
        normal of the nearest surface sample, negative inside."""
        import numpy as np

        pts, tree, normals = self._tree(which)
        _, i = tree.query(points)
        return np.einsum("ij,ij->i", points - pts[i], normals[i]) / self.radius, normals[i]

    def signed_from_truth(self, points) -> float:
        """Median of :meth:`signed_offsets` (radii; negative: inside)."""
        import numpy as np

        return float(np.median(self.signed_offsets(points)[0]))

    def surfel_distances(self, run_folder: Path) -> dict:
        """Where a run's surfels ended: the median distance of the opaque surfels' centres
        (opacity above 0.5) from the visual hull and from the true surface, in bounding radii.

        A run whose surfels sit nearer the hull than the truth has not moved its geometry off
        its start. ``signed_truth`` says on which side of the truth they sit (negative: inside).
        """
        import numpy as np

        from mi_claygs.surfels import SurfelSet

        s = SurfelSet.load_ply(run_folder / "surfels.ply")
        p = np.asarray(s.centers)[np.asarray(s.opacities).ravel() > 0.5]
        out = {f"from_{w}": float(np.median(self._tree(w)[1].query(p)[0]) / self.radius)
               for w in ("hull", "truth")}
        return {**out, "signed_truth": self.signed_from_truth(p)}

    def hull_from_truth(self) -> float:
        """The visual hull's own surface: the median distance of its samples from the truth,
        in bounding radii (what a run that stays on the hull scores in ``from_truth``)."""
        import numpy as np

        return float(np.median(self._tree("truth")[1].query(self._tree("hull")[0])[0]) / self.radius)

    def hull_signed_from_truth(self) -> float:
        """The visual hull's surface samples' median signed distance from the truth (radii)."""
        return self.signed_from_truth(self._tree("hull")[0])


def truth_depth(mesh_path):
    """``render(sensor) -> (depth, coverage)`` of the true surface ``mesh_path`` (its ray
    distance, exact), as :func:`mi_claygs.train.outputs.fuse_mesh` takes it."""
    import mitsuba as mi
    import numpy as np

    scene = mi.load_dict({"type": "scene", "gt": {"type": "ply", "filename": str(mesh_path)}})
    integrator = mi.load_dict({"type": "aov", "aovs": "t:depth"})

    def render(sensor):
        depth = np.array(mi.render(scene, sensor=sensor, integrator=integrator, spp=1))[..., -1]
        return depth, (depth > 0).astype(np.float32)

    return render


def fused_truth_mesh(trainer, mesh_path):
    """The true surface's own depth (``mesh_path``), rendered from the trainer's training views
    and fused as a run's ``mesh.ply`` is (:func:`mi_claygs.train.outputs.fuse_mesh`), without
    the refinement onto surfels: what the fusion alone leaves."""
    from mi_claygs.train import fuse_mesh

    return fuse_mesh(trainer, render=truth_depth(mesh_path))


def perfect_surfel_mesh(trainer, mesh_path, count: int):
    """The true surface's own depth fused as :func:`fused_truth_mesh`, then refined onto the
    planes of ``count`` surfels sampled on the true mesh (``SurfelSet.on_mesh``: tangent to its
    interpolated normals, opacity 0.99), as a run's mesh is refined onto its own surfels: what the
    whole extraction (fusion, refinement, marching cubes on the run's grid) leaves of a perfect
    surfel model."""
    import trimesh

    from mi_claygs.surfels import SurfelSet
    from mi_claygs.train import fuse_mesh

    mesh = trimesh.load(mesh_path, force="mesh", process=False)
    perfect = SurfelSet.on_mesh(mesh, int(count), seed=0, opacities=0.99)
    return fuse_mesh(trainer, render=truth_depth(mesh_path), refine="surfels", refine_surfels=perfect)


def floor_chamfer(trainer, ref: Reference) -> float:
    """Chamfer (NeRO protocol) of the true surface's own depth fused as a run's mesh is
    (:func:`fused_truth_mesh`): the floor that the mesh extraction leaves, below which no run
    can score."""
    return ref.chamfer(fused_truth_mesh(trainer, ref.path / "mesh_gt.ply"))


def depth_error_figure(dataset_path: Path, runs: dict[str, Path], out: Path, *,
                       view: int = 0, scale: float = 0.2) -> Path:
    """Ground-truth clay | signed depth error of each run on test view ``view``.

    Red: the reconstruction lies in front of the true surface (e.g. a dimple left
    at the visual hull), blue: behind it; full colour at ``scale`` world units.
    """
    import numpy as np

    from mi_claygs.clay.rendered import clay_file
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.imageio import read_image, write_png
    from mi_claygs.data.cameras import NEAR_CLIP

    ds = load_dataset(dataset_path)
    v = ds.test[view]
    gt = v.depth(kind="ray_distance")
    if gt is None:
        raise ValueError(f"{dataset_path}: test view {v.name!r} has no depth map")
    clay_png = clay_file(ds, v)
    panels = [read_image(clay_png, channels=3)[..., :3]] if clay_png.is_file() else []
    for folder in runs.values():
        d = read_image(folder / "renders" / f"test_{view}_depth.exr", channels=1)[..., 0]
        d = v.camera.distance_from_center(d, NEAR_CLIP)
        hit = (gt > 0) & (d > 0)
        e = np.where(hit, np.clip((d - gt) / scale, -1, 1), 0.0)
        rgb = np.stack([1 - np.maximum(e, 0), 1 - np.abs(e), 1 + np.minimum(e, 0)], -1)
        panels.append(np.where(hit[..., None], rgb, 0.0))
    img = np.concatenate(panels, 1)
    img = np.repeat(np.repeat(img, 3, 0), 3, 1)
    return write_png(out, np.clip(img, 0, 1))


#: Where ``--init`` puts the surfels, as the rows of their untrained state say it.
def starts(common: dict, methods: Iterable[str]) -> dict[str, dict]:
    """The distinct starts of ``methods`` under the ``common`` settings (``Config.start``, with
    the carving depth): label -> the overrides that give it. With no methods, the common start."""
    out: dict[str, dict] = {}
    for method in list(methods) or ["clay-guided"]:
        extra = METHODS[method][1]
        c = run_config(None, **{**common, **extra})
        label = c.start + (f" ({c.carve:g})" if c.carve else "")
        out.setdefault(label, {k: v for k, v in extra.items() if k == "init_carve"})
    return out


def where_cell(r: dict) -> str:
    """The table cell of where a row's surfels (or the hull's surface) sit, in radii."""
    if r.get("from_hull") is None:
        return "—"
    signed = r.get("signed_truth")
    return (f"{r['from_hull']:.4f} / {r['from_truth']:.4f} / "
            f"{'—' if signed is None else f'{signed:+.4f}'}")


def fmt(v, spec: str | None = None) -> str:
    """A table cell: "—" for a missing value, else ``v`` by ``spec`` (default: 4 decimals
    below 1, 2 above)."""
    if v is None:
        return "—"
    return format(v, spec) if spec else (f"{v:.4f}" if abs(v) < 1 else f"{v:.2f}")


#: Configuration fields this bench (and bench_drift) set through options of their own.
OWN_OPTIONS = ("iters", "clay_iters", "surfels", "init", "seed", "res", "variant")


def add_run_options(parser: argparse.ArgumentParser, *, init_help: str = "") -> None:
    """The options that define one training run of these benches (the data's sizes, the
    schedule, the start, ``--set`` and the variant), shared by the benches that train."""
    parser.add_argument("--res", type=int, default=64, help="image size of the generated data")
    parser.add_argument("--views", type=int, default=32, help=f"training views (+ {TEST_VIEWS} test views)")
    parser.add_argument("--spp", type=int, default=32, help="samples per pixel of the data")
    parser.add_argument("--iters", type=int, default=600)
    parser.add_argument("--clay-iters", type=int, default=200)
    parser.add_argument("--surfels", type=int, default=6000, help="initial surfels")
    parser.add_argument("--init", default="hull", choices=("hull", "sphere", "mesh"),
                        help=init_help or "initial surfels: the visual hull (ours), random in the "
                        "bounding sphere (as 3DGS-based codes, Ref-Gaussian's among them, start "
                        "Blender-format scenes) or on the ground-truth mesh (a diagnostic: does the "
                        "training pull a correct surface away from the truth?)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a configuration field for every run (any option of python -m "
                             "mi_claygs.optimize, with underscores), e.g. --set lr_centers=1.6e-3; "
                             "repeatable. A method's own overrides win over it, and the methods "
                             "name only what they change from the defaults: a --set of the clay "
                             "model (clay_branch, clay_shading, clay_albedo) changes what their "
                             "labels say")
    parser.add_argument("--variant", default="llvm_ad_rgb")


def parse_set(parser: argparse.ArgumentParser, items: list[str], *,
              reserved: tuple[str, ...] = OWN_OPTIONS, base: str = "fast") -> dict[str, str]:
    """The ``--set KEY=VALUE`` options, checked against the ``base`` preset before any work
    (``parser.error`` naming the fix otherwise); ``reserved`` fields are refused in favour of
    the bench's own options."""
    settings = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            parser.error(f"--set {item!r}: write KEY=VALUE, e.g. --set lr_centers=1.6e-3")
        if key.strip() in reserved:
            parser.error(f"--set {key.strip()}: the bench has its own option for that; use "
                         f"--{key.strip().replace('_', '-')}")
        settings[key.strip()] = value.strip()
    if settings:
        from mi_claygs.train import apply_overrides, preset

        try:
            apply_overrides(preset(base), settings, source="--set")
        except ValueError as e:
            parser.error(str(e))
    return settings


def settings_line(args: argparse.Namespace, settings: dict[str, str]) -> str:
    """The results table's first line: what every row ran with (the data's sizes, the start, the
    schedule, the seed and each ``--set``), so that a table read later cannot be taken for another
    schedule's."""
    return (f"Runs: {args.res}² images, {args.views} training views (+ {TEST_VIEWS} test), {args.spp} spp; "
            f"{args.surfels} initial surfels ({args.init}); {args.iters} iterations, clay phase "
            f"{args.clay_iters}; seed {args.seed}" + "".join(f"; {k}={v}" for k, v in settings.items())
            + ".")


def split_methods(text: str, names: Iterable[str] = METHODS) -> tuple[list[str], list[str]]:
    """(the methods of ``names`` named in the comma-separated ``text``, the parts that name
    none). Some method names hold a comma themselves: at each part the longest run of parts
    that names a method is taken; a part that starts none is reported alone and reading goes
    on after it."""
    names = set(names)
    pieces = [p.strip() for p in text.split(",")]
    methods, unknown, i = [], [], 0
    while i < len(pieces):
        for j in range(len(pieces), i, -1):
            if ", ".join(pieces[i:j]) in names:
                methods.append(", ".join(pieces[i:j]))
                i = j
                break
        else:
            if pieces[i]:
                unknown.append(pieces[i])
            i += 1
    return methods, unknown


# ----------------------------------------------------------------- results

RESULTS_DIR = RESULTS


def run_folder(parser: argparse.ArgumentParser, flag: str, name: str) -> Path:
    """The folder of a finished run (one holding ``surfels.ply``): ``name`` as given, or relative
    to ``bench/`` (where ``bench_clay_guidance.py`` keeps ``results/runs/``). Anything else is a
    ``parser.error`` that names ``flag``, both places looked in, and what to give instead."""
    for p in (Path(name), Path(__file__).resolve().parent / name):
        if (p / "surfels.ply").is_file():
            return p
    parser.error(f"{flag} {name}: no surfels.ply there (looked in {Path(name).resolve()} and under "
                 f"bench/); give the folder of a finished run, as bench_clay_guidance.py or "
                 f"python -m mi_claygs.optimize writes it")


def write_results(name: str, markdown: str, payload: dict, wall_s: float) -> None:
    """Writes ``results/<name>.md`` and ``.json`` and prints the table."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / f"{name}.md").write_text(markdown)
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(payload, indent=1))
    print()
    print(markdown)
    print(f"wrote {RESULTS_DIR / name}.md and .json ({wall_s:.0f} s)")
