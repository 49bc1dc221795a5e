"""The schedule of a run: what each iteration trains.

For t < T_clay (``schedule.clay_iters``, with the clay branch on) the clay phase: L_rgb +
lambda_clay L_clay, the geometry in ``schedule.detach`` moved by the clay branch only, and the
split-sum normal blended as N_smooth = (1 - lam) sg(N) + lam N with lam = t / T_clay. After it,
the RGB loss alone with nothing detached. The position learning rate decays exponentially over
the whole run (:meth:`~mi_claygs.train.config.OptimConfig.center_lr`).
"""

from __future__ import annotations

from dataclasses import dataclass

from .config import DETACH_SETS, Config


@dataclass(frozen=True)
class Phase:
    """What iteration ``it`` trains.

    Attributes:
        clay: the clay phase (the clay branch renders and its loss counts).
        smooth_normal: lam of N_smooth, in [0, 1] (1: the plain normal).
        detach: the surfel parameters the RGB loss may not move (letters of
            :class:`~mi_claygs.render.traversal.MarchOptions`'s ``detach``).
    """

    clay: bool
    smooth_normal: float
    detach: frozenset


def phase_at(config: Config, it: int) -> Phase:
    """The :class:`Phase` of iteration ``it`` under ``config``."""
    c = config
    if not (c.clay_enabled and it < c.schedule.clay_iters):
        return Phase(False, 1.0, frozenset())
    lam = it / c.schedule.clay_iters if c.schedule.smooth_normal else 1.0
    return Phase(True, lam, DETACH_SETS[c.schedule.detach])


def position_lr(config: Config, it: int, radius: float) -> float:
    """The surfel centres' learning rate at iteration ``it``, in world units (``radius``: the
    scene's bounding radius)."""
    return config.optim.center_lr(it, config.schedule.iters) * radius
