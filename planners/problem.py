"""From configuration to a plan: build the robot, the task and its NLP once, then solve.

``PlanningProblem`` is the one object the CLI, the lab runner and the benchmarks use:

    problem = PlanningProblem(robot_cfg, task_cfg, solver_cfg)   # builds (timed)
    plan = problem.plan(seed=0)                                  # solves (timed)
    plan = problem.plan(warm=previous_plan, target=(0.0, -1.2))  # re-solve, no rebuild
"""
from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable, Iterable

import numpy as np

from planners import solve as S
from planners.config import REPO, RobotConfig, SolverConfig  # noqa: F401  (re-exported)
from planners.library import nearest
from planners.ocp import MultipleShooting
from planners.plan import NOT_REPRODUCED, Plan
from planners.robot import RobotModel, RobotModelError
from planners.schema import ConfigError, to_dict
from planners.tasks import TASKS

#: stage-vector part order of plans written before "variable_order" was recorded
LEGACY_ORDER = ("tau", "q", "v", "lam", "extra")


def build_robot(cfg: RobotConfig, source: str = "<protocol>") -> RobotModel:
    try:
        robot = RobotModel(cfg.urdf_path(), cfg.actuated_joints, cfg.locked_joints,
                           cfg.tool_frame, cfg.velocity_limit, cfg.torque_limit,
                           cfg.q_min, cfg.q_max)
    except RobotModelError as exc:
        raise ConfigError(source, "robot" + (f".{exc.option}" if exc.option else ""),
                          str(exc)) from None
    q = np.asarray(cfg.q_start)
    bad = [robot.joint_names[i] for i in np.flatnonzero((q < robot.q_lower) | (q > robot.q_upper))]
    if bad:
        raise ConfigError(source, "robot.q_start", f"outside the URDF joint limits for {bad}")
    return robot


def build_task(robot_cfg: RobotConfig | None, task_cfg, source: str = "<protocol>"):
    """(robot model or None, task) of a protocol's robot and task sections; a task whose config
    has ``OWN_ROBOT = True`` carries its robot (no robot section)."""
    task_cls = TASKS[task_cfg.type][1]
    if getattr(type(task_cfg), "OWN_ROBOT", False):
        robot, q_start, tool_radius = None, None, None
    else:
        robot = build_robot(robot_cfg, source)
        q_start, tool_radius = robot_cfg.q_start, robot_cfg.tool_radius
    try:
        return robot, task_cls(robot, task_cfg, q_start, tool_radius)
    except ValueError as exc:
        raise ConfigError(source, "task", str(exc)) from None


def transcription(task, task_cfg) -> MultipleShooting:
    """The task's multiple-shooting NLP on the protocol's grid (N, T, sub-steps)."""
    return MultipleShooting(task, task_cfg.stages, task_cfg.horizon, task_cfg.substeps)


