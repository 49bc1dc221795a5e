"""Relighting and material accuracy of an export, against a synthetic scene's truth.

``python -m mi_claygs.export.study RUN DATASET --env forest --env sunset --out DIR`` exports the
run (into ``DIR/export``), and for each unseen environment (the dataset's ``relight/<name>/``,
rendered by ``mi-claygs-synth --relight-env``) scores against the truth, over black, in sRGB:

- ``export``: the exported asset relit (what a user gets);
- ``surfels``: the trained surfels under the new light, rendered by ``claygs`` (split-sum);
- ``true mesh, fitted``: the dataset's true mesh with the run's materials baked onto it the same
  way (the material error alone, without the geometry's);
- ``true mesh, true material``: the true mesh with the generator's own material through the same
  bake and export (the pipeline's ceiling: noise, 8-bit textures).

Material accuracy: mean absolute error of albedo (linear), metallic and roughness over the
surface (the baked texels) against the generator's material, for the exported mesh (``gbuffer``
and ``nearest`` sampling), the true mesh, and the surfels themselves (opacity-weighted).
Writes ``DIR/study.json`` and ``DIR/relight_<env>.png`` (truth | export | surfels | true mesh).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..cli import Parser, fail

#: The environment's rows for the ``claygs`` render of the surfels.
ENV_ROWS = 64
COLUMNS = ("export", "surfels", "true mesh, fitted", "true mesh, true material")


def _over_black_srgb(rgba: np.ndarray) -> np.ndarray:
    from ..imageio import linear_to_srgb

    return linear_to_srgb(np.clip(rgba[..., :3], 0, None)) * rgba[..., 3:4]


def scores(images: list[np.ndarray], truths: list[np.ndarray]) -> dict[str, float]:
    """Mean PSNR / SSIM of display images [H, W, 3] against the truths."""
    from ..metrics import psnr, ssim

    return {"psnr": round(float(np.mean([psnr(a, b) for a, b in zip(images, truths)])), 2),
            "ssim": round(float(np.mean([ssim(a, b) for a, b in zip(images, truths)])), 4)}


def texel_errors(asset: Any, truth: Any) -> dict[str, float]:
    """Mean absolute error of the baked textures over the surface's texels against ``truth``
    (a :class:`mi_claygs.synth.materials.Material`)."""
    from .atlas import texel_points

    tx = texel_points(asset.mesh)
    t = asset.textures
    albedo = t["albedo"][tx.rows, tx.cols]
    return {"albedo": round(float(np.abs(albedo - np.asarray(truth.base_color)).mean()), 4),
            "metallic": round(float(np.abs(t["metallic"][tx.rows, tx.cols] - truth.metallic).mean()), 4),
            "roughness": round(float(np.abs(t["roughness"][tx.rows, tx.cols] - truth.roughness).mean()), 4)}


def surfel_errors(surfels: Any, truth: Any) -> dict[str, float]:
    """Opacity-weighted mean absolute error of the surfels' own materials."""
    w = surfels.opacities / surfels.opacities.sum()
    return {"albedo": round(float((w[:, None] * np.abs(surfels.albedo - np.asarray(truth.base_color))).sum() / 3), 4),
            "metallic": round(float((w * np.abs(surfels.metallic - truth.metallic)).sum()), 4),
            "roughness": round(float((w * np.abs(surfels.roughness - truth.roughness)).sum()), 4)}


