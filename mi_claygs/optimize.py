"""``python -m mi_claygs.optimize [DATASET] [--out DIR] [options]``: clay-guided reconstruction.

With no dataset, builds the bundled default scene once (cached) and
reconstructs it. Every configuration field is an option (``--help``); a TOML
file (``--config``) and a preset (``--preset fast|default|paper``) set the
base. The resolved configuration is written to ``OUT/config.toml``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from .train.config import Config
from .train.presets import PRESETS, preset
from .train.config_io import add_arguments, apply_overrides, load_toml, to_toml

if TYPE_CHECKING:
    from .train.trainer import Trainer

#: Files in OUT that mean "a previous run is here".
RESULT_FILES = ("surfels.ply", "metrics.json", "checkpoint.npz", "config.toml")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m mi_claygs.optimize", description=__doc__.split("\n")[0],
                                usage="%(prog)s [DATASET] [--out DIR] [--preset NAME] [--config FILE] [options]")
    p.add_argument("dataset_path", nargs="?", default=None, metavar="DATASET",
                   help="dataset folder (NeRF-synthetic, NeRO, DTU, COLMAP); default: the bundled scene")
    p.add_argument("--preset", default=None, choices=sorted(PRESETS), help="base configuration (default: default)")
    p.add_argument("--config", default=None, help="TOML file applied on top of the preset")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz")
    p.add_argument("--force", action="store_true", help="overwrite the results already in OUT")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_arguments(p)
    return p


def resolve_config(args: argparse.Namespace) -> Config:
    """Preset, then the TOML file, then the command-line options."""
    if args.config:
        config = load_toml(args.config, preset(args.preset) if args.preset else None)
    else:
        config = preset(args.preset or "default")
    if args.dataset_path is not None:
        config.data.dataset = args.dataset_path
    given = {k: v for k, v in vars(args).items()
             if v is not None and k not in ("dataset_path", "preset", "config", "resume", "force", "no_progress")}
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
    training views, surfels and their start (carved or not), and how far a centre can move
    (``OptimConfig.center_reach``)."""
    s = config.schedule
    clay = f", clay for the first {s.clay_iters}" if config.clay_enabled else ", no clay"
    reach = config.optim.center_reach(s.iters)
    m = config.model
    start = config.start
    if config.carve:
        start += f" (up to {config.carve:g} radii, --init-carve)"
    elif m.init == "hull" and m.init_carve > 0:
        start += ", not carved (no clay images)"
    return (f"training: {s.iters} iterations{clay}, {len(trainer.views)} views, "
            f"{trainer.surfel_count} surfels {start}; a centre can travel at most about {reach:.3g} "
            f"scene radii (--lr-centers, --lr-centers-final)")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = resolve_config(args)
    except (ValueError, FileNotFoundError) as e:
        parser.error(str(e))
    out = Path(config.run.out)
    existing = [f for f in RESULT_FILES if (out / f).exists()]
    if existing and not (args.force or args.resume):
        parser.error(f"{str(out)!r} already holds results ({', '.join(existing)}); pass --resume to "
                     f"continue, --force to overwrite, or choose another --out")
    if args.resume and not (out / "checkpoint.npz").is_file():
        parser.error(f"--resume: {str(out / 'checkpoint.npz')!r} does not exist")

    from .train.checkpoint import checkpoint_meta
    from .train.errors import TrainingError
    from .train.inputs import load_data
    from .train.outputs import write_outputs
    from .train.trainer import Trainer

    if args.resume:   # an unreadable or old checkpoint fails before any work or any write
        try:
            checkpoint_meta(out / "checkpoint.npz")
        except TrainingError as e:
            parser.error(f"--resume: {e}")
        changed = resume_changes(config, out / "config.toml")
        if changed:
            parser.error(f"--resume: {str(out / 'config.toml')!r} began this run with other settings "
                         f"({'; '.join(changed)}); add --config {str(out / 'config.toml')!r} to go on "
                         f"as it began, or start anew with --force")

    t0 = time.perf_counter()
    try:
        dataset = load_data(config, progress=not args.no_progress)
        trainer = Trainer(config, dataset, progress=not args.no_progress)
        print(start_line(config, trainer), flush=True)
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.toml").write_text(to_toml(config))
        if args.resume:
            trainer.load_checkpoint(out / "checkpoint.npz")
        trainer.train(checkpoint_dir=out)
        trainer.save_checkpoint(out / "checkpoint.npz")
        metrics = write_outputs(trainer, out, wall_seconds=time.perf_counter() - t0)
    except KeyboardInterrupt:
        return 130
    except (TrainingError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    shown = ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if isinstance(v, float))
    print(f"done in {time.perf_counter() - t0:.0f} s -> {out}/ ({shown})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
