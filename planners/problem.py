"""The planning problem, apart from how it is solved: the robot, the task and its
multiple-shooting transcription built from configuration; the residuals that decide whether a
solution is a usable plan; and the plan assembled from a solution vector.

:class:`Problem` imports nothing of the solve strategy (planners.strategy, planners.planning)
or of the back ends (planners.backends): planners.planning.PlanningProblem adds those.
"""
from __future__ import annotations

import time

import numpy as np

from planners.config import REPO, RobotConfig, SolverConfig  # noqa: F401  (re-exported)
from planners.ocp import MultipleShooting
from planners.plan import Plan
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


#: a plan is usable only if every residual is at most this (SI units of each constraint) and its
#: smallest gap at least −this
TOLERANCE = 1e-6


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


class Problem:
    """Robot + task + transcription, built once.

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
        self.build_time_s = time.perf_counter() - t0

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
        return residuals(self.ocp, x, pvec, lbx, ubx)

    def _usable(self, res: dict[str, float], pvec) -> bool:
        """Residuals within tolerance; the staged group only when its switch is on."""
        switch = self.task.staged_switch
        on = switch is None or pvec[self.task.params.index(switch)] > 0.5
        return residuals_ok(res, on, switch)

    def parameters(self, **param_overrides) -> tuple[dict, np.ndarray]:
        """(values by name, parameter vector) of the task's run-time parameters:
        ``param_overrides`` by name (``task.params.names``) or ``target=(...)`` (one value per
        ``task.goal.target_params``)."""
        if "target" in param_overrides:
            target, names = param_overrides.pop("target"), self.task.goal.target_params
            target = np.atleast_1d(np.asarray(target, float))
            if target.shape != (len(names),):
                raise ValueError(f"target {target.tolist()}: expected {len(names)} values "
                                 f"for {names}")
            param_overrides.update(zip(names, target.tolist()))
        values = self.task.parameter_values(**param_overrides)
        return values, self.task.params.vector(values)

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


def failure_word(ipopt_status: str) -> str:
    """A plan's status for a solve that did not converge."""
    s = ipopt_status.lower()
    if "infeasible" in s:
        return "infeasible"
    if "maximum" in s or "exceeded" in s:
        return "max_iterations"
    return "failed"
