"""``python -m mi_claygs.render SCENE.xml -o OUT``: render a scene's AOVs to files.

Writes ``OUT/render.exr`` (every film channel, named), one PNG per AOV
(colours in sRGB, normals as (n + 1) / 2, depths colour-mapped) and
``OUT/overview.png`` with all of them side by side. Refuses to overwrite an
existing output folder's files unless ``--force`` is given.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

DEFAULT_SCENE = Path(__file__).resolve().parents[2] / "scenes" / "clay_torus.xml"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m mi_claygs.render", description=__doc__.split("\n")[0])
    p.add_argument("scene", nargs="?", default=None,
                   help=f"Mitsuba XML scene (default: the bundled {DEFAULT_SCENE.name})")
    p.add_argument("-o", "--out", default="out/render", help="output folder (default: out/render)")
    p.add_argument("--spp", type=int, default=0, help="samples per pixel (0: the scene's sampler)")
    p.add_argument("--variant", default="llvm_ad_rgb", help="Mitsuba variant (llvm_ad_rgb or cuda_ad_rgb)")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="XML <default> override, repeatable (e.g. -D res=256)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scene_path = Path(args.scene) if args.scene else DEFAULT_SCENE
    if not scene_path.is_file():
        print(f"error: scene file {str(scene_path)!r} does not exist", file=sys.stderr)
        return 2
    if args.spp < 0:
        print(f"error: --spp {args.spp} must be >= 0", file=sys.stderr)
        return 2
    defines = {}
    for item in args.defines:
        if "=" not in item:
            print(f"error: -D {item!r} must look like KEY=VALUE", file=sys.stderr)
            return 2
        k, v = item.split("=", 1)
        defines[k] = v
    out = Path(args.out)
    targets = [out / "render.exr", out / "overview.png"]
    if not args.force and any(t.exists() for t in targets):
        print(f"error: {str(out)!r} already holds a render; pass --force to overwrite it "
              f"or choose another --out", file=sys.stderr)
        return 2

    import mitsuba as mi
    import numpy as np

    import mi_claygs
    from ..imageio import write_png
    from .preview import colourise, contact_sheet, split_channels

    try:
        mi_claygs.set_variant(args.variant)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    scene = mi.load_file(str(scene_path), **defines)
    t1 = time.perf_counter()
    image = mi.render(scene, spp=args.spp)
    film = scene.sensors()[0].film()
    bitmap = film.bitmap(raw=False)
    arr = np.array(image)
    t2 = time.perf_counter()
    names = [f.name for f in bitmap.struct_()]
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "render.exr.tmp.exr"
    bitmap.write(str(tmp))
    tmp.replace(out / "render.exr")
    aovs = split_channels(arr, names)
    alpha = aovs.get("alpha")
    tiles = {}
    for name, value in aovs.items():
        pic = colourise(name, value, alpha if name not in ("rgb", "alpha") else None)
        write_png(out / f"{name}.png", pic)
        tiles[name] = pic
    write_png(out / "overview.png", contact_sheet(tiles, scale=max(1, 256 // arr.shape[1])))
    print(f"{scene_path.name}: loaded in {t1 - t0:.2f} s, rendered {arr.shape[1]}x{arr.shape[0]} "
          f"({', '.join(aovs)}) in {t2 - t1:.2f} s -> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
