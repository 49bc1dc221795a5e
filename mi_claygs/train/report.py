"""The pictures a run writes for people: a comparison grid per test view and ``summary.png``.

``renders/test_<i>_compare.png`` (:func:`compare_picture`), upscaled so that a 64-pixel view is
readable::

    ground truth      | render             | |error| heat map (colour bar)
    predicted normals | true normals       | angular error map in degrees (colour bar)
    clay target       | clay render

``summary.png`` (:func:`summary_picture`): the numbers of ``metrics.json`` beside a turntable
of the fused mesh (shaded) and of the surfels' normals (:func:`turntable`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..figures import Bar, Panel, empty_panel, grid, hstack, put_text, text_block, text_size, vstack, canvas
from ..imageio import linear_to_srgb

#: Colour-bar ranges of the error maps: |error| of sRGB values, angular error in degrees.
RGB_ERROR_MAX = 0.25
ANGLE_ERROR_MAX = 30.0
#: Smallest side a panel's picture is upscaled to.
PANEL_SIDE = 192


@dataclass
class ViewResult:
    """What a test view shows of a run: the targets and the renders, as NumPy (sRGB pictures
    in [0, 1] where so named).

    Attributes:
        name: the view's name.
        gt: the photo over the dataset's background, sRGB [H, W, 3].
        rgb: the render over the same background, sRGB [H, W, 3].
        alpha: the render's coverage [H, W].
        normal: the rendered world-space normals [H, W, 3] (0 where nothing is hit).
        clay: the clay render, sRGB [H, W, 3].
        mask: the photo's mask [H, W] (1 where there is no mask).
        true_normal: the dataset's world-space normals [H, W, 3], or ``None``.
        clay_target: the clay image, sRGB [H, W, 3], or ``None``.
        depth: the rendered depth (ray distance) [H, W].
    """

    name: str
    gt: np.ndarray
    rgb: np.ndarray
    alpha: np.ndarray
    normal: np.ndarray
    clay: np.ndarray
    mask: np.ndarray
    true_normal: np.ndarray | None
    clay_target: np.ndarray | None
    depth: np.ndarray


def evaluation_views(trainer: Any) -> list[tuple[Any, Any | None]]:
    """(view ready to render, its dataset view or ``None``) of the test views at full
    resolution, or of the first four training views when there is no test split."""
    from .views import prepare_views

    ds = trainer.dataset
    if ds.test:
        return list(zip(prepare_views(ds, "test", 1, with_clay=False), ds.test))
    return [(v, None) for v in trainer.views[:4]]


def render_result(trainer: Any, view: Any, source: Any | None, *, spp: int = 4) -> ViewResult:
    """Renders ``view`` and gathers its targets (:class:`ViewResult`)."""
    import mitsuba as mi

    from ..imageio import srgb_to_linear

    ds = trainer.dataset
    bg = np.zeros(3) if ds.background is None else srgb_to_linear(np.asarray(ds.background, np.float64))
    r = trainer.render_view(view, spp=spp)
    alpha = np.clip(r["alpha"], 0, 1)
    rgb = linear_to_srgb(np.clip(r["rgb"] + (1 - alpha[..., None]) * bg, 0, 1))
    if source is not None:
        gt = source.rgb(linear=False, background=ds.background)
        mask = source.mask()
        true_normal = source.normals()
        clay_target = source.clay(linear=False) if source.has_clay else None
    else:   # a training view's target over the dataset's background, as the render
        gt = np.array(view.target("rgb", mi.TensorXf(bg.reshape(1, 1, 3).astype(np.float32))))
        mask = np.array(view.mask)[..., 0]
        true_normal = None
        clay_target = None if view.clay_linear is None else np.array(view.clay)
    return ViewResult(name=view.name, gt=np.asarray(gt)[..., :3], rgb=rgb, alpha=alpha,
                      normal=r["normal"], clay=linear_to_srgb(np.clip(r["clay"], 0, 1)), mask=mask,
                      true_normal=true_normal, clay_target=clay_target, depth=r["depth"])


def normal_picture(n: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
    """World-space normals [H, W, 3] as colours (n + 1) / 2; white where ``alpha`` < 0.5 or the
    normal is zero."""
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    nn = n / np.maximum(length, 1e-8)
    covered = (length[..., 0] > 1e-6) if alpha is None else (alpha > 0.5)
    return np.where(covered[..., None], 0.5 * (nn + 1), 1.0)


def angular_error_map(n_pred: np.ndarray, n_gt: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(per-pixel angle in degrees [H, W], where it is defined [H, W]) between two normal maps,
    as :func:`mi_claygs.metrics.normal_mae_deg` counts it (its mean over the defined pixels)."""
    p, g = np.asarray(n_pred, np.float64), np.asarray(n_gt, np.float64)
    lp, lg = np.linalg.norm(p, axis=-1), np.linalg.norm(g, axis=-1)
    valid = (lp > 1e-6) & (lg > 1e-6) & (np.asarray(mask) > 0.5)
    cos = np.sum(p * g, axis=-1) / np.maximum(lp * lg, 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), valid


