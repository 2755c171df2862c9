"""Relaxation homotopy (thesis §5.2): every complementarity product relaxed to ε, ε shrunk
along the schedule, each solve warm-started from the last.  Uses a back end
(planners.backends.nlp.Planner); knows nothing of the task."""
from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from planners.backends.base import SolveResult
from planners.backends.nlp import Planner
from planners.config import DEFAULT_SCHEDULE


def homotopy(planner: Planner, x0, p, lbx, ubx, schedule=DEFAULT_SCHEDULE,
             lam_x0=None, lam_g0=None, hessian: str | None = None,
             on_step: Callable[[dict], None] | None = None) -> SolveResult:
    """Relax every complementarity product to ε and shrink ε, warm-starting each solve.

    Stops at the first failed rung (keeping the last good iterate in ``x``).
    """
    x, lx, lg = np.asarray(x0, float), lam_x0, lam_g0
    total_it, total_t, hist = 0, 0.0, []
    last = None
    for i, eps in enumerate(schedule):
        r = planner.solve(x, p, lbx, ubx, eps, lx, lg, hessian=hessian, warm=lx is not None)
        total_it += r.iterations
        total_t += r.solve_time_s
        hist += r.history
        if on_step:
            on_step(r.history[-1])
        if not r.success:                      # keep the last good rung's iterate, if any
            return replace(last or r, success=False, return_status=r.return_status,
                           iterations=total_it, solve_time_s=total_t, history=hist)
        x, lx, lg, last = r.x, r.lam_x, r.lam_g, r
    return replace(last, iterations=total_it, solve_time_s=total_t, history=hist)
