"""Warm starts from stored plans: the nearest solved plan of a library, and older plan files."""
import dataclasses as D

import numpy as np
import pytest

from planners.library import distance, nearest

pytestmark = pytest.mark.slow


def test_nearest_plan_of_the_same_structure_is_the_warm_start(solved_plans):
    proto, problem, plan2 = solved_plans["exp2"]
    library = [solved_plans[n][2] for n in ("exp1", "exp2", "exp3")]
    target = np.asarray(plan2.target) + np.array([0.0, -0.02])
    values = problem.task.parameter_values(target_x=target[0], target_y=target[1])
    assert nearest(library, values, problem.ocp.N, problem.robot.joint_names) is plan2
    assert nearest(library, values, problem.ocp.N + 1, problem.robot.joint_names) is None
    assert distance({"a": 1.0}, values) == np.inf          # another NLP's parameters
    again = problem.plan(library=library, target=tuple(target))
    assert again.status == "solved"
    assert again.solver["warm_start"] and again.solver["attempts"][0]["strategy"] == "warm"
    assert again.solver["iterations"] < plan2.solver["iterations"] / 3
    assert np.linalg.norm(again.final_object_position - target) <= 0.02


def test_multipliers_of_a_plan_in_the_old_stage_order_are_reordered(solved_plans):
    """Plans written before the stage vector became [q, q̇, τ, λ, F_f] stored λ_x in the order
    [τ, q, q̇, λ, F_f] and no "variable_order": they are permuted, not misread."""
    _, problem, plan = solved_plans["exp2"]
    L, N = problem.task.layout, problem.ocp.N
    Z = plan.warm_start["lam_x"].reshape(N, L.nz)
    legacy = np.hstack([Z[:, L.slice(b)] for b in ("tau", "q", "v", "lam", "extra")]).ravel()
    old = D.replace(plan, warm_start={**plan.warm_start, "lam_x": legacy},
                    solver={k: v for k, v in plan.solver.items() if k != "variable_order"})
    np.testing.assert_array_equal(problem._stored_lam_x(old), plan.warm_start["lam_x"])
    np.testing.assert_array_equal(problem._stored_lam_x(plan), plan.warm_start["lam_x"])
