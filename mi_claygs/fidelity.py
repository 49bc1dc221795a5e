"""Translation fidelity: how close a translator's clay images are to exact clay, and how
consistent they are across views (``python -m mi_claygs.evaluate clay PRED_DIR TRUE_DIR``).

Two questions, two kinds of number:

* **Image fidelity** (the paper's translator comparison, Table "clay-image translation
  fidelity": PSNR, SSIM, LPIPS of predicted against rendered clay). Each image of ``TRUE_DIR``
  is paired with the file of the same relative name (any of the clay-folder extensions) in
  ``PRED_DIR``; images with an alpha channel are composited over the background colour first.
  *Whole-image* values compare every pixel; *masked* values only the object (the true image's
  alpha, or ``--masks DIR`` with the same names): PSNR over the masked pixels, SSIM as the mean
  of scikit-image's SSIM map over them. LPIPS (AlexNet, the usual choice) only when the ``lpips``
  package and torchvision's AlexNet weights are installed; otherwise ``null`` with a note.
* **Multi-view consistency** (:func:`multiview_consistency`): the reconstruction relies on the
  clay of one surface point being the same in every view that sees it (clay is Lambertian, so
  exact clay is). Points sampled on the dataset's mesh are projected into every view, kept where
  a ray from the camera reaches them first and not at grazing angles, and the spread of the clay
  grey value over the views that see a point is averaged over the points.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .clay.folder import EXTENSIONS
from .data.cameras import Camera

#: Background the RGBA images are composited over (sRGB), unless told otherwise.
DEFAULT_BACKGROUND = (1.0, 1.0, 1.0)
#: Surface points sampled for the consistency measure.
CONSISTENCY_POINTS = 20000
#: Points seen at a cosine below this are left out (silhouette pixels mix in background).
MIN_COSINE = 0.3
#: Where torchvision keeps the AlexNet weights LPIPS needs (below ``torch.hub.get_dir()``).
ALEXNET_WEIGHTS = "checkpoints/alexnet-owt-7be5be79.pth"


class FidelityError(ValueError):
    """Folders that cannot be compared (missing pairs, other sizes, no images)."""


# --------------------------------------------------------------------------
#  Pairing files
# --------------------------------------------------------------------------

def image_files(folder: str | os.PathLike) -> dict[str, Path]:
    """Images below ``folder`` keyed by relative path without extension (``train/r_0``)."""
    folder = Path(folder)
    out: dict[str, Path] = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix.lower() in EXTENSIONS and not p.name.startswith("."):
            out.setdefault(p.relative_to(folder).with_suffix("").as_posix(), p)
    return out


def match_folders(pred_dir: str | os.PathLike, true_dir: str | os.PathLike
                  ) -> list[tuple[str, Path, Path]]:
    """``(name, predicted file, true file)`` for every image of ``true_dir``.

    Raises:
        FidelityError: a folder is missing or empty, or predictions are missing (named).
    """
    for what, d in (("PRED_DIR", pred_dir), ("TRUE_DIR", true_dir)):
        if not Path(d).is_dir():
            raise FidelityError(f"{what} {str(d)!r} is not a folder")
    true, pred = image_files(true_dir), image_files(pred_dir)
    if not true:
        raise FidelityError(f"TRUE_DIR {str(true_dir)!r} holds no images ({', '.join(EXTENSIONS)})")
    missing = [k for k in true if k not in pred]
    if missing:
        raise FidelityError(f"PRED_DIR {str(pred_dir)!r} has no image for {len(missing)} of "
                            f"{len(true)} true images: {missing[:8]}{' ...' if len(missing) > 8 else ''}"
                            f"; name each prediction like its true image (same sub-folder and "
                            f"stem)")
    return [(k, pred[k], true[k]) for k in true]


def _load(path: Path, background: Sequence[float]) -> tuple[np.ndarray, np.ndarray | None]:
    """sRGB ``[H, W, 3]`` composited over ``background``, and the alpha (``None``: opaque)."""
    from .imageio import read_image

    img = read_image(path)
    if img.ndim == 2:
        img = img[:, :, None]
    rgb = np.repeat(img[:, :, :1], 3, 2) if img.shape[2] < 3 else img[:, :, :3]
    if img.shape[2] in (2, 4):
        a = img[:, :, -1:]
        rgb = rgb * a + np.asarray(background, np.float32) * (1.0 - a)
        return np.clip(rgb, 0, 1).astype(np.float32), a[:, :, 0]
    return np.clip(rgb, 0, 1).astype(np.float32), None


# --------------------------------------------------------------------------
#  Image fidelity
# --------------------------------------------------------------------------

def masked_ssim(pred: np.ndarray, true: np.ndarray, mask: np.ndarray | None) -> float:
    """SSIM with :func:`mi_claygs.metrics.ssim`'s settings; with a mask, the mean of the SSIM
    map (channels averaged) over the mask's pixels."""
    from skimage.metrics import structural_similarity

    from .metrics import ssim

    if mask is None:
        return ssim(pred, true)
    _, smap = structural_similarity(np.asarray(pred, np.float64), np.asarray(true, np.float64),
                                    gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                    data_range=1.0, channel_axis=-1, full=True)
    return float(smap.mean(axis=2)[mask].mean())


