"""Contact modes (planners.modes): branch NLPs of the MPCC and the switch to a better branch."""
import casadi as ca
import numpy as np
import pytest

from planners import modes as M
from planners.ocp import complementarity


def _toy(zero):
    """min (a − 1)² + (b + 1)²  s.t.  0 ≤ a ⟂ b ≥ 0, solved by IPOPT on the branch ``zero``.

    The MPCC's solution is a = 1, b = 0.  On the branch a = 0 the best point is the biactive
    a = b = 0, where ∂f/∂a = −2 < 0 asks a to leave zero: not strongly stationary.
    """
    x = ca.MX.sym("x", 2)
    g = ca.vertcat(x[0] * x[1])
    nlp = {"x": x, "f": (x[0] - 1) ** 2 + (x[1] + 1) ** 2, "g": g}
    solver = ca.nlpsol("toy", "ipopt", nlp, {"print_time": False, "ipopt.print_level": 0,
                                              "ipopt.sb": "yes"})
    prs = [M.Pair("ab", 0, (M.Factor("x", 0), M.Factor("x", 1)))]
    lbx, ubx, lbg, ubg = M.branch_bounds(prs, np.array([zero]), [0, 0], [10, 10], [-np.inf], [0])
    out = solver(x0=[0.5, 0.5], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    x = np.asarray(out["x"]).ravel()
    return prs, x, np.asarray(out["g"]).ravel(), np.asarray(out["lam_x"]).ravel(), \
        np.asarray(out["lam_g"]).ravel(), (lbx, ubx, lbg, ubg)


def test_branch_bounds_hold_one_factor_and_drop_the_product():
    prs, x, g, lam_x, lam_g, (lbx, ubx, lbg, ubg) = _toy(zero=0)
    assert (lbx[0], ubx[0]) == (0.0, 0.0)           # a held at zero
    assert (lbx[1], ubx[1]) == (0.0, 10.0)          # b keeps its own bounds
    assert (lbg[0], ubg[0]) == (-np.inf, np.inf)    # the product is gone
    np.testing.assert_allclose(x, [0.0, 0.0], atol=1e-7)


def test_biactive_point_that_is_not_strongly_stationary_switches():
    prs, x, g, lam_x, lam_g, _ = _toy(zero=0)
    assert lam_x[0] > 1.0                           # ∇f + λ_x = 0 with ∂f/∂a = −2
    assert M.switches(prs, np.array([0]), x, g, lam_x, lam_g) == [0]
    prs, x, g, lam_x, lam_g, _ = _toy(zero=1)       # the other branch: the MPCC's solution
    np.testing.assert_allclose(x, [1.0, 0.0], atol=1e-7)
    assert M.switches(prs, np.array([1]), x, g, lam_x, lam_g) == []


def test_an_infeasible_branch_flips_the_pair_its_last_iterate_leaves():
    """A block at v₀ = 0.02 m/s under Coulomb friction for one step (6.3): v₁ = v₀ − h (F_s − s)/m
    with 0 ≤ v₁ ⟂ s ≥ 0 (s = F_s − F_f).  Held on the sliding side (s = 0) it would end at
    v₁ < 0: infeasible; IPOPT's least-infeasible point has v₁ at its bound 0 — the free factor
    leaves — and the at-rest branch (v₁ = 0, s = F_s − m v₀/h ≥ 0) is the solution."""
    v0, h, m, F_s = 0.02, 0.04, 1.4, 1.79
    x = ca.MX.sym("x", 2)                    # v₁, s
    g = ca.vertcat(x[0] - v0 + h * (F_s - x[1]) / m, x[0] * x[1])
    prs = [M.Pair("friction", 1, (M.Factor("x", 0), M.Factor("x", 1)))]
    solver = ca.nlpsol("slide", "ipopt", {"x": x, "f": x[1] ** 2, "g": g},
                       {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"})

    def solve(zero):
        lbx, ubx, lbg, ubg = M.branch_bounds(prs, np.array([zero]), [0, 0], [10, 10],
                                             [0, -np.inf], [0, 0])
        out = solver(x0=[0.01, 0.0], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        xs = np.asarray(out["x"]).ravel()
        return solver.stats()["return_status"], xs, np.asarray(out["g"]).ravel()

    status, xs, gs = solve(zero=1)                          # sliding: s held at 0
    assert status == "Infeasible_Problem_Detected"
    assert M.leaving(prs, np.array([1]), xs, gs) == [0]
    status, xs, gs = solve(zero=0)                          # at rest: v₁ held at 0
    assert status == "Solve_Succeeded"
    np.testing.assert_allclose(xs, [0.0, F_s - m * v0 / h], atol=1e-7)
    assert M.leaving(prs, np.array([0]), xs, gs) == []      # s > 0: strictly complementary


def test_modes_compare_factors_relative_to_their_scale():
    prs = [M.Pair("gap_force", k, (M.Factor("g", k), M.Factor("x", k))) for k in range(3)]
    phi = np.array([0.30, 1e-9, 0.0])               # metres
    lam = np.array([1e-7, 80.0, 0.0])               # newtons
    zero = M.modes_at(prs, lam, phi)
    # stage 0 apart (λ ≈ 0), stage 1 in contact (φ ≈ 0); both zero: the first factor is held
    assert list(zero) == [1, 0, 0]


def test_two_sided_products_follow_their_guard():
    lam, gap = M.Factor("x", 0), M.Factor("g", 0)
    prs = [M.Pair("gap_force", 1, (gap, lam)), M.Pair("restitution", 2, (lam,))]
    inf = np.inf
    for zero, expected in (([0, -1], (0.0, 0.0)), ([1, -1], (-inf, inf))):
        _, _, lbg, ubg = M.branch_bounds(prs, np.array(zero), [0], [500], [0, -inf, -1e-7],
                                         [inf, 1e-7, 1e-7])
        assert (lbg[2], ubg[2]) == expected         # λ free: λγ = 0 exactly; λ held: dropped


def test_branch_multipliers_move_the_product_force_onto_the_held_factor():
    prs = [M.Pair("gap_force", 1, (M.Factor("g", 0), M.Factor("x", 0)))]
    x, g = np.array([50.0]), np.array([0.0, 0.0])   # in contact: φ = 0, λ = 50 N
    lam_x, lam_g = M.branch_multipliers(prs, np.array([0]), x, g, [0.0], [-1.0, 2.0])
    assert lam_g[1] == 0.0                          # the dropped product carries nothing
    assert lam_g[0] == pytest.approx(-1.0 + 2.0 * 50.0)   # ν λ ∇φ onto the gap row
    assert lam_x[0] == 0.0


def test_complementarity_declares_its_factors():
    with pytest.raises(ValueError, match="two factors"):
        complementarity("c", ca.SX.sym("p"), ("lam",))
    with pytest.raises(ValueError, match="one factor"):
        complementarity("c", ca.SX.sym("p"), ("lam", "gap"), two_sided=True)
