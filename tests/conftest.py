"""Shared fixtures: protocols, and plans solved once per test session (planning costs seconds)."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def solved_plans():
    """exp1–3 planned with their protocols (seed 0), keyed by protocol name."""
    from lab import protocol as P
    from planners.problem import PlanningProblem

    plans = {}
    for name in ("exp1", "exp2", "exp3"):
        proto = P.load(REPO / "protocols" / f"{name}.yaml")
        problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
        plans[name] = (proto, problem, problem.plan(seed=0))
    return plans
