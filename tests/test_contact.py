"""Gap φ, offset ψ and J_N of the push task against the thesis's closed forms (5.19–5.21, 5.25)."""
import numpy as np
import pytest

from lab.protocol import protocol as P
from planners.problem import build_robot
from planners.tasks.push_block import PushBlock


@pytest.fixture(scope="module")
def task(repo):
    proto = P.load(repo / "protocols" / "exp2.yaml")
    robot = build_robot(proto.robot)
    return PushBlock(robot, proto.task, proto.robot.q_start, proto.robot.tool_radius)


def _random_q(task, rng):
    r = task.robot
    q_r = rng.uniform(r.q_lower, r.q_upper)
    q_o = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi)]
    return q_r, q_o


def test_gap_and_offset_match_5_20_and_5_25(task):
    rng = np.random.default_rng(1)
    for _ in range(20):
        q_r, q_o = _random_q(task, rng)
        x_e, y_e, _ = task.robot.fk_tool(q_r)
        x_o, y_o, th = q_o
        phi = (x_o - x_e) * np.sin(th) - (y_o - y_e) * np.cos(th) - task.contact.radius
        psi = (x_o - x_e) * np.cos(th) + (y_o - y_e) * np.sin(th)
        q = np.r_[q_r, q_o]
        assert float(task.gap_fn(q)) == pytest.approx(phi, abs=1e-12)
        assert float(task.lateral(q)) == pytest.approx(psi, abs=1e-12)


def test_normal_jacobian_by_ad_matches_5_21(task):
    rng = np.random.default_rng(2)
    for _ in range(20):
        q_r, q_o = _random_q(task, rng)
        J_P = task.robot.jac_tool(q_r)
        x_e, y_e, _ = task.robot.fk_tool(q_r)
        x_o, y_o, th = q_o
        expected = np.r_[-J_P[0] * np.sin(th) + J_P[1] * np.cos(th),
                         np.sin(th), -np.cos(th),
                         (x_o - x_e) * np.cos(th) + (y_o - y_e) * np.sin(th)]
        J_N = np.asarray(task.jn_fn(np.r_[q_r, q_o])).ravel()
        np.testing.assert_allclose(J_N, expected, atol=1e-12)


def test_contact_force_enters_both_bodies_through_J_N(task):
    """A push λ on the block face accelerates the block along the normal by λ/m (6.1) and
    adds J_Pᵀ(−nλ) to the arm, which is J_N,rᵀλ."""
    import casadi as ca
    from planners.ocp import Stage

    rng = np.random.default_rng(3)
    q_r, q_o = _random_q(task, rng)
    q_o[2] = 0.3
    v = np.zeros(task.nr + 3)
    tau = np.zeros(task.nr)
    p = task.params.vector(task.parameter_values())
    lam = 20.0
    a = np.asarray(ca.evalf(task.acceleration(Stage(tau, np.r_[q_r, q_o], v, [lam], [0.0]), p))).ravel()
    n = np.array([np.sin(0.3), -np.cos(0.3)])
    np.testing.assert_allclose(a[task.nr:task.nr + 2], n * lam / task.config.block.mass, atol=1e-12)
    f_tool = -np.r_[n, 0.0] * lam
    a_ref = task.robot.aba(q_r, np.zeros(task.nr), task.robot.jac_tool(q_r).T @ f_tool)
    np.testing.assert_allclose(a[:task.nr], a_ref, rtol=1e-9, atol=1e-9)
