"""A plan verified, not believed (issue 24): is this plan file a solution of this problem?

A plan file is data a person or another program may have edited.  :func:`verify` takes the
problem the plan is to be used with (a planners.problem.Problem: robot, task, transcription)
and checks the plan against it without trusting anything the file says about itself:

* the same task: its type, joints, object coordinates, force array, outcome and gap signals,
  the task's force and extra arrays (none missing, none unknown), stages N, horizon T and
  sub-steps;
* the same protocol: every NLP run-time parameter the plan was solved with
  (``task.parameters``: target, window, object, h, μ, weights, ...) equal to the problem's,
  except those the caller allows to differ (``allow``: a warm start at another target); the
  plan's own ``target`` and ``window`` fields equal to its parameters;
  a parameter the plan lacks takes the value the task says its absence meant
  (``task.implied_parameters(given)``, if the task has it: μ_k = μ_s, the ideal drive);
* the protocol's time grid: t_k = k·h, h = T/(N − 1), times the plan's time scale k ≥ 1
  (planners.plan.time_scaled; undone before the residuals);
* its residuals, recomputed from its arrays with the problem's transcription functions, at the
  plan's own parameters and the problem's variable bounds (initial state, limits, λ ≥ 0):
  usable by the problem's own rule (``problem._usable``); the residuals and signals the file
  stores must be those its arrays give, and a plan that says it converged must land in its
  window and keep the task's links clear.

Every refusal is a PlanError naming the file and the field.  Nothing here builds a solver or
compiles code: the transcription's CasADi functions are evaluated at the plan (a few ms).
"""
from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from planners.plan import Plan, PlanError, time_scaled, within_target

from planners.problem import TOLERANCE

#: stage times are the protocol's grid within this, relative to the (scaled) horizon
GRID_TOL = 1e-9
#: a plan's parameters equal the problem's within this, relative (JSON round-trips a float
#: exactly; the margin only absorbs arithmetic done differently to the same end, e.g. T/(N−1))
PARAM_TOL = 1e-12
#: the largest time scale the lab applies (lab.procedure: the ladder's k ∈ [1, 100])
MAX_TIME_SCALE = 100.0


def verify(problem, plan: Plan, source: str = "<plan>", allow: Iterable[str] = ()
           ) -> dict[str, float]:
    """The plan's residuals recomputed from its arrays, if it is a usable solution of
    ``problem``; PlanError naming the field otherwise.

    ``allow``: parameter names (``problem.task.params.names``) that may differ from the
    problem's; ``"target"`` stands for the goal's target parameters.  The residuals are then
    measured at the plan's own values.
    """
    task, ocp = problem.task, problem.ocp
    allowed = _allowed(task, allow)
    _same_task(problem, plan, source)
    values = _same_parameters(problem, plan, source, allowed)
    _same_grid(ocp, plan, source)
    flat = _unscaled(problem, plan, source)

    pvec = task.params.vector(values)
    x = problem.stages_from_plan(flat).ravel()
    lbx, ubx = (np.asarray(a, float).ravel() for a in task.variable_bounds(ocp.N))
    res = {k: float(v) for k, v in problem._residuals(x, pvec, lbx, ubx).items()}
    if not problem._usable(res, pvec):
        raise _residual_error(problem, res, pvec, plan, source)
    _stored_residuals_agree(plan, res, source)
    signals = _stored_signals_agree(ocp, flat, x, pvec, source)
    _claims_hold(task, ocp, plan, x, signals, source)
    return res


# ------------------------------------------------------------------------------ the task
def _allowed(task, allow: Iterable[str]) -> set[str]:
    if isinstance(allow, str):
        allow = (allow,)
    names = set()
    for name in allow:
        names |= set(task.goal.target_params) if name == "target" else {name}
    unknown = sorted(names - set(task.params.names))
    if unknown:
        raise ValueError(f"allow names {unknown}, not parameters of the task "
                         f"{list(task.params.names)}")
    return names


def _task_type(problem) -> str:
    return problem.task_cfg.type


