"""The ball's pybullet model (lab/sim/objects/ball.py) in a bare pybullet client: it is the
planner's ball of §5.3.2 — solid-sphere inertia (5.29), rolling without slip (5.26) with the
acceleration 5/(7m) of the push (5.34), no decelerating force — and it reports what the plan's
final signals mean (ball centre x, y)."""
from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from lab.sim.objects.ball import BallSpec
from planners.tasks.push_ball_config import PushBallConfig


class _BareWorld:
    """What BallSpec.build needs of lab.sim.world.World (SPEC10 B): ``call`` in its client and a
    table plane at z = 0 with lateral friction 1 (pybullet multiplies the coefficients)."""

    def __init__(self, dt: float = 1e-3):
        self.client = pb.connect(pb.DIRECT)
        self.dt = dt
        self.call(pb.setPhysicsEngineParameter, fixedTimeStep=dt, numSolverIterations=50)
        self.call(pb.setGravity, 0.0, 0.0, -9.81)
        self.table = self.call(pb.createMultiBody, baseMass=0.0,
                               baseCollisionShapeIndex=self.call(pb.createCollisionShape,
                                                                 pb.GEOM_PLANE))
        self.call(pb.changeDynamics, self.table, -1, lateralFriction=1.0, rollingFriction=0.0,
                  spinningFriction=0.0, restitution=0.0)

    def build(self, spec):
        """What World does with the task's object: build it, keep the body it returns."""
        self.body, self.link = spec.build(self)
        return self.body, self.link

    def call(self, fn, *args, **kw):
        return fn(*args, physicsClientId=self.client, **kw)

    def step(self, n: int = 1):
        for _ in range(n):
            self.call(pb.stepSimulation)

    def close(self):
        pb.disconnect(self.client)


@pytest.fixture()
def world():
    w = _BareWorld()
    yield w
    w.close()


def _spec(direction=0.0, **ball):
    cfg = PushBallConfig(direction=direction)
    return BallSpec.from_task(cfg) if not ball else BallSpec.from_task(
        PushBallConfig(direction=direction, ball=type(cfg.ball)(**ball)))


def test_spec_from_task_and_perturbation():
    from lab.protocol.config import Perturbation, Randomization, SimConfig
    from lab.sim.objects import object_spec
    from lab.sim.objects.ball import BALL_TABLE_FRICTION
    from lab.sim.objects.base import ObjectSpec
    assert object_spec("push_ball") is BallSpec and issubclass(BallSpec, ObjectSpec)
    cfg = PushBallConfig(direction=-math.pi / 6)
    # the ball–table μ is the ball's own (not the block's μ_s) unless the sim section sets it
    assert BallSpec.from_task(cfg).mu == BALL_TABLE_FRICTION
    assert BallSpec.from_task(cfg, SimConfig(mu_s=0.9)).mu == 0.9
    assert BallSpec.nominal(cfg) == (BALL_TABLE_FRICTION, 0.43)
    rng = np.random.default_rng(3)
    drawn = BallSpec.draw(cfg, SimConfig(mu_s=0.9, randomization=Randomization(mu_s=0.1)), rng)
    assert 0.8 <= drawn.mu_s <= 1.0 and drawn.mass == 0.43
    pert = Perturbation(mu_s=0.13, mass=0.45, offset=(0.004, -0.003), yaw_offset=0.2,
                        force_noise=0.0)
    s = BallSpec.from_task(cfg, SimConfig(mu_s=0.9), pert)             # the draw's values win
    assert (s.radius, s.mass, s.mu) == (0.11, 0.45, 0.13)
    np.testing.assert_allclose(s.centre, np.asarray(cfg.ball.start) + [0.004, -0.003])
    np.testing.assert_allclose(s.start_pose(), cfg.ball.start)       # the plan's start
    np.testing.assert_allclose(s.push_direction, [-0.5, -math.sqrt(3) / 2, 0.0])
    assert BallSpec.settles is False and BallSpec.start_field == "task.ball.start"


def test_ball_rests_on_the_table_with_solid_sphere_inertia(world):
    s = _spec()
    body, link = world.build(s)
    assert link == -1
    info = world.call(pb.getDynamicsInfo, body, -1)
    assert info[0] == pytest.approx(0.43)
    np.testing.assert_allclose(info[2], [0.4 * 0.43 * 0.11 ** 2] * 3, rtol=1e-6)   # (5.29)
    world.step(500)
    np.testing.assert_allclose(s.pose(world), (0.0, -0.665), atol=1e-6)
    pos, _ = world.call(pb.getBasePositionAndOrientation, body)
    assert pos[2] == pytest.approx(0.11, abs=2e-3)                      # on the table
    assert s.speed(world) < 1e-3


