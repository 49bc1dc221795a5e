"""``mi-claygs-render SCENE.xml -o OUT`` (also ``python -m mi_claygs.render``): render a scene's
AOVs to files.

Writes ``OUT/render.exr`` (every film channel, named), one PNG per AOV
(colours in sRGB, normals as (n + 1) / 2, depths colour-mapped) and
``OUT/overview.png`` with all of them side by side. Refuses to overwrite an
existing output folder's files unless ``--force`` is given. SCENE may also name
an example scene that ships with the package (``metal_sphere``, ...).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..cli import Parser, add_quiet, prog
from ..runtime import SUPPORTED_VARIANTS

#: The example scene rendered when none is given (``mi_claygs.resources``).
DEFAULT_SCENE = "clay_torus"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=prog("render"), description=__doc__.split("\n\n")[0].replace("``", ""))
    p.add_argument("scene", nargs="?", default=None,
                   help=f"Mitsuba XML file, or the name of an example scene (default: {DEFAULT_SCENE})")
    p.add_argument("-o", "--out", default="out/render", metavar="DIR",
                   help="output folder (default: out/render)")
    p.add_argument("--sensor", default=None, metavar="ID",
                   help="render the sensor with this id (default: the scene's first)")
    p.add_argument("--spp", type=int, default=0, help="samples per pixel (0: the scene's sampler)")
    p.add_argument("--variant", default="llvm_ad_rgb", choices=SUPPORTED_VARIANTS,
                   help="Mitsuba variant (default: llvm_ad_rgb)")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="XML <default> override, repeatable (e.g. -D res=256)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    add_quiet(p, "print nothing but errors")
    return p


def resolve_scene(name: str | None) -> Path:
    """A scene argument as a file: a path that exists, else an example scene's name.

    Raises:
        FileNotFoundError: neither; the message lists the example scenes.
    """
    from ..resources import scene_names, scene_path

    if name is None:
        return scene_path(DEFAULT_SCENE)
    path = Path(name)
    if path.is_file():
        return path
    if path.suffix in ("", ".xml") and path.parent == Path(".") and path.stem in scene_names():
        return scene_path(path.stem)
    raise FileNotFoundError(f"scene file {name!r} does not exist, and no example scene has that "
                            f"name (examples: {', '.join(scene_names())})")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        scene_path = resolve_scene(args.scene)
    except FileNotFoundError as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    if args.spp < 0:
        print(f"{parser.prog}: error: --spp {args.spp} must be >= 0", file=sys.stderr)
        return 2
    defines = {}
    for item in args.defines:
        if "=" not in item:
            print(f"{parser.prog}: error: -D {item!r} must look like KEY=VALUE (e.g. -D res=64)",
                  file=sys.stderr)
            return 2
        k, v = item.split("=", 1)
        defines[k] = v
    out = Path(args.out)
    targets = [out / "render.exr", out / "overview.png"]
    if not args.force and any(t.exists() for t in targets):
        print(f"{parser.prog}: error: {str(out)!r} already holds a render; pass --force to "
              f"overwrite it or choose another --out", file=sys.stderr)
        return 2

    import mitsuba as mi
    import numpy as np

    import mi_claygs
    from ..imageio import write_png
    from .preview import colourise, contact_sheet, split_channels

    try:
        mi_claygs.set_variant(args.variant)
    except ValueError as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        # Not in parallel: a Python plugin's constructor (the surfels shape evaluates its proxy
        # there) can starve Mitsuba's pool while another object decodes an EXR on it.
        scene = mi.load_file(str(scene_path), parallel=False, **defines)
    except Exception as e:   # Mitsuba reports XML, plugin and file errors as RuntimeError/ValueError
        from ..properties import plugin_error_message

        print(f"{parser.prog}: error: {scene_path}: {plugin_error_message(e)}", file=sys.stderr)
        return 2
    sensors = {s.id(): s for s in scene.sensors()}
    if args.sensor is not None and args.sensor not in sensors:
        print(f"{parser.prog}: error: --sensor {args.sensor!r}: {scene_path.name} has the sensors "
              f"{', '.join(map(repr, sensors))}", file=sys.stderr)
        return 2
    sensor = sensors[args.sensor] if args.sensor is not None else scene.sensors()[0]
    t1 = time.perf_counter()
    image = mi.render(scene, sensor=sensor, spp=args.spp)
    film = sensor.film()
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
    if not args.quiet:
        print(f"{scene_path.name}: loaded in {t1 - t0:.2f} s, rendered {arr.shape[1]}x{arr.shape[0]} "
              f"({', '.join(aovs)}) in {t2 - t1:.2f} s -> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