def _same_task(problem, plan: Plan, src: str) -> None:
    task, ocp, L = problem.task, problem.ocp, problem.task.layout
    kind = plan.task.get("type")
    if kind != _task_type(problem):
        raise PlanError(src, "task.type", f"plan is for task {str(kind)[:80]!r}, the problem's "
                        f"is {_task_type(problem)!r}")
    for field, mine, theirs in (
            ("joint_names", plan.joint_names, task.joint_names),
            ("object_coordinates", plan.object_coordinates, task.object_coordinates),
            ("final_signals", plan.final_signals, task.goal.final_signals),
            ("gap_signals", plan.gap_signals, task.gap_signals),
            ("force_name", (plan.force_name,), (task.force_name,))):
        if tuple(mine) != tuple(theirs):
            raise PlanError(src, field, f"plan has {_short(list(mine))}, the problem's task "
                            f"{list(theirs)}")
    wanted = tuple(L.force_names) + tuple(L.extra_names)
    for name in wanted:
        if name not in plan.arrays:
            raise PlanError(src, f"arrays.{name}", "missing: the task's force and extra arrays "
                            f"are {list(wanted)}")
    for name in plan.arrays:
        if name not in wanted:
            raise PlanError(src, f"arrays.{name[:80]}", "not an array of the task; its force "
                            f"and extra arrays are {list(wanted)}")
    if plan.tau.shape[1] != L.nu:
        raise PlanError(src, "arrays.tau", f"{plan.tau.shape[1]} columns, the task has {L.nu} "
                        "inputs")
    for field, mine, theirs in (("task.stages", plan.task.get("stages"), ocp.N),
                                ("task.horizon", plan.task.get("horizon"), ocp.T),
                                ("task.substeps", plan.task.get("substeps"), ocp.substeps)):
        if not _equal(mine, theirs):
            raise PlanError(src, field, f"plan has {_short(mine)}, the problem's is {theirs:g}")
    if plan.N != ocp.N:
        raise PlanError(src, "arrays.t", f"{plan.N} stages, the problem has N = {ocp.N}")


# ------------------------------------------------------------------------------ the protocol
def _problem_values(problem) -> dict:
    """The problem's run-time parameter values (planners.problem.Problem.parameters)."""
    return dict(problem.parameters()[0])


def _same_parameters(problem, plan: Plan, src: str, allowed: set[str]) -> dict[str, float]:
    """The plan's parameter values (as solved), after checking them against the problem's."""
    task, goal = problem.task, problem.task.goal
    given = plan.task.get("parameters")
    if not isinstance(given, dict):
        raise PlanError(src, "task.parameters", "missing: the NLP parameters the plan was "
                        "solved with are needed to verify it")
    implied = getattr(task, "implied_parameters", None)
    if implied is not None:     # a plan from before a parameter existed: what its absence meant
        given = {**implied(given), **given}
    expected = _problem_values(problem)
    names = list(task.params.names) + [n for n in expected if n not in task.params.names]
    for name in given:
        if name not in names:
            raise PlanError(src, f"task.parameters.{str(name)[:80]}", "not a parameter of the "
                            f"problem's task {_short(names)}")
    values = {}
    for name in names:
        field = f"task.parameters.{name}"
        x = given.get(name)
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise PlanError(src, field, "missing" if name not in given
                            else f"expected a finite number, got {_short(x)}")
        values[name] = float(x)
        if name not in allowed and not _equal(x, expected[name]):
            raise PlanError(src, field, f"plan was solved with {x!r}, the problem has "
                            f"{float(expected[name])!r} (a caller may allow it to differ, e.g. "
                            "a warm start at another target)")
    target = tuple(values[n] for n in goal.target_params)
    if len(plan.target) != len(target) or not all(map(_equal, plan.target, target)):
        raise PlanError(src, "target", f"{_short([float(x) for x in plan.target])}, the plan's "
                        f"parameters {dict(zip(goal.target_params, target))} say {list(target)}")
    if not _equal(plan.window, values[goal.window_param]):
        raise PlanError(src, "window", f"{plan.window!r}, the plan's parameter "
                        f"{goal.window_param} says {values[goal.window_param]!r}")
    return values


def _same_grid(ocp, plan: Plan, src: str) -> None:
    k = plan.time_scale
    if not 1.0 <= k <= MAX_TIME_SCALE:
        raise PlanError(src, "time_scale", f"{k:g}; allowed: 1 to {MAX_TIME_SCALE:g} (a plan is "
                        "only ever slowed down, planners.plan.time_scaled)")
    grid = np.arange(ocp.N) * ocp.h * k
    off = np.abs(plan.t - grid)
    worst = int(np.argmax(off))
    if off[worst] > GRID_TOL * ocp.T * k:
        raise PlanError(src, "arrays.t", f"stage {worst} at {plan.t[worst]:.9g} s, the "
                        f"protocol's grid puts it at {grid[worst]:.9g} s (t_k = k·h, h = T/(N−1)"
                        f" = {ocp.h:g} s{f', × time scale {k:g}' if k != 1 else ''})")


