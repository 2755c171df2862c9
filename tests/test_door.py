"""The ANYpulator-door task of thesis §5.3.1: the solved plan obeys the door's physics, and the
door in pybullet is the planner's door.

Every check recomputes the physics from the plan's arrays with numpy and the robot's forward
kinematics, not with the task's own expressions.
"""
from __future__ import annotations

import copy
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from lab.protocol import protocol as P
from planners.schema import ConfigError

PROTOCOL = "protocols/door.yaml"


def door_inertia_5_23(m, w, d):
    return m * (d ** 2 + w ** 2) / 12 + m * (w / 2) ** 2


@pytest.fixture(scope="module")
def door(protocol_plans):
    proto, _ = protocol_plans.problem("door")
    return protocol_plans.plan("door", seed=proto.seed)


def _psi(robot, door_cfg, q_r, theta):
    """(5.25) by hand: t·(r_hinge − r_E), t = (cos θ_o, sin θ_o) with θ_o = θ_0 + θ."""
    yaw = door_cfg.yaw + theta
    tool = np.asarray(robot.fk_tool(q_r), float)
    return (math.cos(yaw) * (door_cfg.hinge[0] - tool[0])
            + math.sin(yaw) * (door_cfg.hinge[1] - tool[1]))


def _phi(robot, door_cfg, q_r, theta, radius):
    """(5.20) by hand: the head's distance from the face, half a thickness before the hinge."""
    yaw = door_cfg.yaw + theta
    n = np.array([math.sin(yaw), -math.cos(yaw)])
    tool = np.asarray(robot.fk_tool(q_r), float)
    return float(n @ (np.asarray(door_cfg.hinge) - tool[:2])) - door_cfg.depth / 2 - radius


def check_door_dynamics(robot, cfg, plan, mass, damping):
    """θ̈ of both semi-implicit Euler sub-steps, recovered exactly from the stage values
    (q' = q_{k+1} − h_s q̇_{k+1}, q̇' = (q' − q_k)/h_s), equals (λψ − cθ̇)/I_door (5.22)–(5.23)."""
    assert cfg.substeps == 2
    q = np.c_[plan.q, plan.q_obj]
    v = np.c_[plan.v, plan.v_obj]
    lam, nr = plan.lam, plan.q.shape[1]
    hs = plan.h / cfg.substeps
    inertia = door_inertia_5_23(mass, cfg.door.width, cfg.door.depth)
    worst, pushed = 0.0, 0
    for k in range(plan.N - 1):
        q_mid = q[k + 1] - hs * v[k + 1]
        v_mid = (q_mid - q[k]) / hs
        a1 = (v_mid[nr] - v[k, nr]) / hs
        a2 = (v[k + 1, nr] - v_mid[nr]) / hs
        m1 = lam[k] * _psi(robot, cfg.door, q[k, :nr], q[k, nr])
        m2 = lam[k] * _psi(robot, cfg.door, q_mid[:nr], q_mid[nr])
        e1 = (m1 - damping * v[k, nr]) / inertia
        e2 = (m2 - damping * v_mid[nr]) / inertia
        worst = max(worst, abs(a1 - e1), abs(a2 - e2))
        pushed += m1 > 1.0
    assert pushed >= 1                      # the door is pushed open, not found open
    assert worst <= 1e-3, worst             # [rad/s²]; θ̈ is ~10–100 rad/s² while pushed
    return inertia


