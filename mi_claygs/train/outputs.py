"""What a finished run writes to its output folder.

``surfels.ply`` (2DGS-compatible), ``env.exr``, ``mesh.ply`` (TSDF fusion of rendered depth +
marching cubes), ``renders/`` (per test view: RGB, normals, clay, alpha, depth, and a labelled
comparison grid), ``curves.png`` and ``history.csv`` (the training history), ``summary.png`` (the
metrics beside a turntable of the mesh and of the normals), ``config.toml`` (written at the
start) and ``metrics.json`` (with the visual-hull floor, ``hull_*``, unless ``--no-hull-floor``).
Every file is written atomically (a temporary name, then a rename).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..data.cameras import NEAR_CLIP
from ..geometry.clean import taubin_smooth
from ..geometry.fusion import fuse_rendered
from ..imageio import write_exr, write_png
from . import run_folder
from .build import march_properties
from .plots import plot_curves, write_history_csv
from .report import compare_picture, evaluation_views, normal_picture, render_result

__all__ = ["write_outputs", "write_renders", "fuse_mesh", "mesh_supersample", "plot_curves",
           "OUTPUT_STAGES"]

#: The stages of :func:`write_outputs`, in order (its progress bar counts them, and each view).
OUTPUT_STAGES = ("surfels and light", "mesh", "renders", "metrics", "curves", "summary")


def write_renders(trainer: Any, out: Path, *, on_view: Callable[[], None] | None = None) -> int:
    """Renders the test views (or four training views) into ``out/renders``, full resolution.

    The RGB renders and world-space normals use the names :mod:`mi_claygs.evaluate`
    reads; next to them ``test_<i>_normal.png``, ``test_<i>_clay.png``,
    ``test_<i>_alpha.png``, ``test_<i>_depth.exr`` and ``test_<i>_compare.png``
    (the labelled grid of :func:`mi_claygs.train.report.compare_picture`). ``on_view`` is
    called after each view (a progress bar's tick).
    """
    from ..evaluate import normal_render_path, rgb_render_path

    folder = out / "renders"
    folder.mkdir(parents=True, exist_ok=True)
    views = evaluation_views(trainer)
    for i, (view, source) in enumerate(views):
        r = render_result(trainer, view, source)
        write_png(rgb_render_path(out, i), r.rgb)
        write_exr(normal_render_path(out, i), r.normal.astype(np.float32))
        write_exr(folder / f"test_{i}_depth.exr", r.depth.astype(np.float32))
        write_png(folder / f"test_{i}_normal.png", normal_picture(r.normal, r.alpha))
        write_png(folder / f"test_{i}_clay.png", r.clay)
        write_png(folder / f"test_{i}_alpha.png", np.repeat(r.alpha[..., None], 3, -1))
        write_png(folder / f"test_{i}_compare.png", compare_picture(r))
        if on_view is not None:
            on_view()
    return len(views)


def mesh_supersample(trainer: Any, resolution: int) -> int:
    """The multiple of the training resolution at which :func:`fuse_mesh` renders depth."""
    k = trainer.config.run.mesh_supersample
    if k:
        return k
    side = min(min(v.camera.width, v.camera.height) for v in trainer.views)
    return int(np.clip(round(1.5 * resolution / side), 1, 4))


def fuse_mesh(trainer: Any, *, resolution: int | None = None, supersample: int | None = None,
              depth: str | None = None, render: Callable[[Any], tuple[np.ndarray, np.ndarray]] | None = None,
              refine: str | None = None, carve: bool | None = None, smooth: int | None = None,
              refine_surfels: Any = None):
    """TSDF fusion of the surfels' depth seen from the trainer's training views
    (:func:`mi_claygs.geometry.fusion.fuse_rendered`).

    Args:
        trainer: whose surfels, training cameras, scene bounds and run settings are used.
        resolution: voxels along the bounding cube's side (default ``run.mesh_resolution``).
        supersample: render the depth at this multiple of the training resolution
            (default ``run.mesh_supersample``, 0 = automatic, see :func:`mesh_supersample`).
        depth: ``"median"`` or ``"mean"`` (default ``run.mesh_depth``).
        render: instead of the surfels, fuse what ``render(sensor) -> (depth, alpha)`` gives
            (each [H, W]: ray distance from the near plane, 0 where nothing is hit; coverage)
            on the same grid, e.g. the true surface's depth (refined only onto ``refine_surfels``).
        refine: ``"surfels"`` moves the fused surface onto the surfels' own planes
            (:func:`mi_claygs.geometry.surfel_sdf.refine_volume`), ``"none"`` keeps it (default
            ``run.mesh_refine``); only for the surfels' own depth, unless ``refine_surfels``.
        refine_surfels: a :class:`~mi_claygs.surfels.SurfelSet` whose planes refine the fused
            volume instead of the trainer's surfels, whatever depth was fused (with ``refine``
            ``"surfels"``): e.g. surfels sampled on the true surface, for the floor of the
            extraction itself.
        carve: cut the fused volume back to the visual hull of the dataset's masks at their
            full resolution (:func:`mi_claygs.geometry.hull.carve_volume`; default
            ``run.mesh_carve``); like ``refine``, only for the surfels' own depth.
        smooth: Taubin steps of the fused mesh (:func:`mi_claygs.geometry.clean.taubin_smooth`;
            default ``run.mesh_smooth``), whatever depth it was fused from.
    """
    import mitsuba as mi

    from .config import RunConfig, choices_of

    refine = refine or trainer.config.run.mesh_refine
    known = choices_of(RunConfig, "mesh_refine")   # the configuration's own choices
    if refine not in known:
        raise ValueError(f"fuse_mesh(): refine={refine!r} is not one of {', '.join(known)}")
    refine_with = None
    if refine == "surfels" and (render is None or refine_surfels is not None):
        from ..geometry.surfel_sdf import refine_volume

        s = trainer.surfels() if refine_surfels is None else refine_surfels

        def refine_with(volume):
            return refine_volume(volume, s.centers, s.normals, s.scales, s.opacities)[0]

    carve = trainer.config.run.mesh_carve if carve is None else carve
    if render is None and carve:
        from ..geometry.hull import carve_volume, mask_footprint

        dataset, refined = trainer.dataset, refine_with
        footprint = mask_footprint(dataset)

        def refine_with(volume):
            volume = refined(volume) if refined is not None else volume
            return carve_volume(volume, dataset.train, footprint=footprint)[0]

    if render is None:
        aov = {"median": "median_depth", "mean": "depth"}[depth or trainer.config.run.mesh_depth]
        integrator = mi.load_dict({"type": "claygs_clay", "aovs": f"alpha,{aov}",
                                   **march_properties(trainer.config)})

        def render(sensor):
            img = np.array(mi.render(trainer.scene, sensor=sensor, integrator=integrator, spp=1))
            return img[..., 4], img[..., 3]

    res = resolution or trainer.config.run.mesh_resolution
    advice = (f"Rays that run out of hits see the surfels beyond as empty: raise --max-hits (now "
              f"{trainer.config.render.max_hits}); after an opacity reset (--opacity-reset-every) "
              f"train long enough for the opacities to recover; or check --init-opacity.")
    mesh = fuse_rendered(
        [v.camera for v in trainer.views],
        lambda cam: render(cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP)),
        center=trainer.center, radius=trainer.radius, resolution=res,
        supersample=supersample or mesh_supersample(trainer, res),
        masks=[v.mask for v in trainer.views], advice=advice, subject="the surfels render",
        refine=refine_with)
    return taubin_smooth(mesh, trainer.config.run.mesh_smooth if smooth is None else smooth)


def write_outputs(trainer: Any, out: str | os.PathLike, *, wall_seconds: float,
                  progress: bool = False) -> dict[str, Any]:
    """Writes every result file (see the module doc); returns the metrics (also in
    ``metrics.json``). ``progress``: a progress bar over :data:`OUTPUT_STAGES` and the views."""
    from tqdm.auto import tqdm

    from ..evaluate import evaluate
    from .report import summary_picture, turntable

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if run_folder.read(out) is None:   # called from Python, not by optimize: the run starts here
        run_folder.start(out, resume=False)
    n_views = len(trainer.dataset.test) or min(4, len(trainer.views))
    bar = tqdm(total=len(OUTPUT_STAGES) - 1 + n_views, disable=not progress, desc="outputs",
               unit="step", dynamic_ncols=True, leave=False)

    def stage(name: str) -> None:
        bar.set_postfix_str(name, refresh=True)

    try:
        stage(OUTPUT_STAGES[0])
        trainer.pick_proxy(outputs=True)
        trainer.surfels().save_ply(out / "surfels.ply")
        write_exr(out / "env.exr", trainer.environment())
        clay_light = trainer.clay_light()
        if clay_light is not None:   # the shaded clay's own light, when it has one
            write_exr(out / "clay_light.exr", clay_light)
        else:   # a run without one must not leave an earlier (--force'd) run's light beside its results
            (out / "clay_light.exr").unlink(missing_ok=True)
        bar.update(1)
        stage(OUTPUT_STAGES[1])
        mesh = fuse_mesh(trainer)
        tmp = out / "mesh.tmp.ply"
        mesh.export(tmp)
        os.replace(tmp, out / "mesh.ply")
        bar.update(1)
        stage(OUTPUT_STAGES[2])
        write_renders(trainer, out, on_view=lambda: bar.update(1))
        stage(OUTPUT_STAGES[3])
        result: dict[str, Any] = {"psnr": None, "ssim": None, "normal_mae_deg": None, "chamfer": None}
        if trainer.dataset.test:
            result.update(evaluate(out, trainer.dataset, write=False, check_run=False,
                                   hull=trainer.config.run.hull_floor))
        result.update(iterations=trainer.iteration, surfels=trainer.surfel_count,
                      wall_seconds=round(wall_seconds, 1))
        tmp = out / "metrics.json.tmp"
        tmp.write_text(json.dumps(result, indent=2, default=str))
        os.replace(tmp, out / "metrics.json")
        bar.update(1)
        stage(OUTPUT_STAGES[4])
        write_history_csv(trainer.history, out / "history.csv")
        plot_curves(trainer.history, out / "curves.png", final=result)
        bar.update(1)
        stage(OUTPUT_STAGES[5])
        c = trainer.config
        notes = [f"dataset: {Path(c.data.dataset).name if c.data.dataset else 'the bundled default scene'}",
                 f"clay: {c.data.clay if c.clay_enabled else 'none (RGS baseline)'}",
                 f"{c.schedule.iters} iterations, clay for {c.schedule.clay_iters if c.clay_enabled else 0}"]
        picture = summary_picture(result, turntable(trainer, mesh), title=f"mi_claygs: {out.resolve().name}",
                                  notes=notes)
        write_png(out / "summary.png", picture)
        run_folder.finish(out)   # run.json: the outputs are all there, and all this run's
        bar.update(1)
    finally:
        bar.close()
    return result
