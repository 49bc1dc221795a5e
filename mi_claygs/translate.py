"""``mi-claygs-translate`` (``python -m mi_claygs.translate``): photos to clay images.

::

    mi-claygs-translate DATASET --out DIR [--model MODEL]   translate a dataset's views (or a
                                                            mi-claygs-pairs folder's photos)
    mi-claygs-translate train --pairs DIR --out MODEL       train a compact translator (torch)
    mi-claygs-translate export MODEL                        re-export MODEL's ONNX network

``--model`` is a compact model folder (``model.onnx`` + ``model.json``; the default is the one
shipped in the package, run by OpenCV, no torch needed) or a diffusion translator / pipeline
folder (:mod:`mi_claygs.clay.translate`, torch and diffusers).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

from .clay.registry import ClayError


def translate_folder(root: Path, translator, out: Path, *, splits: Sequence[str] = ("train", "test"),
                     progress: bool = True) -> int:
    """Writes ``out/<split>/<name>.png`` for a dataset's views (what ``--clay folder:out``
    reads), or ``out/<id>.png`` for a ``mi-claygs-pairs`` folder's photos; returns the count."""
    from tqdm import tqdm

    from .imageio import read_image, write_png

    if (root / "pairs.json").is_file() and (root / "photo").is_dir():
        jobs = [(p, root / "mask" / p.name, out / p.name) for p in sorted((root / "photo").glob("*.png"))]
        for photo, mask, target in tqdm(jobs, desc="translate", unit="image", disable=not progress):
            m = read_image(mask, channels=1)[..., 0] if mask.is_file() else None
            write_png(target, translator.translate(read_image(photo, channels=3), m))
        return len(jobs)
    from .data import load_dataset

    dataset = load_dataset(root)
    views = [v for v in dataset.views() if v.split in splits]
    for v in tqdm(views, desc="translate", unit="view", disable=not progress):
        photo = v.rgb(linear=False, background=dataset.background)
        write_png(out / v.split / f"{v.name}.png", translator.translate(photo, v.mask()))
    return len(views)


def _require_torch(prog: str, what: str) -> None:
    """Fails with the install command when torch (the ``[translate]`` extra) is missing."""
    from .cli import fail

    try:
        import torch  # noqa: F401
    except ImportError:
        fail(prog, f"{what} needs torch: bash setup.sh --with translate")


