"""From configuration to a plan: the problem (planners.problem) solved by the strategy —
the relaxation homotopy, the two-stage solve over the task's staged switch (§6.1), warm starts
from a stored plan or the library's nearest one, and restarts from fresh guesses until an
attempt converges, lands and reproduces in the task's physics check.

``PlanningProblem`` is the one object the CLI, the lab runner and the benchmarks use:

    problem = PlanningProblem(robot_cfg, task_cfg, solver_cfg)   # builds (timed)
    plan = problem.plan(seed=0, check=...)                       # solves (timed)
    plan = problem.plan(warm=previous_plan, target=(0.0, -1.2))  # re-solve, no rebuild
"""
from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable, Iterable

import numpy as np

from planners.backends.base import SolverSettings
from planners.backends.nlp import Planner
from planners.config import RobotConfig, SolverConfig
from planners.library import nearest
from planners.plan import NOT_REPRODUCED, Plan
from planners.problem import Problem, failure_word
from planners.strategy.branch import branch_solve
from planners.strategy.homotopy import homotopy


class PlanningProblem(Problem):
    """The problem with its back ends (IPOPT, fatrop, the SQP: planners.backends) and the
    strategy that solves it."""

    def __init__(self, robot_cfg: RobotConfig, task_cfg, solver_cfg: SolverConfig = SolverConfig(),
                 source: str = "<protocol>"):
        t0 = time.perf_counter()
        super().__init__(robot_cfg, task_cfg, solver_cfg, source)
        self.planner = Planner(self.ocp, SolverSettings(hessian=solver_cfg.hessian,
                                                        max_iter=solver_cfg.max_iter,
                                                        method=solver_cfg.method))
        self.build_time_s = time.perf_counter() - t0

    # -- one attempt ---------------------------------------------------------------------------
    def _attempt(self, x0, pvec, lbx, ubx, hessian, on_step, lam=None, schedule=None):
        sched = tuple(schedule or self.solver_cfg.schedule)
        switch = self.task.staged_switch
        if self.solver_cfg.two_stage and lam is None and switch is not None:
            p_off = pvec.copy()                # §6.1: first without the staged constraints
            p_off[self.task.params.index(switch)] = 0.0
            first = homotopy(self.planner, x0, p_off, lbx, ubx, sched, hessian=hessian,
                             on_step=on_step)
            if not first.success:
                return first
            second = homotopy(self.planner, first.x, pvec, lbx, ubx, sched[-2:],
                              first.lam_x, first.lam_g, hessian=hessian, on_step=on_step)
            return replace(second, iterations=first.iterations + second.iterations,
                           solve_time_s=first.solve_time_s + second.solve_time_s,
                           history=first.history + second.history)
        lx, lg = lam if lam is not None else (None, None)
        return homotopy(self.planner, x0, pvec, lbx, ubx, sched, lx, lg, hessian=hessian,
                        on_step=on_step)

    def _warm_attempt(self, warm: Plan, pvec, lbx, ubx, hessian, on_step):
        """Re-solve from a stored plan.  With its multipliers: first on its contact mode
        (planners.strategy.branch, the fast path), then the relaxed MPCC at the final ε;
        without them (another NLP size), the last two rungs of the homotopy."""
        x0 = self.stages_from_plan(warm).ravel()
        lam = (self._stored_lam_x(warm), warm.warm_start.get("lam_g"))
        n_g = self.ocp.n_constraints
        if lam[0] is not None and lam[0].size == x0.size and lam[1].size == n_g:
            result = branch_solve(self.planner, x0, pvec, lbx, ubx, *lam, hessian=hessian,
                                  on_step=on_step)
            if result.success and self._usable(self._residuals(result.x, pvec, lbx, ubx), pvec):
                return result
            mpcc = self._attempt(x0, pvec, lbx, ubx, hessian, on_step, lam=lam,
                                 schedule=self.solver_cfg.schedule[-1:])
            mpcc = replace(mpcc, iterations=mpcc.iterations + result.iterations,
                           solve_time_s=mpcc.solve_time_s + result.solve_time_s,
                           history=result.history + mpcc.history)
            if mpcc.success:
                return mpcc
        return self._attempt(x0, pvec, lbx, ubx, hessian, on_step,
                             schedule=self.solver_cfg.schedule[-2:])

    def plan(self, seed: int = 0, warm: Plan | None = None, hessian: str | None = None,
             on_step: Callable[[dict], None] | None = None, library: Iterable[Plan] = (),
             check: Callable[[Plan], dict] | None = None, **param_overrides) -> Plan:
        """Solve; restart from fresh random guesses until success or the budget is spent.

        ``check(plan) -> {"passed": bool, ...numbers}``: the task's physics check
        (lab.planning.plan_check), run on every converged attempt inside the window; an attempt that
        fails it does not end the search, and a plan that only such attempts gave has status
        ``not_reproduced``.  The plan's ``check`` holds the verdict and the start it came from.

        Without ``warm``, the nearest solved plan of ``library`` with this structure (in the
        NLP's parameters, planners.library) is the warm start, if there is one.

        ``param_overrides`` are NLP run-time parameters (``task.params.names``: physical
        parameters, the staged switch, the window, h, cost weights, ...) or ``target=(...)``
        (one value per ``task.goal.target_params``); ``x_init`` replaces the initial state.
        """
        N, T = self.ocp.N, self.ocp.T
        x_init = param_overrides.pop("x_init", None)
        values, pvec = self.parameters(**param_overrides)
        lbx, ubx = (a.ravel() for a in self.task.variable_bounds(N, x_init))
        if warm is None:
            warm = nearest(library, values, N, self.task.joint_names)
        t0 = time.perf_counter()
        attempts, best = [], None
        rng = np.random.default_rng(seed + self.solver_cfg.seed_offset)
        for attempt in range(self.solver_cfg.restarts):
            if warm is not None and attempt == 0:
                result = self._warm_attempt(warm, pvec, lbx, ubx, hessian, on_step)
                start = {"attempt": attempt, "kind": "warm",
                         "from": warm.source.get("path") or warm.source.get("protocol")}
            else:
                x0 = self.task.initial_guess(N, T, rng, self.solver_cfg.noise, x_init).ravel()
                result = self._attempt(x0, pvec, lbx, ubx, hessian, on_step)
                # the k-th draw of the guess generator seeded with seed + seed_offset
                start = {"attempt": attempt, "kind": "guess",
                         "seed": seed + self.solver_cfg.seed_offset,
                         "draw": attempt - (warm is not None)}
            res = self._residuals(result.x, pvec, lbx, ubx)
            ok = result.success and self._usable(res, pvec)
            # another link nearer to the object than its margin: not a plan to run; re-plan
            close = self.task.links_too_close(self.ocp.stages(result.x)) if ok else {}
            ok = ok and not close
            miss = self._miss(result.x, pvec, values)
            lands = ok and miss <= self.solver_cfg.land_tolerance
            candidate = self._plan_of(result, res, pvec, values)
            # a converged NLP is a plan only if it reproduces in the task's own physics check
            # (a forward simulation, pybullet tracking): another machine's BLAS or compiled
            # code can lead the solve to another local optimum, which may not
            verdict = (dict(check(candidate), start=start) if check is not None and ok
                       and candidate.within_target else None)
            passed = verdict is None or bool(verdict["passed"])
            attempts.append({"attempt": attempt, "success": bool(ok), "status": result.return_status,
                             "iterations": result.iterations, "solve_time_s": result.solve_time_s,
                             "strategy": start["kind"] if start["kind"] == "warm" else "cold",
                             "start": start, "miss_m": miss, "links_too_close": close,
                             "check": None if verdict is None else _brief(verdict)})
            score = (ok, passed, lands, -miss if ok else 0.0,
                     -sum(v for k, v in res.items() if k not in ("min_gap",)))
            if best is None or score > best[0]:
                best = (score, candidate, result, ok, close, verdict, start)
            if (lands and passed) or time.perf_counter() - t0 > self.solver_cfg.time_budget_s:
                break
        _, plan, result, ok, close, verdict, start = best
        reproduced = verdict is None or bool(verdict["passed"])
        plan.status = "solved" if ok and plan.within_target and reproduced else (
            NOT_REPRODUCED if ok and plan.within_target else
            "outside_target" if ok else "link_collision" if close
            else failure_word(result.return_status))
        if verdict is not None:
            plan.check = verdict
        elif check is None:
            plan.check = {"passed": None, "skipped": True, "why": "planned without the check "
                          "(--no-check)", "start": start}
        else:
            plan.check = {"passed": None, "skipped": True, "why": f"not checked: {plan.status}",
                          "start": start}
        plan.solver = {
            "status": result.return_status, "iterations": sum(a["iterations"] for a in attempts),
            "build_time_s": self.build_time_s, "solve_time_s": time.perf_counter() - t0,
            "objective": self.ocp.objective(result.x, pvec), "hessian": hessian or self.solver_cfg.hessian,
            "attempts": attempts, "history": result.history, "seed": seed,
            "seed_offset": self.solver_cfg.seed_offset,
            "warm_start": warm is not None, "size": self.ocp.count(),
            "method": self.solver_cfg.method, "cached_structure": self.planner.cached_structure,
            "variable_order": [b for b, _ in self.task.layout.blocks],
        }
        return plan

    def _plan_of(self, result, res, pvec, values) -> Plan:
        plan = self.to_plan(result.x, pvec, values)
        plan.residuals = res
        plan.warm_start = {"lam_x": result.lam_x, "lam_g": result.lam_g}
        plan.status = "solved"            # for the check; the loop's verdict replaces it
        return plan

def _brief(verdict: dict) -> dict:
    """What an attempt's record keeps of a check: the verdict and its scalar numbers."""
    return {k: v for k, v in verdict.items()
            if k != "start" and (isinstance(v, (bool, int, float, str)) or v is None)}



