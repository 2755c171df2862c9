"""The solved-plan cache's one policy (lab.planning.plan_cache.solved), shared by `lab run` and
`lab mpc`: a hit never plans, a plan the caller's check refuses is planned again, and only
usable plans are kept — and only those whose physics check passed (issue 22); a cached plan is
verified before it is reused (issue 24: lab.planning.plan_check.gate), one edited in the cache
is planned again."""
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lab.planning import plan_cache, plan_check
from lab.protocol.protocol import load as load_protocol
from planners import plan as plan_file

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "tests" / "data" / "exp2_v1.plan.json"


@pytest.fixture(scope="module")
def check():
    """The gate of exp2's plans (exp2_v1.plan.json is a solution of its problem)."""
    return plan_check.gate(load_protocol(ROOT / "protocols" / "exp2.yaml"))


@pytest.fixture
def planner():
    calls = []

    def new_plan():
        calls.append(1)
        plan = plan_file.load(PLAN)
        plan.check = {"passed": True, "kind": "test"}
        return plan
    return new_plan, calls


def test_a_miss_plans_and_caches_then_a_hit_does_not_plan(tmp_path, planner, check):
    new_plan, calls = planner
    plan, hit = plan_cache.solved("exp2", "k1", new_plan, check=check, cache_dir=tmp_path)
    assert not hit and len(calls) == 1 and plan.source["protocol_name"] == "exp2"
    assert plan_cache.path("exp2", "k1", tmp_path).is_file()
    again, hit = plan_cache.solved("exp2", "k1", new_plan, check=check, cache_dir=tmp_path)
    assert hit and len(calls) == 1                   # verified against exp2, and reused
    assert again.impulse() == pytest.approx(plan.impulse(), rel=1e-15)
    _, hit = plan_cache.solved("exp2", "k1", new_plan, check=check, use_cache=False,
                               cache_dir=tmp_path)
    assert not hit and len(calls) == 2


def _flip_torques(doc):
    doc["arrays"]["tau"] = (-np.array(doc["arrays"]["tau"])).tolist()


def _target(doc):
    doc["target"][1] += 0.1


def _stored_residual(doc):
    doc["residuals"]["dynamics"] = 1e3


@pytest.mark.parametrize("edit", [_flip_torques, _target, _stored_residual])
def test_a_cached_plan_edited_in_the_cache_is_planned_again(tmp_path, planner, check, edit):
    """The cache holds data someone may have edited: its plan is verified (residuals recomputed
    from its arrays), and one that fails is planned again — and replaced — not used."""
    new_plan, calls = planner
    plan_cache.solved("exp2", "k5", new_plan, check=check, cache_dir=tmp_path)
    path = plan_cache.path("exp2", "k5", tmp_path)
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    assert plan_cache.load("exp2", "k5", tmp_path, check=check) is None
    _, hit = plan_cache.solved("exp2", "k5", new_plan, check=check, cache_dir=tmp_path)
    assert not hit and len(calls) == 2
    assert plan_cache.load("exp2", "k5", tmp_path, check=check) is not None   # replaced


def test_a_cached_plan_the_check_refuses_is_planned_again(tmp_path, planner, check):
    new_plan, calls = planner
    plan_cache.solved("exp2", "k2", new_plan, check=check, cache_dir=tmp_path)

    def refuse(plan, source):
        raise plan_file.PlanError(source, "task", "not this protocol's")
    _, hit = plan_cache.solved("exp2", "k2", new_plan, check=refuse, cache_dir=tmp_path)
    assert not hit and len(calls) == 2


def test_an_unusable_plan_is_returned_but_not_kept(tmp_path, check):
    def failed():
        return replace(plan_file.load(PLAN), status="infeasible")
    plan, hit = plan_cache.solved("exp2", "k3", failed, check=check, cache_dir=tmp_path)
    assert not hit and not plan.usable
    assert not plan_cache.path("exp2", "k3", tmp_path).exists()


@pytest.mark.parametrize("record", [{"passed": False, "kind": "test"},
                                    dict(plan_file.UNCHECKED)])
def test_a_plan_whose_check_did_not_pass_is_not_kept(tmp_path, check, record):
    """Not reproduced, or planned with --no-check: returned to the caller (whose gate decides)
    but never cached, so a later checked command never meets it."""
    def unchecked():
        return replace(plan_file.load(PLAN), check=record)
    plan, hit = plan_cache.solved("exp2", "k4", unchecked, check=check, cache_dir=tmp_path)
    assert not hit and not plan.reproduced
    assert not plan_cache.path("exp2", "k4", tmp_path).exists()
    # and one put there by hand is not read back
    plan_file.save(plan, plan_cache.path("exp2", "k4", tmp_path))
    assert plan_cache.load("exp2", "k4", tmp_path, check=check) is None
