"""planners.backends.sqp: the SQP with HPIPM QPs on the contact-mode branch NLP of exp2 (issue 9)."""
import casadi as ca
import numpy as np
import pytest
from planners.problem import residuals, residuals_ok


@pytest.fixture(scope="module")
def exp2(protocol_plans):
    """exp2, its seed-0 plan and an SQP on the same planner."""
    from planners.backends.sqp import SQP

    _, problem, plan = protocol_plans.plan("exp2")
    assert plan.usable
    return problem, plan, SQP(problem.planner, hessian="exact", qp="hpipm")


def branch(problem, plan, **over):
    """The branch NLP at the plan's contact mode for parameters changed by ``over``: start,
    multipliers and bounds exactly as planners.strategy.branch.branch_solve builds them."""
    from planners import modes as M
    pl, ocp, task = problem.planner, problem.ocp, problem.task
    x0 = problem.stages_from_plan(plan).ravel()
    p = task.params.vector(task.parameter_values(**over))
    lbx, ubx = (a.ravel() for a in task.variable_bounds(ocp.N))
    g0 = ocp.constraint_values(x0, p)
    zero = M.modes_at(pl.pairs, x0, g0)
    lx, lg = M.branch_multipliers(pl.pairs, zero, x0, g0, plan.warm_start["lam_x"],
                                  plan.warm_start["lam_g"])
    lbg, ubg = ocp.constraint_bounds(0.0)
    blx, bux, blg, bug = M.branch_bounds(pl.pairs, zero, lbx, ubx, lbg, ubg)
    return dict(x0=x0, p=p, lbx=blx, ubx=bux, lbg=blg, ubg=bug, lam_x0=lx, lam_g0=lg), (lbx, ubx)


