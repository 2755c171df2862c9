"""One compiled stage library per structure: block, target, weights and horizon are parameters."""
import dataclasses as D

import numpy as np
import pytest

from planners import compiled as C

pytestmark = pytest.mark.slow


def test_new_block_target_and_weights_reuse_the_compiled_library(solved_plans):
    """exp2 with another block (size, mass, μ_s, start, yaw), target, window, weights, horizon,
    tool radius and minimum tool height: same .so, no compile, and the plan is solved."""
    from planners.planning import PlanningProblem

    proto, problem, _ = solved_plans["exp2"]
    t = proto.task
    task = D.replace(
        t, block=D.replace(t.block, size=(0.16, 0.20, 0.18), mass=0.9, mu_s=0.15,
                           start=(0.02, -0.66), yaw=0.05),
        displacement=0.5, window=0.08, terminal_weight=500.0, horizon=1.4,
        min_tool_height=0.04, torque_weights=(1.0, 2.0, 1.0, 1.0, 1.0))
    robot = D.replace(proto.robot, tool_radius=0.02)
    compiled_before = list(C.COMPILED)
    other = PlanningProblem(robot, task, proto.solver)
    assert other.planner.library == problem.planner.library is not None
    assert other.planner.cached_structure
    assert C.COMPILED == compiled_before                    # no compiler ran (build time:
                                                            # bench/bench_planner.py --methods)

    # the new values reach the NLP as parameters, not as the first problem's constants
    values = other.task.parameter_values()
    assert (values["length"], values["width"], values["height"]) == (0.16, 0.20, 0.18)
    assert values["h"] == pytest.approx(1.4 / (t.stages - 1))
    assert values["tool_radius"] == 0.02

    plan = other.plan(seed=0)
    assert plan.status == "solved", plan.solver["attempts"]
    assert plan.within_target
    r = plan.residuals
    assert max(r["dynamics"], r["complementarity"], r["restitution"], r["friction"]) <= 1e-6
    assert r["min_gap"] >= -1e-6
    np.testing.assert_allclose(plan.t[-1], 1.4, rtol=1e-12)
    # the shorter block lands with its own length: centre = face + L/2 along the push
    face = plan.q_obj[-1, :2]
    n = np.array([np.sin(0.05), -np.cos(0.05)])
    np.testing.assert_allclose(plan.final_object_position, face + 0.08 * n, atol=1e-9)
    assert np.all(plan.signals["tool_z"] >= 0.04 - 1e-6)
