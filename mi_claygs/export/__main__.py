"""Exports a reconstruction as a relightable asset: the run's mesh with its learned albedo,
metallic and roughness baked into textures, as a Mitsuba scene, glTF 2.0 and a Blender file.

Examples:

    mi-claygs-export out/default                        # every format into out/default/export
    mi-claygs-export out/default --format gltf --texture-res 2048 --out asset/
    mi-claygs-export out/default --relight forest --relight sunsky   # and renders it relit
    mi-claygs-export out/default --format none --relight night       # relight an earlier export

(also python -m mi_claygs.export, with the same options)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..cli import Parser, add_debug, add_quiet, fail, guarded, prog
from ..runtime import SUPPORTED_VARIANTS
from .asset import DEFAULT_FACES
from .bake import SAMPLINGS

EPILOG = """\
what it writes (into --out, default RUN/export):
  scene.xml     Mitsuba: mesh.ply with a principled BSDF (albedo.png, metallic.png, roughness.png),
                the learned env.exr as an envmap, the dataset's cameras as sensors
  asset.glb     glTF 2.0, one metallic-roughness material, textures embedded (Blender, three.js)
  asset.blend   Blender: asset.glb imported, env.exr as the world (needs Blender)
  bake.json     how the materials were baked (sampler, coverage, texture size, mean values)
  relight/NAME/ with --relight: the asset rendered under NAME from the test views
"""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=prog("export"), description=__doc__, epilog=EPILOG,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", metavar="RUN", help="a finished run's folder (mi-claygs-optimize --out)")
    p.add_argument("--format", default="all",
                   help="mitsuba, gltf, blend (comma-separated), all (blend where Blender is "
                        "installed) or none (only --relight an earlier export) [all]")
    p.add_argument("--out", default=None, metavar="DIR", help="export folder [RUN/export]")
    p.add_argument("--texture-res", type=int, default=1024, metavar="N",
                   help="side of the material textures (xatlas may enlarge it to fit its charts); "
                        "0: per-vertex materials only [1024]")
    p.add_argument("--faces", type=int, default=DEFAULT_FACES, metavar="N",
                   help=f"simplify the mesh to about this many triangles first (0: keep all) [{DEFAULT_FACES}]")
    p.add_argument("--sampling", choices=SAMPLINGS, default="gbuffer",
                   help="gbuffer: the blended materials the training views saw (nearest surfels "
                        "where none saw the surface); nearest: the nearest surfels everywhere [gbuffer]")
    p.add_argument("--dataset", default=None, metavar="PATH",
                   help="the run's dataset, if not where its config.toml says (its cameras)")
    p.add_argument("--relight", action="append", default=[], metavar="ENV",
                   help="render the exported asset under ENV (studio, sunsky, an .exr/.hdr, a "
                        "Blender studio light such as forest; repeatable) into OUT/relight/NAME/")
    p.add_argument("--relight-spp", type=int, default=64, metavar="N", help="samples per pixel of --relight [64]")
    p.add_argument("--relight-views", type=int, default=0, metavar="N",
                   help="at most this many views (0: every test view, else 4 training views) [0]")
    p.add_argument("--variant", default="llvm_ad_rgb", choices=SUPPORTED_VARIANTS,
                   help="Mitsuba variant [llvm_ad_rgb]")
    p.add_argument("--force", action="store_true", help="replace an earlier export in --out")
    add_quiet(p, "no progress bar, and no report of what was written")
    add_debug(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    name = prog("export")
    if args.texture_res < 0 or args.texture_res > 16384:
        fail(name, f"--texture-res {args.texture_res} must be 0 (per-vertex) or 1..16384")
    if args.faces < 0:
        fail(name, f"--faces {args.faces} must be >= 0 (0: keep every triangle)")
    if args.relight_spp < 1 or args.relight_views < 0:
        fail(name, "--relight-spp must be >= 1 and --relight-views >= 0")
    if args.format == "none" and not args.relight:
        fail(name, "--format none exports nothing: add --relight ENV, or choose a --format")
    return guarded(name, lambda: _run(args, name), debug=args.debug)


def _run(args: argparse.Namespace, name: str) -> int:
    from tqdm.auto import tqdm

    from .. import set_variant
    from .atlas import AtlasError
    from .pipeline import export_run, resolve_formats
    from .relight import relight
    from .run import ExportError, load_run

    out = Path(args.out) if args.out else Path(args.run) / "export"
    set_variant(args.variant)
    try:
        if args.format != "none":
            formats = resolve_formats(args.format)
            assets = load_run(args.run, dataset=args.dataset, need_cameras=args.sampling == "gbuffer")
            bar = tqdm(desc="export", disable=args.quiet, bar_format="{desc} [{elapsed}]", leave=False)
            try:
                record = export_run(assets, out, formats, texture_res=args.texture_res, faces=args.faces,
                                    sampling=args.sampling, force=args.force,
                                    stage=lambda s: bar.set_description_str(f"export: {s}", refresh=True))
            finally:
                bar.close()
            if not args.quiet:
                b = record["bake"]
                size = "x".join(map(str, b["texture_size"])) if "texture_size" in b else "per-vertex"
                print(f"{out}: {', '.join(record['files'])} ({b['faces']} faces, textures {size}, "
                      f"{b['sampling']} sampling, {record['seconds']} s)")
        for env in args.relight:
            bar = tqdm(desc=f"relight {env}", unit="view", disable=args.quiet, leave=False)
            try:
                folder = relight(out, env, spp=args.relight_spp, views=args.relight_views,
                                 force=args.force, on_view=lambda: bar.update(1))
            finally:
                bar.close()
            if not args.quiet:
                print(folder)
    except (ExportError, AtlasError, FileExistsError, FileNotFoundError, ValueError) as err:
        fail(name, str(err))
    return 0


if __name__ == "__main__":
    sys.exit(main())