def test_declared_hpipm_structure_is_the_transcription_plus_an_empty_stage(exp2):
    """HPIPM sees N = 40 intervals: 40 stages [x_k (16), u_k (7)], the terminal rows as stage
    39's, and an empty stage 40 (CasADi's interface has no u_N).  Every Jacobian nonzero is in
    its stage's [A B | C D] block or is the +1 of x_{k+1} in a dynamics row."""
    problem, _, sqp = exp2
    ocp, L = problem.ocp, problem.task.layout
    s = sqp.structure
    assert s["N"] == ocp.N == 40
    assert s["nx"] == [16] * 40 + [0] and s["nu"] == [7] * 40 + [0]
    assert s["ng"] == [14] * 39 + [15, 0]
    assert sum(s["nx"]) + sum(s["nu"]) == ocp.n_vars
    assert sum(s["nx"][1:]) + sum(s["ng"]) == ocp.n_constraints
    J = sqp._eval(problem.stages_from_plan(exp2[1]).ravel(), problem.task.params.vector(
        problem.task.parameter_values()), 1.0, np.zeros(ocp.n_constraints))[3]
    rows, cols = (np.asarray(a) for a in J.sparsity().get_triplet())
    vals = np.asarray(J.nonzeros()).ravel()
    ngs, nz = len(ocp.stage_rows.names), L.nz
    stage_of_row = np.minimum(rows // ngs, ocp.N - 1)
    own = cols // nz == stage_of_row
    gap = (~own & (rows < (ocp.N - 1) * ngs) & (rows % ngs < L.nx)
           & (cols == (stage_of_row + 1) * nz + rows % ngs))
    assert np.all(own | gap)
    np.testing.assert_array_equal(vals[gap], 1.0)
    assert gap.sum() == (ocp.N - 1) * L.nx


def test_qp_step_satisfies_its_kkt_conditions(exp2):
    """One HPIPM QP at the plan, target moved 3 cm: the step satisfies the linearised branch
    constraints and the bounds, and with the returned multipliers (CasADi's signs) the QP's
    stationarity H d + ∇f + Jᵀλ_g + λ_x = 0 — the structure mapping and the multiplier
    conventions are what planners.modes.switches reads."""
    problem, plan, sqp = exp2
    args, _ = branch(problem, plan, target_y=problem.task.parameter_values()["target_y"] + 0.03)
    x, lbx, ubx, lbg, ubg = (args[k] for k in ("x0", "lbx", "ubx", "lbg", "ubg"))
    f, g, grad, J, H = sqp._evaluate(x, args["p"], args["lam_g0"])
    pinned = sqp.determined_states(J, lbx == ubx)
    assert pinned.sum() > 0                       # the block's yaw, fixed at every stage
    qlbx, qubx = np.where(pinned, -np.inf, lbx), np.where(pinned, np.inf, ubx)
    d, lam_x, lam_g = sqp._qp_step(x, g, grad, J, H, qlbx, qubx, lbg, ubg)
    Jd = np.asarray(ca.mtimes(sqp.jacobian(J), ca.DM(d))).ravel()
    assert np.max(sqp.violation(g + Jd, lbg, ubg)) < 1e-6
    assert np.max(sqp.violation(x + d, qlbx, qubx)) < 1e-9
    Hd = np.einsum("kij,kj->ki", sqp.last_H, d.reshape(sqp.N, sqp.nz)).ravel()
    assert np.min(np.linalg.eigvalsh(sqp.last_H)) >= 0.99 * sqp.options.reg   # convexified
    r = Hd + grad + np.asarray(ca.mtimes(sqp.jacobian(J).T, ca.DM(lam_g))).ravel() + lam_x
    assert np.max(np.abs(r)) < 1e-5 * max(1.0, np.max(np.abs(grad)))
    assert np.max(np.abs(d)) > 1e-3               # the target moved: the step is not zero


def test_real_time_step_reduces_the_violation_of_a_perturbed_plan(exp2):
    """real_time=True: one full QP step from the plan with its torques and forces perturbed
    (the dynamics no longer hold) cuts the constraint violation at least tenfold."""
    problem, plan, sqp = exp2
    args, _ = branch(problem, plan)
    L = problem.task.layout
    Z = args["x0"].reshape(problem.ocp.N, L.nz).copy()
    rng = np.random.default_rng(0)
    Z[1:-1, L.slice("tau")] += 0.05 * rng.standard_normal(Z[1:-1, L.slice("tau")].shape)
    args["x0"] = np.clip(Z.ravel(), args["lbx"], args["ubx"])
    r = sqp.solve(**args, real_time=True)
    before, after = r.history[-1]["sqp"][0]["primal"], r.history[-1]["sqp"][-1]["primal"]
    assert r.iterations == 1 and r.return_status == "real_time_step"
    assert before > 1e-4
    assert after < 0.1 * before


def test_resolve_on_the_plans_branch_matches_ipopt(exp2):
    """Re-solving the plan's own branch NLP: residuals ≤ 1e-6 and the objective of IPOPT's
    branch solve within 1e-4 relative."""
    from planners.problem import residuals, residuals_ok
    problem, plan, sqp = exp2
    args, (lbx, ubx) = branch(problem, plan)
    r = sqp.solve(**args, max_iter=40)
    ref = problem.planner.solve(args["x0"], args["p"], args["lbx"], args["ubx"], 0.0,
                                args["lam_x0"], args["lam_g0"], warm=True, lbg=args["lbg"],
                                ubg=args["ubg"], start="branch")
    assert ref.success
    assert residuals_ok(residuals(problem.ocp, r.x, args["p"], lbx, ubx))
    assert abs(r.objective - ref.objective) <= 1e-4 * abs(ref.objective)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 9 bar not reached by the SQP: on exp2's branch "
                   "NLPs it converges linearly (kept products λ·γ = 0 with small λ, per-stage "
                   "convexified Hessian); see bench/RESULTS.md")
@pytest.mark.parametrize("change", ["target +3 cm", "target -3 cm", "mass +10 %"])
def test_warm_resolve_meets_the_issue_9_bar(exp2, change):

    problem, plan, sqp = exp2
    v = problem.task.parameter_values()
    over = {"target +3 cm": {"target_y": v["target_y"] + 0.03},
            "target -3 cm": {"target_y": v["target_y"] - 0.03},
            "mass +10 %": {"mass": v["mass"] * 1.1}}[change]
    args, (lbx, ubx) = branch(problem, plan, **over)
    r = sqp.solve(**args, max_iter=100)
    ref = problem.planner.solve(args["x0"], args["p"], args["lbx"], args["ubx"], 0.0,
                                args["lam_x0"], args["lam_g0"], warm=True, lbg=args["lbg"],
                                ubg=args["ubg"], start="branch")
    assert r.success and residuals_ok(residuals(problem.ocp, r.x, args["p"], lbx, ubx))
    assert abs(r.objective - ref.objective) <= 1e-4 * abs(ref.objective)


