"""The validation itself: render a :class:`~mi_claygs.blender.scene.Scene` with Cycles (twice,
two seeds: the noise floor) and with Mitsuba, compare, and write the report folder.

>>> from mi_claygs.blender import runner, sources, validation
>>> scene = sources.load("data/default", "/tmp/work")
>>> validation.validate(scene, "out/validate", blender=runner.find_blender(), spp=64)

The folder (written under a temporary name, renamed at the end: never half-written)::

    DIR/report.json   settings, per view and channel PSNR/SSIM (+ noise floor), the summary
    DIR/report.md     the same as tables, with the pictures
    DIR/view_<i>.png  Blender | Mitsuba | difference (colour bar), one row per channel
    DIR/renders/      the Cycles EXRs (view_<i>_<material>_seed<s>.exr) and Mitsuba's
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..imageio import write_exr, write_png
from . import compare as cmp
from . import runner
from .report import write_markdown
from .scene import Scene, mitsuba_dict, write_job
from ..folders import publish_folder

REPORT = "report.json"


class OutputExistsError(FileExistsError):
    """DIR holds earlier results and ``force`` was not given."""


def render_mitsuba(scene: Scene, work: Path, *, spp: int, seed: int, clay: bool,
                   aovs: bool, principled: bool = True, on_view: Callable[[], None] | None = None
                   ) -> tuple[list[cmp.Render], list[np.ndarray]]:
    """Mitsuba's renders of every camera: the object's material (with normal and depth AOVs
    when ``aovs``), Mitsuba's matching clay (:func:`conventions.clay_bsdf`) and, for the
    report, Mitsuba's principled clay. Returns the renders and the principled-clay RGBAs."""
    import mitsuba as mi

    from ..data.cameras import NEAR_CLIP
    from ..synth.scene import render_rgba

    obj = mi.load_dict(mitsuba_dict(scene, work, material="object"))
    which = ("clay", "clay_principled") if principled else ("clay",)
    clays = {m: mi.load_dict(mitsuba_dict(scene, work, material=m)) for m in which} if clay else {}
    aov = (mi.load_dict({"type": "aov", "aovs": "dd:depth,nn:sh_normal",
                         "integrator": {"type": "path", "max_depth": int(scene.max_depth),
                                        "hide_emitters": True}}) if aovs else None)
    out, principled_rgba = [], []
    for i, cam in enumerate(scene.cameras):
        sensor = cam.sensor(near_clip=NEAR_CLIP, far_clip=1e4)
        rgba, ch = render_rgba(obj, sensor, spp, seed + i, aov)
        prem = np.concatenate([rgba[..., :3] * rgba[..., 3:], rgba[..., 3:]], -1)
        r = cmp.Render(prem)
        if aov is not None:
            a = np.maximum(rgba[..., 3:4], 1e-4)
            full = rgba[..., 3] > cmp.FULL
            n = ch["nn"] / a
            r.normal = np.where(full[..., None], n / np.maximum(np.linalg.norm(n, axis=-1,
                                                                               keepdims=True), 1e-8), 0.0)
            r.depth = np.where(full, cam.distance_from_center(ch["dd"][..., 0] / a[..., 0], NEAR_CLIP,
                                                              full), 0.0)
        if clay:
            for m, sc in clays.items():
                c, _ = render_rgba(sc, sensor, spp, seed + i)
                c = np.concatenate([c[..., :3] * c[..., 3:], c[..., 3:]], -1)
                if m == "clay":
                    r.clay = c
                else:
                    principled_rgba.append(c)
        out.append(r)
        if on_view is not None:
            on_view()
    return out, principled_rgba


def check_output(out: Path, force: bool) -> None:
    """Refuses a DIR that holds something unless ``force``; a DIR that is a file always."""
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"--out {str(out)!r} is a file; name a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise OutputExistsError(f"--out {str(out)!r} already holds results; pass --force to "
                                f"replace them, or choose another folder")