class Lpips:
    """LPIPS (AlexNet) if the ``lpips`` package and the AlexNet weights are on this machine."""

    def __init__(self) -> None:
        self.model, self.note = None, None
        try:
            import lpips  # noqa: F401
            import torch
        except ImportError:
            self.note = "LPIPS skipped: the lpips package is not installed (pip install lpips)"
            return
        weights = Path(torch.hub.get_dir()) / ALEXNET_WEIGHTS
        if not weights.is_file():
            self.note = (f"LPIPS skipped: torchvision's AlexNet weights are not at "
                         f"{weights} (copy them there; nothing is downloaded at run time)")
            return
        import lpips

        self.model = lpips.LPIPS(net="alex", verbose=False).eval()

    def __call__(self, pred: np.ndarray, true: np.ndarray) -> float | None:
        if self.model is None:
            return None
        import torch

        def t(x: np.ndarray):
            return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None].float() * 2 - 1
        with torch.no_grad():
            return float(self.model(t(pred), t(true)).item())


def pair_fidelity(pred: np.ndarray, true: np.ndarray, mask: np.ndarray | None) -> dict[str, Any]:
    """PSNR and SSIM of one pair, whole image and (with ``mask`` [H, W] bool) masked."""
    from .metrics import psnr

    out = {"psnr": psnr(pred, true), "ssim": masked_ssim(pred, true, None),
           "psnr_masked": None, "ssim_masked": None}
    if mask is not None and mask.any():
        out["psnr_masked"] = psnr(pred, true, mask)
        out["ssim_masked"] = masked_ssim(pred, true, mask)
    return out


@dataclass
class FidelityReport:
    """Per-image values and their means (``None`` where not computable), with notes."""

    images: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    consistency: dict[str, Any] | None = None

    def means(self) -> dict[str, Any]:
        keys = ("psnr", "ssim", "psnr_masked", "ssim_masked", "lpips")
        out: dict[str, Any] = {"n_images": len(self.images)}
        for k in keys:
            vals = [r[k] for r in self.images if r.get(k) is not None]
            # The mean PSNR of identical images is inf, as for one pair.
            out[k] = float(np.mean(vals)) if vals else None
        return out

    def to_json(self) -> dict[str, Any]:
        return {"mean": self.means(), "consistency": self.consistency, "notes": self.notes,
                "images": self.images}


