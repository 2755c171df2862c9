"""Shared fixtures: protocols, and plans solved once per test session (planning costs seconds)."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


class ProtocolPlans:
    """Protocols, their planning problems and their plans, each built or solved once per test
    session: a problem costs seconds to build (a compile on a fresh machine), a plan seconds to
    solve, and several modules need the same ones.  Tests must not change what they get."""

    def __init__(self):
        self._problems: dict[str, tuple] = {}
        self._plans: dict[tuple[str, int], object] = {}

    def problem(self, name: str):
        """(protocol, PlanningProblem) of protocols/<name>.yaml."""
        if name not in self._problems:
            from lab.protocol import protocol as P
            from planners.planning import PlanningProblem

            proto = P.load(REPO / "protocols" / f"{name}.yaml")
            self._problems[name] = (proto, PlanningProblem(proto.robot, proto.task, proto.solver,
                                                           source=str(proto.path)))
        return self._problems[name]

    def plan(self, name: str, seed: int = 0):
        """(protocol, problem, plan) with the plan solved as `lab plan --seed` would: with
        the task's physics check inside planning (lab.planning.plan_check)."""
        from lab.planning import plan_check
        proto, problem = self.problem(name)
        if (name, seed) not in self._plans:
            plan = plan_check.plan(problem, proto, seed=seed, robot_model=problem.robot)
            plan.source["protocol_name"] = proto.name
            self._plans[name, seed] = plan
        return proto, problem, self._plans[name, seed]


@pytest.fixture(scope="session")
def protocol_plans() -> ProtocolPlans:
    return ProtocolPlans()


@pytest.fixture(scope="session")
def solved_plans(protocol_plans):
    """exp1–3 planned with their protocols (seed 0), keyed by protocol name."""
    return {name: protocol_plans.plan(name) for name in ("exp1", "exp2", "exp3")}
