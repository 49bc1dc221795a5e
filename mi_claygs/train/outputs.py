"""What a finished run writes to its output folder.

``surfels.ply`` (2DGS-compatible), ``env.exr``, ``mesh.ply`` (TSDF fusion of
rendered depth + marching cubes), ``renders/`` (test views: RGB, normal,
clay and a side-by-side with the ground truth), ``curves.png``,
``config.toml`` (written at the start) and ``metrics.json``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..data.cameras import NEAR_CLIP
from ..geometry.fusion import fuse_rendered
from ..imageio import linear_to_srgb, write_exr, write_png
from .views import prepare_views


def plot_curves(history: list[dict[str, float]], path: str | os.PathLike, *,
                keys: tuple[str, ...] = ("rgb", "clay", "mask", "normal"),
                size: tuple[int, int] = (720, 300)) -> Path:
    """Loss terms (log scale) and training PSNR over iterations, as a PNG."""
    import cv2

    w, h = size
    img = np.full((h, 2 * w, 3), 255, np.uint8)
    colours = {"rgb": (200, 60, 40), "clay": (40, 120, 220), "mask": (60, 170, 60),
               "normal": (150, 80, 170), "psnr": (30, 30, 30)}
    its = np.array([r["it"] for r in history]) if history else np.zeros(0)

    def panel(x0: int, series: dict[str, np.ndarray], title: str, log: bool) -> None:
        m = 40
        cv2.rectangle(img, (x0 + m, 20), (x0 + w - 10, h - m), (0, 0, 0), 1)
        cv2.putText(img, title, (x0 + m, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        vals = [v for v in series.values() if v.size]
        if not vals or its.size < 2:
            return
        allv = np.concatenate(vals)
        allv = allv[np.isfinite(allv) & ((allv > 0) if log else True)]
        if not allv.size:
            return
        tr = (lambda v: np.log10(np.maximum(v, 1e-12))) if log else (lambda v: v)
        lo, hi = tr(allv).min(), tr(allv).max()
        hi = hi if hi > lo else lo + 1
        for k, (name, v) in enumerate(series.items()):
            ok = np.isfinite(v)
            if ok.sum() < 2:
                continue
            # Smooth for legibility (running mean over ~1% of the run).
            win = max(1, len(v) // 100)
            filled = np.where(ok, v, np.nan_to_num(v[ok].mean()))
            padded = np.pad(filled, (win // 2, win - 1 - win // 2), mode="edge")
            vs = np.convolve(padded, np.ones(win) / win, mode="valid")
            x = x0 + m + (its - its.min()) / max(its.max() - its.min(), 1) * (w - m - 10)
            y = (h - m) - (tr(vs) - lo) / (hi - lo) * (h - m - 20)
            pts = np.stack([x, y], 1).astype(np.int32)[ok]
            # The canvas is RGB (write_png converts): colours as RGB.
            cv2.polylines(img, [pts], False, colours.get(name, (0, 0, 0)), 1, cv2.LINE_AA)
            cv2.putText(img, name, (x0 + w - 80, 35 + 15 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        colours.get(name, (0, 0, 0)), 1, cv2.LINE_AA)
        for frac, label in ((0, lo), (1, hi)):
            text = f"1e{label:.1f}" if log else f"{label:.1f}"
            cv2.putText(img, text, (x0 + 2, int((h - m) - frac * (h - m - 20)) + 4),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, f"iteration {int(its.min())}..{int(its.max())}", (x0 + m, h - 15),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)

    loss_series = {k: np.array([r.get(k, np.nan) for r in history]) for k in keys
                   if any(k in r for r in history)}
    panel(0, loss_series, "losses (log10)", True)
    panel(w, {"psnr": np.array([r.get("psnr", np.nan) for r in history])}, "training PSNR (dB)", False)
    return write_png(path, img.astype(np.float32) / 255.0)


def _normal_picture(n: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    nn = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-8)
    return np.where(alpha[..., None] > 0.5, 0.5 * (nn + 1), 1.0)


def write_renders(trainer: Any, out: Path) -> int:
    """Renders the test views (or four training views) into ``out/renders``, full resolution.

    The RGB renders and world-space normals use the names :mod:`mi_claygs.evaluate`
    reads; next to them ``test_<i>_normal.png``, ``test_<i>_clay.png``,
    ``test_<i>_alpha.png``, ``test_<i>_depth.exr`` and ``test_<i>_compare.png``
    (ground truth | RGB | normal | clay).
    """
    import mitsuba as mi

    from ..evaluate import normal_render_path, rgb_render_path
    from ..imageio import srgb_to_linear

    ds = trainer.dataset
    views = prepare_views(ds, "test", 1, with_clay=False) if ds.test else trainer.views[:4]
    folder = out / "renders"
    folder.mkdir(parents=True, exist_ok=True)
    bg = np.zeros(3) if ds.background is None else srgb_to_linear(np.asarray(ds.background, np.float64))
    for i, view in enumerate(views):
        r = trainer.render_view(view)
        alpha = np.clip(r["alpha"], 0, 1)[..., None]
        rgb = linear_to_srgb(np.clip(r["rgb"] + (1 - alpha) * bg, 0, 1))
        if ds.test:
            gt = ds.test[i].rgb(linear=False, background=ds.background)
        else:   # a training view's target over the dataset's background, as the render
            gt = np.array(view.target("rgb", mi.TensorXf(bg.reshape(1, 1, 3).astype(np.float32))))
        normal = _normal_picture(r["normal"], r["alpha"])
        clay = linear_to_srgb(np.clip(r["clay"], 0, 1))
        write_png(rgb_render_path(out, i), rgb)
        write_exr(normal_render_path(out, i), r["normal"].astype(np.float32))
        write_exr(folder / f"test_{i}_depth.exr", r["depth"].astype(np.float32))
        write_png(folder / f"test_{i}_normal.png", normal)
        write_png(folder / f"test_{i}_clay.png", clay)
        write_png(folder / f"test_{i}_alpha.png", np.repeat(alpha, 3, -1))
        write_png(folder / f"test_{i}_compare.png", np.concatenate([gt[..., :3], rgb, normal, clay], axis=1))
    return len(views)


def mesh_supersample(trainer: Any, resolution: int) -> int:
    """The multiple of the training resolution at which :func:`fuse_mesh` renders depth."""
    k = trainer.config.run.mesh_supersample
    if k:
        return k
    side = min(min(v.camera.width, v.camera.height) for v in trainer.views)
    return int(np.clip(round(1.5 * resolution / side), 1, 4))


def fuse_mesh(trainer: Any, *, resolution: int | None = None, supersample: int | None = None,
              depth: str | None = None, render: Callable[[Any], tuple[np.ndarray, np.ndarray]] | None = None):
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
            on the same grid, e.g. the true surface's depth.
    """
    import mitsuba as mi

    if render is None:
        aov = {"median": "median_depth", "mean": "depth"}[depth or trainer.config.run.mesh_depth]
        integrator = mi.load_dict({"type": "claygs_clay", "aovs": f"alpha,{aov}",
                                   "max_hits": trainer.config.render.max_hits})

        def render(sensor):
            img = np.array(mi.render(trainer.scene, sensor=sensor, integrator=integrator, spp=1))
            return img[..., 4], img[..., 3]

    res = resolution or trainer.config.run.mesh_resolution
    advice = (f"Rays that run out of hits see the surfels beyond as empty: raise --max-hits (now "
              f"{trainer.config.render.max_hits}); after an opacity reset (--opacity-reset-every) "
              f"train long enough for the opacities to recover; or check --init-opacity.")
    return fuse_rendered(
        [v.camera for v in trainer.views],
        lambda cam: render(cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP)),
        center=trainer.center, radius=trainer.radius, resolution=res,
        supersample=supersample or mesh_supersample(trainer, res),
        masks=[v.mask for v in trainer.views], advice=advice, subject="the surfels render")


