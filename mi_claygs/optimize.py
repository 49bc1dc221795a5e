"""``mi-claygs-optimize [DATASET] [--out DIR] [options]`` (also ``python -m mi_claygs.optimize``):
clay-guided reconstruction.

With no dataset, builds the bundled default scene once (cached) and
reconstructs it. Every configuration field is an option (``--help``); a TOML
file (``--config``) and a preset (``--preset fast|default|paper``: the schedule's size) set
the base; ``--method default|paper|rgs`` chooses the model (ours, the paper's, the RGS
baseline). The resolved configuration is written to ``OUT/config.toml``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from .cli import Parser, add_debug, add_quiet, fail, prog, unexpected
from .train.config import Config
from .train.presets import PRESETS, preset
from .train.config_io import add_arguments, apply_overrides, load_toml, to_toml
from .train.method import apply_method, deviations

if TYPE_CHECKING:
    from .train.trainer import Trainer

#: Files in OUT that mean "a previous run is here".
RESULT_FILES = ("surfels.ply", "metrics.json", "checkpoint.npz", "config.toml")


DESCRIPTION = """\
Reconstructs a reflective object from its photos with 2D Gaussian surfels, guided by clay
images. With no DATASET it builds the bundled default scene once (cached in data/default)
and reconstructs it. Options set the fields of the configuration, grouped by its sections;
a preset (--preset: the schedule's size) and a TOML file (--config) set the base. --method
chooses the model: default (ours), paper (the paper's model in one flag) or rgs (the RGS
baseline); options after it override single fields. The resolved configuration is written
to OUT/config.toml."""

EPILOG = """\
Each default shown is what a plain run uses (the default preset). Why each default is what
it is: docs/configuration.md. The files a run writes: README.md, "What a run writes"."""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=prog("optimize"), description=DESCRIPTION, epilog=EPILOG,
               formatter_class=argparse.RawDescriptionHelpFormatter,
               usage="%(prog)s [DATASET...] [--out DIR] [--preset NAME] [--config FILE] [options]")
    p.add_argument("dataset_path", nargs="*", default=None, metavar="DATASET",
                   help="dataset folder (NeRF-synthetic, NeRO, DTU, COLMAP); default: the bundled "
                        "scene. Several: one run each in OUT/<name>, then OUT/summary.csv")
    p.add_argument("--preset", default=None, choices=sorted(PRESETS), help="base configuration (default: default)")
    p.add_argument("--config", default=None, metavar="FILE", help="TOML file applied on top of the preset")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz")
    p.add_argument("--force", action="store_true", help="overwrite the results already in OUT (removed first)")
    add_debug(p)
    add_quiet(p, "print nothing but warnings and errors (no progress bars)", aliases=("--no-progress",))
    from .scheduler import add_arguments as add_scheduler_arguments

    add_scheduler_arguments(p, workers_default=1)   # several datasets: where their runs go
    p.set_defaults(scheduler="local")
    add_arguments(p)
    return p


#: Options of the command itself, not fields of the configuration.
COMMAND_OPTIONS = ("dataset_path", "preset", "config", "resume", "force", "quiet", "debug",
                   "scheduler", "workers")


def resolve_config(args: argparse.Namespace) -> Config:
    """Preset, then the TOML file, then ``--method``, then the other command-line options."""
    if args.config:
        config = load_toml(args.config, preset(args.preset) if args.preset else None)
    else:
        config = preset(args.preset or "default")
    if args.dataset_path:
        config.data.dataset = args.dataset_path[0]
    given = {k: v for k, v in vars(args).items()
             if v is not None and k not in COMMAND_OPTIONS}
    if "method" in given:   # the method's fields, then the single options over them
        apply_method(config, given.pop("method"))
    apply_overrides(config, given, source="command line")
    return config.validate()


#: Fields of the run section a resumed run may change (where it writes, how often it reports).
RESUMABLE = ("out", "checkpoint_every", "log_every")


def resume_changes(config: Config, path: Path) -> list[str]:
    """The settings in which ``config`` differs from the resolved ``config.toml`` a run began
    with ("section.field old -> new"; fields only one of them has are not compared): a resumed
    run must go on with the settings it started with, whatever the defaults are now."""
    import tomllib

    if not path.is_file():
        return []
    try:
        old = tomllib.loads(path.read_text())
    except (OSError, ValueError):
        return [f"{path.name} is unreadable"]
    new = tomllib.loads(to_toml(config))
    out = []
    for section, fields_ in new.items():
        if not isinstance(fields_, dict) or not isinstance(old.get(section), dict):
            continue
        for key, value in fields_.items():
            if key in old[section] and old[section][key] != value and not (
                    section == "run" and key in RESUMABLE):
                out.append(f"{section}.{key} {old[section][key]!r} -> {value!r}")
    return out


def start_line(config: Config, trainer: Trainer) -> str:
    """What a run is about to do, printed before its first iteration: iterations and clay phase,
    training views, surfels and their start (carved or not), how far a centre can move
    (``OptimConfig.center_reach``) and, other than the default, the model (``--method``) with
    the options that changed it."""
    s = config.schedule
    clay = f", clay for the first {s.clay_iters}" if config.clay_enabled else ", no clay"
    reach = config.optim.center_reach(s.iters)
    m = config.model
    start = config.start
    if config.carve:
        start += f" (up to {config.carve:g} radii, --init-carve)"
    elif m.init == "hull" and m.init_carve > 0:
        start += ", not carved (no clay images)"
    method = ""
    if m.method != "default":   # the model named, and the options that changed it
        changed = deviations(config)
        method = f"; the {m.method} model (--method){' but ' + ', '.join(changed) if changed else ''}"
    d = config.data

    def at(res: int) -> str:
        return "full resolution" if res == 1 else f"1/{res} resolution"
    views = f"{len(trainer.views)} views at {at(d.res)}"
    if d.fine_res and d.fine_res != d.res:
        views += f", at {at(d.fine_res)} from iteration {d.fine_from} (--fine-res)"
    return (f"training: {s.iters} iterations{clay}, {views}, "
            f"{trainer.surfel_count} surfels {start}; a centre can travel at most about {reach:.3g} "
            f"scene radii (--lr-centers, --lr-centers-final){method}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if len(args.dataset_path or ()) > 1:
        return main_many(parser, args, sys.argv[1:] if argv is None else list(argv))
    try:
        config = resolve_config(args)
    except (ValueError, FileNotFoundError) as e:   # one line naming the field and the fix
        fail(parser.prog, str(e))
    out = Path(config.run.out)
    from .train import run_folder

    try:   # a file or an unwritable place fails now, not after the training
        run_folder.check_writable(out)
    except run_folder.RunFolderError as e:
        fail(parser.prog, str(e))
    existing = [f for f in RESULT_FILES if (out / f).exists()]
    if existing and not (args.force or args.resume):
        fail(parser.prog, f"{str(out)!r} already holds results ({', '.join(existing)}); pass "
                          f"--resume to continue, --force to overwrite, or choose another --out")
    if args.resume and not (out / "checkpoint.npz").is_file():
        fail(parser.prog, f"--resume: {str(out / 'checkpoint.npz')!r} does not exist; start anew "
                          f"without --resume")

    from .train.checkpoint import checkpoint_meta
    from .train.errors import TrainingError
    from .train.inputs import load_data
    from .train.monitor import CheckpointMetrics
    from .train.outputs import write_outputs
    from .train.trainer import Trainer

    if args.resume:   # an unreadable or old checkpoint fails before any work or any write
        try:
            checkpoint_meta(out / "checkpoint.npz")
        except TrainingError as e:
            fail(parser.prog, f"--resume: {e}")
        changed = resume_changes(config, out / "config.toml")
        if changed:
            fail(parser.prog, f"--resume: {str(out / 'config.toml')!r} began this run with other "
                              f"settings ({'; '.join(changed)}); add --config "
                              f"{str(out / 'config.toml')!r} to go on as it began, or start anew "
                              f"with --force")

    say = (lambda text: None) if args.quiet else (lambda text: print(text, flush=True))
    t0 = time.perf_counter()
    phase = "set-up"
    try:
        dataset = load_data(config, progress=not args.quiet)
        trainer = Trainer(config, dataset, progress=not args.quiet)
        say(start_line(config, trainer))
        out.mkdir(parents=True, exist_ok=True)
        if args.force and not args.resume:   # no file of the earlier run may stand beside this one's
            run_folder.clear(out)
        run_folder.start(out, resume=args.resume)
        tmp = out / "config.toml.tmp"
        tmp.write_text(to_toml(config))
        os.replace(tmp, out / "config.toml")
        if args.resume:
            trainer.load_checkpoint(out / "checkpoint.npz")
        # The test views' PSNR and normal error at every checkpoint, for curves.png.
        phase = "training"
        trainer.train(checkpoint_dir=out, callback=CheckpointMetrics(trainer))
        trainer.save_checkpoint(out / "checkpoint.npz")
        phase = "outputs"
        metrics = write_outputs(trainer, out, wall_seconds=time.perf_counter() - t0,
                                progress=not args.quiet)
    except KeyboardInterrupt:
        if phase == "outputs":
            print(f"{parser.prog}: interrupted while writing the outputs; missing: "
                  f"{', '.join(run_folder.missing(out)) or 'none, but some may be half-written'}. "
                  f"The training is done: run the same command with --resume to write them",
                  file=sys.stderr)
        elif phase == "set-up":
            print(f"{parser.prog}: interrupted before the training began", file=sys.stderr)
        # (in the training, Trainer.train has written its checkpoint and said how to go on)
        return 130
    except (TrainingError, ValueError, FileNotFoundError) as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:   # noqa: BLE001 - one line, or the traceback with --debug
        unexpected(parser.prog, e, args.debug)
    shown = ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if isinstance(v, float))
    say(f"done in {time.perf_counter() - t0:.0f} s -> {out}/ ({shown}); the summary: {out / 'summary.png'}")
    return 0


def main_many(parser: argparse.ArgumentParser, args: argparse.Namespace, argv: list[str]) -> int:
    """Several datasets: one run each on the scheduler (:mod:`mi_claygs.batch`), then a summary."""
    from .batch import format_summary, run_many, split_argv
    from .scheduler import SchedulerError, check_spec

    try:
        check_spec(args.scheduler, args.workers)
        root = Path(resolve_config(argparse.Namespace(**{**vars(args), "dataset_path": None})).run.out)
        rows = run_many(args.dataset_path, root, split_argv(argv, args.dataset_path),
                        scheduler=args.scheduler, workers=args.workers, progress=not args.quiet)
    except (SchedulerError, ValueError, FileNotFoundError) as e:
        fail(parser.prog, str(e))
    if not args.quiet:
        print(format_summary(rows))
        print(f"summary: {root / 'summary.csv'}")
    return 0 if all(r["status"] == "done" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