def folder_fidelity(pred_dir: str | os.PathLike, true_dir: str | os.PathLike, *,
                    masks: str | os.PathLike | None = None,
                    background: Sequence[float] = DEFAULT_BACKGROUND, lpips: bool = True,
                    progress: bool = False) -> FidelityReport:
    """Compares every image of ``true_dir`` with its prediction (see the module docstring).

    Args:
        pred_dir: the translator's clay images.
        true_dir: exact clay images, same names.
        masks: optional folder of object masks with the same names (grey, > 0.5 = object);
            otherwise the true images' alpha is the mask, when they have one.
        background: sRGB colour RGBA images are composited over.
        lpips: compute LPIPS where possible.
        progress: a tqdm bar.

    Raises:
        FidelityError: missing predictions or masks, or other aspect ratios.
    """
    from tqdm import tqdm

    from .imageio import read_image, resize

    pairs = match_folders(pred_dir, true_dir)
    mask_files = image_files(masks) if masks is not None else None
    report = FidelityReport()
    metric = Lpips() if lpips else None
    if metric is not None and metric.note:
        report.notes.append(metric.note)
    if mask_files is None:
        report.notes.append("masked values use the true images' alpha (null where opaque)")
    for name, pf, tf in tqdm(pairs, desc="clay fidelity", unit="image", disable=not progress):
        true, alpha = _load(tf, background)
        pred, _ = _load(pf, background)
        h, w = true.shape[:2]
        if pred.shape[:2] != (h, w):
            ph, pw = pred.shape[:2]
            if abs((pw / ph) / (w / h) - 1) > 0.01:
                raise FidelityError(f"{pf} is {pw}x{ph} but {tf} is {w}x{h}: another aspect ratio")
            pred = np.clip(resize(pred, w, h), 0, 1)
        mask = alpha > 0.5 if alpha is not None and (alpha < 0.5).any() else None
        if mask_files is not None:
            if name not in mask_files:
                raise FidelityError(f"--masks {str(masks)!r} has no mask for {name!r}")
            m = read_image(mask_files[name])
            m = m[:, :, 0] if m.ndim == 3 else m
            if m.shape != (h, w):
                raise FidelityError(f"mask {mask_files[name]} is {m.shape[1]}x{m.shape[0]}, "
                                    f"its image {w}x{h}")
            mask = m > 0.5
        row = {"name": name, **pair_fidelity(pred, true, mask)}
        row["lpips"] = metric(pred, true) if metric is not None else None
        report.images.append(row)
    return report


# --------------------------------------------------------------------------
#  Multi-view consistency
# --------------------------------------------------------------------------

def visible_points(points: np.ndarray, normals: np.ndarray, camera: Camera, scene,
                   *, min_cosine: float = MIN_COSINE) -> tuple[np.ndarray, np.ndarray]:
    """Which ``points`` [N, 3] ``camera`` sees (first hit, inside the image, not grazing).

    Args:
        points, normals: surface samples and their unit normals [N, 3].
        camera, scene: the view; a Mitsuba scene holding the mesh (the occluders).
        min_cosine: smallest cosine between the normal and the direction to the camera.

    Returns:
        ``(seen [N] bool, uv [N, 2])``: pixel coordinates of every point.
    """
    import drjit as dr
    import mitsuba as mi

    uv, z = camera.project(points)
    inside = (z > 0) & (uv[:, 0] >= 0.5) & (uv[:, 1] >= 0.5) \
        & (uv[:, 0] <= camera.width - 0.5) & (uv[:, 1] <= camera.height - 0.5)
    to_cam = camera.center[None, :] - points
    dist = np.linalg.norm(to_cam, axis=1)
    cos = np.einsum("ij,ij->i", to_cam / dist[:, None], normals)
    d = -to_cam / dist[:, None]
    o = camera.center
    ray = mi.Ray3f(mi.Point3f(*[float(x) for x in o]),
                   mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)]))
    si = scene.ray_intersect(ray)
    dr.eval(si.t)
    t = np.array(si.t, dtype=np.float64)
    first = np.isfinite(t) & (np.abs(t - dist) < 2e-3 * dist + 1e-4)
    return inside & first & (cos > min_cosine), uv


