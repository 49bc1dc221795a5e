"""Checkpoints of a run: everything needed to continue it bit for bit, in one ``.npz``.

Written atomically (temporary file, then rename) every ``checkpoint_every`` iterations, at
the end and on Ctrl-C; ``--resume`` reads :func:`checkpoint_meta` before any work.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..parameters import NAMES
from . import adam
from .errors import TrainingError


class CheckpointedRun(Protocol):
    """What a checkpoint saves and restores of a run (:class:`~mi_claygs.train.trainer.Trainer`
    has it)."""

    opt: Any                     # the mi.ad.Adam
    params: Any                  # the scene's mi.SceneParameters
    clay: Any                    # the clay branch's integrator (its radiance transfer)
    densify_state: dict[str, np.ndarray]
    iteration: int
    rng: np.random.Generator
    history: list[dict[str, float]]

    @property
    def surfel_count(self) -> int: ...

    def update_params(self) -> None: ...

#: The checkpoint's file name in a run folder.
CHECKPOINT = "checkpoint.npz"
#: Version of what a checkpoint holds. 2: the densification statistics are screen-space
#: gradients in NDC units (``strategy.ndc_gradient``); format 1 (no ``format`` key) held them
#: per pixel, so resuming one would densify by the wrong measure.
CHECKPOINT_FORMAT = 2



def _unreadable(path: Path, e: Exception) -> TrainingError:
    return TrainingError(f"checkpoint {str(path)!r} is unreadable ({e}); delete it or start "
                         f"without --resume")


def checkpoint_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The metadata of a checkpoint written by :meth:`Trainer.save_checkpoint` (reads only that
    entry, so ``--resume`` can check it before any work); raises :class:`TrainingError` naming
    the fix when the file is missing, unreadable or of another format."""
    path = Path(path)
    if not path.is_file():
        raise TrainingError(f"checkpoint {str(path)!r} does not exist; start without --resume")
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
    except Exception as e:
        raise _unreadable(path, e) from None
    fmt = meta.get("format", 1)
    if fmt != CHECKPOINT_FORMAT:
        raise TrainingError(
            f"checkpoint {str(path)!r} has format {fmt}; this mi_claygs reads format "
            f"{CHECKPOINT_FORMAT} (format 1 accumulated the densification gradient per pixel, "
            f"format 2 in NDC units): start the run afresh (--force) instead of --resume")
    return meta


def state_arrays(trainer: CheckpointedRun) -> dict[str, np.ndarray]:
    """Everything needed to continue ``trainer`` bit for bit, as NumPy arrays."""
    arrays: dict[str, np.ndarray] = {}
    for key in trainer.opt.keys():
        state = adam.moments(trainer.opt, key)
        arrays[f"value/{key}"] = np.array(trainer.opt[key])
        arrays[f"m/{key}"] = state.m
        arrays[f"v/{key}"] = state.v
        arrays[f"t/{key}"] = state.step
        arrays[f"lr/{key}"] = np.array(np.nan if state.lr is None else state.lr)
    for name in NAMES:   # also the per-surfel arrays the optimiser does not own
        arrays[f"param/surfels.{name}"] = np.array(trainer.params[f"surfels.{name}"])
    for k, v in trainer.densify_state.items():
        arrays[f"densify/{k}"] = np.asarray(v)
    clay = trainer.clay
    if getattr(clay, "clay_transfer", False) and clay.clay_transfer_state() is not None:
        arrays["clay_transfer"] = np.array(clay.clay_transfer_state())
    meta = {"format": CHECKPOINT_FORMAT, "iteration": trainer.iteration,
            "rng": trainer.rng.bit_generator.state, "history": trainer.history}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return arrays


def save_checkpoint(trainer: CheckpointedRun, path: str | os.PathLike) -> Path:
    """Writes ``trainer``'s checkpoint to ``path`` atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **state_arrays(trainer))
    os.replace(tmp, path)
    return path


def load_checkpoint(trainer: CheckpointedRun, path: str | os.PathLike) -> None:
    """Restores a checkpoint written by :func:`save_checkpoint` into ``trainer`` (built with the
    same configuration)."""
    import mitsuba as mi

    path = Path(path)
    meta = checkpoint_meta(path)
    try:
        data = dict(np.load(path))
    except Exception as e:
        raise _unreadable(path, e) from None
    del data["meta"]
    opt = trainer.opt
    keys = [k[len("value/"):] for k in data if k.startswith("value/")]
    missing = set(opt.keys()) - set(keys)
    if missing:
        raise TrainingError(f"checkpoint {str(path)!r} lacks {sorted(missing)}: it was written by a "
                            f"different configuration")
    for name in NAMES:
        key = f"param/surfels.{name}"
        if key not in data:
            raise TrainingError(f"checkpoint {str(path)!r} lacks {key[6:]}; it is not a "
                                f"mi_claygs checkpoint")
        trainer.params[key[6:]] = mi.TensorXf(data[key])
    for key in keys:
        opt[key] = mi.TensorXf(data[f"value/{key}"])
        lr = float(data[f"lr/{key}"])
        try:
            adam.set_moments(opt, key, adam.Moments(
                step=np.asarray(data[f"t/{key}"]).ravel(), m=data[f"m/{key}"].ravel(),
                v=data[f"v/{key}"].ravel(), lr=None if math.isnan(lr) else lr))
        except ValueError as e:
            raise TrainingError(f"checkpoint {str(path)!r} is inconsistent ({e}); delete it or start "
                                f"without --resume") from None
    trainer.update_params()
    trainer.densify_state = {k[len("densify/"):]: data[k].copy() for k in data if k.startswith("densify/")}
    clay = trainer.clay
    if "clay_transfer" in data and getattr(clay, "clay_transfer", False):
        clay.set_clay_transfer_state(data["clay_transfer"], trainer.surfel_count)
    trainer.iteration = int(meta["iteration"])
    trainer.rng.bit_generator.state = meta["rng"]
    trainer.history = list(meta["history"])