def test_buffered_qp_repeats_the_plain_call(exp2):
    """The QP goes through Function.buffer on numpy nonzeros (planners.backends.sqp_eval.Buffered): over
    repeated calls (CasADi 3.8's hpipm adds into its outputs and returns zeros from a reused
    buffer) the step and multipliers equal CasADi's ordinary call with DM matrices."""
    problem, plan, sqp = exp2
    args, _ = branch(problem, plan, target_y=problem.task.parameter_values()["target_y"] + 0.03)
    x, lbx, ubx, lbg, ubg = (args[k] for k in ("x0", "lbx", "ubx", "lbg", "ubg"))
    f, g, grad, jv, B = sqp._evaluate(x, args["p"], args["lam_g0"])
    H = sqp.hessian_blocks(B)
    qlbx, qubx = lbx - x, ubx - x
    plain = sqp.qp(h=ca.DM(sqp.hess_sparsity, sqp._hess_nz(H)), g=grad, a=sqp.jacobian(jv),
                   lba=lbg - g, uba=ubg - g, lbx=qlbx, ubx=qubx, x0=np.zeros(sqp.n_x))
    for _ in range(3):
        out = sqp._qp_buf(h=sqp._hess_nz(H), g=grad, a=jv, lba=lbg - g, uba=ubg - g,
                          lbx=qlbx, ubx=qubx, x0=0.0, lam_x0=0.0, lam_a0=0.0)
        for k in ("x", "lam_a", "lam_x"):
            np.testing.assert_array_equal(out[k], np.asarray(plain[k]).ravel())
    assert np.max(np.abs(out["x"])) > 1e-3


def test_determined_states_match_a_stage_by_stage_reference(exp2):
    """The vectorised determined_states against the per-stage rule written out: x_{k+1,i}
    is determined when it is fixed and its defect row's own-stage entries on free variables
    are ≤ 1e-12 of the row's largest (exp2: the block's yaw, fixed at every stage)."""
    problem, plan, sqp = exp2
    args, _ = branch(problem, plan)
    ocp, L = problem.ocp, problem.task.layout
    f, g, grad, jv, B = sqp._evaluate(args["x0"], args["p"], args["lam_g0"])
    fixed = args["lbx"] == args["ubx"]
    Jd = np.asarray(sqp.jacobian(jv).full())
    ngs, nz, nx = len(ocp.stage_rows.names), L.nz, L.nx
    want = np.zeros(ocp.n_vars, bool)
    for k in range(ocp.N - 1):
        for i in range(nx):
            row = np.abs(Jd[k * ngs + i, k * nz:(k + 1) * nz])
            loose = np.max(np.where(fixed[k * nz:(k + 1) * nz], 0.0, row), initial=0.0)
            var = (k + 1) * nz + i
            want[var] = fixed[var] and loose <= 1e-12 * max(1.0, row.max(initial=0.0))
    got = sqp.determined_states(jv, fixed)
    np.testing.assert_array_equal(got, want)
    assert got.sum() >= ocp.N - 1


def test_gauss_newton_blocks_are_the_lagrangian_hessian_without_constraints(exp2):
    """hessian="gauss-newton" evaluates the cost's Hessian from SX functions; it equals the
    compiled Lagrangian Hessian with every constraint multiplier zero, and differs from the
    exact one with the plan's multipliers (the constraints' curvature is left out)."""
    from planners.backends.sqp import SQP
    problem, plan, sqp = exp2
    gn = SQP(problem.planner, hessian="gauss-newton", qp="hpipm")
    args, _ = branch(problem, plan)
    x, p, lam = args["x0"], args["p"], args["lam_g0"]
    B_gn = gn._evaluate(x, p, lam)[4]
    B_mu0 = sqp._evaluate(x, p, np.zeros_like(lam))[4]
    B_ex = sqp._evaluate(x, p, lam)[4]
    np.testing.assert_allclose(B_gn, B_mu0, rtol=1e-10, atol=1e-10 * np.max(np.abs(B_mu0)))
    assert np.max(np.abs(B_ex - B_gn)) > 1e-3 * np.max(np.abs(B_gn))
    for a, b in zip(gn._evaluate(x, p, lam)[:4], sqp._evaluate(x, p, lam)[:4]):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