@pytest.mark.parametrize("theta", [0.0, -math.pi / 6])
def test_push_through_the_centre_rolls_with_five_sevenths(world, theta):
    """F = 3 N along (sin θ, −cos θ) at the centre for 0.2 s, then nothing for 1 s:
    v = 5/(7m) F t without slip (5.34), then the same speed (no decelerating force)."""
    s = _spec(direction=theta)
    body, _ = world.build(s)
    world.step(200)                                                     # settle on the table
    start = s.pose(world)
    n = np.array(s.push_direction)
    F, T = 3.0, 0.2
    for _ in range(int(round(T / world.dt))):
        pos, _ = world.call(pb.getBasePositionAndOrientation, body)
        world.call(pb.applyExternalForce, body, -1, tuple(F * n), pos, pb.WORLD_FRAME)
        world.step()
        assert s.slip_speed(world) < 2e-3                               # (5.26) while pushed
    v_expected = 5.0 / (7.0 * 0.43) * F * T
    lin, _ = world.call(pb.getBaseVelocity, body)
    np.testing.assert_allclose(np.asarray(lin)[:2], v_expected * n[:2], rtol=1e-2, atol=2e-3)
    d_push = 0.5 * v_expected * T
    np.testing.assert_allclose(s.pose(world) - start, d_push * n[:2], atol=2e-3)
    world.step(1000)                                                    # coasting for 1 s
    lin, _ = world.call(pb.getBaseVelocity, body)
    assert np.linalg.norm(lin) == pytest.approx(v_expected, rel=1e-2)
    np.testing.assert_allclose(s.pose(world) - start, (d_push + v_expected) * n[:2], atol=5e-3)
    assert s.slip_speed(world) < 2e-3
    assert s.speed(world) == pytest.approx(2 * v_expected, rel=2e-2)    # top point: 2 v


@pytest.mark.parametrize("fraction, rolls", [(0.9, True), (1.3, False)])
def test_push_above_seven_halves_mu_m_g_skids_the_ball(world, fraction, rolls):
    """planners.objects.ball.no_slip_force against pybullet: a push through the centre of
    0.9 × 7/2 μ m g rolls the ball without slip (5.26) at 5/(7m) F t; 1.3 × skids it, its
    centre then a mass m under F less the table's μ m g — the plan's bound
    ``ball.table_friction`` is where pybullet's ball stops being the planner's."""
    from planners.objects.ball import no_slip_force
    mu = 0.3
    s = BallSpec(radius=0.11, mass=0.43, mu=mu, centre=(0.0, -0.665), direction=0.0)
    body, _ = world.build(s)
    world.step(200)
    F, T, n = fraction * no_slip_force(0.43, mu), 0.05, np.array(s.push_direction)
    assert no_slip_force(0.43, mu) == pytest.approx(3.5 * mu * 0.43 * 9.81)
    slip = 0.0
    for _ in range(int(round(T / world.dt))):
        pos, _ = world.call(pb.getBasePositionAndOrientation, body)
        world.call(pb.applyExternalForce, body, -1, tuple(F * n), pos, pb.WORLD_FRAME)
        world.step()
        slip = max(slip, s.slip_speed(world))
    lin, _ = world.call(pb.getBaseVelocity, body)
    rolling_speed = 5.0 / (7.0 * 0.43) * F * T
    if rolls:
        assert slip < 2e-3
        assert np.linalg.norm(lin) == pytest.approx(rolling_speed, rel=1e-2)
    else:
        assert slip > 0.05
        assert np.linalg.norm(lin) == pytest.approx((F - mu * 0.43 * 9.81) * T / 0.43, rel=3e-2)


# ------------------------------------------------------------------------- plan tracked in pybullet
@pytest.mark.slow
@pytest.mark.parametrize("name", ["ball", "ball_30"])
def test_planned_strike_rolls_the_ball_to_its_target_in_pybullet(protocol_plans, name):
    """Issue 10's done-when: the plan of each §5.3.2 task, tracked by the controller (4.13)–(4.15)
    in pybullet (sphere rolling on the table, frictionless tool), leaves the ball within 2 cm of
    its target at T, struck by the tool only, along θ_desired."""
    from lab.sim.sim import simulate
    proto, _, plan = protocol_plans.plan(name)   # as lab.planning.experiment.plan_protocol plans it
    assert plan.status == "solved"
    out = simulate(plan, proto.robot, proto.task, proto.controller, proto.sim, seed=0)
    c = proto.task
    error = np.linalg.norm(out.final_object_pose - c.target())
    assert error <= 0.02, out.summary()
    assert out.success and not out.must_settle and out.simulated_time_s == pytest.approx(1.5)
    # it rolled along θ_desired: sideways of the line through its start by less than 5 mm
    n = np.array([math.sin(c.direction), -math.cos(c.direction)])
    d = out.final_object_pose - np.asarray(c.ball.start)
    assert abs(d[0] * n[1] - d[1] * n[0]) <= 0.005
    # what it was given: the planned impulse within 10 % (a rigid contact for the plan's ZOH λ)
    assert out.impulse_ratio == pytest.approx(1.0, abs=0.10)
