"""RobotModel: CasADi dynamics against pinocchio on the full (unreduced) model, and bad inputs.

The reference for a model with locked joints is the URDF's full pinocchio model with the locked
joints held at their values and at rest (thesis §5.2: q6 = 0, q̇6 = 0, sixth equation dropped):
the reduced quantities are the actuated rows/columns of the full ones.
"""
from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from planners.robot import RobotModel, RobotModelError

ANYPULATOR = Path(__file__).resolve().parents[1] / "data" / "robots" / "anypulator.urdf"
N_STATES = 20
TOL = 1e-9


def ur5_urdf() -> Path:
    """ur5_robot.urdf of the installed example-robot-data (its cmeel wheel puts share/ in
    site-packages), found through the distribution's file list."""
    dist = importlib.metadata.distribution("example-robot-data")
    hits = [f for f in dist.files or () if str(f).endswith("ur_description/urdf/ur5_robot.urdf")]
    assert hits, "example-robot-data is installed but ships no ur5_robot.urdf"
    return Path(dist.locate_file(hits[0]))


@dataclass(frozen=True)
class Case:
    urdf: Path
    actuated: tuple[str, ...]
    tool: str
    locked: dict[str, float] = field(default_factory=dict)
    velocity_limit: float | None = None
    torque_limit: float | None = None

    def robot(self) -> RobotModel:
        return RobotModel(self.urdf, self.actuated, self.locked, self.tool,
                          self.velocity_limit, self.torque_limit)


# A branched tree exercising what the two arms do not: prismatic and unaligned axes (one of them
# negative), rotated joint and inertial origins, two branches, a prismatic joint locked mid-tree.
TREE_URDF = """\
<robot name="tree">
  <link name="base_link"/>
  <joint name="Ja" type="revolute">
    <parent link="base_link"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="20" velocity="5"/>
  </joint>
  <link name="l1"><inertial><origin xyz="0.02 0.01 0.1" rpy="0.1 0.2 0.3"/><mass value="1.5"/>
    <inertia ixx="0.01" iyy="0.02" izz="0.015" ixy="0.001" ixz="-0.002" iyz="0.0005"/>
    </inertial></link>
  <joint name="Jb" type="prismatic">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.05 -0.02 0.2" rpy="0.3 -0.2 0.1"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-0.1" upper="0.2" effort="100" velocity="1"/>
  </joint>
  <link name="l2"><inertial><origin xyz="0 0.1 0.02" rpy="-0.2 0 0.4"/><mass value="0.8"/>
    <inertia ixx="0.004" iyy="0.003" izz="0.005" ixy="0.0002" ixz="0" iyz="-0.0003"/>
    </inertial></link>
  <joint name="Jc" type="revolute">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.1 0.2 0" rpy="0.5 0 0.2"/><axis xyz="0 0.6 0.8"/>
    <limit lower="-2" upper="2" effort="10" velocity="6"/>
  </joint>
  <link name="l3"><inertial><origin xyz="0.05 0.1 -0.03"/><mass value="0.5"/>
    <inertia ixx="0.002" iyy="0.001" izz="0.0025" ixy="0" ixz="0.0001" iyz="0"/></inertial></link>
  <joint name="tip_joint" type="fixed">
    <parent link="l3"/><child link="tip"/><origin xyz="0.03 0.15 -0.02" rpy="0.4 0.1 -0.3"/>
  </joint>
  <link name="tip"/>
  <joint name="Jd" type="prismatic">
    <parent link="l1"/><child link="l4"/>
    <origin xyz="-0.1 0 0.15" rpy="0 0.3 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.3" effort="100" velocity="1"/>
  </joint>
  <link name="l4"><inertial><origin xyz="-0.05 0 0"/><mass value="0.7"/>
    <inertia ixx="0.001" iyy="0.002" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="Je" type="revolute">
    <parent link="l4"/><child link="l5"/>
    <origin xyz="-0.1 0.05 0" rpy="0 0 0.7"/><axis xyz="0 0 -1"/>
    <limit lower="-2" upper="2" effort="10" velocity="6"/>
  </joint>
  <link name="l5"><inertial><origin xyz="0 -0.08 0"/><mass value="0.4"/>
    <inertia ixx="0.0008" iyy="0.0003" izz="0.0008" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="Jf" type="prismatic">
    <parent link="l5"/><child link="l6"/>
    <origin xyz="0 -0.15 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.05" upper="0.05" effort="50" velocity="0.5"/>
  </joint>
  <link name="l6"><inertial><origin xyz="0 -0.02 0.01"/><mass value="0.2"/>
    <inertia ixx="0.0001" iyy="0.0001" izz="0.0001" ixy="0" ixz="0" iyz="0"/></inertial></link>
</robot>
"""


