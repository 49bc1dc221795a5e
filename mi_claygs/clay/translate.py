"""``--clay diffusion[+paste]:PATH`` and ``mi-claygs-translate DATASET --model PATH --out DIR``: a dataset's views translated to clay by
a diffusion model (:mod:`.diffusion`), written in the ``folder:`` clay layout
(``DIR/<split>/<name>.png``), with a cache keyed by the photo's pixels, the model and its
settings, and a fixed seed per view. ``--scheduler``/``--workers`` spread the views over Dask
workers (each loads the model once: one worker per GPU).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..data.dataset import Dataset
from .diffusion import (DEFAULT_CACHE, Translator, TranslatorConfig, fingerprint, load_config,
                        view_seed)
from .registry import ClayError

OPTIONS = ("paste",)

#: Per worker process: the translator it loaded, by fingerprint.
_LOADED: dict[str, Translator] = {}


def _translator(cfg: TranslatorConfig, device: str | None) -> Translator:
    key = fingerprint(cfg)
    if key not in _LOADED:
        _LOADED.clear()
        _LOADED[key] = Translator(cfg, device=device)
    return _LOADED[key]


def translate_job(job: tuple[dict, str | None, list[tuple[np.ndarray, int, str]]]) -> int:
    """Translates ``(photo, seed, cache file)`` items into their cache files (a scheduler job)."""
    from ..imageio import write_png

    cfg_json, device, items = job
    tr = _translator(TranslatorConfig(**cfg_json), device)
    for photo, seed, target in items:
        write_png(target, tr.translate(photo, seed))
    return len(items)


def translate_views(dataset, cfg: TranslatorConfig, out: str | os.PathLike, *,
                    cache: str | os.PathLike = DEFAULT_CACHE,
                    splits: Sequence[str] = ("train", "test"), scheduler: str = "local",
                    workers: int = 1, device: str | None = None,
                    progress: bool = False) -> dict[str, int]:
    """Translates the views of ``splits`` into ``out/<split>/<name>.png``.

    Args:
        dataset: a :class:`~mi_claygs.data.Dataset`.
        cfg: the translator (:func:`~mi_claygs.clay.diffusion.load_config`).
        out: the clay folder.
        cache: translations by (model fingerprint, photo digest, seed).
        splits: which views.
        scheduler, workers: where the model runs (:mod:`mi_claygs.scheduler`).
        device: ``'cuda'``/``'cpu'``; ``None``: CUDA when available.
        progress: a progress bar.

    Returns:
        ``{"views", "translated", "cached"}``.
    """
    from ..imageio import _tmp_path
    from ..scheduler import run_jobs

    out, cache = Path(out), Path(os.path.expanduser(str(cache))) / fingerprint(cfg)
    views = [v for v in dataset.views() if v.split in splits]
    todo, targets = [], []
    for v in views:
        photo = v.rgb(linear=False, background=dataset.background)
        digest = hashlib.sha256(np.ascontiguousarray(photo, np.float32).tobytes()
                                + str(photo.shape).encode()).hexdigest()[:24]
        seed = view_seed(cfg, v.key)
        file = cache / f"{digest}_{seed}.png"
        targets.append((v, file))
        if not file.is_file():
            todo.append((photo, seed, str(file)))
    if todo:
        chunks = [todo[k::workers] for k in range(workers)] if scheduler != "local" else [todo]
        run_jobs(translate_job, [(cfg.to_json(), device, c) for c in chunks if c],
                 spec=scheduler, workers=workers, progress=progress, desc="translate",
                 unit="chunk")
    for v, file in targets:
        dst = out / v.split / f"{v.name}.png"
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = _tmp_path(dst)
        shutil.copyfile(file, tmp)
        os.replace(tmp, dst)
    return {"views": len(views), "translated": len(todo), "cached": len(views) - len(todo)}


@dataclass(frozen=True)
class DiffusionClay:
    """The ``diffusion`` clay source.

    Attributes:
        path: translator or pipeline folder.
        paste_foreground: keep the photo's background (``diffusion+paste:PATH``).
        cache: cache folder (``None``: :data:`~mi_claygs.clay.diffusion.DEFAULT_CACHE`).
        name: registry name.
    """

    path: Path
    paste_foreground: bool = False
    cache: Path | None = None
    name: str = "diffusion"

    def attach(self, dataset: Dataset) -> Dataset:
        from .folder import FolderClay

        cfg = load_config(self.path)
        cache = Path(os.path.expanduser(str(self.cache or DEFAULT_CACHE)))
        layout = cache / "views" / hashlib.sha256(
            f"{Path(dataset.root).resolve()}:{fingerprint(cfg)}".encode()).hexdigest()[:16]
        translate_views(dataset, cfg, layout, cache=cache, splits=("train",))
        return FolderClay(layout, paste_foreground=self.paste_foreground,
                          name=self.name).attach(dataset)


def factory(arg: str | None, options: frozenset[str]) -> DiffusionClay:
    if not arg:
        raise ClayError("--clay diffusion: needs a model folder, e.g. diffusion:models/clay-lora")
    unknown = sorted(options - set(OPTIONS))
    if unknown:
        raise ClayError(f"--clay diffusion: unknown options {unknown}; known: {list(OPTIONS)}")
    return DiffusionClay(Path(os.path.expanduser(arg)), paste_foreground="paste" in options)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    from ..cli import Parser, add_debug, add_quiet, fail, prog, unexpected
    from ..scheduler import add_arguments

    parser = Parser(prog=prog("translate"), description=(
        "Translate a dataset's photos into clay images with a local diffusion model "
        "(FLUX + LoRA OminiControl-style, or any image-to-image pipeline); the output folder is "
        "what --clay folder:DIR (or folder+paste:DIR) reads."))
    parser.add_argument("dataset", metavar="DATASET", help="dataset folder")
    parser.add_argument("--model", required=True, metavar="PATH",
                        help="diffusers pipeline folder or translator folder (translator.json)")
    parser.add_argument("--out", required=True, metavar="DIR", help="clay folder to write")
    parser.add_argument("--splits", nargs="+", default=["train", "test"], choices=["train", "test"])
    parser.add_argument("--steps", type=int, default=None, help="sampling steps (default: the model's)")
    parser.add_argument("--seed", type=int, default=None, help="base seed (default: the model's)")
    parser.add_argument("--device", default=None, help="cuda or cpu (default: cuda when present)")
    parser.add_argument("--cache", default=DEFAULT_CACHE, metavar="DIR",
                        help=f"translation cache (default: {DEFAULT_CACHE})")
    parser.add_argument("--force", action="store_true", help="write into a non-empty --out")
    add_arguments(parser, workers_default=1)
    parser.set_defaults(scheduler="local")
    add_quiet(parser, "no progress bar, no report")
    add_debug(parser)
    args = parser.parse_args(argv)
    out = Path(args.out)
    if out.is_dir() and any(out.iterdir()) and not args.force:
        fail(parser.prog, f"--out {args.out!r} is not empty; pass --force to overwrite its images")
    from ..data import DatasetError, load_dataset
    from ..scheduler import SchedulerError
    try:
        cfg = load_config(args.model)
        over: dict[str, Any] = {k: v for k, v in (("steps", args.steps), ("seed", args.seed))
                                if v is not None}
        cfg = replace(cfg, **over)
        res = translate_views(load_dataset(args.dataset), cfg, out, cache=args.cache,
                              splits=args.splits, scheduler=args.scheduler, workers=args.workers,
                              device=args.device, progress=not args.quiet)
    except (ClayError, DatasetError, SchedulerError, ValueError) as err:
        fail(parser.prog, str(err))
    except ImportError as err:
        fail(parser.prog, f"{err}; install the translate extra: pip install \"mi-claygs[translate]\"")
    except Exception as err:   # noqa: BLE001 - one line, or the traceback with --debug
        unexpected(parser.prog, err, args.debug)
    if not args.quiet:
        print(f"{res['views']} views: {res['translated']} translated, {res['cached']} from the "
              f"cache; clay in {out} (--clay folder:{out})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