def multiview_consistency(images: Sequence[np.ndarray], cameras: Sequence[Camera], mesh, *,
                          n_points: int = CONSISTENCY_POINTS, seed: int = 0,
                          min_cosine: float = MIN_COSINE) -> dict[str, Any]:
    """How much the clay of one surface point varies over the views that see it.

    Args:
        images: clay images [H, W, 3] (or [H, W]), one per camera, in [0, 1].
        cameras: their cameras (the mesh's frame).
        mesh: ``trimesh.Trimesh`` of the object.
        n_points: surface samples.
        seed: sampling seed.
        min_cosine: see :func:`visible_points`.

    Returns:
        ``spread``: mean over points seen by >= 2 views of the standard deviation of their grey
        value; ``spread_relative``: the same divided by the mean grey value; ``points`` used;
        ``views_per_point`` (mean). Exact clay gives ~0 (render noise, resampling).
    """
    import mitsuba as mi
    import trimesh

    from .geometry.raycast import mitsuba_mesh
    from .imageio import sample_bilinear

    if len(images) != len(cameras) or len(images) < 2:
        raise FidelityError(f"multiview_consistency(): {len(images)} images for {len(cameras)} "
                            f"cameras; need one image per camera and at least two")
    pts, face = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    nrm = np.asarray(mesh.face_normals)[face]
    scene = mi.load_dict({"type": "scene", "mesh": mitsuba_mesh(mesh)})
    vals = np.full((len(cameras), len(pts)), np.nan)
    for k, (img, cam) in enumerate(zip(images, cameras)):
        grey = np.asarray(img, np.float64)
        grey = grey.mean(axis=2) if grey.ndim == 3 else grey
        if grey.shape != (cam.height, cam.width):
            raise FidelityError(f"clay image {k} is {grey.shape[1]}x{grey.shape[0]}, its camera "
                                f"{cam.width}x{cam.height}")
        seen, uv = visible_points(pts, nrm, cam, scene, min_cosine=min_cosine)
        vals[k, seen] = sample_bilinear(grey, uv[seen])
    count = np.isfinite(vals).sum(0)
    use = count >= 2
    if not use.any():
        raise FidelityError("multiview_consistency(): no surface point is seen by two views; "
                            "check that the cameras and the mesh share a frame")
    v = vals[:, use]
    std = np.nanstd(v, axis=0)
    mean = np.nanmean(v, axis=0)
    return {"spread": float(std.mean()),
            "spread_relative": float(std.mean() / max(float(mean.mean()), 1e-6)),
            "points": int(use.sum()), "views_per_point": float(count[use].mean())}


def dataset_consistency(clay_dir: str | os.PathLike, dataset, *, mesh=None,
                        background: Sequence[float] = DEFAULT_BACKGROUND,
                        **kwargs: Any) -> dict[str, Any]:
    """:func:`multiview_consistency` of a clay folder (the ``folder:`` clay layout) on the views
    of ``dataset`` (a :class:`~mi_claygs.data.Dataset` or its folder) that have an image there;
    ``mesh`` defaults to the dataset's ground-truth mesh."""
    import trimesh

    from .clay.folder import FolderClay
    from .data import load_dataset
    from .imageio import resize

    if not hasattr(dataset, "train"):
        dataset = load_dataset(dataset)
    if mesh is None:
        if dataset.mesh_path is None or not Path(dataset.mesh_path).is_file():
            raise FidelityError(f"dataset {str(dataset.root)!r} has no ground-truth mesh; pass "
                                f"--mesh FILE (a mesh in the dataset's frame)")
        mesh = dataset.mesh_path
    if not isinstance(mesh, trimesh.Trimesh):
        mesh = trimesh.load(mesh, force="mesh", process=False)
    folder = FolderClay(Path(clay_dir))
    images, cams = [], []
    for view in dataset.views():
        p = folder.find(view)
        if p is None:
            continue
        img, _ = _load(p, background)
        images.append(np.clip(resize(img, view.width, view.height), 0, 1))
        cams.append(view.camera)
    if len(images) < 2:
        raise FidelityError(f"{str(clay_dir)!r}: fewer than two images named after the views of "
                            f"{str(dataset.root)!r} (<split>/<name>.png or <name>.png)")
    return {**multiview_consistency(images, cams, mesh, **kwargs), "views": len(images)}


