"""IK placement and minimum-jerk paths."""
import numpy as np
import pytest

from lab.procedure.motion import IKError, min_jerk, min_jerk_duration, solve_ik
from lab.protocol import protocol as P
from planners.problem import build_robot


@pytest.fixture(scope="module")
def robot_and_start(repo):
    proto = P.load(repo / "protocols" / "exp2.yaml")
    return build_robot(proto.robot), np.asarray(proto.robot.q_start)


def test_ik_reaches_block_face_within_limits(robot_and_start):
    robot, q0 = robot_and_start
    target = np.array([0.0, -0.525, 0.12])        # in front of the block face
    res = solve_ik(robot, target, q0)
    assert res.error_m < 1e-5
    np.testing.assert_allclose(robot.fk_tool(res.q), target, atol=1e-5)
    assert np.all(res.q >= robot.q_lower) and np.all(res.q <= robot.q_upper)


def test_ik_out_of_reach_is_an_error(robot_and_start):
    robot, q0 = robot_and_start
    with pytest.raises(IKError, match="residual"):
        solve_ik(robot, np.array([0.0, -2.0, 0.1]), q0)


def test_min_jerk_boundary_conditions_and_speed():
    a, b = np.zeros(3), np.array([1.0, -0.5, 0.2])
    T = min_jerk_duration(a, b, np.full(3, 12.0), fraction=0.1)
    q0, v0 = min_jerk(a, b, T, 0.0)
    q1, v1 = min_jerk(a, b, T, T)
    np.testing.assert_allclose(q0, a)
    np.testing.assert_allclose(q1, b)
    np.testing.assert_allclose(v0, 0.0, atol=1e-12)
    np.testing.assert_allclose(v1, 0.0, atol=1e-12)
    speeds = [np.max(np.abs(min_jerk(a, b, T, t)[1])) for t in np.linspace(0, T, 201)]
    assert max(speeds) <= 0.1 * 12.0 + 1e-9
