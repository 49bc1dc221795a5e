"""The optimiser: configuration, data, the training loop, outputs.

Where each concept lives:

==================  ===========================================================
``config``          the schema of the configuration (sections, fields, checks)
``presets``         the named configurations (fast, default, paper)
``config_io``       TOML files and the ``--<field-name>`` command line
``inputs``          the dataset a run trains on, with its clay attached
``views``           training and test views ready for rendering
``init``, ``carve`` the initial surfels (visual hull, carved with the clay)
``build``           the branches' integrators, the scene and the optimiser groups
``schedule``        what each iteration trains: clay phase, N_smooth, detaching, lr decay
``losses``          image losses and the training loss of one view
``regularizers``    normals from depth, the normal consistency (2DGS)
``strategy``        densification and pruning (gsplat style)
``adam``            the one reader and writer of Dr.Jit's Adam state
``trainer``         the loop: one iteration's renders, backward pass, step, constraints
``checkpoint``      bit-exact checkpoints and ``--resume``
``outputs``         the result files of a run (surfels, mesh, renders, metrics)
``report``          the comparison grids and ``summary.png`` of a run
``plots``           ``curves.png`` and ``history.csv``
``monitor``         the test views' metrics at the checkpoints
``errors``          :class:`TrainingError`
==================  ===========================================================

The names below are the public API for notebooks and scripts::

    from mi_claygs.train import Trainer, load_data, preset, write_outputs

    config = preset("fast")
    trainer = Trainer(config, load_data(config))
    trainer.train()
    write_outputs(trainer, config.run.out, wall_seconds=0.0)

They are imported on first use, so ``import mi_claygs.train.config`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> the module (under ``mi_claygs.train``) that defines it.
_EXPORTS = {
    "Config": "config", "preset": "presets", "PRESETS": "presets",
    "apply_overrides": "config_io", "load_toml": "config_io", "to_toml": "config_io",
    "load_data": "inputs", "prepare_views": "views", "TrainView": "views",
    "initial_surfels": "init", "hull_mesh": "init",
    "Trainer": "trainer", "TrainingError": "errors",
    "write_outputs": "outputs", "fuse_mesh": "outputs",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'mi_claygs.train' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
