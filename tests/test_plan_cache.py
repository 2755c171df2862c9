"""The solved-plan cache's one policy (lab.planning.plan_cache.solved), shared by `lab run` and
`lab mpc`: a hit never plans, a plan the caller's check refuses is planned again, and only
usable plans are kept — and only those whose physics check passed (issue 22)."""
from dataclasses import replace
from pathlib import Path

import pytest

from lab.planning import plan_cache
from planners import plan as plan_file

PLAN = Path(__file__).resolve().parent / "data" / "exp2_v1.plan.json"


@pytest.fixture
def planner():
    calls = []

    def new_plan():
        calls.append(1)
        plan = plan_file.load(PLAN)
        plan.check = {"passed": True, "kind": "test"}
        return plan
    return new_plan, calls


def test_a_miss_plans_and_caches_then_a_hit_does_not_plan(tmp_path, planner):
    new_plan, calls = planner
    plan, hit = plan_cache.solved("exp2", "k1", new_plan, cache_dir=tmp_path)
    assert not hit and len(calls) == 1 and plan.source["protocol_name"] == "exp2"
    assert plan_cache.path("exp2", "k1", tmp_path).is_file()
    again, hit = plan_cache.solved("exp2", "k1", new_plan, cache_dir=tmp_path)
    assert hit and len(calls) == 1
    assert again.impulse() == pytest.approx(plan.impulse(), rel=1e-15)
    _, hit = plan_cache.solved("exp2", "k1", new_plan, use_cache=False, cache_dir=tmp_path)
    assert not hit and len(calls) == 2


def test_a_cached_plan_the_check_refuses_is_planned_again(tmp_path, planner):
    new_plan, calls = planner
    plan_cache.solved("exp2", "k2", new_plan, cache_dir=tmp_path)

    def refuse(plan, source):
        raise plan_file.PlanError(source, "task", "not this protocol's")
    _, hit = plan_cache.solved("exp2", "k2", new_plan, check=refuse, cache_dir=tmp_path)
    assert not hit and len(calls) == 2


def test_an_unusable_plan_is_returned_but_not_kept(tmp_path):
    def failed():
        return replace(plan_file.load(PLAN), status="infeasible")
    plan, hit = plan_cache.solved("exp2", "k3", failed, cache_dir=tmp_path)
    assert not hit and not plan.usable
    assert not plan_cache.path("exp2", "k3", tmp_path).exists()


@pytest.mark.parametrize("check", [{"passed": False, "kind": "test"}, dict(plan_file.UNCHECKED)])
def test_a_plan_whose_check_did_not_pass_is_not_kept(tmp_path, check):
    """Not reproduced, or planned with --no-check: returned to the caller (whose gate decides)
    but never cached, so a later checked command never meets it."""
    def unchecked():
        return replace(plan_file.load(PLAN), check=check)
    plan, hit = plan_cache.solved("exp2", "k4", unchecked, cache_dir=tmp_path)
    assert not hit and not plan.reproduced
    assert not plan_cache.path("exp2", "k4", tmp_path).exists()
    # and one put there by hand is not read back
    plan_file.save(plan, plan_cache.path("exp2", "k4", tmp_path))
    assert plan_cache.load("exp2", "k4", tmp_path) is None
