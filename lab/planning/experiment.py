"""A protocol's experiment planned and simulated: the plan of `lab sim` (with the task's physics
check inside planning, lab.planning.plan_check), the plan simulated (lab.sim.sim.simulate) and
thesis §6.2's restitution ablation (Figs 6.4/6.5): the same experiment planned with and without
Newton's restitution law (4.19), both simulated.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from lab.planning import plan_check
from lab.protocol.config import SimConfig
from lab.sim.sim import SimOutcome, simulate
from planners.plan import Plan


def plan_protocol(proto, *, seed: int = 0, restitution: bool | None = None,
                  on_step=None, check: bool = True) -> Plan:
    """Plan a protocol's experiment (``restitution`` overrides task.restitution), with the
    task's physics check inside planning (lab.planning.plan_check) unless ``check`` is False."""
    from planners.planning import PlanningProblem

    task = proto.task if restitution is None else replace(proto.task, restitution=restitution)
    problem = PlanningProblem(proto.robot, task, proto.solver, source=str(proto.path))
    plan = plan_check.plan(problem, proto, seed=seed, task_cfg=task, check=check,
                           robot_model=problem.robot, on_step=on_step)
    plan.source["protocol_name"] = proto.name
    return plan


def simulate_protocol(proto, plan: Plan | None = None, *, seed: int = 0,
                      restitution: bool | None = None, gui: bool = False,
                      source: str | None = None) -> tuple[Plan, SimOutcome]:
    """Plan (unless ``plan`` is given) and simulate a protocol's experiment."""
    if plan is None:
        plan = plan_protocol(proto, seed=seed, restitution=restitution)
        source = source or f"plan of {proto.path}"
    out = simulate(plan, proto.robot, proto.task, proto.controller, proto.sim, seed=seed,
                   gui=gui, source=source or "<plan>")
    return plan, out


@dataclass
class Ablation:
    """Thesis §6.2 (Figs 6.4/6.5): one experiment planned with and without restitution."""

    name: str
    with_restitution: tuple[Plan, SimOutcome | None]
    without_restitution: tuple[Plan, SimOutcome | None]

    def rows(self) -> list[tuple[str, Plan, SimOutcome | None]]:
        return [("with restitution", *self.with_restitution),
                ("without restitution", *self.without_restitution)]


def ablation(proto, *, seed: int = 0, plans: dict[bool, Plan] | None = None,
             sim: SimConfig | None = None) -> Ablation:
    """Plan ``proto`` with restitution on and off and simulate both (a plan that is not solved
    is reported with outcome None: it is never run).  The plan without restitution is planned
    without the physics check: simulating it is the experiment — the thesis's point is that it
    does not reproduce (§6.2) — and its plan says it was not checked."""
    proto = proto if sim is None else replace(proto, sim=sim)
    plans = dict(plans or {})
    result = {}
    for on in (True, False):
        plan = plans.get(on) or plan_protocol(proto, seed=seed, restitution=on, check=on)
        task = replace(proto.task, restitution=on)
        out = (simulate(plan, proto.robot, task, proto.controller, proto.sim, seed=seed,
                        source=f"{proto.name} plan, restitution {'on' if on else 'off'}")
               if plan.usable else None)
        result[on] = (plan, out)
    return Ablation(proto.name, result[True], result[False])
