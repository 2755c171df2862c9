"""Contact-mode (branch) re-solves: from a neighbouring solution, solve the smooth NLP of
its contact mode (planners.modes), flip the pairs that are not strongly stationary (or that an
infeasible round's last iterate leaves) and solve again.  Uses a back end
(planners.backends.nlp.Planner); knows nothing of the task."""
from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from planners import modes as M
from planners.backends.base import INFEASIBLE, SolveResult
from planners.backends.nlp import Planner


def branch_solve(planner: Planner, x0, p, lbx, ubx, lam_x0, lam_g0,
                 hessian: str | None = None,
                 on_step: Callable[[dict], None] | None = None,
                 method: str | None = None, free_rows=None) -> SolveResult:
    """Re-solve from a neighbouring solution on its contact mode (planners.modes).
    ``free_rows``: constraint rows dropped from every branch NLP (planners.mpc: the rows of
    the first stage that its measured, fixed state alone decides).

    Solve the branch NLP of the mode at ``x0``; where the answer is biactive and not strongly
    stationary, flip those pairs and solve again, up to ``branch_rounds`` times.  A round whose
    branch is infeasible flips the pairs its last iterate leaves on the other side
    (planners.modes.leaving) and solves again from that iterate.  No mode is solved twice.
    Success means a point of the MPCC with every product exactly zero that is stationary on
    its branch and strongly stationary but for pairs whose flip leads back to a mode already
    solved.
    """
    ocp, prs = planner.ocp, planner.pairs
    x, lx, lg = np.asarray(x0, float), lam_x0, lam_g0
    g0 = ocp.constraint_values(x, p)
    zero = M.modes_at(prs, x, g0)
    lx, lg = M.branch_multipliers(prs, zero, x, g0, lx, lg)
    lbg0, ubg0 = ocp.constraint_bounds(0.0)
    total_it, total_t, hist, r, visited = 0, 0.0, [], None, {zero.tobytes()}
    for round_ in range(planner.settings.branch_rounds):
        blx, bux, blg, bug = M.branch_bounds(prs, zero, lbx, ubx, lbg0, ubg0)
        if free_rows is not None:
            blg[free_rows], bug[free_rows] = -np.inf, np.inf
        r = planner.solve(x, p, blx, bux, 0.0, lx, lg, hessian=hessian, warm=True,
                          lbg=blg, ubg=bug, start="branch", method=method)
        total_it += r.iterations
        total_t += r.solve_time_s
        flips = []
        if r.success or r.return_status in INFEASIBLE:
            g = ocp.constraint_values(r.x, p)
            flips = (M.switches(prs, zero, r.x, g, r.lam_x, r.lam_g) if r.success else
                     M.leaving(prs, zero, r.x, g))
        nxt = zero.copy()
        nxt[flips] = 1 - nxt[flips]
        # a mode solved before is not solved again: a biactive pair whose two branches each
        # send the solve to the other, both ending at this point (seen on the NMPC's window
        # past T: an object that stops exactly at a stage)
        again = bool(flips) and nxt.tobytes() in visited
        step = {"relax": 0.0, "branch": round_, "status": r.return_status,
                "iterations": r.iterations, "time_s": r.solve_time_s, "switched": len(flips),
                "eval_s": r.history[-1]["eval_s"], "revisits": again}
        hist.append(step)
        if on_step:
            on_step(step)
        if not flips or again:
            break
        zero = nxt
        visited.add(zero.tobytes())
        x = r.x
        if r.success:    # an infeasible round's multipliers belong to its restoration phase
            lx, lg = r.lam_x, r.lam_g
    else:
        r = replace(r, success=False, return_status="mode_switches_exhausted")
    return replace(r, iterations=total_it, solve_time_s=total_t, history=hist)