def _train(argv: Sequence[str]) -> int:
    from .cli import Parser, add_debug, add_quiet, fail, guarded, prog
    from .clay.compact_train import TrainSettings

    d = TrainSettings()
    p = Parser(prog=f"{prog('translate')} train", description=(
        "Train the compact image-to-clay translator (a small U-Net) on mi-claygs-pairs pairs; "
        "the pairs' test split (by mesh) is the validation set. Writes MODEL/checkpoint.pt "
        "after every epoch and MODEL/model.onnx + model.json at the end."))
    p.add_argument("--pairs", required=True, metavar="DIR", help="a mi-claygs-pairs folder")
    p.add_argument("--out", required=True, metavar="MODEL", help="model folder to write")
    p.add_argument("--epochs", type=int, default=d.epochs, help=f"passes over the pairs (default: {d.epochs})")
    p.add_argument("--res", type=int, default=d.res, help=f"network input side (default: {d.res})")
    p.add_argument("--crop", type=int, default=d.crop, help=f"training crop side (default: {d.crop})")
    p.add_argument("--batch", type=int, default=d.batch, help=f"pairs per step (default: {d.batch})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"peak learning rate (default: {d.lr})")
    p.add_argument("--widths", type=int, nargs="+", default=list(d.widths),
                   help=f"channels per U-Net level (default: {' '.join(map(str, d.widths))})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"seed (default: {d.seed})")
    p.add_argument("--resume", action="store_true", help="continue MODEL/checkpoint.pt")
    p.add_argument("--force", action="store_true", help="start afresh in a MODEL folder in use")
    add_quiet(p, "no progress bar, no report")
    add_debug(p)
    args = p.parse_args(argv)

    def run() -> int:
        _require_torch(p.prog, "training")
        from .clay.compact_train import train
        try:
            settings = TrainSettings(epochs=args.epochs, batch=args.batch, res=args.res,
                                     crop=args.crop, lr=args.lr, widths=tuple(args.widths),
                                     seed=args.seed)
            info = train(args.pairs, args.out, settings, resume=args.resume, force=args.force,
                         progress=not args.quiet)
        except ClayError as err:
            fail(p.prog, str(err))
        if not args.quiet:
            v = info["validation"]
            print(f"{info['train_pairs']} pairs, {info['steps']} steps in {info['seconds']:.0f} s; "
                  f"validation ({info['val_pairs']} pairs of held-out meshes): "
                  f"{v['psnr_object']:.2f} dB on the object, {v['psnr_image']:.2f} dB whole "
                  f"image; model in {args.out} (--clay translate:{args.out})")
        return 0
    return guarded(p.prog, run, debug=args.debug)


def _export(argv: Sequence[str]) -> int:
    from .cli import Parser, add_debug, fail, guarded, prog

    p = Parser(prog=f"{prog('translate')} export",
               description="Re-export MODEL/model.onnx and model.json from MODEL/checkpoint.pt.")
    p.add_argument("model", metavar="MODEL", help="model folder with checkpoint.pt")
    add_debug(p)
    args = p.parse_args(argv)

    def run() -> int:
        _require_torch(p.prog, "exporting")
        from .clay.compact_train import export
        try:
            print(f"wrote {export(args.model)}")
        except ClayError as err:
            fail(p.prog, str(err))
        return 0
    return guarded(p.prog, run, debug=args.debug)


def _apply(argv: Sequence[str]) -> int:
    from .cli import Parser, add_debug, add_quiet, fail, guarded, prog
    from .clay.compact import CompactTranslator, is_compact_model

    i = list(argv).index("--model") if "--model" in argv else -1
    model = argv[i + 1] if 0 <= i < len(argv) - 1 else None
    if model is not None and not is_compact_model(model):
        from .clay.translate import main as diffusion_main
        return diffusion_main(argv)
    p = Parser(prog=prog("translate"), description=(
        "Translate a dataset's photos (or a mi-claygs-pairs folder's) into clay images; the "
        "output folder is what --clay folder:DIR reads. Subcommands: train, export (see "
        "'train --help'). --model: a compact model folder (default: the shipped one) or a "
        "diffusion translator folder (then see the diffusion options with --model PATH --help)."))
    p.add_argument("dataset", metavar="DATASET", help="dataset folder or mi-claygs-pairs folder")
    p.add_argument("--out", required=True, metavar="DIR", help="clay folder to write")
    p.add_argument("--model", default=None, metavar="MODEL", help="model folder (default: the shipped compact model)")
    p.add_argument("--splits", nargs="+", default=["train", "test"], choices=["train", "test"])
    p.add_argument("--no-flip", action="store_true", help="no test-time mirror averaging")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    add_quiet(p, "no progress bar, no report")
    add_debug(p)
    args = p.parse_args(argv)
    out = Path(args.out)

    def run() -> int:
        if out.is_dir() and any(out.iterdir()) and not args.force:
            fail(p.prog, f"--out {args.out!r} is not empty; pass --force to overwrite its images")
        if not Path(args.dataset).is_dir():
            fail(p.prog, f"dataset {args.dataset!r} is not a folder")
        from .data import DatasetError
        try:
            tr = CompactTranslator(args.model, flip=False if args.no_flip else None)
            n = translate_folder(Path(args.dataset), tr, out, splits=args.splits,
                                 progress=not args.quiet)
        except (ClayError, DatasetError) as err:
            fail(p.prog, str(err))
        if not args.quiet:
            print(f"{n} images translated by {tr.path}; clay in {out} (--clay folder:{out})")
        return 0
    return guarded(p.prog, run, debug=args.debug)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "train":
        return _train(argv[1:])
    if argv and argv[0] == "export":
        return _export(argv[1:])
    return _apply(argv)


if __name__ == "__main__":
    sys.exit(main())
