"""Renders a scene with Blender's Cycles and with Mitsuba and compares them, view by view.

SCENE is a dataset folder written by mi-claygs-synth, a Mitsuba XML scene (meshes with a
principled / diffuse / conductor material, an envmap or constant emitter, perspective sensors),
or a run folder of mi-claygs-optimize (its mesh.ply with the learned material and light, beside
the dataset's photos). DIR gets report.md, report.json and view_<i>.png (Blender | Mitsuba |
difference heat map), with the noise floor: each renderer renders every view twice, with
different seeds.

Examples:

    mi-claygs-validate --setup-blender                  # once: PyPI's bpy in its own venv
    mi-claygs-validate data/default --out out/validate --views 4 --spp 128
    mi-claygs-validate scene.xml --out out/xml --what rgb,clay --blender /opt/blender/blender
    mi-claygs-validate out/default --out out/validate_run   # a trained run vs Cycles

(also python -m mi_claygs.validate, with the same options)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from .cli import Parser, add_debug, add_quiet, fail, guarded, prog
from .runtime import SUPPORTED_VARIANTS


def _views(text: str) -> int | None:
    if text == "all":
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"--views {text!r}: expected a count >= 1 or 'all'")
    return n


def _what(text: str) -> tuple[str, ...]:
    from .blender.compare import CHANNELS

    names = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [n for n in names if n not in CHANNELS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"--what {text!r}: expected a comma list of "
                                         f"{','.join(CHANNELS)}")
    return names


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=prog("validate"), description=__doc__,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scene", nargs="?", help="dataset folder, .xml scene or run folder")
    p.add_argument("--out", help="report folder (must be empty unless --force)")
    p.add_argument("--blender", default="auto",
                   help="'auto' (the --setup-blender venv, then `blender` on PATH), or a path to "
                        "a blender executable or to a Python with the bpy module [auto]")
    p.add_argument("--views", type=_views, default=4, help="how many views, or 'all' [4]")
    p.add_argument("--spp", type=int, default=64, help="samples per pixel, both renderers [64]")
    p.add_argument("--res", type=int, default=None,
                   help="render at this width (height by the aspect ratio) instead of the "
                        "scene's own size")
    p.add_argument("--what", type=_what, default=None,
                   help="channels to compare: rgb,clay,normal,depth,alpha [all]")
    p.add_argument("--seed", type=int, default=0, help="first seed (the noise floor's: +1) [0]")
    p.add_argument("--threads", type=int, default=None, help="Cycles threads [all cores]")
    p.add_argument("--variant", default="llvm_ad_rgb", choices=SUPPORTED_VARIANTS,
                   help="Mitsuba variant [llvm_ad_rgb]")
    p.add_argument("--force", action="store_true", help="replace an earlier report in --out")
    p.add_argument("--setup-blender", action="store_true",
                   help="install Blender (PyPI bpy 5.0.1 in ~/.cache/mi_claygs/blender-venv, or "
                        "$MI_CLAYGS_BLENDER_VENV) and exit")
    add_quiet(p, "no progress bar and no summary")
    add_debug(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    name = prog("validate")
    from .blender import runner

    if args.setup_blender:
        try:
            runner.setup_blender(log=(lambda _: None) if args.quiet else print)
        except (runner.BlenderError, OSError) as err:
            fail(name, str(err))
        return 0
    if not args.scene or not args.out:
        fail(name, "give SCENE and --out DIR (or --setup-blender); see --help")
    if args.spp < 1:
        fail(name, f"--spp {args.spp} must be >= 1")
    return guarded(name, lambda: _run(args, name), debug=args.debug,
                   interrupted=f"interrupted; nothing was written to {args.out}")


def _run(args: argparse.Namespace, name: str) -> int:
    from .blender import compare, runner, sources, validation

    out = Path(args.out)
    try:
        validation.check_output(out, args.force)
    except validation.OutputExistsError as err:
        fail(name, str(err))
    scene_path = Path(args.scene)
    if not scene_path.exists():
        fail(name, f"SCENE {args.scene!r} does not exist")
    from . import set_variant

    set_variant(args.variant)
    with tempfile.TemporaryDirectory(prefix="mi_claygs_validate_") as work:
        try:   # the scene first: a bad SCENE is named whether or not Blender is installed
            scene = sources.load(scene_path, work)
        except (sources.SceneError, ValueError) as err:
            fail(name, str(err))
        try:
            blender = runner.find_blender(args.blender)
        except runner.BlenderError as err:
            fail(name, str(err))
        n = len(scene.cameras) if args.views is None else min(args.views, len(scene.cameras))
        scene = scene.subset(_spread(len(scene.cameras), n))
        if args.res:
            scene = _resized(scene, args.res)
        try:
            report = validation.validate(scene, out, blender=blender, spp=args.spp,
                                         channels=args.what or compare.CHANNELS, seed=args.seed,
                                         threads=args.threads, force=args.force,
                                         progress=not args.quiet)
        except runner.BlenderError as err:
            fail(name, str(err))
    if not args.quiet:
        from .blender.report import verdict

        for ch, entry in report["summary"].items():
            a, b = entry["mitsuba_vs_blender"], entry.get("expected")
            floor = f", noise alone {b['psnr']:6.2f} dB" if b else ""
            print(f"{ch:7s} Mitsuba vs Blender {a['psnr']:6.2f} dB{floor}  {verdict(entry, ch)}")
        print(out / "report.md")
    return 0


def _spread(total: int, n: int) -> list[int]:
    """``n`` view indices spread evenly over ``total``."""
    if n >= total:
        return list(range(total))
    return sorted({int(round(k * (total - 1) / max(n - 1, 1))) for k in range(n)})


def _resized(scene, width: int):
    from dataclasses import replace

    import numpy as np

    from .imageio import resize

    cams = tuple(c.resized(width, max(1, round(c.height * width / c.width))) for c in scene.cameras)
    def sized(images: tuple) -> tuple:
        return tuple(np.asarray(resize(r, c.width, c.height)) for r, c in zip(images, cams))
    return replace(scene, cameras=cams, reference=sized(scene.reference),
                   model_renders=sized(scene.model_renders))


if __name__ == "__main__":
    sys.exit(main())