def tree_urdf(tmp: Path) -> Path:
    path = tmp / "tree.urdf"
    path.write_text(TREE_URDF)
    return path


UR5_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint")
CASES = {  # name -> Case, given a scratch directory
    "anypulator": lambda tmp: Case(ANYPULATOR, ("J1", "J2", "J3", "J4", "J5"), "tool_frame",
                                   {"J6": 0.0}, 12.0, 30.0),
    "ur5_wrist3_locked": lambda tmp: Case(ur5_urdf(), UR5_JOINTS[:5], "tool0",
                                          {"wrist_3_joint": 0.0}),
    "ur5_all_joints": lambda tmp: Case(ur5_urdf(), UR5_JOINTS, "tool0"),
    "tree": lambda tmp: Case(tree_urdf(tmp), ("Ja", "Jb", "Jc", "Je", "Jf"), "tip", {"Jd": 0.1}),
}


class FullModelReference:
    """Pinocchio on the unreduced URDF model, locked joints fixed at their values and at rest."""

    def __init__(self, case: Case):
        self.model = pin.buildModelFromUrdf(str(case.urdf))
        self.data = self.model.createData()
        self.q0 = pin.neutral(self.model)
        for name, value in case.locked.items():
            self.q0[self.model.joints[self.model.getJointId(name)].idx_q] = value
        self.idx = [self.model.joints[self.model.getJointId(n)].idx_v for n in case.actuated]
        self.tool = self.model.getFrameId(case.tool)

    def _full(self, x, base):
        out = base.copy()
        out[self.idx] = x
        return out

    def _q(self, q):
        return self._full(q, self.q0)

    def _v(self, v):
        return self._full(v, np.zeros(self.model.nv))

    def mass(self, q):
        M = pin.crba(self.model, self.data, self._q(q))
        M = np.triu(M) + np.triu(M, 1).T
        return M[np.ix_(self.idx, self.idx)]

    def gravity(self, q):
        return pin.computeGeneralizedGravity(self.model, self.data, self._q(q))[self.idx]

    def nle(self, q, v):
        return pin.nonLinearEffects(self.model, self.data, self._q(q), self._v(v))[self.idx]

    def bias(self, q, v):
        return self.nle(q, v) - self.gravity(q)

    def rnea(self, q, v, a):
        return pin.rnea(self.model, self.data, self._q(q), self._v(v), self._v(a))[self.idx]

    def fk_tool(self, q):
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return self.data.oMf[self.tool].translation.copy()

    def jac_tool(self, q):
        J = pin.computeFrameJacobian(self.model, self.data, self._q(q), self.tool,
                                     pin.LOCAL_WORLD_ALIGNED)
        return J[:3, self.idx]

    def aba_ext(self, q, v, tau, f):
        """q̈ = M⁻¹ (τ + J_Pᵀ f − b − g), the locked joints' equations dropped."""
        return np.linalg.solve(self.mass(q), tau + self.jac_tool(q).T @ f - self.nle(q, v))


@dataclass(frozen=True)
class State:
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    f: np.ndarray


def random_states(robot: RobotModel, seed: int) -> list[State]:
    rng = np.random.default_rng(seed)
    n = robot.nq
    return [State(q=rng.uniform(robot.q_lower, robot.q_upper),
                  v=rng.uniform(-robot.v_max, robot.v_max),
                  a=rng.uniform(-50.0, 50.0, n),
                  tau=rng.uniform(-robot.tau_max, robot.tau_max),
                  f=rng.uniform(-100.0, 100.0, 3))
            for _ in range(N_STATES)]


def assert_close(actual, expected, what: str) -> None:
    """Absolute tolerance TOL on quantities of order one, relative above (q̈ reaches ~1e4)."""
    actual = np.asarray(actual, dtype=float).reshape(np.shape(expected))
    err = np.max(np.abs(actual - expected))
    scale = max(1.0, np.max(np.abs(expected)))
    assert err <= TOL * scale, f"{what}: max error {err:.3e} (scale {scale:.3e})"


def evaluate(fn: ca.Function, *args) -> np.ndarray:
    return np.array(fn(*args), dtype=float)


@pytest.fixture(scope="module", params=list(CASES))
def setup(request, tmp_path_factory):
    case = CASES[request.param](tmp_path_factory.mktemp(request.param))
    robot = case.robot()
    return robot, FullModelReference(case), random_states(robot, seed=len(request.param))