@pytest.mark.slow
def test_door_plan_is_solved_and_physical(door):
    proto, problem, plan = door
    robot, cfg, task = problem.robot, proto.task, problem.task
    assert plan.status == "solved", plan.solver["attempts"]
    res = plan.residuals
    for name in ("dynamics", "complementarity", "restitution", "door_face", "other", "bounds"):
        assert res[name] <= 1e-6, (name, res)
    assert res["min_gap"] >= -1e-6
    nr = plan.q.shape[1]
    q, v, tau, lam = np.c_[plan.q, plan.q_obj], np.c_[plan.v, plan.v_obj], plan.tau, plan.lam
    theta, theta_dot = plan.q_obj[:, 0], plan.v_obj[:, 0]
    assert plan.object_coordinates == ("theta",) and plan.final_signals == ("theta_rest",)

    # (5.22) with I_door of (5.23) — the parallel-axis term is 3/4 of it: a door turning about
    # its centre would fail this by a factor ~4
    inertia = check_door_dynamics(robot, cfg, plan, cfg.door.mass, cfg.door.damping)
    assert inertia == pytest.approx(task.inertia()) and inertia == pytest.approx(3.203125)

    # contact: only with the gap closed (φλ = 0) and only within the door's width (5.24)
    assert plan.contact_stages
    for k in range(plan.N):
        phi = _phi(robot, cfg.door, q[k, :nr], theta[k], proto.robot.tool_radius)
        assert phi == pytest.approx(plan.phi[k], abs=1e-9)
        assert phi >= -1e-6
        assert abs(phi * lam[k]) <= 1e-6
    for k in plan.contact_stages:
        assert 0.0 <= _psi(robot, cfg.door, q[k, :nr], theta[k]) <= cfg.door.width
    # the tool stays above 5 cm (§5.3.1)
    z = np.array([robot.fk_tool(qk)[2] for qk in plan.q])
    assert z.min() >= cfg.min_tool_height - 1e-6

    # the thesis's bounds: 0 ≤ θ_k ≤ π/2 − 0.1, |θ̇_k| ≤ 2π, θ_N and θ̇_N in their ranges
    tol = 1e-6
    assert theta.min() >= -tol and theta.max() <= math.pi / 2 - 0.1 + tol
    assert np.abs(theta_dot).max() <= 2 * math.pi + tol
    assert math.pi / 2 - 0.6 - tol <= theta[-1] <= math.pi / 2 - 0.1 + tol
    assert -tol <= theta_dot[-1] <= 0.5 + tol
    # where it coasts to after T (θ̇ decays as e^{−ct/I}) is inside the final range too
    rest = theta[-1] + inertia * theta_dot[-1] / cfg.door.damping
    assert rest <= math.pi / 2 - 0.1 + tol
    assert plan.signals["theta_rest"][-1] == pytest.approx(rest, abs=1e-9)
    # the arm ends at rest, holding itself against gravity, no longer pushing
    np.testing.assert_allclose(v[-1, :nr], 0.0, atol=1e-9)
    np.testing.assert_allclose(tau[-1], robot.gravity(plan.q[-1]), atol=1e-6)
    assert lam[-1] == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.abs(tau) <= robot.tau_max + 1e-6)

    # the goal: where the door comes to rest within the window (half the final range) of its
    # middle
    assert plan.target == pytest.approx((math.pi / 2 - 0.35,))
    assert plan.window == pytest.approx(0.25)
    assert plan.within_target
    assert plan.final_object_position == pytest.approx([rest])
    np.testing.assert_allclose(plan.signals["hinge_moment"],
                               [lam[k] * _psi(robot, cfg.door, q[k, :nr], theta[k])
                                for k in range(plan.N)], atol=1e-9)


@pytest.mark.slow
def test_door_mass_and_damping_are_run_time_parameters(door):
    """A heavier, more damped door on the same compiled NLP: the plan follows the new values."""
    proto, problem, _ = door
    solver_before = problem.planner.solver(problem.solver_cfg.hessian, "cold")
    plan = problem.plan(seed=1, mass=20.0, damping=4.5)
    assert problem.planner.solver(problem.solver_cfg.hessian, "cold") is solver_before
    assert plan.status == "solved", plan.solver["attempts"]
    check_door_dynamics(problem.robot, proto.task, plan, 20.0, 4.5)
    with pytest.raises(AssertionError):          # and not the configured 15 kg, 3 N·m·s/rad
        check_door_dynamics(problem.robot, proto.task, plan, proto.task.door.mass,
                            proto.task.door.damping)


