"""Warm re-solve on the contact-mode branch (planners.strategy.branch.branch_solve) with the branch NLPs'
own IPOPT settings (SolverSettings.branch_constr_viol_tol, branch_jacobian_regularization;
issue 9) against the earlier ones (the cold solves' feasibility tolerance, IPOPT's default
Jacobian regularisation): the same plan, to the residual bar."""
import dataclasses

import pytest

pytestmark = pytest.mark.slow                   # the session's exp2 plan is a cold solve


@pytest.mark.parametrize("change", ["target +2 cm", "size -2 cm"])
def test_branch_resolve_with_its_own_settings_matches_the_earlier_ones(solved_plans, change):
    from planners.backends.nlp import Planner
    from planners.problem import TOLERANCE, residuals, residuals_ok
    from planners.strategy.branch import branch_solve

    _, problem, plan = solved_plans["exp2"]
    settings = problem.planner.settings
    assert settings.branch_constr_viol_tol > settings.constr_viol_tol
    assert settings.branch_constr_viol_tol <= 0.1 * TOLERANCE     # a margin under the bar
    earlier = Planner(problem.ocp, dataclasses.replace(
        settings, branch_constr_viol_tol=settings.constr_viol_tol,
        branch_jacobian_regularization=1e-8))
    v = problem.task.parameter_values()
    over = {"target +2 cm": {"target_y": v["target_y"] + 0.02},
            "size -2 cm": {k: v[k] - 0.02 for k in ("length", "width", "height")}}[change]
    p = problem.task.params.vector(problem.task.parameter_values(**over))
    x0 = problem.stages_from_plan(plan).ravel()
    lam = (plan.warm_start["lam_x"], plan.warm_start["lam_g"])
    lbx, ubx = (a.ravel() for a in problem.task.variable_bounds(problem.ocp.N))

    new = branch_solve(problem.planner, x0, p, lbx, ubx, *lam)
    old = branch_solve(earlier, x0, p, lbx, ubx, *lam)
    assert new.success and old.success, (new.return_status, old.return_status)
    res = residuals(problem.ocp, new.x, p, lbx, ubx)
    assert residuals_ok(res)
    # IPOPT stopped at its feasibility tolerance, every product exactly zero on the branch
    assert max(v for k, v in res.items() if k != "min_gap") <= settings.branch_constr_viol_tol
    assert res["min_gap"] >= -settings.branch_constr_viol_tol
    assert new.objective == pytest.approx(old.objective, rel=1e-4)
    assert problem.ocp.objective(new.x, p) == pytest.approx(new.objective, rel=1e-9)
