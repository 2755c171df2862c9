"""Solve strategies for the contact-implicit NLP: relaxation homotopy, multi-start, two-stage
solve over the task's staged switch (§6.1), warm start from a stored plan, contact-mode
(branch) re-solve; and the residuals that decide whether a solution is a usable plan.

One IPOPT solver is built per Hessian mode and start kind, and reused for every solve: initial
state, target, the task's physical parameters, its staged switch, the relaxation ε and the
contact mode are all run-time data (parameters and bounds).
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import casadi as ca
import numpy as np

from planners import modes as M
from planners.compiled import compiled, enabled as compiled_enabled, stage_functions
from planners.config import DEFAULT_SCHEDULE, METHODS  # noqa: F401  (re-exported)
from planners.ocp import MultipleShooting

#: a plan is usable only if every residual is at most this (SI units of each constraint) and its
#: smallest gap at least −this
TOLERANCE = 1e-6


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


class Planner:
    """A transcribed task with its IPOPT solvers; build once, solve many times.

    Two IPOPT instances share the compiled derivatives: a cold one (default barrier start)
    and a warm one that starts from given primal and dual values with a small barrier
    parameter, which is what homotopy steps and re-solves need.
    """

    def __init__(self, ocp: MultipleShooting, settings: SolverSettings = SolverSettings(),
                 log=None, stages_of: "Planner | None" = None):
        """``stages_of``: a planner of the same task and sub-steps (another N or T) whose
        stage functions are reused — they do not depend on N or T (h is a parameter) — so
        neither the SX derivatives nor the C code are generated again."""
        self.ocp, self.settings = ocp, settings
        self._solvers: dict[tuple[str, bool], ca.Function] = {}
        t0 = time.perf_counter()
        if stages_of is not None:
            if stages_of.ocp.task is not ocp.task or stages_of.ocp.substeps != ocp.substeps:
                raise ValueError("stages_of: another task or sub-step count")
            self.plain, self.funcs = stages_of.plain, stages_of.funcs
            self.library, self.cached_structure = stages_of.library, True
        else:
            self.plain = stage_functions(ocp.stage_fn, ocp.terminal_fn)
            log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
            lib = (compiled(self.plain, log=log) if settings.compile and compiled_enabled()
                   else None)
            self.funcs = lib.functions if lib else self.plain
            self.library = lib.path if lib else None
            self.cached_structure = bool(lib) and not lib.compiled_now
        self._nlp = ocp.nlp(self.funcs, self.plain)     # shared by every IPOPT instance
        self.build_time_s = time.perf_counter() - t0
        self.pairs = M.pairs(ocp)
        for start in ("cold", "warm", "branch"):    # eagerly: build time is reported apart
            self.solver(settings.hessian, start)
        if settings.method == "fatrop":
            self.fatrop(settings.hessian)
        if settings.method == "sqp":
            self.sqp(settings.hessian)

    def sqp(self, hessian: str = "exact"):
        """The structure-exploiting SQP (planners.sqp, HPIPM QPs) on the same NLP and compiled
        stage functions; IPOPT's "limited-memory" maps to the SQP's Gauss–Newton Hessian."""
        from planners.sqp import SQP, SQPOptions
        mode = "exact" if hessian == "exact" else "gauss-newton"
        key = (mode, "sqp")
        if key not in self._solvers:
            t0 = time.perf_counter()
            s = self.settings
            self._solvers[key] = SQP(self, mode, "hpipm", SQPOptions(
                tol=s.branch_tol, constr_viol_tol=s.branch_constr_viol_tol,
                max_iter=min(s.max_iter, 100)))
            self.build_time_s += time.perf_counter() - t0
        return self._solvers[key]

    def fatrop(self, hessian: str = "exact", structure: str = "manual") -> ca.Function:
        """fatrop on the same NLP and compiled stage functions, with the OCP structure declared
        from the transcription (``structure="auto"``: detected by CasADi from the Jacobian)."""
        key = (hessian, "fatrop-" + structure)
        if key not in self._solvers:
            t0 = time.perf_counter()
            s, (nlp, derivs) = self.settings, self._nlp
            opts = {"cache": MultipleShooting.fatrop_functions(nlp, derivs, self.ocp.n_constraints),
                    "print_time": False, "error_on_fail": False,
                    "fatrop": {"print_level": s.print_level, "max_iter": s.max_iter,
                               "tol": s.branch_tol, "constr_viol_tol": s.branch_constr_viol_tol,
                               "mu_init": s.warm_mu_init, "bound_push": 1e-9, "bound_frac": 1e-9,
                               **({} if hessian == "exact"
                                  else {"hessian_approximation": hessian})}}
            if structure == "manual":
                opts.update(structure_detection="manual", **self.ocp.stage_structure())
            else:
                opts.update(structure_detection="auto", equality=self.ocp.stage_equality())
            self._solvers[key] = ca.nlpsol("cio_fatrop", "fatrop", nlp, opts)
            self.build_time_s += time.perf_counter() - t0
        return self._solvers[key]

    def solver(self, hessian: str, start: str) -> ca.Function:
        """IPOPT for one Hessian mode and start: "cold", "warm" (primal-dual start, small μ)
        or "branch" (warm, monotone μ from ``branch_mu_init``, tolerances ``branch_tol`` and
        ``branch_constr_viol_tol``, ``branch_jacobian_regularization``)."""
        key = (hessian, start)
        if key not in self._solvers:
            t0 = time.perf_counter()
            s = self.settings
            nlp, derivs = self._nlp
            opts = {
                "ipopt.print_level": s.print_level, "print_time": False,
                "ipopt.max_iter": s.max_iter, "ipopt.tol": s.tol,
                "ipopt.constr_viol_tol": s.constr_viol_tol,
                "ipopt.acceptable_tol": 1e-6, "ipopt.acceptable_constr_viol_tol": 1e-9,
                "ipopt.acceptable_iter": 10,
                "ipopt.linear_solver": s.linear_solver, "ipopt.mu_strategy": "adaptive",
                "ipopt.hessian_approximation": hessian, "ipopt.sb": "yes",
                "error_on_fail": False, "calc_lam_p": False, **derivs,
            }
            if hessian != "exact":
                del opts["hess_lag"]
            if start != "cold":
                opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": s.warm_mu_init,
                             "ipopt.warm_start_bound_push": 1e-9,
                             "ipopt.warm_start_bound_frac": 1e-9,
                             "ipopt.warm_start_slack_bound_push": 1e-9,
                             "ipopt.warm_start_slack_bound_frac": 1e-9,
                             "ipopt.warm_start_mult_bound_push": 1e-9})
            if start == "branch":
                opts.update({"ipopt.mu_strategy": "monotone", "ipopt.mu_init": s.branch_mu_init,
                             "ipopt.tol": s.branch_tol,
                             "ipopt.constr_viol_tol": s.branch_constr_viol_tol,
                             "ipopt.jacobian_regularization_value":
                                 s.branch_jacobian_regularization})
            self._solvers[key] = ca.nlpsol("cio", "ipopt", nlp, opts)
            self.build_time_s += time.perf_counter() - t0
        return self._solvers[key]

    def solve(self, x0, p, lbx, ubx, relax: float, lam_x0=None, lam_g0=None,
              hessian: str | None = None, warm: bool = False, lbg=None, ubg=None,
              start: str | None = None, method: str | None = None) -> SolveResult:
        """One IPOPT run at relaxation ε = ``relax`` (or with explicit ``lbg``/``ubg``); branch
        NLPs (``start="branch"``) go to ``method`` (default: the settings')."""
        warm = warm and lam_x0 is not None
        hessian = hessian or self.settings.hessian
        if lbg is None:
            lbg, ubg = self.ocp.constraint_bounds(relax)
        if start == "branch" and (method or self.settings.method) == "sqp":
            return self.sqp(hessian).solve(x0, p, lbx, ubx, lbg, ubg,
                                           lam_x0 if warm else None, lam_g0 if warm else None)
        if start == "branch" and (method or self.settings.method) == "fatrop":
            solver = self.fatrop(hessian)
        else:
            solver = self.solver(hessian, start or ("warm" if warm else "cold"))
        args = dict(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        if warm:
            args.update(lam_x0=lam_x0, lam_g0=lam_g0)
        t0 = time.perf_counter()
        out = solver(**args)
        dt = time.perf_counter() - t0
        stats = solver.stats()
        if stats["return_status"] in INTERRUPTED:
            raise SolveInterrupted(f"the NLP solver stopped with {stats['return_status']} "
                                   f"after {stats['iter_count']} iterations")
        return SolveResult(
            x=np.asarray(out["x"], float).ravel(), lam_x=np.asarray(out["lam_x"], float).ravel(),
            lam_g=np.asarray(out["lam_g"], float).ravel(), success=bool(stats["success"]),
            return_status=str(stats["return_status"]), iterations=int(stats["iter_count"]),
            solve_time_s=dt, objective=float(out["f"]),
            history=[{"relax": relax, "status": str(stats["return_status"]),
                      "iterations": int(stats["iter_count"]), "time_s": dt,
                      "eval_s": _evaluation_time(stats)}])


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


def _evaluation_time(stats: dict) -> float:
    """Seconds a solve spent evaluating f, g and their derivatives (the rest is the solver's:
    linear algebra and its own bookkeeping)."""
    if "fatrop" in stats:
        return float(sum(v for k, v in stats["fatrop"].items()
                         if k.startswith("eval_") and k.endswith("_time")))
    return float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_")))


def residuals(ocp: MultipleShooting, x: np.ndarray, p: np.ndarray,
              lbx: np.ndarray, ubx: np.ndarray) -> dict[str, float]:
    """Unrelaxed residuals of a solution, grouped as the task declares them (ocp.task).

    "dynamics": the largest defect of (5.16); one entry per ``task.residual_groups`` name (the
    largest violation of its constraints, complementarity products unrelaxed); "min_gap": the
    smallest value of the ``task.gap_signals``; "other": the largest violation of every
    constraint in no group; "bounds": the largest bound violation.  The task's staged switch
    is forced on for the measurement, so a plan solved with it off shows how far it is from
    satisfying the staged constraints.
    """
    task = ocp.task
    check_declarations(ocp)
    p_on = np.array(p, float)
    if task.staged_switch is not None:
        p_on[task.params.index(task.staged_switch)] = 1.0
    worst = ocp.evaluate(x, p_on)
    sig = ocp.signals(x, p)
    out = {"dynamics": worst.get("dynamics", 0.0)}
    for group, names in task.residual_groups.items():
        out[group] = max([worst.get(n, 0.0) for n in names], default=0.0)
    grouped = {n for names in task.residual_groups.values() for n in names} | {"dynamics"}
    gaps = [float(np.min(sig[n])) for n in task.gap_signals]
    out["min_gap"] = min(gaps) if gaps else 0.0
    out["other"] = max([v for n, v in worst.items() if n not in grouped], default=0.0)
    out["bounds"] = float(np.max(np.maximum(0.0, np.maximum(lbx - x, x - ubx))))
    return out


#: names the core adds to a task's residual groups (a task may not declare them)
CORE_RESIDUALS = ("dynamics", "min_gap", "other", "bounds")


def check_declarations(ocp: MultipleShooting) -> None:
    """ValueError if the task's residual groups, gap signals or staged switch name something
    its transcription does not have (a task-author error: it would report 0 silently)."""
    task = ocp.task
    constraints = set(ocp.stage_rows.names) | set(ocp.terminal_rows.names)
    for group, names in task.residual_groups.items():
        if group in CORE_RESIDUALS:
            raise ValueError(f"residual group '{group}' is one the core adds {CORE_RESIDUALS}")
        unknown = sorted(set(names) - constraints)
        if unknown:
            raise ValueError(f"residual group '{group}' names no constraint {unknown}")
    unknown = sorted(set(task.gap_signals) - set(ocp.signal_names))
    if unknown:
        raise ValueError(f"gap_signals {unknown} are not signals of the task")
    sw = task.staged_switch
    if sw is not None and (sw not in task.params.names or sw not in task.residual_groups):
        raise ValueError(f"staged_switch '{sw}' must be a parameter and a residual group")


def residuals_ok(res: dict[str, float], staged_on: bool = True, staged: str | None = None
                 ) -> bool:
    """Is a plan with residuals ``res`` usable: every residual ≤ TOLERANCE and the smallest
    gap ≥ −TOLERANCE; the ``staged`` group (the task's staged switch) only when it is on."""
    for name, value in res.items():
        if name == "min_gap":
            if value < -TOLERANCE:
                return False
        elif (name != staged or staged_on) and not value <= TOLERANCE:
            return False
    return True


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
