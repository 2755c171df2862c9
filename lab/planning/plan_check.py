"""A plan is solved only when it reproduces: the task's own physics check, run inside planning.

:func:`checker` gives the planner (``PlanningProblem.plan(check=...)``) the check of a
protocol's task: for a planar task its independent forward simulation (lab.sim.planar_sim), for an
arm task tracking in pybullet at the protocol's gains (lab.sim.sim.simulate, thesis §5.2) — the
same code, seed and settings that `lab sim` runs, so a plan that passed here passes there.
:func:`plan` is the one way every command plans (`lab plan`, `lab sim`, `lab mpc`, `lab run`,
`lab sweep`); :func:`accept` is the one gate every plan a command did not solve itself passes
before it is tracked, swept or warm-started from (`lab sim --plan`, `lab mpc --plan`,
`lab sweep --plan`, `lab plan --warm`, a plan from the plan cache, a sweep grid's warm start):
verified, not believed (issue 24); :func:`require_reproduced` is its last step for a plan to
track.
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Callable

from planners.plan import Plan, PlanError

#: what a check's record keeps of the outcome's summary (planar and pybullet outcomes)
_NUMBERS = ("error_m", "final_error", "max_deviation", "tolerance", "within_target",
            "matches_plan", "at_rest", "upright", "impulse_ratio", "max_tracking_error_rad",
            "final_object_pose", "final_object_position", "planned_final_object_position",
            "other_link_contacts")


#: start-noise draws of a planar task's forward simulation a plan must reproduce in
NOISE_DRAWS = 3


class PlanNotReproduced(PlanError):
    """A plan whose physics check failed (or was skipped) given to a command that tracks it:
    exit 1 (the plan is well-formed, it is not a plan to run), not 2."""


def checker(proto, task_cfg=None, robot_model=None, seed: int = 0) -> Callable[[Plan], dict]:
    """The check of ``proto``'s task (``task_cfg``: the task as planned, e.g. calibrated)."""
    from lab.sim.objects import lab_task, resolve

    task_cfg = task_cfg if task_cfg is not None else proto.task
    entry = lab_task(task_cfg.type, str(proto.path))
    if entry.forward_sim is not None:
        forward = resolve(entry.forward_sim)

        def check(plan: Plan) -> dict:
            # the forward sim starts from a noisy state: the plan must reproduce from each of
            # NOISE_DRAWS draws (seed, seed + 1, ...); the record is the worst draw's
            outs = [forward(plan, task_cfg, seed=seed + i) for i in range(NOISE_DRAWS)]
            worst = max(range(NOISE_DRAWS), key=lambda i: (not outs[i].ok,
                                                           float(max(outs[i].max_deviation))))
            return {**_record("forward_sim", all(o.ok for o in outs), outs[worst].summary(),
                              seed + worst), "draws": NOISE_DRAWS}
        return check

    from lab.sim import sim
    from lab.system.stdio import stdout_to_stderr
    from planners.problem import build_robot
    model = robot_model if robot_model is not None else build_robot(proto.robot,
                                                                    str(proto.path))

    from lab.sim.reality import of_model
    model_world = of_model(task_cfg)             # μ_k and the drive model the plan assumes

    def check(plan: Plan) -> dict:
        with stdout_to_stderr():                 # pybullet's C code may print to fd 1
            out = sim.simulate(plan, proto.robot, task_cfg, proto.controller, proto.sim,
                               seed=seed, source="the planner's check", robot_model=model,
                               reality=model_world)
        return _record("pybullet", bool(out.success), out.summary(), seed)
    return check


def _record(kind: str, passed: bool, summary: dict, seed: int) -> dict:
    return {"passed": passed, "kind": kind, "seed": seed,
            **{k: summary[k] for k in _NUMBERS if k in summary}}


def plan(problem, proto, *, seed: int = 0, task_cfg=None, check: bool = True,
         robot_model=None, **kwargs) -> Plan:
    """``problem.plan(seed=seed, **kwargs)`` with the protocol's check (``check=False``: the
    plan says it was not checked)."""
    fn = checker(proto, task_cfg, robot_model, seed) if check else None
    return problem.plan(seed=seed, check=fn, **kwargs)


def describe(plan: Plan) -> str:
    """One line on a plan's check, for messages."""
    c = plan.check
    if c.get("passed") is None:
        return f"its check was skipped ({c.get('why', 'not checked')})"
    numbers = ", ".join(f"{k} {_short(c[k])}" for k in ("error_m", "final_error",
                                                         "max_deviation", "impulse_ratio")
                        if k in c)
    return (f"its {c.get('kind', 'physics')} check {'passed' if c['passed'] else 'FAILED'}"
            + (f" ({numbers})" if numbers else ""))


