"""The contact-implicit planner on the thesis's three experiments (§6.2), and its failures."""
import dataclasses

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", ["exp1", "exp2", "exp3"])
def test_experiment_plan_is_solved_and_physical(solved_plans, name):
    proto, problem, plan = solved_plans[name]
    r = plan.residuals
    assert plan.status == "solved", plan.solver["attempts"]
    assert r["complementarity"] <= 1e-6          # max |φλ|
    assert r["dynamics"] <= 1e-6
    assert r["restitution"] <= 1e-6              # restitution law holds at the end of the solve
    assert r["friction"] <= 1e-6
    assert plan.phi.min() >= -1e-6
    assert plan.lam.min() >= -1e-6
    # the block centre ends inside the window and within 2 cm of the request
    final = plan.final_object_position
    assert np.all(np.abs(final - np.asarray(plan.target)) <= proto.task.window)
    start = np.asarray(proto.task.block.start)
    travelled = np.linalg.norm(final - start)
    assert abs(travelled - proto.task.displacement) <= 0.02
    # it is a push: contact happens and the block is at rest at the end
    assert plan.contact_stages
    assert np.allclose(plan.v_obj[-1], 0.0, atol=1e-9)
    assert np.allclose(plan.v[-1], 0.0, atol=1e-9)


def test_plans_obey_limits_and_friction_law(solved_plans):
    proto, problem, plan = solved_plans["exp2"]
    robot = problem.robot
    assert np.all(np.abs(plan.tau) <= robot.tau_max + 1e-6)
    assert np.all(np.abs(plan.v) <= robot.v_max + 1e-6)
    assert np.all(plan.signals["tool_z"] >= proto.task.min_tool_height - 1e-6)
    # Coulomb (6.2): while the block slides at the end of an interval, friction is F_s = μ m g
    F_s = proto.task.block.mu_s * proto.task.block.mass * 9.81
    n = np.array([np.sin(proto.task.block.yaw), -np.cos(proto.task.block.yaw)])
    v_dir = plan.v_obj[:, :2] @ n
    sliding = np.flatnonzero(v_dir[1:] > 1e-3)
    assert len(sliding) > 5
    np.testing.assert_allclose(plan.friction[sliding], F_s, atol=1e-3)
    # contact only when the gap is closed, and only on the face (6.4)
    for k in plan.contact_stages:
        assert abs(plan.phi[k]) <= 1e-6
        assert abs(plan.psi[k]) <= proto.task.block.size[1] / 2


def test_warm_resolve_with_new_target_does_not_rebuild(solved_plans):
    proto, problem, plan = solved_plans["exp2"]
    solver_before = problem.planner.solver(problem.solver_cfg.hessian, "cold")
    target = np.asarray(plan.target) + np.array([0.0, -0.03])
    again = problem.plan(warm=plan, target=tuple(target))
    assert problem.planner.solver(problem.solver_cfg.hessian, "cold") is solver_before
    assert again.status == "solved"
    assert np.linalg.norm(again.final_object_position - target) <= 0.02
    assert again.solver["warm_start"] is True


def test_unreachable_target_fails_explicitly(solved_plans):
    proto, _, _ = solved_plans["exp2"]
    from planners.planning import PlanningProblem

    task = dataclasses.replace(proto.task, displacement=5.0)
    solver = dataclasses.replace(proto.solver, restarts=1)
    problem = PlanningProblem(proto.robot, task, solver)
    plan = problem.plan(seed=0)
    assert plan.status != "solved"
    assert not plan.usable
    assert set(plan.residuals) >= {"dynamics", "complementarity", "restitution", "friction", "min_gap"}


def test_every_complementarity_row_knows_its_factors(solved_plans):
    from planners import modes as M

    _, problem, _ = solved_plans["exp2"]
    ocp, L = problem.ocp, problem.task.layout
    prs = problem.planner.pairs
    assert len(prs) == ocp.count()["complementarity"]
    ngs, nz = len(ocp.stage_rows.names), L.nz
    gap = [p for p in prs if p.name == "gap_force"]
    assert len(gap) == ocp.N
    for k, p in enumerate(gap):                       # φ_k ⟂ λ_k of the same stage
        rows = ocp.stage_rows if k < ocp.N - 1 else ocp.terminal_rows
        lam = M.Factor("x", k * nz + L.slice("lam").start)
        assert p.factors == (M.Factor("g", k * ngs + rows.rows_of("gap")[0]), lam)
    assert {len(p.factors) for p in prs if p.name == "restitution"} == {1}


def test_contact_mode_resolve_matches_the_relaxed_mpcc_in_fewer_iterations(solved_plans):
    """exp2 with the target 3 cm further: the branch re-solve (default warm path) and the relaxed
    MPCC at the final ε, both from the same plan, reach the same optimum; the branch one has
    every product exactly zero and needs fewer iterations."""
    from planners.strategy.homotopy import homotopy

    proto, problem, plan = solved_plans["exp2"]
    target = np.asarray(plan.target) + np.array([0.0, -0.03])
    branch = problem.plan(warm=plan, target=tuple(target))
    assert branch.status == "solved"
    assert all("branch" in h for h in branch.solver["history"])
    assert branch.residuals["complementarity"] <= 1e-8      # exact, not relaxed to ε
    assert branch.residuals["restitution"] <= 1e-8
    assert np.linalg.norm(branch.final_object_position - target) <= 0.02

    values = problem.task.parameter_values(target_x=target[0], target_y=target[1])
    p = problem.task.params.vector(values)
    lbx, ubx = (a.ravel() for a in problem.task.variable_bounds(problem.ocp.N))
    mpcc = homotopy(problem.planner, problem.stages_from_plan(plan).ravel(), p, lbx, ubx,
                      proto.solver.schedule[-1:], plan.warm_start["lam_x"],
                      plan.warm_start["lam_g"])
    assert mpcc.success
    assert branch.solver["objective"] == pytest.approx(problem.ocp.objective(mpcc.x, p), rel=1e-3)
    assert branch.solver["iterations"] < mpcc.iterations


def test_a_solved_plan_landing_off_target_is_kept_only_if_no_restart_lands_closer(solved_plans):
    """With land_tolerance 0 no answer is close enough: every restart runs and the plan returned
    is the one that lands closest (a warm re-solve can stop in its old mode's local optimum)."""
    _, problem, plan = solved_plans["exp2"]
    saved = problem.solver_cfg
    problem.solver_cfg = dataclasses.replace(saved, land_tolerance=0.0, restarts=2)
    try:
        target = np.asarray(plan.target) + np.array([0.0, 0.01])
        again = problem.plan(warm=plan, target=tuple(target))
    finally:
        problem.solver_cfg = saved
    attempts = again.solver["attempts"]
    assert [a["strategy"] for a in attempts] == ["warm", "cold"]
    assert again.status == "solved"
    miss = np.linalg.norm(again.final_object_position - target)
    assert miss == pytest.approx(min(a["miss_m"] for a in attempts if a["success"]), abs=1e-9)