# --------------------------------------------------------------------------
#  Command line
# --------------------------------------------------------------------------

def format_report(report: FidelityReport) -> str:
    """The means (and consistency) as an aligned two-column table, notes below."""
    rows = list(report.means().items())
    for key, c in (report.consistency or {}).items():
        rows += [(f"{key}_spread", c["spread"]), (f"{key}_spread_relative", c["spread_relative"]),
                 (f"{key}_points", c["points"])]
    width = max(len(k) for k, _ in rows)

    def fmt(v: Any) -> str:
        return "-" if v is None else (f"{v:.4f}" if isinstance(v, float) else str(v))
    lines = [f"{k:<{width}}  {fmt(v)}" for k, v in rows]
    return "\n".join(lines + [f"note: {n}" for n in report.notes])


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mi_claygs.evaluate clay PRED_DIR TRUE_DIR``."""
    from .cli import Parser, add_debug, add_quiet, fail, prog, unexpected
    from .runtime import SUPPORTED_VARIANTS

    parser = Parser(
        prog=f"{prog('evaluate')} clay",
        description="Translation fidelity of predicted clay images against exact clay: PSNR, "
                    "SSIM (and LPIPS when installed), whole-image and masked; with --dataset, "
                    "how much the clay of a surface point varies across the views that see it.")
    parser.add_argument("pred", metavar="PRED_DIR", help="the translator's clay images")
    parser.add_argument("true", metavar="TRUE_DIR", help="exact clay images with the same names")
    parser.add_argument("--masks", metavar="DIR", default=None,
                        help="object masks with the same names (default: the true images' alpha)")
    parser.add_argument("--dataset", metavar="DATASET", default=None,
                        help="dataset whose views the images are named after: adds multi-view "
                             "consistency (its cameras and ground-truth mesh)")
    parser.add_argument("--mesh", metavar="FILE", default=None,
                        help="mesh for the consistency measure (default: the dataset's)")
    parser.add_argument("--background", default="1,1,1", metavar="R,G,B",
                        help="sRGB colour RGBA images are composited over (default: 1,1,1)")
    parser.add_argument("--no-lpips", action="store_true", help="skip LPIPS")
    parser.add_argument("--json", metavar="FILE", default=None,
                        help="also write the report (per-image values too) to FILE")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --json FILE")
    parser.add_argument("--variant", default="llvm_ad_rgb", choices=SUPPORTED_VARIANTS,
                        help="Mitsuba variant for the consistency ray casts")
    add_quiet(parser, "print nothing but errors")
    add_debug(parser)
    args = parser.parse_args(argv)
    try:
        bg = tuple(float(x) for x in args.background.split(","))
    except ValueError:
        bg = ()
    if len(bg) != 3:
        fail(parser.prog, f"--background {args.background!r}: give three numbers, e.g. 1,1,1")
    if args.json and Path(args.json).exists() and not args.force:
        fail(parser.prog, f"--json {args.json!r} exists; pass --force to overwrite it")
    from .data import DatasetError
    from .imageio import ImageReadError

    try:
        report = folder_fidelity(args.pred, args.true, masks=args.masks, background=bg,
                                 lpips=not args.no_lpips, progress=not args.quiet)
        if args.dataset:
            from .registration import set_variant

            set_variant(args.variant)
            report.consistency = {
                "pred": dataset_consistency(args.pred, args.dataset, mesh=args.mesh, background=bg),
                "true": dataset_consistency(args.true, args.dataset, mesh=args.mesh, background=bg)}
    except (FidelityError, DatasetError, ImageReadError, ValueError) as err:
        fail(parser.prog, str(err))
    except Exception as err:   # noqa: BLE001 - one line, or the traceback with --debug
        unexpected(parser.prog, err, args.debug)
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
        tmp.write_text(json.dumps(report.to_json(), indent=2))
        os.replace(tmp, path)
    if not args.quiet:
        print(format_report(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