def compare_panels(r: ViewResult) -> list[list[Panel | None]]:
    """The rows of a view's comparison grid (see the module doc)."""
    from ..figures import colormap
    from ..metrics import psnr

    err = np.abs(r.rgb - r.gt[..., :3]).mean(-1)
    rows: list[list[Panel | None]] = [[
        Panel("ground truth", r.gt),
        Panel(f"render, PSNR {psnr(r.rgb, r.gt):.2f} dB", r.rgb),
        Panel("|error| (sRGB)", colormap(err, 0, RGB_ERROR_MAX), Bar(0, RGB_ERROR_MAX)),
    ]]
    predicted = Panel("predicted normals", normal_picture(r.normal, r.alpha))
    if r.true_normal is None:
        rows.append([predicted, empty_panel("true normals", r.gt, "the dataset has\nno normal maps"), None])
    else:
        angle, valid = angular_error_map(r.normal, r.true_normal, r.mask)
        mean = f", mean {angle[valid].mean():.2f} deg" if valid.any() else ""
        rows.append([predicted, Panel("true normals", normal_picture(r.true_normal, r.mask)),
                     Panel(f"angular error{mean}", colormap(angle, 0, ANGLE_ERROR_MAX, mask=valid),
                           Bar(0, ANGLE_ERROR_MAX, "deg"))])
    target = (empty_panel("clay target", r.gt, "no clay image\nfor this view") if r.clay_target is None
              else Panel("clay target", r.clay_target))
    rows.append([target, Panel("clay render", r.clay), None])
    return rows


def compare_picture(r: ViewResult) -> np.ndarray:
    """The comparison grid of one view, as an RGB picture."""
    return grid(compare_panels(r), side=PANEL_SIDE, title=f"view {r.name}")


# ------------------------------------------------------------------ turntable

def up_direction(cameras: Sequence[Any]) -> np.ndarray:
    """The world's up as the training cameras see it: their mean image-up vector."""
    up = -np.mean([c.c2w[:3, 1] for c in cameras], axis=0)
    n = np.linalg.norm(up)
    return up / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])


def turntable_cameras(center: np.ndarray, radius: float, up: np.ndarray, *, count: int = 6,
                      side: int = 160, elevation_deg: float = 20.0, fov_deg: float = 30.0) -> list:
    """``count`` cameras around ``center`` (every 360/count degrees about ``up``, looking down
    ``elevation_deg``) at the distance where the bounding sphere fills the frame."""
    from ..data.cameras import Camera

    up = np.asarray(up, np.float64)
    a = np.cross(up, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-3:
        a = np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    dist = 1.1 * radius / np.sin(np.radians(fov_deg) / 2)
    el = np.radians(elevation_deg)
    cams = []
    for k in range(count):
        az = 2 * np.pi * k / count
        d = np.cos(el) * (np.cos(az) * a + np.sin(az) * b) + np.sin(el) * up
        cams.append(Camera.look_at(center + dist * d, center, up, fov_deg=fov_deg, width=side, height=side))
    return cams


def shaded_mesh_views(mesh: Any, cameras: Sequence[Any], *, spp: int = 4) -> list[np.ndarray]:
    """The mesh from each camera, grey clay under a head light (two-sided), on white."""
    import mitsuba as mi

    from ..data.cameras import NEAR_CLIP
    from ..geometry.raycast import mitsuba_mesh

    scene = mi.load_dict({"type": "scene", "mesh": mitsuba_mesh(mesh),
                          "integrator": {"type": "aov", "aovs": "nn:sh_normal"}})
    pictures = []
    for cam in cameras:
        n = np.array(mi.render(scene, sensor=cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP), spp=spp))[..., :3]
        cover = np.clip(np.linalg.norm(n, axis=-1), 0, 1)
        nn = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-8)
        # A light above and left of the camera, in world space.
        light = cam.c2w[:3, :3] @ np.array([-0.35, -0.45, -0.82])
        light /= np.linalg.norm(light)
        shade = 0.22 + 0.72 * np.abs(nn @ light)
        grey = shade[..., None] * np.array([0.93, 0.91, 0.88])
        pictures.append(cover[..., None] * grey + (1 - cover[..., None]))
    return pictures


