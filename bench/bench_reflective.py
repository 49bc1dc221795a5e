"""Physics check of ``claygs``: split-sum surfels against Mitsuba's path tracer.

Two objects -- a unit sphere and a torus (non-convex: its inner ring reflects
itself) -- with a **metal** and a **plastic** material at several roughnesses
are rendered twice under the *same* ``envmap`` emitter dict (the project's
studio map, Z up):

* **reference**: Mitsuba's ``path`` integrator on the exact surface (analytic
  ``sphere``; the torus as a smooth-normal triangle mesh), ``hide_emitters``
  so that the background is black like ``claygs``'s premultiplied output,
  ``max_depth`` 8 (inter-reflections of the torus), many spp;
* **claygs**: the reflective integrator on a dense surfel cloud fitted to the
  same surface (:meth:`SurfelSet.on_mesh`, opacity 0.95), same material.

Materials and their references (why: see ``bench/README.md``):

* ``metal`` -- ``principled`` with ``metallic=1``: GGX with alpha = r², Schlick
  Fresnel with F0 = base colour, no diffuse. This *is* our specular model
  except for the masking term (Mitsuba's exact separable Smith against our
  Schlick-GGX k = alpha/2).
* ``metal-model`` (sphere only) -- :func:`model_bsdf` with metallic 1: the same
  with our Schlick-GGX masking, to separate the masking term from the split sum.
* ``plastic`` -- :func:`model_bsdf` (a Python BSDF): exactly the shading model of
  ``claygs`` -- GGX + Schlick with F0 = 0.04 and Schlick-GGX masking, plus a
  Lambertian (1 - M) Λ/π weighted by 1 - S(n.v, r) (``energy_conserving``) --
  path traced. Isolates the split-sum and visibility/indirect errors from any
  material mismatch.
* ``plastic-principled`` (sphere only) -- Mitsuba's own ``principled`` with
  ``metallic=0, specular=0.5`` (eta 1.5, exact dielectric Fresnel, F0 = 0.04,
  Burley diffuse with retro-reflection, diffuse *not* weighted by 1 - S) against
  ``claygs`` with ``energy_conserving=false`` (the same plain sum): what remains
  against an independent, standard material.

Columns: ``exact`` is the split-sum shading evaluated on the exact surface
(:func:`split_sum_exact`, no surfels): its gap to the reference is the
shading approximation alone. ``claygs`` modes are visibility/indirect:
``off/off`` for both objects; on the torus also ``surfels/off`` (reflected rays
occluded by the surfels see black), ``mesh/off`` (occlusion by the exact mesh)
and ``surfels/sh-fit``: the paper's per-surfel indirect SH ``ind_sh`` (degree
``--ind-degree``) fitted by Adam to path-traced images of ``fit_views``
*other* views (geometry, material and environment fixed), then evaluated on
the test view.

Metric: PSNR in dB over the pixels the surface fully covers (every one of
8x8 stratified sub-pixel rays hits it), of ``linear_to_srgb(clip(L, 0, 1))``.
``floor`` is the PSNR between two references with different seeds: the
reference noise alone; a perfect ``claygs`` would score about floor + 3 dB.
In brackets (torus): the PSNR over the covered pixels whose reflected ray (from the
mesh, the exact surface) hits the torus itself, where visibility and
indirect light act.

Usage::

    python bench/bench_reflective.py [--res 96] [--ref-spp 2048] [--quick]

Writes ``bench/results/<out>.md`` and ``.json`` (``--out``, default
``reflective``) and prints the tables.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from typing import Any

import numpy as np
from common import write_results
from reflective_scenes import (IND_START, OBJECT_MATERIALS, BenchConfig, ObjectSetup,
                               coverage_and_occlusion, environment, objects, render_reference,
                               sensor, surfel_material)


def parse_args(argv: list[str] | None = None) -> BenchConfig:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--res", type=int, default=96, help="test view size in pixels (default 96)")
    p.add_argument("--roughness", default="0.05,0.1,0.25,0.5", help="roughnesses (comma-separated)")
    p.add_argument("--ref-spp", type=int, default=2048, help="reference spp (default 2048)")
    p.add_argument("--claygs-spp", type=int, default=16, help="claygs spp (default 16)")
    p.add_argument("--fit-steps", type=int, default=40, help="Adam steps of the ind_sh fit (default 40)")
    p.add_argument("--ind-degree", type=int, default=1, choices=(0, 1, 2, 3),
                   help="SH degree of ind_sh (default 1; 2 generalised slightly worse to the test view)")
    p.add_argument("--no-fit", action="store_true", help="skip the ind_sh fit")
    p.add_argument("--quick", action="store_true",
                   help="64², 512 spp, roughness 0.1/0.5, 20 fit steps at 40² (~3 min)")
    p.add_argument("--out", default="reflective", help="results file stem in bench/results")
    a = p.parse_args(argv)
    try:
        rough = tuple(float(x) for x in a.roughness.split(",") if x.strip())
    except ValueError:
        p.error(f"--roughness={a.roughness!r}: expected comma-separated numbers, e.g. 0.1,0.5")
    if not rough or not all(0.0 < r <= 1.0 for r in rough):
        p.error(f"--roughness={a.roughness!r}: need values in (0, 1]")
    for name in ("res", "ref_spp", "claygs_spp"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')}={getattr(a, name)} must be >= 1")
    if a.fit_steps < 0:
        p.error(f"--fit-steps={a.fit_steps} must be >= 0")
    cfg = BenchConfig(res=a.res, roughness=rough, ref_spp=a.ref_spp, claygs_spp=a.claygs_spp,
                      fit=not a.no_fit and a.fit_steps > 0, fit_steps=a.fit_steps,
                      ind_degree=a.ind_degree, out=a.out)
    if a.quick:
        from dataclasses import replace

        cfg = replace(cfg, res=64, ref_spp=512, roughness=(0.1, 0.5), fit_steps=min(cfg.fit_steps, 20),
                      fit_res=40, sphere_surfels=30000, torus_surfels=40000)
    return cfg


# ---------------------------------------------------------------------- claygs

def claygs_scene(o: ObjectSetup, env: dict, camera, res: int, spp: int) -> Any:
    from mi_claygs.scene import surfel_scene

    s = sensor(camera, res)
    s["sampler"]["sample_count"] = spp
    return surfel_scene(o.surfels, sensors=[s], extra={"env": env},
                        integrator={"type": "claygs", "visibility": "off", "indirect": "off"})


def claygs_integrator(o: ObjectSetup, mode: str, energy_conserving: bool) -> Any:
    """``mode`` = '<visibility>/<indirect>'; indirect 'sh-fit' is ``sh`` with fitted ``ind_sh``."""
    import mitsuba as mi

    vis, ind = mode.split("/")
    d = {"type": "claygs", "visibility": vis, "indirect": "sh" if ind == "sh-fit" else ind,
         "aovs": "alpha", "energy_conserving": energy_conserving}
    if vis == "mesh":
        d["visibility_mesh"] = o.shape["filename"]
    return mi.load_dict(d)


def set_material(scene: Any, material: str, roughness: float) -> None:
    import mitsuba as mi

    params = mi.traverse(scene)
    albedo, metallic, _ = surfel_material(material)
    n = params["surfels.metallic"].shape[0]
    params["surfels.albedo"] = mi.TensorXf(np.tile(np.asarray(albedo, np.float32), (n, 1)))
    params["surfels.metallic"] = mi.TensorXf(np.full(n, metallic, np.float32))
    params["surfels.roughness"] = mi.TensorXf(np.full(n, roughness, np.float32))
    params.update()


def set_ind_sh(scene: Any, value: np.ndarray | None) -> None:
    import mitsuba as mi

    params = mi.traverse(scene)
    shape = tuple(params["surfels.ind_sh"].shape)
    params["surfels.ind_sh"] = mi.TensorXf(np.zeros(shape, np.float32) if value is None else value)
    params.update()


def render_claygs(scene: Any, integ: Any, spp: int, seed: int = 0) -> np.ndarray:
    import mitsuba as mi

    return np.array(mi.render(scene, integrator=integ, spp=spp, seed=seed), np.float32)


def split_sum_exact(o: ObjectSetup, env: dict, material: str, roughness: float, camera, res: int,
                    sub: int = 4) -> np.ndarray:
    """The split-sum shading of ``claygs`` evaluated on the *exact* surface (no surfels).

    A slow, obvious twin of the integrator's deferred shading (visibility and
    indirect off) on the reference shape's own normals, through the same
    :class:`EnvironmentLight` and DFG table, ``sub``² stratified rays per
    pixel: comparing it with the reference measures the split-sum (and
    masking-term) error alone; comparing it with ``claygs`` the surfel
    representation's.
    """
    import drjit as dr
    import mitsuba as mi

    from mi_claygs.shading.envlight import EnvironmentLight
    from mi_claygs.shading.ggx import DFG

    scene = mi.load_dict({"type": "scene", "sensor": sensor(camera, res), "object": o.shape, "env": env})
    light = EnvironmentLight.from_emitter(scene.environment())
    albedo, metallic, ec = surfel_material(material)
    ys, xs = np.mgrid[0:res, 0:res]
    oy, ox = np.mgrid[0:sub, 0:sub]
    fx = (xs[..., None, None] + (ox + 0.5) / sub).ravel() / res
    fy = (ys[..., None, None] + (oy + 0.5) / sub).ravel() / res
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(fx, fy), mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    v = -ray.d
    n = si.sh_frame.n
    n = dr.select(dr.dot(n, v) < 0, -n, n)
    n_dot_v = dr.clip(dr.dot(n, v), 1e-4, 1.0)
    wr = 2.0 * dr.dot(v, n) * n - v
    base = mi.Color3f(*albedo)
    f0 = 0.04 * (1.0 - metallic) + base * metallic
    rough = dr.full(mi.Float, roughness, dr.width(n_dot_v))
    A, B = DFG().eval(n_dot_v, rough)
    S = f0 * A + B
    kd = (1.0 - metallic) * (1.0 - S if ec else 1.0)
    L = dr.select(si.is_valid(), S * light.specular(wr, rough) + base * kd * light.irradiance(n), 0.0)
    img = np.stack([np.array(L.x), np.array(L.y), np.array(L.z)], -1)
    return img.reshape(res, res, sub * sub, 3).mean(2).astype(np.float32)


def fit_ind_sh(cfg: BenchConfig, scene: Any, integ: Any, targets: list[np.ndarray],
               masks: list[np.ndarray]) -> dict:
    """Adam on ``surfels.ind_sh`` only: L2 (linear radiance, covered pixels) to the
    path-traced ``targets`` of the sensors of ``scene``, one render per sensor per step."""
    import drjit as dr
    import mitsuba as mi

    from mi_claygs.render.differentiable import render
    from mi_claygs.surfels import rgb_to_sh_dc

    params = mi.traverse(scene)
    key = "surfels.ind_sh"
    opt = mi.ad.Adam(lr=cfg.fit_lr)
    # Start from L_ind ~ 0 (the surfels/off image; zero coefficients would mean grey
    # 0.5 in the 3DGS convention), slightly above the clamp at 0 so gradients flow.
    start = np.zeros(tuple(params[key].shape), np.float32)
    start[:, 0, :] = rgb_to_sh_dc(np.full(3, IND_START))
    opt[key] = mi.TensorXf(start)   # a fresh leaf
    params.update(opt)
    tgt = [mi.TensorXf(t) for t in targets]
    w = [mi.TensorXf(np.repeat(m[..., None], 3, -1).astype(np.float32) / max(m.sum(), 1)) for m in masks]
    losses = []
    t0 = time.perf_counter()
    for it in range(cfg.fit_steps):
        total = 0.0
        for i in range(len(tgt)):
            img = render(scene, params, i, integ, it * len(tgt) + i, 1)
            loss = dr.sum(dr.square(img[..., :3] - tgt[i]) * w[i], axis=None)
            dr.backward(loss)
            total += float(np.array(loss).ravel()[0])
        dr.sync_thread()   # DESIGN.md, "Races"
        opt.step()
        params.update(opt)
        losses.append(total / len(tgt))
    ind = np.array(params[key])
    params[key] = mi.TensorXf(np.zeros(ind.shape, np.float32))
    params.update()
    return {"ind_sh": ind, "loss_first": losses[0], "loss_last": losses[-1],
            "seconds": time.perf_counter() - t0, "steps": cfg.fit_steps}


# --------------------------------------------------------------------- metrics

def psnr_srgb(img: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> float:
    from mi_claygs.imageio import linear_to_srgb
    from mi_claygs.metrics import psnr

    if not mask.any():
        return float("nan")
    return psnr(linear_to_srgb(img[..., :3]), linear_to_srgb(ref[..., :3]), mask)


# ------------------------------------------------------------------------ main

@dataclass
class Row:
    object: str
    material: str
    roughness: float
    floor: float                                   # PSNR between two reference seeds
    psnr: dict = field(default_factory=dict)       # mode -> PSNR (covered pixels)
    psnr_occl: dict = field(default_factory=dict)  # mode -> PSNR (self-reflecting pixels)
    mean_ratio: dict = field(default_factory=dict)  # mode -> mean(L) / mean(L_ref) over covered pixels
    fit: dict = field(default_factory=dict)


def object_modes(cfg: BenchConfig, name: str) -> list[str]:
    if name == "sphere":
        return ["exact", "off/off"]
    return ["exact", "off/off", "surfels/off", "mesh/off"] + (["surfels/sh-fit"] if cfg.fit else [])


def run(cfg: BenchConfig) -> tuple[list[Row], dict]:
    import drjit as dr

    from mi_claygs.scene import surfel_scene

    timings: dict[str, float] = {"reference": 0.0, "claygs": 0.0, "fit": 0.0}
    rows: list[Row] = []
    env = environment(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        for o in objects(cfg, Path(tmp)):
            modes = object_modes(cfg, o.name)
            cover, occl = coverage_and_occlusion(o, o.camera, cfg.res)
            mask = cover >= 1.0
            occl_mask = mask & occl
            scene = claygs_scene(o, env, o.camera, cfg.res, cfg.claygs_spp)
            fit_scene = fit_masks = None
            if "surfels/sh-fit" in modes:
                fit_scene = surfel_scene(o.surfels, sensors=[sensor(c, cfg.fit_res) for c in o.fit_cameras],
                                         extra={"env": env}, integrator={"type": "claygs"})
                fit_masks = [coverage_and_occlusion(o, c, cfg.fit_res, sub=4)[0] >= 1.0 for c in o.fit_cameras]
            print(f"{o.name}: {int(mask.sum())} covered pixels, {int(occl_mask.sum())} self-reflecting; "
                  f"{len(o.surfels)} surfels", flush=True)
            for material in OBJECT_MATERIALS[o.name]:
                _, _, ec = surfel_material(material)
                integs = {m: claygs_integrator(o, m, ec) for m in modes if m != "exact"}
                for r in cfg.roughness:
                    t0 = time.perf_counter()
                    ref = render_reference(cfg, o, env, material, r, o.camera, cfg.res, cfg.ref_spp, seed=0)
                    ref2 = render_reference(cfg, o, env, material, r, o.camera, cfg.res, cfg.ref_spp, seed=1)
                    timings["reference"] += time.perf_counter() - t0
                    row = Row(o.name, material, r, psnr_srgb(ref2, ref, mask))
                    set_material(scene, material, r)
                    for mode in modes:
                        if mode == "exact":
                            img = split_sum_exact(o, env, material, r, o.camera, cfg.res)
                        elif mode == "surfels/sh-fit":
                            set_material(fit_scene, material, r)
                            t1 = time.perf_counter()
                            targets = [render_reference(cfg, o, env, material, r, c, cfg.fit_res, cfg.fit_spp, 2)
                                       for c in o.fit_cameras]
                            timings["reference"] += time.perf_counter() - t1
                            fit = fit_ind_sh(cfg, fit_scene, integs[mode], targets, fit_masks)
                            timings["fit"] += fit["seconds"]
                            set_ind_sh(scene, fit.pop("ind_sh"))
                            row.fit = fit
                            t1 = time.perf_counter()
                            img = render_claygs(scene, integs[mode], cfg.claygs_spp)
                            timings["claygs"] += time.perf_counter() - t1
                            set_ind_sh(scene, None)
                        else:
                            t1 = time.perf_counter()
                            img = render_claygs(scene, integs[mode], cfg.claygs_spp)
                            timings["claygs"] += time.perf_counter() - t1
                        row.psnr[mode] = psnr_srgb(img, ref, mask)
                        row.mean_ratio[mode] = float(img[..., :3][mask].mean() / ref[mask].mean())
                        if o.name == "torus":
                            row.psnr_occl[mode] = psnr_srgb(img, ref, occl_mask)
                    rows.append(row)
                    text = ", ".join(f"{m} {row.psnr[m]:.2f}" + (f" ({row.psnr_occl[m]:.2f})" if m in row.psnr_occl
                                                                 else "") for m in modes)
                    print(f"  {material:18s} r={r:<5} floor {row.floor:.2f} | {text}"
                          + (f" | fit loss {row.fit['loss_first']:.2e} -> {row.fit['loss_last']:.2e} "
                             f"in {row.fit['seconds']:.0f} s" if row.fit else ""), flush=True)
                    dr.flush_malloc_cache()
    return rows, timings


def markdown(rows: list[Row], info: dict, cfg: BenchConfig) -> str:
    lines = ["# claygs against Mitsuba's path tracer", "",
             f"{info['date']}, {info['cpu_count']} cores (load {info['loadavg']:.1f}), Mitsuba {info['mitsuba']}, "
             f"Dr.Jit {info['drjit']}; {cfg.res}² px; reference `path` {cfg.ref_spp} spp, max_depth {cfg.max_depth}; "
             f"claygs {cfg.claygs_spp} spp; studio map {cfg.env_width}×{cfg.env_width // 2} × {cfg.env_scale}; "
             f"surfels: sphere {cfg.sphere_surfels}, torus {cfg.torus_surfels}, opacity {cfg.opacity}, "
             f"scale factor {cfg.scale_factor}. PSNR (dB) of sRGB(clip(L, 0, 1)) over the fully covered pixels. "
             "*floor*: reference against reference (other seed). *exact*: the split-sum shading on the exact "
             "surface (no surfels). claygs modes are visibility/indirect.", ""]
    sphere = [r for r in rows if r.object == "sphere"]
    if sphere:
        head = " | ".join(f"{m} exact / claygs (floor)" for m in OBJECT_MATERIALS["sphere"])
        lines += ["## Sphere (claygs off/off)", "", f"| r | {head} |",
                  "|---:|" + "---:|" * len(OBJECT_MATERIALS["sphere"])]
        for r in cfg.roughness:
            cells = []
            for m in OBJECT_MATERIALS["sphere"]:
                row = next((x for x in sphere if x.material == m and x.roughness == r), None)
                cells.append(f"{row.psnr['exact']:.1f} / **{row.psnr['off/off']:.1f}** ({row.floor:.0f})"
                             if row else "–")
            lines.append(f"| {r} | " + " | ".join(cells) + " |")
        lines.append("")
    torus = [r for r in rows if r.object == "torus"]
    if torus:
        modes = list(torus[0].psnr)
        lines += ["## Torus: all covered pixels (in brackets: the self-reflecting ones)", "",
                  "| material | r | floor | " + " | ".join(modes) + " |",
                  "|---|---:|---:|" + "---:|" * len(modes)]
        for row in torus:
            cells = [f"{row.psnr[m]:.1f} ({row.psnr_occl[m]:.1f})" for m in modes]
            lines.append(f"| {row.material} | {row.roughness} | {row.floor:.0f} | " + " | ".join(cells) + " |")
        fits = [row for row in torus if row.fit]
        if fits:
            lines += ["", f"sh-fit: `ind_sh` (SH degree {cfg.ind_degree}) fitted by Adam (lr {cfg.fit_lr}, "
                          f"{fits[0].fit['steps']} steps) to {cfg.fit_views} other views ({cfg.fit_res}², "
                          f"{cfg.fit_spp} spp references), geometry, material and environment fixed; loss "
                      + "; ".join(f"{row.material} r={row.roughness} {row.fit['loss_first']:.2e}→"
                                  f"{row.fit['loss_last']:.2e}" for row in fits) + "."]
        lines.append("")
    lines += ["Mean brightness claygs / reference (covered pixels): "
              + "; ".join(f"{row.object} {row.material} r={row.roughness} {row.mean_ratio['off/off']:.3f}"
                          for row in rows) + ".", ""]
    t = info["timings"]
    lines += [f"Wall {info['wall_s']:.0f} s (references {t['reference']:.0f} s, claygs renders {t['claygs']:.0f} s, "
              f"ind_sh fits {t['fit']:.0f} s).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    import mi_claygs

    mi_claygs.register()
    info = {"date": time.strftime("%Y-%m-%d"), "cpu_count": os.cpu_count(), "loadavg": os.getloadavg()[0],
            "mitsuba": mi.__version__, "drjit": dr.__version__, "python": platform.python_version()}
    print(f"bench_reflective: {info['cpu_count']} cores, {cfg.res}² px, ref {cfg.ref_spp} spp, "
          f"roughness {list(cfg.roughness)}", flush=True)
    t0 = time.perf_counter()
    rows, timings = run(cfg)
    info["wall_s"] = time.perf_counter() - t0
    info["timings"] = timings
    info["loadavg_end"] = os.getloadavg()[0]
    md = markdown(rows, info, cfg)
    write_results(cfg.out, md, {"machine": info, "config": asdict(cfg),
                                 "rows": [asdict(x) for x in rows]}, info["wall_s"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