def _short(x) -> str:
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_short(v) for v in x) + "]"
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def require_reproduced(plan: Plan, source: str, no_check: bool = False) -> None:
    """Refuse (PlanNotReproduced, exit 1) a plan whose physics check did not pass, unless the
    operator said ``--no-check``."""
    if no_check or plan.reproduced:
        return
    raise PlanNotReproduced(source, "check", f"the plan is not tracked: {describe(plan)}; "
                            "re-plan it with `lab plan`, or pass --no-check to track it anyway")


# ------------------------------------------------------------------------------ the gate
#: parameters a warm start may have been solved with at other values than the problem's
#: (planners.verify's ``allow``; names the task does not have are ignored).  `lab plan --warm`:
#: none — it re-solves the protocol as written from an earlier plan of that protocol, so the
#: plan's target, window, block, horizon, stages and robot are the protocol's (issue 24)
WARM_PLAN = ()
#: a sweep grid point's warm start, its neighbour's plan (lab.sweep.sweep_tasks.obtain_plan):
#: the task fields a grid steps (lab.sweep.sweep_spec.TASK_FIELDS: the displacement is the
#: target; μ_s, the mass and the block's size are NLP parameters)
GRID_WARM = ("target", "mu_s", "mass", "length", "width", "height")


def accept(plan: Plan | str | Path, proto, *, task_cfg=None, problem=None, model=None,
           source: str | None = None, warm: bool = False, allow: Iterable[str] = (),
           no_check: bool = False) -> Plan:
    """The plan (a file: read size-limited, a key given twice refused) if ``proto`` may use it:

    1. its stages are the protocol's and it converged (a warm start too: a plan that did not
       is not one to start from);
    2. it fits the robot (lab.sim.sim.check_plan: task type, joints, start, horizon, limits,
       the object's start; a task without a robot section: its task type);
    3. it is a solution of the protocol's problem (planners.verify: task, parameters, the
       time grid, residuals recomputed from its arrays, the file's residuals, signals and
       claims its own) — ``task_cfg`` is the task as planned (default the protocol's; `lab run`
       and `lab sweep`: the calibrated task); ``problem``: the command's Problem or
       PlanningProblem of that task if it has one (else a Problem is built: no solver, ~50 ms);
    4. to be tracked (``warm`` False): its physics check passed (:func:`require_reproduced`,
       exit 1, unless ``no_check``).  A warm start (``warm``) need not have one: the new plan
       gets its own; ``allow``: the parameters it may have been solved with at other values
       (:data:`WARM_PLAN`, :data:`GRID_WARM`).

    A mismatch or a failed residual is a PlanError naming the field (exit 2)."""
    from lab.sim.sim import check_plan, check_task_type
    from planners import plan as plan_file
    from planners.verify import verify

    if not isinstance(plan, Plan):
        source = source or str(plan)
        plan = plan_file.load(plan)
    src = source or "<plan>"
    if task_cfg is None:
        task_cfg = problem.task_cfg if problem is not None else proto.task
    if plan.N != task_cfg.stages:
        raise PlanError(src, "arrays.t", f"plan has {plan.N} stages, the protocol's "
                        f"task.stages is {task_cfg.stages}")
    if not plan.converged:
        raise PlanError(src, "status", f"plan is {plan.status!r}, not 'solved': it must not be "
                        + ("a warm start" if warm else "run"))
    problem = problem if problem is not None else _problem(proto, task_cfg)
    if proto.robot is None:                # a task with its own model
        check_task_type(plan, task_cfg, src, required=True)
    else:
        check_plan(plan, proto.robot, task_cfg, src, model if model is not None
                   else problem.robot)
    names = set(problem.task.params.names) | {"target"}
    verify(problem, plan, src, allow=[n for n in allow if n in names])
    if not warm:
        require_reproduced(plan, src, no_check)
    return plan


def gate(proto, task_cfg=None, *, problem=None, model=None) -> Callable[[Plan, str], Plan]:
    """:func:`accept` of a plan to track, bound to ``proto`` and the task as planned: the plan
    cache's ``check(plan, source)``.  The Problem is built on the first plan it meets (a cache
    miss builds none)."""
    built = [problem]

    def check(plan: Plan, source: str) -> Plan:
        if built[0] is None:
            built[0] = _problem(proto, task_cfg if task_cfg is not None else proto.task)
        return accept(plan, proto, task_cfg=task_cfg, problem=built[0], model=model,
                      source=source)
    return check


def _problem(proto, task_cfg):
    """The protocol's problem of ``task_cfg``: robot, task and transcription, no solver."""
    from planners.problem import Problem
    return Problem(proto.robot, task_cfg, proto.solver, source=str(proto.path))