def render_surfels(surfels: Any, light: Any, cameras: list, *, max_hits: int, kappa: float,
                   spp: int = 8) -> list[np.ndarray]:
    """The surfels under ``light`` (an envmap :class:`Environment`) from ``cameras``, by
    ``claygs``: straight-alpha linear RGBA per view."""
    import mitsuba as mi

    from ..data.cameras import NEAR_CLIP
    from ..imageio import read_image, resize
    from ..scene import surfel_scene

    emitter = light.emitter_dict()
    if emitter["type"] != "envmap":
        raise ValueError(f"claygs renders under an envmap, not {emitter['type']!r}: give an EXR/HDR "
                         f"environment (a Blender studio light such as forest)")
    # The bitmap, not the file: an EXR decoded while a surfels shape loads can deadlock (README).
    # At most ENV_ROWS rows: claygs' exact prefiltering operators grow with the texels squared (a
    # 512-row map took 6.7 GB); the runs learn 16-row maps.
    image = read_image(emitter.pop("filename"), channels=3).astype(np.float32)
    if image.shape[0] > ENV_ROWS:
        image = resize(image, 2 * ENV_ROWS, ENV_ROWS)
    emitter["bitmap"] = mi.Bitmap(image)
    scene = surfel_scene(surfels, integrator={"type": "claygs", "aovs": "alpha", "max_hits": max_hits},
                         sensors=(), kappa=kappa, extra={"env": emitter})
    out = []
    for cam in cameras:
        img = np.array(mi.render(scene, sensor=cam.sensor(pixel_format="rgb", near_clip=NEAR_CLIP),
                                 spp=spp), np.float32)
        a = img[..., 3:4]
        out.append(np.concatenate([np.where(a > 1e-4, img[..., :3] / np.maximum(a, 1e-4), 0), a], -1))
    return out


def study(run: Path, dataset: Path, envs: list[str], out: Path, *, texture_res: int = 512,
          faces: int = 30000, spp: int = 64, progress: bool = True) -> dict[str, Any]:
    """Runs the study (see the module doc); returns what ``study.json`` holds."""
    import trimesh
    from tqdm import tqdm

    from ..data.loaders import load_dataset
    from ..figures import Panel, grid
    from ..imageio import read_image, write_png
    from ..synth.environments import resolve_environment
    from ..synth.relight import relit_views
    from ..surfels import SurfelSet
    from ..synth.scene import SCENE_FILE, SceneConfig
    from .asset import bake_asset
    from .mitsuba_scene import write_mitsuba
    from .relight import render_under
    from .run import load_run

    config = SceneConfig.from_json(json.loads((dataset / SCENE_FILE).read_text())["config"])
    truth_material = config.material
    assets = load_run(run, dataset=dataset)
    ds = load_dataset(dataset)
    train, test = [v.camera for v in ds.train], [v.camera for v in ds.test]
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=4 + 4 * len(envs), desc="study", disable=not progress)
    # The export as --format mitsuba writes it (its bake kept, for the material errors).
    exported = bake_asset(assets.mesh, assets.surfels, train, texture_res=texture_res, faces=faces,
                          max_hits=assets.max_hits, kappa=assets.kappa)
    write_mitsuba(out / "export", exported, assets.env_path, train, test)
    bar.update(1)
    nearest = bake_asset(assets.mesh, assets.surfels, train, sampling="nearest", atlas=exported.mesh)
    bar.update(1)
    gt = trimesh.load(dataset / "mesh_gt.ply", force="mesh")
    fitted = bake_asset(gt, assets.surfels, train, texture_res=texture_res, faces=faces,
                        max_hits=assets.max_hits, kappa=assets.kappa)
    write_mitsuba(out / "true_mesh_fitted", fitted, assets.env_path, train, test)
    bar.update(1)
    exact = SurfelSet.on_mesh(gt, 20000, seed=0, opacities=0.95)
    n = len(exact)
    exact = replace(exact, albedo=np.tile(np.asarray(truth_material.base_color, np.float32), (n, 1)),
                    metallic=np.full(n, truth_material.metallic, np.float32),
                    roughness=np.full(n, truth_material.roughness, np.float32))
    write_mitsuba(out / "true_mesh_true_material",
                  bake_asset(gt, exact, train, atlas=fitted.mesh),
                  assets.env_path, train, test)
    bar.update(1)
    result: dict[str, Any] = {
        "run": str(run), "dataset": str(dataset), "material": truth_material.to_json(),
        "bake": exported.stats,
        "material_error": {"export (gbuffer)": texel_errors(exported, truth_material),
                           "export (nearest)": texel_errors(nearest, truth_material),
                           "true mesh (gbuffer)": texel_errors(fitted, truth_material),
                           "surfels": surfel_errors(assets.surfels, truth_material)},
        "relight": {}}
    for env in envs:
        truth_files = relit_views(dataset, env)
        if not truth_files:
            raise FileNotFoundError(f"{str(dataset)!r} has no relit truth under {env!r}: run "
                                    f"mi-claygs-synth --out {dataset} ... --relight-env {env}")
        truths = [_over_black_srgb(read_image(f.with_suffix(".exr"), channels=4)) for f in truth_files]
        light = resolve_environment(env, out_dir=out / "envs")
        renders = {}
        for col, folder in zip((COLUMNS[0], COLUMNS[2], COLUMNS[3]),
                               (out / "export", out / "true_mesh_fitted", out / "true_mesh_true_material")):
            imgs = render_under(folder / "scene.xml", light.emitter_dict(), spp=spp, max_depth=config.max_depth)
            renders[col] = [_over_black_srgb(imgs[f"test_{i}"]) for i in range(len(truths))]
            bar.update(1)
        renders[COLUMNS[1]] = [_over_black_srgb(x) for x in
                               render_surfels(assets.surfels, light, test, max_hits=assets.max_hits,
                                              kappa=assets.kappa)]
        bar.update(1)
        result["relight"][env] = {c: scores(renders[c], truths) for c in COLUMNS}
        rows = [[Panel(f"truth, {env}", truths[i])] + [Panel(c, renders[c][i]) for c in COLUMNS]
                for i in range(min(2, len(truths)))]
        write_png(out / f"relight_{env}.png", grid(rows, side=160, title=f"{run.name} relit under {env}"))
    bar.close()
    (out / "study.json").write_text(json.dumps(result, indent=2))
    return result


