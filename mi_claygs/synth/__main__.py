"""Renders a synthetic reflective dataset: photos, masks, normals, depth and exact clay images
of a mesh under an environment, in the NeRF-synthetic layout the optimiser reads.

Examples:

    mi-claygs-synth --out data/default                 # the built-in default scene
    mi-claygs-synth --mesh knot --material chrome --env sunsky --out data/knot
    mi-claygs-synth --mesh armadillo --mesh-up +y --env courtyard --out data/arma   # Debian assets
    mi-claygs-synth --mesh knot --env forest --renderer blender --out data/knot_cycles
    mi-claygs-synth --mesh my.obj --base-color 0.9,0.9,0.9 --metallic 1 \\
        --roughness 0.2 --env my.exr --views 100 --test-views 20 --res 256 --out data/mine
    mi-claygs-synth --out data/default --relight-env sunsky --relight-env forest
        # the test views also under unseen lights (an existing dataset of the same scene is kept)

(also python -m mi_claygs.synth, with the same options)
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from ..cli import Parser, add_quiet, prog
from ..runtime import SUPPORTED_VARIANTS
from .environments import BUILTIN
from .materials import PRESETS, resolve_material
from .meshes import MAX_SUBDIVIDE, PROCEDURAL, UP_ROTATIONS, MeshError
from .scene import CameraRig, default_scene_config, render_dataset


def _color(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"--base-color {text!r}: expected R,G,B like 0.9,0.7,0.3")
    return vals  # type: ignore[return-value]


def _resolution(text: str) -> tuple[int, int]:
    try:
        parts = [int(x) for x in text.lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        parts *= 2
    if len(parts) != 2 or min(parts) < 1:
        raise argparse.ArgumentTypeError(f"--res {text!r}: expected N or WxH, like 128 or 160x120")
    return parts[0], parts[1]


def build_parser() -> argparse.ArgumentParser:
    d = default_scene_config()
    p = Parser(prog=prog("synth"), description=__doc__,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output dataset folder")
    p.add_argument("--mesh", default=d.mesh,
                   help=f"procedural {sorted(PROCEDURAL)}, a mesh file, or an asset name "
                        f"(armadillo, cow, ...; 'cgal:NAME' forces the asset) [{d.mesh}]")
    p.add_argument("--mesh-up", default=d.mesh_up, choices=sorted(UP_ROTATIONS),
                   help=f"the mesh file's up axis, turned to +Z before anything else (+y for "
                        f"Y-up files such as CGAL's armadillo; both renderers get the turned "
                        f"mesh; a negative axis as --mesh-up=-y) [{d.mesh_up}]")
    p.add_argument("--subdivide", type=int, default=d.mesh_subdivide, metavar="N",
                   help=f"Loop-subdivide the mesh N times before rendering (0-{MAX_SUBDIVIDE}): a "
                        f"coarse mesh's faces lie off the smooth normals it is shaded with, which "
                        f"no reconstruction of its geometry can match [{d.mesh_subdivide}]")
    p.add_argument("--material", default=None,
                   help=f"preset {sorted(PRESETS)} [{d.material_name}]; combine with the "
                        f"explicit options below to override single values")
    p.add_argument("--base-color", type=_color, default=None, help="linear R,G,B in [0, 1]")
    p.add_argument("--metallic", type=float, default=None)
    p.add_argument("--roughness", type=float, default=None)
    p.add_argument("--env", default=d.env,
                   help=f"built-in {list(BUILTIN)}, an .exr/.hdr file, or a Blender studio-light "
                        f"name (courtyard, forest, ...) [{d.env}]")
    p.add_argument("--env-strength", type=float, default=d.env_strength)
    p.add_argument("--env-rotation", type=float, default=d.env_rotation_deg,
                   help="environment rotation about Z in degrees")
    p.add_argument("--views", type=int, default=d.views, help=f"training views [{d.views}]")
    p.add_argument("--test-views", type=int, default=d.test_views)
    p.add_argument("--res", type=_resolution, default=(d.width, d.height), help="N or WxH")
    p.add_argument("--spp", type=int, default=d.spp)
    p.add_argument("--clay-spp", type=int, default=d.clay_spp)
    p.add_argument("--max-depth", type=int, default=d.max_depth)
    p.add_argument("--fov", type=float, default=d.rig.fov_deg, help="horizontal fov, degrees")
    p.add_argument("--distance", type=float, default=d.rig.distance)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--assets", action="append", default=[],
                   help="extra folder with extracted Debian assets (repeatable)")
    p.add_argument("--variant", default="llvm_ad_rgb", choices=SUPPORTED_VARIANTS,
                   help="Mitsuba variant [llvm_ad_rgb]")
    p.add_argument("--relight-env", action="append", default=[], metavar="ENV",
                   help="also render the test views under this unseen environment (as --env; "
                        "repeatable) into OUT/relight/<name>/: the truth a relit export is compared "
                        "with; a dataset of the same scene already in --out is kept")
    p.add_argument("--renderer", choices=("mitsuba", "blender"), default="mitsuba",
                   help="who renders the photos, clay, normals and depth: Mitsuba's path tracer, "
                        "or Blender's Cycles (the same layout; needs a Blender, see "
                        "mi-claygs-validate --setup-blender) [mitsuba]")
    p.add_argument("--blender", default="auto",
                   help="with --renderer blender: 'auto' or a blender executable / a Python "
                        "with bpy [auto]")
    p.add_argument("--force", action="store_true", help="replace an existing dataset")
    add_quiet(p, "no progress bar, and no report of the folder written")
    return p


def _render(args: argparse.Namespace, config) -> Path:
    """Renders the dataset with the chosen ``--renderer`` (Cycles errors become ValueErrors)."""
    if args.renderer == "blender":
        from ..blender.dataset import render_dataset_blender
        from ..blender.runner import BlenderError, find_blender

        try:
            return render_dataset_blender(config, args.out, blender=find_blender(args.blender),
                                          force=args.force, progress=not args.quiet)
        except BlenderError as err:
            raise ValueError(str(err)) from None
    return render_dataset(config, args.out, force=args.force, progress=not args.quiet)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .. import set_variant

    try:
        explicit = args.material is None and any(
            v is not None for v in (args.base_color, args.metallic, args.roughness))
        name = None if explicit else (args.material or default_scene_config().material_name)
        material = resolve_material(name, base_color=args.base_color, metallic=args.metallic,
                                    roughness=args.roughness)
        config = replace(default_scene_config(), mesh=args.mesh, mesh_up=args.mesh_up,
                         mesh_subdivide=args.subdivide,
                         material=material,
                         material_name=name, env=args.env, env_strength=args.env_strength,
                         env_rotation_deg=args.env_rotation, views=args.views,
                         test_views=args.test_views, width=args.res[0], height=args.res[1],
                         spp=args.spp, clay_spp=args.clay_spp, max_depth=args.max_depth,
                         seed=args.seed,
                         rig=replace(CameraRig(), fov_deg=args.fov, distance=args.distance),
                         asset_dirs=tuple(args.assets))
        set_variant(args.variant)
        from .relight import holds_scene, render_relit

        if args.relight_env and not args.force and holds_scene(args.out, config):
            out = Path(args.out)   # only the relit views are new
        else:
            out = _render(args, config)
        for env in args.relight_env:
            render_relit(out, env, force=args.force, progress=not args.quiet)
    except (FileExistsError, MeshError, ValueError) as err:
        print(f"{prog('synth')}: error: {err}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
