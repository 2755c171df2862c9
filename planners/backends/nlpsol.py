"""IPOPT and fatrop through CasADi's ``nlpsol``: their options, and one back end class that
wraps a built solver in the shared interface (planners.backends.base).

The options follow from :class:`SolverSettings`: a "cold" IPOPT (default barrier start), a
"warm" one (primal-dual start, small μ: homotopy steps and re-solves) and a "branch" one
(warm, monotone μ from ``branch_mu_init``, the branch tolerances and Jacobian
regularisation: the contact-mode NLPs of planners.strategy.branch); fatrop with the OCP
structure declared by the transcription or detected by CasADi.
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from planners.backends.base import (INTERRUPTED, SolveInterrupted, SolveResult, SolverSettings,
                                    evaluation_time)

#: IPOPT start kinds (planners.backends.nlp.Planner.solver)
STARTS = ("cold", "warm", "branch")


def ipopt_options(s: SolverSettings, hessian: str, start: str, derivs: dict) -> dict:
    """CasADi/IPOPT options of one Hessian mode and start kind."""
    if start not in STARTS:
        raise ValueError(f"IPOPT start {start!r}: expected one of {STARTS}")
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
                     "ipopt.jacobian_regularization_value": s.branch_jacobian_regularization})
    return opts


def fatrop_options(s: SolverSettings, hessian: str, cache: dict, structure: dict) -> dict:
    """CasADi/fatrop options; ``structure``: the declared stage structure, or
    ``{"structure_detection": "auto", "equality": ...}``."""
    opts = {"cache": cache, "print_time": False, "error_on_fail": False,
            "fatrop": {"print_level": s.print_level, "max_iter": s.max_iter,
                       "tol": s.branch_tol, "constr_viol_tol": s.branch_constr_viol_tol,
                       "mu_init": s.warm_mu_init, "bound_push": 1e-9, "bound_frac": 1e-9,
                       **({} if hessian == "exact" else {"hessian_approximation": hessian})}}
    opts.update(structure)
    return opts


class NlpsolBackend:
    """A built CasADi ``nlpsol`` (IPOPT, fatrop) behind the shared ``solve`` interface."""

    def __init__(self, name: str, plugin: str, nlp: dict, options: dict):
        self.function = ca.nlpsol(name, plugin, nlp, options)

    def stats(self) -> dict:
        return self.function.stats()

    def solve(self, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None,
              relax: float = 0.0) -> SolveResult:
        """One run; ``lam_x0``/``lam_g0`` given: a primal-dual warm start.  A stop signal
        inside the run raises SolveInterrupted (CasADi reports it as a status)."""
        args = dict(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        if lam_x0 is not None:
            args.update(lam_x0=lam_x0, lam_g0=lam_g0)
        t0 = time.perf_counter()
        out = self.function(**args)
        dt = time.perf_counter() - t0
        stats = self.function.stats()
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
                      "eval_s": evaluation_time(stats)}])
