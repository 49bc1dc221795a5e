"""Where do the surfels' learned clay reflectances sit, against the clay's true shadowing?

With ``--clay-albedo surfels`` each surfel of the forward-shaded clay learns its own
reflectance rho_i, so that the clay's self-shadowing and inter-reflection can darken the
surfels instead of bending their normals. This compares, on the test views' interior pixels
(true mask and rendered alpha above 0.99):

* the true *shading ratio* S = clay / (rho E(n) / pi): the true clay image over the
  unshadowed clay at the true normals under the clay's own light (the scene's environment,
  through the project's irradiance lookup), 1 where nothing shadows or inter-reflects;
* the learned ratio R = (blended rho_i) / rho of a run's surfels.

Reported: the correlation of S and R, and the mean R where S says shadow (S < 0.7) and where it
says open sky (0.9 < S < 1.1); a picture of the first test views (true clay | S | R, ratios
shown from 0 (black) to 1.2 (white), enlarged 3x).

    python bench/bench_clay_albedo.py --scene gold-knot \\
        --run bench/results/runs/64px-32v-32spp-6000s-2400it-2400clay/gold-knot/clay-guided
        (runs before 22 December: .../lambda_normal-0.5/normal_edges-skip/gold-knot/shaded-albedo)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS_DIR, run_folder, write_results  # noqa: E402


def shading_ratio(data: Path, views, rho: float) -> list[np.ndarray]:
    """S = clay / (rho E(n)/pi) per test view ([H, W]; 0 off the object)."""
    import drjit as dr
    import mitsuba as mi

    from mi_claygs.clay.rendered import clay_environment
    from mi_claygs.data.loaders import load_dataset

    dataset = load_dataset(data)
    integrator = mi.load_dict({"type": "claygs", "indirect": "off", "visibility": "off"})
    scene = mi.load_dict({"type": "scene", "light": clay_environment(dataset).emitter_dict(),
                          "integrator": integrator})
    light = integrator.environment(scene)
    out = []
    for v, tv in zip(dataset.views("test"), views):
        n = v.normals()
        if n is None:
            raise SystemExit(f"{data}: test view {v.key} has no normal map; S needs the true normals")
        flat = n.reshape(-1, 3).astype(np.float64)
        length = np.linalg.norm(flat, axis=1)
        unit = flat / np.maximum(length, 1e-12)[:, None]
        with dr.suspend_grad():
            e = np.array(light.irradiance(mi.Vector3f(*[mi.Float(unit[:, i].astype(np.float32))
                                                         for i in range(3)]))).T
        clay = np.array(tv.clay_linear).reshape(-1, 3)
        s = np.where(length > 0.5, clay.mean(1) / np.maximum(rho * e.mean(1), 1e-6), 0.0)
        out.append(s.reshape(n.shape[:2]))
    return out


def main(argv: list[str] | None = None) -> int:
    import common

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", default="gold-knot", choices=[s[0] for s in common.SCENES])
    p.add_argument("--run", required=True, help="a run folder (its surfels.ply) trained with --clay-albedo surfels")
    p.add_argument("--res", type=int, default=64)
    p.add_argument("--views", type=int, default=32)
    p.add_argument("--spp", type=int, default=32, help="samples per pixel of the dataset")
    p.add_argument("--render-spp", type=int, default=4)
    p.add_argument("--pictures", type=int, default=3, help="test views in the picture")
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.add_argument("--name", default="", help="results stem (default clay_albedo_<scene>)")
    args = p.parse_args(argv)
    ply = run_folder(p, "--run", args.run) / "surfels.ply"

    import mitsuba as mi

    mi.set_variant(args.variant)
    import mi_claygs
    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.scene import surfels_shape
    from mi_claygs.surfels import SurfelSet
    from mi_claygs.parameters import CLAY_REFLECTANCE
    from mi_claygs.train import prepare_views

    mi_claygs.register()
    t0 = time.perf_counter()
    data = common.build_named_scene(p, args.scene, res=args.res, views=args.views, spp=args.spp)
    views = prepare_views(attach_clay(load_dataset(data), "rendered"), "test", 1, with_clay=True)
    ratios = shading_ratio(data, views, CLAY_REFLECTANCE)
    surfels = SurfelSet.load_ply(ply)
    integrator = mi.load_dict({"type": "claygs", "aovs": "alpha,albedo", "indirect": "off",
                               "visibility": "off", "clay_reflectance": CLAY_REFLECTANCE,
                               "clay_light": "sh", "clay_shading": "forward", "clay_albedo": "surfels"})
    scene = mi.load_dict({"type": "scene", "surfels": surfels_shape(surfels), "env": {"type": "constant"},
                          "integrator": integrator})
    s_all, r_all, pictures = [], [], []
    for k, (v, s) in enumerate(zip(views, ratios)):
        img = np.array(mi.render(scene, sensor=v.sensor, spp=args.render_spp, seed=0))
        alpha, albedo = img[..., 3], img[..., 4]
        r = albedo / np.maximum(alpha, 1e-6) / CLAY_REFLECTANCE
        m = (np.array(v.mask)[..., 0] > 0.99) & (alpha > 0.99)
        s_all.append(s[m])
        r_all.append(r[m])
        if k < args.pictures:
            clay = np.clip(np.array(v.clay_linear), 0.0, 1.0)
            show = [np.repeat((np.clip(x, 0.0, 1.2) / 1.2 * m)[..., None], 3, -1) for x in (s, r)]
            pictures.append(np.concatenate([clay ** (1 / 2.2)] + show, 1))
    s_all, r_all = np.concatenate(s_all), np.concatenate(r_all)
    shadow, open_sky = s_all < 0.7, (s_all > 0.9) & (s_all < 1.1)
    stats = {"pixels": int(len(s_all)), "correlation": float(np.corrcoef(s_all, r_all)[0, 1]),
             "shadow_fraction": float(shadow.mean()),
             "r_in_shadow": float(r_all[shadow].mean()) if shadow.any() else None,
             "s_in_shadow": float(s_all[shadow].mean()) if shadow.any() else None,
             "r_open_sky": float(r_all[open_sky].mean()) if open_sky.any() else None,
             "r_mean": float(r_all.mean()), "s_mean": float(s_all.mean())}

    import cv2

    name = args.name or f"clay_albedo_{args.scene}"
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    picture = np.clip(np.concatenate(pictures, 0), 0.0, 1.0)
    picture = cv2.resize(picture, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)   # 64 px views are small
    cv2.imwrite(str(RESULTS_DIR / f"{name}.png"), (picture[..., ::-1] * 255).round().astype(np.uint8))

    def fmt(x):
        return "—" if x is None else f"{x:.3f}"

    lines = [f"# Learned clay reflectance against the true shading ratio, {args.scene}, run {args.run}", "",
             "| interior pixels | corr(S, R) | mean S | mean R | S < 0.7: share / mean S / mean R | "
             "0.9 < S < 1.1: mean R |", "|---|---|---|---|---|---|",
             f"| {stats['pixels']} | {stats['correlation']:.3f} | {stats['s_mean']:.3f} | {stats['r_mean']:.3f} | "
             f"{stats['shadow_fraction']:.3f} / {fmt(stats['s_in_shadow'])} / {fmt(stats['r_in_shadow'])} | "
             f"{fmt(stats['r_open_sky'])} |", "",
             f"{len(views)} test views; picture (a row per view: true clay | S | R, ratios 0-1.2): "
             f"results/{name}.png"]
    write_results(name, "\n".join(lines) + "\n", {"args": vars(args), **stats}, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