def relit_picture(export_dir: Path, dataset: Path, envs: list[str], out: Path, *, side: int = 192,
                  spp: int = 64, view: int = 0) -> Path:
    """One picture of the export relit: the asset under the training light (``studio``) and each of
    ``envs`` from test view ``view`` at ``side``² (top row), the truth at the dataset's size below."""
    from ..data.loaders import load_dataset
    from ..figures import Panel, grid
    from ..imageio import read_image, write_png
    from ..synth.environments import resolve_environment
    from ..synth.relight import relit_views
    from .relight import render_under

    ds = load_dataset(dataset)
    cam = ds.test[view].camera
    sensor = cam.resized(side, side).sensor(near_clip=1e-2)
    top, bottom = [], []
    work = tempfile.TemporaryDirectory()
    for env in ["studio", *envs]:
        light = resolve_environment(env, out_dir=work.name)
        rgba = render_under(export_dir / "scene.xml", light.emitter_dict(), spp=spp,
                            sensors={"view": sensor})["view"]
        label = env
        top.append(Panel(f"export, {label}", _over_black_srgb(rgba)))
        truth = (read_image(ds.test[view].image_path, channels=4) if env == "studio"
                 else read_image(relit_views(dataset, env)[view], channels=4))
        bottom.append(Panel(f"truth, {label}", truth[..., :3] * truth[..., 3:]))
    work.cleanup()
    return write_png(out, grid([top, bottom], side=side))


def main(argv: list[str] | None = None) -> int:
    p = Parser(prog="python -m mi_claygs.export.study", description=__doc__,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("dataset", type=Path)
    p.add_argument("--env", action="append", required=True, help="an unseen environment (repeatable)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--texture-res", type=int, default=512)
    p.add_argument("--faces", type=int, default=30000)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--picture", type=Path, default=None,
                   help="also write this picture: the export under the training light and each --env")
    p.add_argument("-q", "--quiet", action="store_true")
    args = p.parse_args(argv)
    from .. import set_variant
    from .run import ExportError

    set_variant("llvm_ad_rgb")
    try:
        result = study(args.run, args.dataset, args.env, args.out, texture_res=args.texture_res,
                       faces=args.faces, spp=args.spp, progress=not args.quiet)
        if args.picture is not None:
            relit_picture(args.out / "export", args.dataset, args.env, args.picture, spp=args.spp)
    except (ExportError, FileNotFoundError, ValueError) as e:
        fail(p.prog, str(e))
    if not args.quiet:
        print(json.dumps({"material_error": result["material_error"], "relight": result["relight"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