def test_symbolic_dynamics_match_full_pinocchio_model(setup):
    robot, ref, states = setup
    for k, s in enumerate(states):
        at = f"state {k}"
        assert_close(evaluate(robot.cs_mass, s.q), ref.mass(s.q), f"M, {at}")
        assert_close(evaluate(robot.cs_bias, s.q, s.v), ref.bias(s.q, s.v), f"b, {at}")
        assert_close(evaluate(robot.cs_gravity, s.q), ref.gravity(s.q), f"g, {at}")
        assert_close(evaluate(robot.cs_rnea, s.q, s.v, s.a), ref.rnea(s.q, s.v, s.a),
                     f"rnea, {at}")
        assert_close(evaluate(robot.cs_aba, s.q, s.v, s.tau),
                     ref.aba_ext(s.q, s.v, s.tau, np.zeros(3)), f"aba, {at}")
        assert_close(evaluate(robot.cs_aba_ext, s.q, s.v, s.tau, s.f),
                     ref.aba_ext(s.q, s.v, s.tau, s.f), f"aba_ext, {at}")
        assert_close(evaluate(robot.cs_fk_tool, s.q), ref.fk_tool(s.q), f"fk, {at}")
        assert_close(evaluate(robot.cs_jac_tool, s.q), ref.jac_tool(s.q), f"J_P, {at}")


def test_numeric_methods_match_symbolic(setup):
    robot, _, states = setup
    for k, s in enumerate(states):
        at = f"state {k}"
        assert_close(robot.mass(s.q), evaluate(robot.cs_mass, s.q), f"M, {at}")
        assert_close(robot.bias(s.q, s.v), evaluate(robot.cs_bias, s.q, s.v), f"b, {at}")
        assert_close(robot.gravity(s.q), evaluate(robot.cs_gravity, s.q), f"g, {at}")
        assert_close(robot.rnea(s.q, s.v, s.a), evaluate(robot.cs_rnea, s.q, s.v, s.a),
                     f"rnea, {at}")
        assert_close(robot.aba(s.q, s.v, s.tau), evaluate(robot.cs_aba, s.q, s.v, s.tau),
                     f"aba, {at}")
        assert_close(robot.fk_tool(s.q), evaluate(robot.cs_fk_tool, s.q), f"fk, {at}")
        assert_close(robot.jac_tool(s.q), evaluate(robot.cs_jac_tool, s.q), f"J_P, {at}")
        R = robot.tool_rotation(s.q)
        assert_close(R.T @ R, np.eye(3), f"tool rotation orthonormal, {at}")


def test_symbolic_functions_are_cached_and_work_on_mx(setup):
    robot, _, states = setup
    assert robot.cs_aba_ext is robot.cs_aba_ext
    assert robot.cs_fk_tool.name() == "fk_tool" and robot.cs_aba_ext.name() == "aba_ext"
    # The planner calls the SX functions on MX decision variables and differentiates them.
    q = ca.MX.sym("q", robot.nq)
    jac = ca.Function("j", [q], [ca.jacobian(robot.cs_fk_tool(q), q)])
    s = states[0]
    assert_close(evaluate(jac, s.q), robot.jac_tool(s.q), "d fk / dq through MX")


@pytest.fixture(scope="module")
def anypulator() -> RobotModel:
    return CASES["anypulator"](None).robot()


def test_anypulator_joint_axes():
    robot = RobotModel(ANYPULATOR, ["J1", "J2", "J3", "J4", "J5", "J6"])
    kinds = [j.shortname() for j in robot.pin_model.joints[1:]]
    assert kinds == ["JointModelRZ", "JointModelRX", "JointModelRX", "JointModelRX",
                     "JointModelRZ", "JointModelRX"]


def test_anypulator_limits_and_shapes(anypulator):
    assert anypulator.joint_names == ("J1", "J2", "J3", "J4", "J5")
    assert anypulator.nq == 5
    np.testing.assert_array_equal(anypulator.v_max, np.full(5, 12.0))
    np.testing.assert_array_equal(anypulator.tau_max, np.full(5, 30.0))
    np.testing.assert_allclose(anypulator.q_lower, [-3.1416, -2.0, -2.6, -2.2, -2.2])
    np.testing.assert_allclose(anypulator.gravity_vector, [0.0, 0.0, -9.81])
    assert anypulator.jac_tool(np.zeros(5)).shape == (3, 5)


def test_anypulator_horizontal_static_gravity_torque(anypulator):
    q = np.zeros(5)
    p = anypulator.fk_tool(q)
    assert abs(p[0]) < 1e-12 and p[1] < -0.5  # straight out along -y ...
    assert p[2] == pytest.approx(0.18)          # ... at the height of J2: horizontal
    g = anypulator.gravity(q)
    assert abs(g[1]) == pytest.approx(16.5, abs=0.1)
    ratio = anypulator.static_gravity_torque_ratio(q)
    assert ratio == pytest.approx(np.max(np.abs(g)) / 30.0)
    assert ratio < 0.6


