"""The test views' metrics during training, for ``curves.png`` and ``history.csv``.

:class:`CheckpointMetrics` is a ``Trainer.train`` callback: at every checkpoint iteration
(``run.checkpoint_every``) before the last, it renders the test views (1 sample per pixel) and
writes their mean PSNR and normal error into that iteration's history row, as ``test_psnr``
and ``test_normal_mae_deg``; the last iteration's come from ``metrics.json``. Rendering reads the
surfels and changes nothing a later iteration uses (each iteration sets its own phase), so a run
with the callback trains exactly as one without.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .plots import TEST_NORMAL, TEST_PSNR


class CheckpointMetrics:
    """``callback(iteration, terms)`` for :meth:`Trainer.train` (see the module doc).

    Args:
        trainer: the run's trainer.
        every: iterations between evaluations (default: its ``run.checkpoint_every``; 0: never).
        spp: samples per pixel of the test renders.
    """

    def __init__(self, trainer: Any, *, every: int | None = None, spp: int = 1) -> None:
        self.trainer = trainer
        self.every = trainer.config.run.checkpoint_every if every is None else every
        self.spp = spp
        self._views: list | None = None

    def __call__(self, iteration: int, terms: dict[str, float]) -> None:
        last = self.trainer.config.schedule.iters
        if not self.every or iteration % self.every or iteration >= last or not self.trainer.dataset.test:
            return
        terms.update(self.evaluate())

    def evaluate(self) -> dict[str, float]:
        """``test_psnr`` and (where the test views have true normals) ``test_normal_mae_deg``."""
        from ..metrics import normal_mae_deg, psnr
        from .report import evaluation_views, render_result

        if self._views is None:
            self._views = evaluation_views(self.trainer)
        ps, ns = [], []
        for view, source in self._views:
            r = render_result(self.trainer, view, source, spp=self.spp)
            ps.append(psnr(r.rgb, r.gt))
            if r.true_normal is not None:
                ns.append(normal_mae_deg(r.normal, r.true_normal, r.mask > 0.5))
        out = {TEST_PSNR: float(np.mean(ps))}
        if ns:
            out[TEST_NORMAL] = float(np.mean(ns))
        return out
