"""The data a run trains on: the dataset of its configuration, with its clay attached."""

from __future__ import annotations

from pathlib import Path

from ..data.dataset import Dataset
from .config import Config

#: Where the bundled default scene is built (relative to the working directory) when a run
#: names no dataset.
DEFAULT_DATA = Path("data") / "default"


def load_data(config: Config, *, progress: bool = True) -> Dataset:
    """The dataset a run trains on: ``data.dataset`` (the bundled default scene, built into
    :data:`DEFAULT_DATA` on first use, if empty), with the clay of ``data.clay`` attached where
    the run reads clay (:attr:`Config.needs_clay`). Sets the run's Mitsuba variant first.

    Raises:
        FileNotFoundError: the dataset folder does not exist.
        ClayError: the clay images cannot be attached (naming what is missing).
    """
    from .. import set_variant
    from ..clay.registry import ClayError, attach_clay
    from ..data.loaders import load_dataset

    set_variant(config.run.variant)

    if config.data.dataset:
        path = Path(config.data.dataset)
        if not path.exists():
            raise FileNotFoundError(f"dataset {str(path)!r} does not exist")
    else:
        from ..synth import build_default_dataset

        path = build_default_dataset(DEFAULT_DATA, progress=progress)
    dataset = load_dataset(path)
    if config.needs_clay:
        try:
            dataset = attach_clay(dataset, config.data.clay)
        except ClayError as e:
            if config.clay_enabled:
                raise
            raise ClayError(f"{e}. Without the clay branch the clay is read only to carve the hull "
                            f"start (--init-carve, on by default): --init-carve 0 or --clay none "
                            f"starts from the plain hull") from e
    return dataset
