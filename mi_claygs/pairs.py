"""``mi-claygs-pairs --out DIR --count N`` (also ``python -m mi_claygs.pairs``): rendered
(reflective photo, clay) training pairs for image-to-clay translators.

The paper's protocol (§3.2) with any meshes and HDR environments (:mod:`mi_claygs.clay.pairs`):
deterministic per sample, resumable (run the same command again after a kill), a manifest in
JSON lines and a train/test split by mesh, rendered on a local Dask cluster or an existing one
(``--scheduler``, :mod:`mi_claygs.scheduler`).
"""

from __future__ import annotations

import json
import sys
from typing import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    from .cli import Parser, add_debug, add_quiet, fail, prog, unexpected
    from .clay.pair_sources import DEFAULT_ENVS, DEFAULT_MESHES
    from .runtime import SUPPORTED_VARIANTS
    from .scheduler import add_arguments

    parser = Parser(prog=prog("pairs"), description=(
        "Render (reflective photo, clay) training pairs: per sample a random mesh, environment, "
        "camera and pose; metallic = 1 for 70%% of the samples, roughness ~ U(0.03, 0.3); 30%% "
        "without background. Resumable: the same command continues a killed run."))
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--count", required=True, type=int, metavar="N", help="number of pairs")
    parser.add_argument("--res", type=int, default=512, help="image side in pixels (default: 512)")
    parser.add_argument("--seed", type=int, default=0, help="the set's seed (default: 0)")
    parser.add_argument("--meshes", nargs="+", default=None, metavar="SRC",
                        help=f"mesh folders/files or 'procedural', 'cgal', 'pymeshfix' (default: "
                             f"{' '.join(DEFAULT_MESHES)}, those installed)")
    parser.add_argument("--envs", nargs="+", default=None, metavar="SRC",
                        help=f"HDR folders/files or 'studio', 'sunsky', 'blender' (default: "
                             f"{' '.join(DEFAULT_ENVS)}, those installed)")
    parser.add_argument("--spp", type=int, default=64, help="samples per pixel, photo (default: 64)")
    parser.add_argument("--clay-spp", type=int, default=64, help="samples per pixel, clay (default: 64)")
    parser.add_argument("--test-fraction", type=float, default=0.1,
                        help="share of the meshes held out as the test split (default: 0.1)")
    add_arguments(parser)
    parser.add_argument("--contact-sheet", metavar="FILE.png", default=None,
                        help="also draw the first pairs into FILE.png")
    parser.add_argument("--force", action="store_true",
                        help="replace pairs of another configuration in --out")
    parser.add_argument("--variant", default="llvm_ad_rgb", choices=SUPPORTED_VARIANTS,
                        help="Mitsuba variant (default: llvm_ad_rgb)")
    add_quiet(parser, "no progress bar, no report")
    add_debug(parser)
    args = parser.parse_args(argv)

    from .clay.pair_sources import SourceError, resolve_envs, resolve_meshes
    from .clay.pairs import PairsConfig, PairsError, contact_sheet, generate
    from .scheduler import SchedulerError, check_spec, describe

    try:
        check_spec(args.scheduler, args.workers)
        config = PairsConfig(count=args.count, meshes=tuple(resolve_meshes(args.meshes)),
                             envs=tuple(resolve_envs(args.envs)), res=args.res, seed=args.seed,
                             spp=args.spp, clay_spp=args.clay_spp,
                             test_fraction=args.test_fraction)
        if not args.quiet:
            print(f"{len(config.meshes)} meshes ({len(config.test_meshes())} held out for test), "
                  f"{len(config.envs)} environments; rendering on "
                  f"{describe(args.scheduler, args.workers)}", file=sys.stderr)
        result = generate(args.out, config, scheduler=args.scheduler, workers=args.workers,
                          force=args.force, progress=not args.quiet, variant=args.variant)
        if args.contact_sheet:
            contact_sheet(args.out, args.contact_sheet)
    except (PairsError, SourceError, SchedulerError, ValueError) as err:
        fail(parser.prog, str(err))
    except KeyboardInterrupt:
        fail(parser.prog, "interrupted; finished pairs are kept, the same command continues")
    except Exception as err:   # noqa: BLE001 - one line, or the traceback with --debug
        unexpected(parser.prog, err, args.debug)
    if not args.quiet:
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                          for k, v in result.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
