"""``mi-claygs-evaluate OUT DATASET`` (also ``python -m mi_claygs.evaluate``): metrics of a
reconstruction. ``mi-claygs-evaluate clay PRED_DIR TRUE_DIR``: a translator's clay images against
exact clay (:mod:`mi_claygs.fidelity`).

Reads an output folder written by the optimiser and the dataset it was trained
on, computes what can be computed, merges the numbers into ``OUT/metrics.json``
and prints a table. The file names below are the contract with the optimiser::

    OUT/mesh.ply                     the reconstructed mesh, dataset frame
    OUT/renders/test_<i>_rgb.png     test view i (index into Dataset.test, from 0):
                                     sRGB PNG composited on Dataset.background
                                     (NeRF-synthetic: white), as the ground truth is
    OUT/renders/test_<i>_normal.exr  world-space normals [H, W, 3] of test view i
                                     (normalised here; zero = no surface)
    OUT/metrics.json                 written / merged by this module

Metrics (``null`` when they cannot be computed):

* ``psnr``, ``ssim`` -- means over test views of the per-view values
  (:func:`mi_claygs.metrics.psnr` / :func:`~mi_claygs.metrics.ssim`), against
  ``View.rgb(linear=False, background=Dataset.background)``; need the RGB renders.
* ``normal_mae_deg`` -- mean over test views of the per-view mean angular error
  inside the ground-truth mask where the dataset has normal maps; needs the
  normal renders.
* ``mesh_normal_mae_deg`` -- the same error of ``mesh.ply``'s own interpolated normals,
  rendered from the test cameras (as the floor's meshes are scored, below).
* ``chamfer`` -- NeRO protocol (:func:`~mi_claygs.metrics.chamfer_nero`, test
  cameras, or the training cameras when there is no test split) against the
  dataset's GT mesh, or NeRO's ``eval_pts.ply``; DTU protocol
  (:func:`~mi_claygs.metrics.chamfer_dtu`, training masks) when the dataset is DTU
  and ``--gt-points`` gives ``stl<scan>_total.ply``.
* ``hull_chamfer``, ``hull_normal_mae_deg``, ``hull_smooth_chamfer``,
  ``hull_smooth_normal_mae_deg`` -- the floor: the visual hull of the dataset's full-resolution
  masks and a smoothed copy (:mod:`mi_claygs.geometry.hull`), scored with the same Chamfer
  protocol and the same test views' normals (their interpolated normals rendered), with
  ``hull_resolution`` (voxels) and ``hull_seconds``; off with ``--no-hull-floor`` (``hull=False``;
  the optimiser's ``--no-hull-floor``).
* ``truth_facets_normal_mae_deg`` -- the true mesh's own faces, flat-shaded, scored as a mesh
  (:func:`facet_floor`): what an exact geometry scores against smooth-shaded true normals.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

#: Output-folder names (the contract with the optimiser, see the module docstring).
MESH_FILE = "mesh.ply"
RENDERS_DIR = "renders"
RGB_RENDER = "test_{i}_rgb.png"
NORMAL_RENDER = "test_{i}_normal.exr"
METRICS_FILE = "metrics.json"
#: Keys always present in ``metrics.json`` after an evaluation.
METRIC_KEYS = ("psnr", "ssim", "normal_mae_deg", "chamfer")
#: The visual-hull floor's keys (:func:`hull_metrics`), each mesh's Chamfer and normal MAE.
HULL_KEYS = ("hull_chamfer", "hull_normal_mae_deg", "hull_smooth_chamfer", "hull_smooth_normal_mae_deg")
#: The normal MAE of the true mesh's own faces (:func:`facet_floor`).
FACET_KEY = "truth_facets_normal_mae_deg"


class EvaluationError(ValueError):
    """A missing or inconsistent file in the output folder or the dataset."""


def rgb_render_path(out: str | os.PathLike, i: int) -> Path:
    """``OUT/renders/test_<i>_rgb.png``."""
    return Path(out) / RENDERS_DIR / RGB_RENDER.format(i=i)


def normal_render_path(out: str | os.PathLike, i: int) -> Path:
    """``OUT/renders/test_<i>_normal.exr``."""
    return Path(out) / RENDERS_DIR / NORMAL_RENDER.format(i=i)


def _render_set(out: Path, n: int, kind: str) -> list[Path] | None:
    """The ``kind`` ('rgb' / 'normal') render files of n test views, or None if none exist."""
    fn = rgb_render_path if kind == "rgb" else normal_render_path
    paths = [fn(out, i) for i in range(n)]
    present = [p.is_file() for p in paths]
    if not any(present):
        return None
    if not all(present):
        missing = [p.name for p, ok in zip(paths, present) if not ok]
        raise EvaluationError(
            f"evaluate: {out / RENDERS_DIR} has {sum(present)} of {n} {kind} renders; missing "
            f"{missing[:5]}{' ...' if len(missing) > 5 else ''}. Render every test view "
            f"(names: {RGB_RENDER if kind == 'rgb' else NORMAL_RENDER}, i = 0..{n - 1}) or "
            f"remove the partial set.")
    return paths


def _read(path: Path, channels: int, shape: tuple[int, int], what: str) -> np.ndarray:
    from .imageio import read_image

    img = read_image(path, channels=channels)
    if img.shape[:2] != shape:
        raise EvaluationError(f"evaluate: {what} {str(path)!r} is {img.shape[1]}x{img.shape[0]} "
                              f"but the test view is {shape[1]}x{shape[0]}; render at the "
                              f"dataset resolution")
    return img


def image_metrics(out: Path, dataset) -> dict[str, Any]:
    """``psnr``, ``ssim``, ``normal_mae_deg`` (``None`` where not computable)."""
    from .metrics import normal_mae_deg, psnr, ssim

    res: dict[str, Any] = {"psnr": None, "ssim": None, "normal_mae_deg": None}
    views = dataset.test
    if not views or not (out / RENDERS_DIR).is_dir():
        return res
    rgb = _render_set(out, len(views), "rgb")
    if rgb is not None:
        ps, ss = [], []
        for view, path in zip(views, rgb):
            gt = view.rgb(linear=False, background=dataset.background)
            pred = np.clip(_read(path, 3, gt.shape[:2], "RGB render"), 0.0, 1.0)
            ps.append(psnr(pred, gt))
            ss.append(ssim(pred, gt))
        res["psnr"], res["ssim"] = float(np.mean(ps)), float(np.mean(ss))
    normals = _render_set(out, len(views), "normal")
    if normals is not None:
        errs = []
        for view, path in zip(views, normals):
            gt = view.normals()
            if gt is None:
                continue
            pred = _read(path, 3, gt.shape[:2], "normal render")
            errs.append(normal_mae_deg(pred, gt, view.mask() > 0.5))
        res["normal_mae_deg"] = float(np.mean(errs)) if errs else None
    return res


def geometry_metrics(mesh, dataset, *, gt_points: np.ndarray | None = None) -> dict[str, Any]:
    """``chamfer`` (+ accuracy, completeness, protocol) or ``None`` values."""
    from .metrics import chamfer_dtu, chamfer_nero

    res: dict[str, Any] = {"chamfer": None}
    cams = dataset.cameras("test") if dataset.test else dataset.cameras("train")
    result, protocol = None, None
    if dataset.format == "dtu":
        if gt_points is not None:
            train = dataset.train
            result = chamfer_dtu(mesh, gt_points, masks=[v.mask() for v in train],
                                 cameras=[v.camera for v in train],
                                 world_from_data=dataset.world_from_data)
            protocol = "dtu"
    else:
        if gt_points is None and dataset.metadata.get("eval_pts"):
            gt_points = _read_points(Path(dataset.metadata["eval_pts"]))
        if gt_points is not None:
            result, protocol = chamfer_nero(mesh, gt_points, cams), "nero"
        elif dataset.mesh_path is not None and Path(dataset.mesh_path).is_file():
            gt = _load_mesh(Path(dataset.mesh_path), "ground-truth mesh")
            result, protocol = chamfer_nero(mesh, gt, cams), "nero"
    if result is not None:
        res.update(chamfer=result.chamfer, chamfer_accuracy=result.accuracy,
                   chamfer_completeness=result.completeness, chamfer_protocol=protocol,
                   chamfer_views=len(cams))
    return res


def _normal_views(dataset) -> list[tuple[Any, np.ndarray]]:
    """The test views with true normals, each with its normal map (read once)."""
    return [(v, n) for v in dataset.test if (n := v.normals()) is not None]


def mesh_normal_mae(mesh, dataset, *, views: list[tuple[Any, np.ndarray]] | None = None) -> float | None:
    """The normal MAE of a mesh itself: its interpolated normals rendered from the test views
    with true normals (:func:`mi_claygs.geometry.hull.mesh_normal_maps`), each view's mean angle
    inside its true mask, averaged; ``None`` without such views. The floor's meshes are scored
    so, and the reconstruction's ``mesh.ply`` too (``mesh_normal_mae_deg``), beside the
    surfels' rendered normals (``normal_mae_deg``). ``views``: those views with their normal
    maps, where the caller scores several meshes (default: read from ``dataset``)."""
    from .geometry.hull import mesh_normal_maps
    from .metrics import normal_mae_deg

    views = _normal_views(dataset) if views is None else views
    if not views:
        return None
    maps = mesh_normal_maps(mesh, [v.camera for v, _ in views])
    return float(np.mean([normal_mae_deg(p, n, v.mask() > 0.5) for p, (v, n) in zip(maps, views)]))


def facet_floor(dataset, *, views: list[tuple[Any, np.ndarray]] | None = None) -> float | None:
    """The normal MAE of the true mesh's own geometry: its faces, flat-shaded, scored as a
    reconstruction is (:func:`mesh_normal_mae`). The true normal maps are smooth-shaded (the
    normals interpolated over each face, as the images were rendered), so a reconstruction of
    the geometry itself, however exact, scores this much; on a coarse mesh it is degrees
    (``mi-claygs-synth --subdivide`` renders a mesh whose faces and shading agree). ``None``
    without a true mesh or views with true normals."""
    if dataset.mesh_path is None or not Path(dataset.mesh_path).is_file():
        return None
    views = _normal_views(dataset) if views is None else views
    if not views:
        return None
    flat = _load_mesh(Path(dataset.mesh_path), "ground-truth mesh")
    flat.unmerge_vertices()   # every face its own vertices: the vertex normals are the face's
    return mesh_normal_mae(flat, dataset, views=views)


def hull_metrics(dataset, *, gt_points: np.ndarray | None = None,
                 views: list[tuple[Any, np.ndarray]] | None = None) -> dict[str, Any]:
    """The visual-hull floor (:data:`HULL_KEYS`, ``None`` where not computable): the hull of the
    dataset's full-resolution masks and a smoothed copy
    (:func:`mi_claygs.geometry.hull.floor_meshes`), each scored as a reconstruction is: the
    Chamfer of :func:`geometry_metrics`, the normal MAE over the test views with true normals
    (the mesh's normals rendered from their cameras). Also ``hull_resolution`` and
    ``hull_seconds`` (carving and scoring); where there is no hull (no masks, or masks that
    carve everything away), ``None`` values and ``hull_note`` saying why. ``views``: the test
    views with their normal maps, where the caller has read them (default: read here)."""
    import time

    from .geometry.hull import floor_meshes, floor_resolution

    t0 = time.perf_counter()
    res: dict[str, Any] = dict.fromkeys(HULL_KEYS)
    views = _normal_views(dataset) if views is None else views
    truth = gt_points is not None or bool(dataset.metadata.get("eval_pts")) or (
        dataset.format != "dtu" and dataset.mesh_path is not None and Path(dataset.mesh_path).is_file())
    if not views and not truth:   # carving would cost seconds for nothing
        return {**res, "hull_note": "nothing to score the visual hull against (no true mesh or "
                                    "points, no normal maps)"}
    resolution = floor_resolution(dataset)
    try:
        meshes = floor_meshes(dataset, resolution=resolution)
    except ValueError as e:   # no masks (a COLMAP scene), or masks that carve everything
        return {**res, "hull_note": str(e)}
    for name, mesh in meshes.items():
        res[f"{name}_chamfer"] = geometry_metrics(mesh, dataset, gt_points=gt_points)["chamfer"]
        res[f"{name}_normal_mae_deg"] = mesh_normal_mae(mesh, dataset, views=views)
    res.update(hull_resolution=resolution, hull_seconds=round(time.perf_counter() - t0, 1))
    return res


def _load_mesh(path: Path, what: str):
    import trimesh

    if not path.is_file():
        raise EvaluationError(f"evaluate: no {what} at {str(path)!r}; the optimiser writes "
                              f"{MESH_FILE} at the end of training (or run the mesh "
                              f"extraction again)")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:   # trimesh raises several types for unreadable files
        raise EvaluationError(f"evaluate: {what} {str(path)!r} is not a readable mesh ({e}); it is "
                              f"empty or truncated: run the optimiser's output phase again "
                              f"(--resume) or give another mesh") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise EvaluationError(f"evaluate: {what} {str(path)!r} has no triangles; it is empty "
                              f"or a point cloud")
    return mesh


def _read_points(path: Path) -> np.ndarray:
    import trimesh

    if not path.is_file():
        raise EvaluationError(f"evaluate: no point file {str(path)!r}")
    try:
        obj = trimesh.load(path, process=False)
    except Exception as e:   # trimesh raises several types for unreadable files
        raise EvaluationError(f"evaluate: point file {str(path)!r} is not readable ({e})") from None
    pts = np.asarray(getattr(obj, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise EvaluationError(f"evaluate: {str(path)!r} holds no 3-D points")
    return pts


def evaluate(out: str | os.PathLike, dataset, *, gt_points: str | os.PathLike | None = None,
             write: bool = True, check_run: bool = True, hull: bool = True) -> dict[str, Any]:
    """Computes the metrics of ``out`` and merges them into ``out/metrics.json``.

    Args:
        out: the optimiser's output folder.
        dataset: a :class:`~mi_claygs.data.Dataset` or a dataset folder.
        gt_points: DTU ``stl<scan>_total.ply`` (or any GT point file) for the Chamfer.
        write: merge the result into ``out/metrics.json``.
        check_run: refuse a folder whose outputs are half-written or come from two runs (its
            ``run.json``, :func:`mi_claygs.train.run_folder.check_complete`); the optimiser's
            own output phase, which evaluates before it has finished, turns it off.
        hull: also score the visual-hull floor (:func:`hull_metrics`, seconds to tens of
            seconds); without it, keys a former evaluation wrote stay as they were.

    Returns:
        The merged metrics dictionary (keys :data:`METRIC_KEYS`, ``None`` where not
        computable, plus details).
    """
    from .data import load_dataset

    out = Path(out)
    if not out.is_dir():
        raise EvaluationError(f"evaluate: output folder {str(out)!r} does not exist; pass the "
                              f"folder the optimiser wrote (it holds {MESH_FILE})")
    if check_run:
        from .train.run_folder import RunFolderError, check_complete

        try:
            check_complete(out)
        except RunFolderError as e:
            raise EvaluationError(f"evaluate: {e}") from None
    if not hasattr(dataset, "train"):
        dataset = load_dataset(dataset)
    mesh = _load_mesh(out / MESH_FILE, "mesh")
    pts = _read_points(Path(gt_points)) if gt_points is not None else None
    metrics: dict[str, Any] = {}
    path = out / METRICS_FILE
    if path.is_file():
        try:
            metrics = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise EvaluationError(f"evaluate: {str(path)!r} is not valid JSON ({err}); fix or "
                                  f"delete it") from err
        if not isinstance(metrics, dict):
            raise EvaluationError(f"evaluate: {str(path)!r} does not hold a JSON object; "
                                  f"delete it")
    metrics.update(image_metrics(out, dataset))
    metrics.update(geometry_metrics(mesh, dataset, gt_points=pts))
    views = _normal_views(dataset)
    metrics["mesh_normal_mae_deg"] = mesh_normal_mae(mesh, dataset, views=views)
    metrics[FACET_KEY] = facet_floor(dataset, views=views)
    if hull:
        metrics.update(hull_metrics(dataset, gt_points=pts, views=views))
    metrics["dataset"] = str(dataset.root)
    metrics["n_test_views"] = len(dataset.test)
    if write:
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(metrics, indent=2))
        os.replace(tmp, path)
    return metrics


def format_table(metrics: dict[str, Any]) -> str:
    """The metric keys as an aligned two-column table (the hull floor's after them, where
    scored)."""
    rows = [(k, metrics.get(k)) for k in METRIC_KEYS]
    for k in ("mesh_normal_mae_deg", "chamfer_accuracy", "chamfer_completeness", "chamfer_protocol",
              *HULL_KEYS, FACET_KEY):
        if metrics.get(k) is not None:
            rows.append((k, metrics[k]))
    width = max(len(k) for k, _ in rows)

    def fmt(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float) and math.isfinite(v):
            return f"{v:.5f}" if abs(v) < 1 else f"{v:.3f}"
        return str(v)

    return "\n".join(f"{k:<{width}}  {fmt(v)}" for k, v in rows)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (``clay PRED_DIR TRUE_DIR ...``: :func:`mi_claygs.fidelity.main`)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "clay" and not (len(argv) == 2 and not argv[1].startswith("-")):
        from .fidelity import main as clay_main   # the translation-fidelity subcommand

        return clay_main(argv[1:])
    from .cli import Parser, add_debug, add_quiet, prog, unexpected
    from .runtime import SUPPORTED_VARIANTS

    parser = Parser(
        prog=prog("evaluate"),
        description="Metrics of a reconstruction (PSNR, SSIM, normal MAE, Chamfer) merged "
                    "into OUT/metrics.json and printed as a table. `clay PRED_DIR TRUE_DIR` "
                    "instead: the fidelity of a translator's clay images (--help after it).")
    parser.add_argument("out", metavar="OUT", help="output folder of the optimiser (holds mesh.ply)")
    parser.add_argument("dataset", metavar="DATASET",
                        help="dataset folder (NeRF-synthetic, NeRO, DTU, COLMAP)")
    parser.add_argument("--gt-points", default=None, metavar="FILE",
                        help="GT point cloud for the Chamfer (DTU: stl<scan>_total.ply)")
    parser.add_argument("--variant", default="llvm_ad_rgb", choices=SUPPORTED_VARIANTS,
                        help="Mitsuba variant used for ray casting (default: llvm_ad_rgb)")
    parser.add_argument("--hull-floor", dest="hull", action=argparse.BooleanOptionalAction, default=True,
                        help="also score the floor: the visual hull of the dataset's "
                             "full-resolution masks and a smoothed one (hull_* keys; seconds) "
                             "(default: on)")
    add_quiet(parser, "print nothing but errors (metrics.json is still written)")
    add_debug(parser)
    args = parser.parse_args(argv)

    from .data import DatasetError
    from .imageio import ImageReadError
    from .registration import set_variant

    try:
        set_variant(args.variant)
        metrics = evaluate(args.out, args.dataset, gt_points=args.gt_points, hull=args.hull)
    except (EvaluationError, DatasetError, ImageReadError, ValueError) as err:
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return 2
    except Exception as err:   # noqa: BLE001 - one line, or the traceback with --debug
        unexpected(parser.prog, err, args.debug)
    if not args.quiet:
        print(format_table(metrics))
        print(f"written to {Path(args.out) / METRICS_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