def validate(scene: Scene, out: str | os.PathLike, *, blender: runner.Blender, spp: int = 64,
             channels: Sequence[str] = cmp.CHANNELS, seed: int = 0, threads: int | None = None,
             force: bool = False, progress: bool = True) -> dict[str, Any]:
    """Renders ``scene`` with Cycles and Mitsuba, compares and writes the report folder ``out``.

    Args:
        scene: the scene (its cameras are the views compared).
        out: the report folder (see the module docstring).
        blender: from :func:`runner.find_blender`.
        spp: samples per pixel of every render (both renderers).
        channels: a subset of :data:`compare.CHANNELS`.
        seed: the first seed; the noise floor's second Cycles render uses ``seed + 1``.
        threads: Cycles threads (``None``: all).
        force: replace an earlier report in ``out``.
        progress: show progress bars.

    Returns:
        The report (what ``report.json`` holds).

    Raises:
        OutputExistsError: ``out`` holds results and not ``force``.
        runner.BlenderError: Cycles failed.
    """
    from tqdm import tqdm

    out = Path(out)
    check_output(out, force)
    channels = tuple(c for c in cmp.CHANNELS if c in channels)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "renders").mkdir(parents=True)
    t0 = time.time()
    try:
        clay = "clay" in channels
        passes = tuple(c for c in ("normal", "depth") if c in channels)
        n = len(scene.cameras)
        renders = []
        for i in range(n):
            for mat in ("object", "clay") if clay else ("object",):
                for s in (seed, seed + 1):
                    renders.append({"camera": i, "material": mat, "seed": s + 1000 * i,
                                    "out": str(tmp / "renders" / f"view_{i}_{mat}_seed{s}.exr")})
            for p in passes:  # a pixel's normal and depth are averages over its footprint: as
                # many samples as the colour, so that both renderers' averages are as noisy
                renders.append({"camera": i, "material": p, "seed": seed, "spp": spp,
                                "out": str(tmp / "renders" / f"view_{i}_{p}.exr")})
        job = write_job(scene, tmp / "job", renders, spp=spp, threads=threads)
        bar = tqdm(total=len(renders) + 2 * n, desc="Cycles + Mitsuba", unit="render",
                   disable=not progress)
        t_b0 = time.time()
        runner.run_job(blender, job, on_render=lambda _: bar.update(1))
        t_blender = time.time() - t_b0
        t_m0 = time.time()
        mitsuba, principled = render_mitsuba(scene, tmp / "job", spp=spp, seed=seed + 7919,
                                             clay=clay, aovs=bool(passes),
                                             on_view=lambda: bar.update(1))
        mitsuba2, _ = render_mitsuba(scene, tmp / "job", spp=spp, seed=seed + 15331, clay=clay,
                                     aovs=bool(passes), principled=False,
                                     on_view=lambda: bar.update(1))
        t_mitsuba = time.time() - t_m0
        bar.close()
        views = []
        for i, cam in enumerate(scene.cameras):
            def read(name: str) -> np.ndarray | None:
                f = tmp / "renders" / f"view_{i}_{name}.exr"
                return runner.read_render(f) if f.is_file() else None
            extra = {"normal": read("normal"), "depth": read("depth")}
            ba = cmp.from_blender(read(f"object_seed{seed}"), cam,
                                  clay=read(f"clay_seed{seed}"), **extra)
            bb = cmp.from_blender(read(f"object_seed{seed + 1}"), cam,
                                  clay=read(f"clay_seed{seed + 1}"), **extra)
            mi_r = mitsuba[i]
            write_exr(tmp / "renders" / f"view_{i}_mitsuba.exr", mi_r.rgba)
            if mi_r.clay is not None:
                write_exr(tmp / "renders" / f"view_{i}_mitsuba_clay.exr", mi_r.clay)
            entry: dict[str, Any] = {"view": i, "picture": pic_name(i), "channels": {}}
            for ch in channels:
                res = {"mitsuba_vs_blender": cmp.compare(mi_r, ba, ch)}
                # Cycles renders normals and depth once: their floor is Mitsuba's alone (a
                # pixel's average normal is noisy where the surface is: a rough fused mesh).
                if ch not in ("normal", "depth"):
                    res["noise_floor"] = cmp.compare(bb, ba, ch)
                res["mitsuba_noise_floor"] = cmp.compare(mitsuba2[i], mi_r, ch)
                if ch in ("rgb", "clay", "alpha"):
                    e = cmp.expected_psnr(res["noise_floor"], res["mitsuba_noise_floor"])
                    res["expected"] = None if e is None else {"psnr": e}
                if ch == "clay" and principled:
                    res["principled_clay_vs_blender"] = cmp.compare(
                        cmp.Render(ba.rgba, principled[i]), ba, "clay")
                if ch == "rgb" and scene.reference:  # over white, as the run's renders are
                    ref = scene.reference[i]
                    truth = cmp.display(np.concatenate([ref[..., :3] * ref[..., 3:], ref[..., 3:]],
                                                       -1), 1.0)
                    res["blender_vs_ground_truth"] = cmp.vs_truth(cmp.display(ba.rgba, 1.0), truth)
                    res["mitsuba_vs_ground_truth"] = cmp.vs_truth(cmp.display(mi_r.rgba, 1.0), truth)
                    if scene.model_renders:
                        res["claygs_vs_ground_truth"] = cmp.vs_truth(scene.model_renders[i], truth)
                if res["mitsuba_vs_blender"] is not None:
                    entry["channels"][ch] = res
            views.append(entry)
            pic = cmp.side_by_side(ba, mi_r, channels, title=f"{Path(scene.source).name or 'scene'}: "
                                   f"view {i} ({cam.width}x{cam.height}, {spp} spp)",
                                   reference=scene.reference[i] if scene.reference else None,
                                   model=scene.model_renders[i] if scene.model_renders else None)
            write_png(tmp / pic_name(i), pic)
        shutil.rmtree(tmp / "job", ignore_errors=True)
        report = {"scene": {"source": scene.source, "kind": scene.kind,
                            "objects": [{"name": o.name, "material": o.material.describe(),
                                         "vertices": int(len(o.vertices)), "faces": int(len(o.faces))}
                                        for o in scene.objects],
                            "environment": {k: v for k, v in asdict(scene.environment).items()
                                            if k != "to_world"},
                            "max_depth": scene.max_depth},
                  "blender": {"version": blender.version, "path": blender.path, "kind": blender.kind},
                  "settings": {"spp": spp, "views": n, "width": scene.cameras[0].width,
                               "height": scene.cameras[0].height, "channels": list(channels),
                               "seeds": [seed, seed + 1]},
                  "seconds": {"cycles": round(t_blender, 2), "mitsuba": round(t_mitsuba, 2),
                              "total": round(time.time() - t0, 2)},
                  "summary": cmp.summarise(views, channels), "views": views}
        (tmp / REPORT).write_text(json.dumps(report, indent=2))
        write_markdown(tmp / "report.md", report)
        publish_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def pic_name(i: int) -> str:
    """The side-by-side picture of view ``i``."""
    return f"view_{i}.png"