def test_limits_from_urdf_and_per_joint_override():
    case = CASES["ur5_wrist3_locked"](None)
    robot = case.robot()
    np.testing.assert_allclose(robot.tau_max, [150, 150, 150, 28, 28])
    np.testing.assert_allclose(robot.v_max, [3.15, 3.15, 3.15, 3.2, 3.2])
    override = RobotModel(case.urdf, case.actuated, case.locked, case.tool,
                          velocity_limit=[1, 2, 3, 3.2, 0.5], torque_limit=10,
                          q_min=[-1, -2, -3, -1, -1], q_max=[1, 2, 3, 1, 1])
    np.testing.assert_array_equal(override.v_max, [1, 2, 3, 3.2, 0.5])
    np.testing.assert_array_equal(override.tau_max, np.full(5, 10.0))
    np.testing.assert_array_equal(override.q_lower, [-1, -2, -3, -1, -1])


@pytest.mark.parametrize("kwargs, option, words", [
    (dict(torque_limit=[150, 150, 150, 28, 30]), "torque_limit", "wrist_2_joint 30 > 28"),
    (dict(torque_limit=30), "torque_limit", "wrist_1_joint 30 > 28"),
    (dict(velocity_limit=[3.15, 3.15, 3.2, 3.2, 3.2]), "velocity_limit", "elbow_joint 3.2 > 3.15"),
    (dict(q_min=[-7, -1, -1, -1, -1]), "q_min", "shoulder_pan_joint -7 vs -6.28319"),
    (dict(q_max=[1, 1, 3.5, 1, 1]), "q_max", "elbow_joint 3.5 vs 3.14159"),
    (dict(q_min=[1, 0, 0, 0, 0], q_max=[0.5, 1, 1, 1, 1]), "q_max", "q_min < q_max"),
])
def test_urdf_limits_are_a_ceiling(kwargs, option, words):
    """A URDF is taken at its word: a protocol may ask for less than its limits, never more."""
    case = CASES["ur5_wrist3_locked"](None)
    with pytest.raises(RobotModelError) as exc:
        RobotModel(case.urdf, case.actuated, case.locked, case.tool, **kwargs)
    assert exc.value.option == option and words in str(exc.value)


ANY5 = ["J1", "J2", "J3", "J4", "J5"]


@pytest.mark.parametrize("kwargs, expected", [
    (dict(actuated_joints=ANY5[:4] + ["J7"], locked_joints={"J6": 0.0}),
     ["anypulator.urdf", "'J7'", "J1, J2, J3, J4, J5, J6"]),
    (dict(actuated_joints=ANY5, locked_joints={"J9": 0.0}), ["'J9'", "J1, J2, J3, J4, J5, J6"]),
    (dict(actuated_joints=ANY5, locked_joints={"J6": 0.0}, tool_frame="gripper"),
     ["anypulator.urdf", "'gripper'", "tool_frame"]),
    (dict(actuated_joints=ANY5), ["neither actuated nor locked", "J6"]),
    (dict(actuated_joints=["J2", "J1", "J3", "J4", "J5"], locked_joints={"J6": 0.0}),
     ["kinematic order", "J1, J2, J3, J4, J5"]),
    (dict(actuated_joints=ANY5, locked_joints={"J5": 0.0, "J6": 0.0}),
     ["both actuated and locked", "J5"]),
    (dict(actuated_joints=ANY5, locked_joints={"J6": 0.0}, torque_limit=[30, 30]),
     ["torque_limit", "5 values"]),
])
def test_bad_inputs_name_the_problem(kwargs, expected):
    with pytest.raises(RobotModelError) as exc:
        RobotModel(ANYPULATOR, **kwargs)
    for text in expected:
        assert text in str(exc.value)


def test_missing_urdf(tmp_path):
    missing = tmp_path / "nope.urdf"
    with pytest.raises(RobotModelError, match="nope.urdf.*not found"):
        RobotModel(missing, ["J1"])


def test_unsupported_joint_type(tmp_path):
    urdf = tmp_path / "spinner.urdf"
    urdf.write_text("""<robot name="spinner">
      <link name="base"/>
      <joint name="spin" type="continuous">
        <parent link="base"/><child link="disc"/><axis xyz="0 0 1"/>
      </joint>
      <link name="disc"><inertial><mass value="1"/>
        <inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
    </robot>""")
    with pytest.raises(RobotModelError) as exc:
        RobotModel(urdf, ["spin"], tool_frame="disc")
    message = str(exc.value)
    assert "spinner.urdf" in message and "'spin'" in message and "JointModelRX" in message
