"""What every NLP back end of the planner shares: the result of one solve, the solver
settings, and the stop a signal makes inside a solve.

A back end takes ``solve(x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None)`` and returns a
:class:`SolveResult` (planners.backends.nlpsol for IPOPT and fatrop through CasADi,
planners.backends.sqp for the structure-exploiting SQP).  This module imports no other module
of the planner.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

@dataclass
class SolveResult:
    """One NLP solve (or a whole strategy, with the totals)."""

    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    success: bool
    return_status: str
    iterations: int
    solve_time_s: float
    objective: float
    history: list[dict] = field(default_factory=list)


@dataclass(frozen=True)
class SolverSettings:
    hessian: str = "exact"              # "exact" or "limited-memory" (BFGS, what FORCES used)
    max_iter: int = 1500
    tol: float = 1e-8
    constr_viol_tol: float = 1e-9
    print_level: int = 0
    linear_solver: str = "mumps"
    compile: bool = True                # per-stage derivatives as cached C (planners.compiled)
    warm_mu_init: float = 1e-4
    #: branch NLPs start next to their solution: a monotone barrier from a small μ keeps the
    #: iterates there (the adaptive rule lets μ collapse and then creeps; bench/RESULTS.md)
    branch_mu_init: float = 1e-7
    branch_tol: float = 1e-6           # stationarity
    #: feasibility of the branch NLPs (SI units of each row): a tenth of the plan's bar
    #: (TOLERANCE).  With 1e-9, the cold solves' constr_viol_tol, a round spent up to 8 IPOPT
    #: iterations pushing a ≈ 1e-8 violation under 1e-9: exp1–3's warm re-solves took 1.2–2×
    #: as long at the same objective (bench/RESULTS.md, issue 9)
    branch_constr_viol_tol: float = 1e-7
    #: IPOPT's δ_c = this · μ^¼ on the constraint rows' diagonal of the KKT matrix when it is singular
    #: (IPOPT: jacobian_regularization_value, default 1e-8).  The branch NLPs have dependent
    #: rows: MUMPS finds the KKT matrix singular in every solve, so IPOPT regularises every
    #: iteration, and with the default (δ_c = 1.8e-10 at μ = 1e-7) the round after a mode switch
    #: crept for 7–150 iterations at full steps, the dual infeasibility falling ≈ 10 % per
    #: iteration; 1e-12 ends those rounds in 2–5 (exp2, bench/RESULTS.md, issue 9).
    #: 1e-13 … 1e-16: more iterations, and other local solutions.
    branch_jacobian_regularization: float = 1e-12
    branch_rounds: int = 4              # mode switches tried before giving up on a branch
    method: str = "ipopt"               # solver of the branch NLPs (METHODS)


#: return statuses of a solve that an exception raised inside it ended: CasADi catches what
#: a Python signal handler raises while IPOPT runs — Ctrl-C, SIGTERM, an e-stop — and reports
#: it as this status instead of letting it through (fatrop's and the SQP's QP statuses for
#: the same case are not known)
INTERRUPTED = ("NonIpopt_Exception_Thrown",)
#: IPOPT's statuses of an NLP it found infeasible (its last iterate least infeasible)
INFEASIBLE = ("Infeasible_Problem_Detected",)


class SolveInterrupted(KeyboardInterrupt):
    """The solve was interrupted (a stop signal while the NLP solver ran).  Raised instead of
    returning a failed solve, so the stop is not lost: the planner would otherwise go on to its
    next attempt and a run on to its motion.  A KeyboardInterrupt, so every caller's stop
    handling applies."""


def evaluation_time(stats: dict) -> float:
    """Seconds a solve spent evaluating f, g and their derivatives (the rest is the solver's:
    linear algebra and its own bookkeeping)."""
    if "fatrop" in stats:
        return float(sum(v for k, v in stats["fatrop"].items()
                         if k.startswith("eval_") and k.endswith("_time")))
    return float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_")))