def surfel_normal_views(trainer: Any, cameras: Sequence[Any], *, spp: int = 2) -> list[np.ndarray]:
    """The surfels' blended normals from each camera, as colours, on white."""
    import mitsuba as mi

    from ..data.cameras import NEAR_CLIP

    pictures = []
    for cam in cameras:
        img = np.array(mi.render(trainer.scene, sensor=cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP),
                                 integrator=trainer.clay, spp=spp))
        alpha = np.clip(img[..., 3], 0, 1)
        n = img[..., 5:8]
        nn = 0.5 * (n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-8) + 1)
        pictures.append(alpha[..., None] * nn + (1 - alpha[..., None]))
    return pictures


def turntable(trainer: Any, mesh: Any | None, *, count: int = 6, side: int = 160) -> dict[str, list[np.ndarray]]:
    """``{"mesh": [...], "normals": [...]}``: ``count`` views around the object of the fused mesh
    (when given) and of the surfels' normals."""
    cams = turntable_cameras(np.asarray(trainer.center, np.float64), float(trainer.radius),
                             up_direction([v.camera for v in trainer.views]), count=count, side=side)
    out = {"normals": surfel_normal_views(trainer, cams)}
    if mesh is not None and len(getattr(mesh, "faces", ())):
        out["mesh"] = shaded_mesh_views(mesh, cams)
    return out


# -------------------------------------------------------------------- summary

#: How the Chamfer protocols are written.
PROTOCOLS = {"nero": "NeRO", "dtu": "DTU"}


def metric_lines(metrics: dict[str, Any]) -> list[tuple[str, str]]:
    """The lines of ``summary.png``'s table: each metric that has a value, formatted."""
    def num(key: str, fmt: str, unit: str = "") -> str | None:
        v = metrics.get(key)
        return None if not isinstance(v, (int, float)) else format(v, fmt) + unit

    rows = [("PSNR", num("psnr", ".2f", " dB")), ("SSIM", num("ssim", ".3f")),
            ("normal MAE", num("normal_mae_deg", ".2f", " deg")),
            (f"Chamfer ({PROTOCOLS.get(metrics.get('chamfer_protocol'), 'NeRO')})", num("chamfer", ".4f")),
            ("iterations", num("iterations", "d")), ("surfels", num("surfels", ",d")),
            ("wall time", num("wall_seconds", ".0f", " s"))]
    for label, key in (("visual hull", "hull"), ("smoothed hull", "hull_smooth")):   # the floor
        c, n = num(f"{key}_chamfer", ".4f"), num(f"{key}_normal_mae_deg", ".2f", " deg")
        if c is not None or n is not None:
            rows.append((label, f"{c or '-'}, {n or '-'}"))
    return [(k, "-" if v is None else v) for k, v in rows]


def summary_picture(metrics: dict[str, Any], views: dict[str, list[np.ndarray]], *,
                    title: str, notes: Sequence[str] = ()) -> np.ndarray:
    """``metrics`` as a table beside the turntable rows (``views``: row name -> pictures)."""
    table = text_block(metric_lines(metrics), width=300, title="metrics.json")
    if notes:
        table = vstack([table, text_block([(n, "") for n in notes], width=300, scale=0.42)])
    labels = {"mesh": "mesh.ply (shaded)", "normals": "surfels' normals"}
    rows = []
    for key in ("mesh", "normals"):
        if key not in views:
            continue
        strip = hstack(views[key], gap=4)
        label = canvas(22, strip.shape[1])
        put_text(label, labels[key], (2, 16))
        rows.append(vstack([label, strip], gap=0))
    right = vstack(rows) if rows else canvas(table.shape[0], 10)
    body = hstack([table, right], gap=12)
    head = canvas(30, body.shape[1])
    put_text(head, title, (8, 21), scale=0.6)
    if text_size(title, 0.6)[0] > body.shape[1]:
        head = canvas(30, text_size(title, 0.6)[0] + 16)
        put_text(head, title, (8, 21), scale=0.6)
    return vstack([head, body], gap=4)
