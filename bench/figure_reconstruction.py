"""The README's first picture: a test photo, its clay image, the run's normals and its mesh.

Reads a finished run's folder (``renders/test_<i>_normal.exr``, ``_alpha.png``, ``mesh.ply``)
and its dataset, and writes one labelled strip::

    python bench/figure_reconstruction.py out/default data/default --view 0 \\
        --out docs/images/reconstruction.png

The mesh is rendered from the test view's camera at twice its resolution (grey clay under a head
light, ``mi_claygs.train.report.shaded_mesh_views``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path



def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", help="the run's output folder")
    p.add_argument("dataset", help="the dataset it was trained on")
    p.add_argument("--view", type=int, default=0, help="test view index (default 0)")
    p.add_argument("--side", type=int, default=256, help="panel size in pixels (default 256)")
    p.add_argument("--out", default="docs/images/reconstruction.png")
    args = p.parse_args(argv)

    import trimesh

    import mi_claygs
    from mi_claygs.clay.registry import attach_clay
    from mi_claygs.data.loaders import load_dataset
    from mi_claygs.figures import Panel, grid
    from mi_claygs.imageio import read_image, write_png
    from mi_claygs.train.report import normal_picture, shaded_mesh_views

    mi_claygs.set_variant("llvm_ad_rgb")
    run = Path(args.run)
    ds = attach_clay(load_dataset(args.dataset), "rendered")
    if not 0 <= args.view < len(ds.test):
        print(f"error: --view {args.view}: the dataset has {len(ds.test)} test views", file=sys.stderr)
        return 2
    view = ds.test[args.view]
    normal = read_image(run / "renders" / f"test_{args.view}_normal.exr", channels=3)
    alpha = read_image(run / "renders" / f"test_{args.view}_alpha.png", channels=1)[..., 0]
    mesh = trimesh.load(run / "mesh.ply", force="mesh", process=False)
    cam = view.camera.resized(view.width * 2, view.height * 2)
    panels = [Panel("photo (a test view)", view.rgb(linear=False, background=ds.background)),
              Panel("its clay image", view.clay(linear=False)),
              Panel("normals (trained surfels)", normal_picture(normal, alpha)),
              Panel("mesh.ply (fused)", shaded_mesh_views(mesh, [cam])[0])]
    write_png(args.out, grid([panels], side=args.side))
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