@pytest.mark.slow
def test_lab_sim_door_ends_in_the_final_range(repo):
    """`lab sim protocols/door.yaml`: the plan tracked in pybullet pushes the door open and it
    comes to rest inside θ ∈ [π/2 − 0.6, π/2 − 0.1]."""
    out = subprocess.run([sys.executable, "-m", "lab.cli", "sim", PROTOCOL, "--json"], cwd=repo,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    assert doc["task"] == "open_door" and doc["success"] and doc["at_rest"]
    (theta,) = doc["final_object_pose"]
    assert math.pi / 2 - 0.6 <= theta <= math.pi / 2 - 0.1
    assert doc["within_target"]
    # where it came to rest against where the plan says it will (θ_N + I θ̇_N / c), in metres
    # as every task's error_m: the arc of the free edge, w |Δθ|
    planned = doc["planned_final_object_position"][0]
    assert doc["error_m"] == pytest.approx(0.8 * abs(theta - planned), rel=1e-12)
    assert abs(theta - planned) <= 0.1, (theta, planned)
    assert doc["impulse_sim_Ns"] == pytest.approx(doc["impulse_plan_Ns"], rel=0.15)
    assert not doc["other_link_contacts"]                 # only the tool touched the door


def _mapping(repo):
    from planners.textfile import load_yaml
    return load_yaml(repo / PROTOCOL, "protocol")


@pytest.mark.parametrize("field, value, where", [
    ("final_theta", [0.5, 1.6], "task.final_theta"),          # beyond θ ≤ π/2 − 0.1
    ("final_rate", [0.6, 0.5], "task.final_rate"),
    ("theta_range", [0.2, 1.4], "task.theta_range"),          # the door starts closed, θ = 0
])
def test_bad_door_bounds_name_file_and_field(repo, field, value, where):
    data = copy.deepcopy(_mapping(repo))
    data["task"][field] = value
    with pytest.raises(ConfigError) as exc:
        P.from_mapping(data, PROTOCOL)
    assert exc.value.field == where and exc.value.source == PROTOCOL


def test_bad_door_size_names_field(repo):
    data = copy.deepcopy(_mapping(repo))
    data["task"]["door"]["size"] = [2.0, 0.8]
    with pytest.raises(ConfigError) as exc:
        P.from_mapping(data, PROTOCOL)
    assert exc.value.field == "task.door.size"


# ------------------------------------------------------------------------------ pybullet door
class BareWorld:
    """The two things DoorSpec.build needs from lab.sim.world.World: ``call`` in its client and the
    table (a plane at z = 0), with gravity on and 1 kHz steps."""

    def __init__(self, dt=1e-3):
        import pybullet as pb
        self.pb, self.dt = pb, dt
        self.client = pb.connect(pb.DIRECT)
        self.call(pb.setGravity, 0.0, 0.0, -9.81)
        self.call(pb.setTimeStep, dt)
        plane = self.call(pb.createCollisionShape, pb.GEOM_PLANE)
        self.table = self.call(pb.createMultiBody, baseMass=0.0, baseCollisionShapeIndex=plane)

    def call(self, fn, *args, **kwargs):
        return fn(*args, physicsClientId=self.client, **kwargs)

    def close(self):
        self.pb.disconnect(self.client)


@pytest.fixture
def bare_door(repo):
    from lab.sim.objects.door import DoorSpec
    spec = DoorSpec.from_task(P.load(repo / PROTOCOL).task)
    world = BareWorld()
    body, link = spec.build(world)
    yield spec, world, body, link
    world.close()


def test_sim_door_matches_the_planner_geometry(bare_door):
    import casadi as ca
    from planners.objects.door import DoorGeometry
    spec, world, body, link = bare_door
    pb = world.pb
    l, w, d = spec.size
    xh, yh = spec.hinge
    assert link == 0 and spec.start_pose().tolist() == [0.0]
    lo, hi = world.call(pb.getAABB, body, link)
    np.testing.assert_allclose(lo, [xh - w, yh - d / 2, 0.0], atol=1e-6)
    np.testing.assert_allclose(hi, [xh, yh + d / 2, l], atol=1e-6)
    # opened by 0.7 rad: the slab's face is where the planner's door puts it
    theta, tool_radius = 0.7, 0.025
    world.call(pb.resetJointState, body, link, theta, 0.0)
    assert spec.pose(world) == pytest.approx([theta])
    geo = DoorGeometry(xh, yh, spec.yaw, w, d)
    n, t = (np.asarray(ca.DM(a), float).ravel() for a in geo.axes(theta))
    _, orn = world.call(pb.getLinkState, body, link, computeForwardKinematics=True)[4:6]
    R = np.asarray(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
    np.testing.assert_allclose(R[:, 0], t, atol=1e-7)          # link x: along the face
    np.testing.assert_allclose(R[:, 1], -n, atol=1e-7)         # link y: towards the robot
    # a point half a head in front of the face at ψ = 0.5: the planner's φ is 0 there and
    # pybullet's closest point of the slab is one head radius away
    tool = np.r_[xh, yh, 0.0] - 0.5 * t - (d / 2 + tool_radius) * n + [0, 0, 0.3]
    phi = float(ca.DM(geo.gap(ca.DM(tool), theta, tool_radius)))
    assert phi == pytest.approx(0.0, abs=1e-12)
    probe = world.call(pb.createMultiBody, baseMass=0.0, baseCollisionShapeIndex=world.call(
        pb.createCollisionShape, pb.GEOM_SPHERE, radius=1e-3), basePosition=tool.tolist())
    pts = world.call(pb.getClosestPoints, probe, body, 1.0, -1, link)
    assert min(p[8] for p in pts) + 1e-3 == pytest.approx(tool_radius, abs=1e-6)
    assert spec.push_direction == pytest.approx((0.0, -1.0, 0.0))


def test_sim_door_inertia_is_5_23_about_the_hinge(bare_door):
    spec, world, body, link = bare_door
    pb = world.pb
    inertia = door_inertia_5_23(spec.mass, spec.size[1], spec.size[2])
    assert spec.inertia == pytest.approx(inertia) and inertia == pytest.approx(3.203125)
    world.call(pb.changeDynamics, body, link, jointDamping=0.0)   # the torque alone
    world.call(pb.setJointMotorControl2, body, link, pb.TORQUE_CONTROL, force=10.0)
    world.call(pb.stepSimulation)
    assert spec.rate(world) / world.dt == pytest.approx(10.0 / inertia, rel=1e-9)


def test_sim_door_free_swing_decays_at_the_damping_rate(bare_door):
    """θ̇(t) = θ̇_0 e^{−c t / I} and θ(t) = I θ̇_0 / c (1 − e^{−c t / I}) (5.22) with no push;
    gravity (on) has no moment about the vertical hinge and the slab never touches the floor."""
    spec, world, body, link = bare_door
    pb = world.pb
    w0, c, inertia = 1.2, spec.damping, spec.inertia
    world.call(pb.resetJointState, body, link, 0.0, w0)
    worst_rate, worst_angle = 0.0, 0.0
    for i in range(1, 2001):
        world.call(pb.stepSimulation)
        t = i * world.dt
        decay = math.exp(-c * t / inertia)
        worst_rate = max(worst_rate, abs(spec.rate(world) - w0 * decay))
        worst_angle = max(worst_angle, abs(spec.pose(world)[0] - w0 * inertia / c * (1 - decay)))
    # explicit damping in 1 ms steps: θ̇_0 (1 − cΔt/I)^n, within (c/I)² Δt t / 2 of the exponential
    assert worst_rate <= 1e-3 * w0
    assert worst_angle <= 1e-3
    assert spec.rate(world) == pytest.approx(w0 * (1 - c * world.dt / inertia) ** 2000, rel=1e-9)
    assert spec.speed(world) == pytest.approx(abs(spec.rate(world)) * math.hypot(0.8, 0.025))
    assert not world.call(pb.getContactPoints, world.table, body)
    # a door without damping would have kept 1.2 rad/s: the test can tell
    assert spec.rate(world) < 0.6 * w0


def test_sim_door_from_task_takes_the_perturbation(repo):
    from lab.protocol.config import Perturbation
    from lab.sim.objects.door import DoorSpec
    task = P.load(repo / PROTOCOL).task
    spec = DoorSpec.from_task(task, None, Perturbation(mu_s=0.1, mass=16.0, offset=(0.01, -0.02),
                                                      yaw_offset=0.03, force_noise=0.0))
    assert spec.mass == 16.0 and spec.damping == task.door.damping
    assert spec.hinge == pytest.approx((task.door.hinge[0] + 0.01, task.door.hinge[1] - 0.02))
    assert spec.yaw == pytest.approx(task.door.yaw + 0.03)
    assert spec.start_pose().tolist() == [0.0]