def write_outputs(trainer: Any, out: str | os.PathLike, *, wall_seconds: float) -> dict[str, Any]:
    """Writes every result file; returns the metrics (also in ``metrics.json``)."""
    from ..evaluate import evaluate

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trainer.surfels().save_ply(out / "surfels.ply")
    write_exr(out / "env.exr", trainer.environment())
    clay_light = trainer.clay_light()
    if clay_light is not None:   # the shaded clay's own light, when it has one
        write_exr(out / "clay_light.exr", clay_light)
    else:   # a run without one must not leave an earlier (--force'd) run's light beside its results
        (out / "clay_light.exr").unlink(missing_ok=True)
    mesh = fuse_mesh(trainer)
    tmp = out / "mesh.tmp.ply"
    mesh.export(tmp)
    os.replace(tmp, out / "mesh.ply")
    plot_curves(trainer.history, out / "curves.png")
    write_renders(trainer, out)
    result: dict[str, Any] = {"psnr": None, "ssim": None, "normal_mae_deg": None, "chamfer": None}
    if trainer.dataset.test:
        result.update(evaluate(out, trainer.dataset, write=False))
    result.update(iterations=trainer.iteration, surfels=trainer.surfel_count,
                  wall_seconds=round(wall_seconds, 1))
    tmp = out / "metrics.json.tmp"
    tmp.write_text(json.dumps(result, indent=2, default=str))
    os.replace(tmp, out / "metrics.json")
    return result