class PlanningProblem:
    """Robot + task + transcription + IPOPT, built once.

    Everything task-specific comes from the task's declarations (planners.ocp.Task): its staged
    switch, goal, residual groups and layout names.  ``robot_cfg`` may be None for a task whose
    config class has ``OWN_ROBOT = True`` (its robot model comes from the task config)."""

    def __init__(self, robot_cfg: RobotConfig, task_cfg, solver_cfg: SolverConfig = SolverConfig(),
                 source: str = "<protocol>"):
        t0 = time.perf_counter()
        self.robot_cfg, self.task_cfg, self.solver_cfg, self.source = (
            robot_cfg, task_cfg, solver_cfg, source)
        self.robot, self.task = build_task(robot_cfg, task_cfg, source)
        self.ocp = transcription(self.task, task_cfg)
        self.planner = S.Planner(self.ocp, S.SolverSettings(hessian=solver_cfg.hessian,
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
            first = S.homotopy(self.planner, x0, p_off, lbx, ubx, sched, hessian=hessian,
                               on_step=on_step)
            if not first.success:
                return first
            second = S.homotopy(self.planner, first.x, pvec, lbx, ubx, sched[-2:],
                                first.lam_x, first.lam_g, hessian=hessian, on_step=on_step)
            return replace(second, iterations=first.iterations + second.iterations,
                           solve_time_s=first.solve_time_s + second.solve_time_s,
                           history=first.history + second.history)
        lx, lg = lam if lam is not None else (None, None)
        return S.homotopy(self.planner, x0, pvec, lbx, ubx, sched, lx, lg, hessian=hessian,
                          on_step=on_step)

    def _warm_attempt(self, warm: Plan, pvec, lbx, ubx, hessian, on_step):
        """Re-solve from a stored plan.  With its multipliers: first on its contact mode
        (S.branch_solve, the fast path), then the relaxed MPCC at the final ε; without them
        (another NLP size), the last two rungs of the homotopy."""
        x0 = self.stages_from_plan(warm).ravel()
        lam = (self._stored_lam_x(warm), warm.warm_start.get("lam_g"))
        n_g = self.ocp.n_constraints
        if lam[0] is not None and lam[0].size == x0.size and lam[1].size == n_g:
            result = S.branch_solve(self.planner, x0, pvec, lbx, ubx, *lam, hessian=hessian,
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

    def _stored_lam_x(self, warm: Plan):
        """A stored plan's bound multipliers in this NLP's variable order (plans written before
        the stage vector became [x_k, u_k] carry no order and used [τ, q, q̇, λ, e])."""
        lam_x, L = warm.warm_start.get("lam_x"), self.task.layout
        order = warm.solver.get("variable_order", LEGACY_ORDER)
        if lam_x is None or list(order) == [b for b, _ in L.blocks]:
            return lam_x
        if sorted(order) != sorted(b for b, _ in L.blocks) or lam_x.size != self.ocp.n_vars:
            return None
        sizes, start, src = dict(L.blocks), 0, {}
        for b in order:                            # where each part sat in the stored stage
            src[b] = np.arange(start, start + sizes[b])
            start += sizes[b]
        stage = np.concatenate([src[b] for b, _ in L.blocks])
        return lam_x.reshape(self.ocp.N, L.nz)[:, stage].ravel()

    def _miss(self, x, pvec, values) -> float:
        """Distance of the outcome (the goal's final signals, as Plan.final_object_position)
        from the requested target (the goal's target parameters), Euclidean over components."""
        sig = np.asarray(self.ocp.signal_fn(self.ocp.stages(x)[-1], pvec), float).ravel()
        names, goal = self.ocp.signal_names, self.task.goal
        final = sig[[names.index(n) for n in goal.final_signals]]
        return float(np.linalg.norm(final - np.array([values[n] for n in goal.target_params])))

    def _residuals(self, x, pvec, lbx, ubx) -> dict[str, float]:
        return S.residuals(self.ocp, x, pvec, lbx, ubx)

    def _usable(self, res: dict[str, float], pvec) -> bool:
        """Residuals within tolerance; the staged group only when its switch is on."""
        switch = self.task.staged_switch
        on = switch is None or pvec[self.task.params.index(switch)] > 0.5
        return S.residuals_ok(res, on, switch)

    def plan(self, seed: int = 0, warm: Plan | None = None, hessian: str | None = None,
             on_step: Callable[[dict], None] | None = None, library: Iterable[Plan] = (),
             check: Callable[[Plan], dict] | None = None, **param_overrides) -> Plan:
        """Solve; restart from fresh random guesses until success or the budget is spent.

        ``check(plan) -> {"passed": bool, ...numbers}``: the task's physics check
        (lab.plan_check), run on every converged attempt inside the window; an attempt that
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
        if "target" in param_overrides:
            target, names = param_overrides.pop("target"), self.task.goal.target_params
            target = np.atleast_1d(np.asarray(target, float))
            if target.shape != (len(names),):
                raise ValueError(f"target {target.tolist()}: expected {len(names)} values "
                                 f"for {names}")
            param_overrides.update(zip(names, target.tolist()))
        values = self.task.parameter_values(**param_overrides)
        pvec = self.task.params.vector(values)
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
            else _failure_word(result.return_status))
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

    # -- conversions ---------------------------------------------------------------------------
    def stages_from_plan(self, plan: Plan) -> np.ndarray:
        """A plan's stage arrays as the (N, nz) stage vectors of this NLP (warm starts); the
        force and extra arrays by the layout's names (zeros for any the plan lacks)."""
        L, nr = self.task.layout, self.task.nr
        if plan.N != self.ocp.N or plan.q.shape[1] != nr or plan.q_obj.shape[1] != L.nq - nr:
            raise ValueError(f"warm-start plan has {plan.N} stages × {plan.q.shape[1]} joints "
                             f"× {plan.q_obj.shape[1]} object coordinates, the problem "
                             f"{self.ocp.N} × {nr} × {L.nq - nr}")
        Z = np.zeros((plan.N, L.nz))
        Z[:, L.slice("tau")] = plan.tau
        Z[:, L.slice("q")] = np.hstack([plan.q, plan.q_obj])
        Z[:, L.slice("v")] = np.hstack([plan.v, plan.v_obj])
        for part, names in (("lam", L.force_names), ("extra", L.extra_names)):
            for j, name in enumerate(names):
                if name in plan.arrays:
                    Z[:, L.slice(part).start + j] = plan.arrays[name]
        return Z

    def to_plan(self, x: np.ndarray, pvec: np.ndarray, values: dict) -> Plan:
        task = self.task
        L, nr, goal = task.layout, task.nr, task.goal
        Z = self.ocp.stages(x)
        q, v = Z[:, L.slice("q")], Z[:, L.slice("v")]
        forces = np.hstack([Z[:, L.slice("lam")], Z[:, L.slice("extra")]])
        return Plan(
            t=np.arange(self.ocp.N) * values["h"], tau=Z[:, L.slice("tau")], q=q[:, :nr],
            v=v[:, :nr], q_obj=q[:, nr:], v_obj=v[:, nr:],
            arrays={name: forces[:, j].copy() for j, name in enumerate(L.array_names)},
            joint_names=tuple(task.joint_names),
            object_coordinates=tuple(task.object_coordinates),
            signals=self.ocp.signals(x, pvec), final_signals=goal.final_signals,
            force_name=task.force_name, gap_signals=tuple(task.gap_signals),
            task={**to_dict(self.task_cfg), "parameters": values},
            source={"protocol": self.source,
                    "robot": None if self.robot_cfg is None else to_dict(self.robot_cfg)},
            target=tuple(values[n] for n in goal.target_params),
            window=values[goal.window_param])


def _brief(verdict: dict) -> dict:
    """What an attempt's record keeps of a check: the verdict and its scalar numbers."""
    return {k: v for k, v in verdict.items()
            if k != "start" and (isinstance(v, (bool, int, float, str)) or v is None)}


def _failure_word(ipopt_status: str) -> str:
    s = ipopt_status.lower()
    if "infeasible" in s:
        return "infeasible"
    if "maximum" in s or "exceeded" in s:
        return "max_iterations"
    return "failed"

