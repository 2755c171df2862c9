"""A plan is solved only when it reproduces: the task's own physics check, run inside planning.

:func:`checker` gives the planner (``PlanningProblem.plan(check=...)``) the check of a
protocol's task: for a planar task its independent forward simulation (lab.sim.planar_sim), for an
arm task tracking in pybullet at the protocol's gains (lab.sim.sim.simulate, thesis §5.2) — the
same code, seed and settings that `lab sim` runs, so a plan that passed here passes there.
:func:`plan` is the one way every command plans (`lab plan`, `lab sim`, `lab mpc`, `lab run`,
`lab sweep`); :func:`require_reproduced` is the one gate every command that tracks a plan
passes it through.
"""
from __future__ import annotations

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

    def check(plan: Plan) -> dict:
        with stdout_to_stderr():                 # pybullet's C code may print to fd 1
            out = sim.simulate(plan, proto.robot, task_cfg, proto.controller, proto.sim,
                               seed=seed, source="the planner's check", robot_model=model)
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