def _unscaled(problem, plan: Plan, src: str) -> Plan:
    """The plan as solved: a time-scaled plan (k > 1) scaled back by 1/k."""
    if plan.time_scale == 1.0:
        return plan
    robot = getattr(problem, "robot", None)
    if robot is None:
        raise PlanError(src, "time_scale", f"{plan.time_scale:g}: a time-scaled plan needs the "
                        "robot's gravity to be undone, and this task has no robot model")
    return time_scaled(plan, 1.0 / plan.time_scale, robot.gravity)


# ------------------------------------------------------------------------------ the residuals
def _failing(problem, res: dict[str, float], pvec) -> dict[str, float]:
    """The residual groups that fail the problem's rule, each on its own."""
    return {n: v for n, v in res.items() if not problem._usable({n: v}, pvec)}


def _residual_error(problem, res, pvec, plan: Plan, src: str) -> PlanError:
    bad = _failing(problem, res, pvec) or res

    def excess(item):
        name, v = item
        if not math.isfinite(v):
            return math.inf
        return -v / TOLERANCE if name == "min_gap" else v / TOLERANCE

    order = sorted(bad.items(), key=excess, reverse=True)
    name, v = order[0]
    rule = f"< -{TOLERANCE:g}" if name == "min_gap" else f"> {TOLERANCE:g}"
    also = ", ".join(f"{n} {x:.2g}" for n, x in order[1:6])
    stored = plan.residuals.get(name)
    said = f"; the file says {stored:.2g}" if isinstance(stored, (int, float)) else ""
    return PlanError(src, f"residuals.{name}", f"recomputed {v:.2g} {rule} from the plan's "
                     f"arrays{said}{f' (also failing: {also})' if also else ''}: not a solution "
                     "of the problem")


def _agree(stored, recomputed) -> bool:
    return (isinstance(stored, (int, float)) and not isinstance(stored, bool)
            and abs(stored - recomputed) <= TOLERANCE * max(1.0, abs(recomputed)))


def _stored_residuals_agree(plan: Plan, res: dict[str, float], src: str) -> None:
    for name, value in res.items():
        stored = plan.residuals.get(name)
        if not _agree(stored, value):
            said = "the file says nothing" if name not in plan.residuals else \
                f"the file says {_short(stored)}"
            raise PlanError(src, f"residuals.{name}", f"{said}, the plan's arrays give "
                            f"{value:.3g}: the file's residuals are not its own")
    for name in plan.residuals:
        if name not in res:
            raise PlanError(src, f"residuals.{str(name)[:80]}", "not a residual group of the "
                            f"problem {list(res)}")


def _stored_signals_agree(ocp, flat: Plan, x, pvec, src: str) -> dict[str, np.ndarray]:
    signals = ocp.signals(x, pvec)
    for name in flat.signals:
        if name not in signals:
            raise PlanError(src, f"signals.{str(name)[:80]}", "not a signal of the task "
                            f"{list(signals)}")
    for name, value in signals.items():
        stored = flat.signals.get(name)
        if stored is None:
            raise PlanError(src, f"signals.{name}", "missing")
        off = np.abs(stored - value) > TOLERANCE * np.maximum(1.0, np.abs(value))
        if np.any(off):
            k = int(np.argmax(off))
            raise PlanError(src, f"signals.{name}", f"stage {k}: the file says {stored[k]:.6g}, "
                            f"the plan's arrays give {value[k]:.6g}")
    return signals


def _claims_hold(task, ocp, plan: Plan, x, signals, src: str) -> None:
    """A plan that says it converged lands in its window and keeps the links clear (what the
    planner requires of a solved plan, planners.planning)."""
    if not plan.converged:
        return
    final = [float(signals[n][-1]) for n in task.goal.final_signals]
    if not within_target(final, plan.target, plan.window):
        raise PlanError(src, "status", f"{plan.status!r}, but the plan's arrays end at {final}, "
                        f"outside target {list(plan.target)} ± {plan.window:g}")
    close = task.links_too_close(ocp.stages(x))
    if close:
        raise PlanError(src, "status", f"{plan.status!r}, but links come closer to the object "
                        f"than their margin: {_short(close)}")


def _equal(a, b) -> bool:
    return (isinstance(a, (int, float)) and not isinstance(a, bool)
            and isinstance(b, (int, float)) and math.isfinite(a)
            and abs(a - b) <= PARAM_TOL * max(1.0, abs(b)))


def _short(x, n: int = 120) -> str:
    text = repr(x)
    return text if len(text) <= n else text[:n - 1] + "…"
