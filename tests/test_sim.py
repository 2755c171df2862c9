"""The pybullet world, the simulated experiments exp1–3 and the restitution ablation (§6.2).

World checks are physics against closed forms (pinocchio's model, Coulomb sliding, breakaway);
experiment checks track the planned trajectories, planned once per session (conftest).
"""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest
import yaml

from drivers.plant import JointPlant
from lab.control.controller import ControllerConfig
from lab.planning import experiment
from lab.protocol import protocol as P
from lab.sim import sim as S
from lab.sim.objects.block import BlockSpec
from lab.sim.world import GRAVITY, World, WorldError
from planners import plan as plan_file
from planners.plan import PlanError
from planners.problem import build_robot
from planners.schema import ConfigError

EXPERIMENTS = ("exp1", "exp2", "exp3")
MODELS = ("free", "planar")


@pytest.fixture(scope="module")
def proto(repo):
    return P.load(repo / "protocols" / "exp2.yaml")


@pytest.fixture
def world(proto):
    with World(proto.robot, BlockSpec.from_task(proto.task)) as w:
        yield w


def hold(world, robot_model, seconds):
    """Gravity compensation plus a stiff PD at the start pose."""
    q0 = np.array(world.robot_cfg.q_start)
    for _ in range(int(round(seconds / world.dt))):
        q, v, _ = world.joint_state()
        world.set_torques(robot_model.gravity(q) + 50 * (q0 - q) - 5 * v)
        world.step()


# -- the world -----------------------------------------------------------------------------
def test_world_is_a_joint_plant_with_j6_locked(world):
    assert isinstance(world, JointPlant)
    assert world.n_joints == 5 and world.joint_names == ("J1", "J2", "J3", "J4", "J5")
    movable = [i for i in range(pb.getNumJoints(world.robot, physicsClientId=world.client))
               if pb.getJointInfo(world.robot, i, physicsClientId=world.client)[2]
               != pb.JOINT_FIXED]
    assert movable == world.joint_ids                  # J6 is a fixed joint: locked
    q, v, tau = world.joint_state()
    np.testing.assert_allclose(q, world.robot_cfg.q_start)
    assert not v.any() and not tau.any()
    shapes = pb.getCollisionShapeData(world.robot, world.tool_link, physicsClientId=world.client)
    assert len(shapes) == 1 and shapes[0][2] == pb.GEOM_SPHERE
    assert shapes[0][3][0] == pytest.approx(world.robot_cfg.tool_radius)


def test_arm_dynamics_and_kinematics_match_the_planner(world, proto):
    """pybullet's M q̈ + b + g and tool frame equal pinocchio's on the planner's reduced model."""
    model = build_robot(proto.robot)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(model.q_lower, model.q_upper) * 0.8
        v, a = rng.normal(0, 2, 5), rng.normal(0, 5, 5)
        np.testing.assert_allclose(world.inverse_dynamics(q, v, a), model.rnea(q, v, a),
                                   atol=1e-9)
        world.reset(q)
        # (pybullet's link states are single precision)
        np.testing.assert_allclose(world.tool_position(), model.fk_tool(q), atol=1e-6)


def test_gravity_compensation_holds_the_arm(world, proto):
    model = build_robot(proto.robot)
    for _ in range(1000):
        q, _, _ = world.joint_state()
        world.set_torques(model.gravity(q))
        world.step()
    q, v, tau = world.joint_state()
    np.testing.assert_allclose(q, proto.robot.q_start, atol=1e-6)
    np.testing.assert_allclose(tau, model.gravity(q), atol=1e-6)
    assert world.t == pytest.approx(1.0) and world.steps == 1000


def test_torques_are_clipped_at_the_limit(world):
    world.set_torques([100.0, -100.0, 5.0, 31.0, -29.0])
    world.step()
    np.testing.assert_array_equal(world.joint_state()[2], [30.0, -30.0, 5.0, 30.0, -29.0])
    with pytest.raises(ValueError, match="5 torques"):
        world.set_torques([1.0, 2.0])
    with pytest.raises(ValueError, match="non-finite"):
        world.set_torques([np.nan] * 5)


def test_control_period_is_whole_physics_steps(proto):
    with World(proto.robot, BlockSpec.from_task(proto.task), physics_dt=2.5e-4,
               control_dt=1e-3) as w:
        assert w.substeps == 4 and w.dt == pytest.approx(1e-3)
        w.step()
        assert w.t == pytest.approx(1e-3)
    with pytest.raises(WorldError, match="whole multiple"):
        World(proto.robot, BlockSpec.from_task(proto.task), physics_dt=1e-3, control_dt=1.5e-3)


@pytest.mark.parametrize("model", MODELS)
def test_block_placement_size_and_yaw(proto, model):
    task = replace(proto.task, block=replace(proto.task.block, yaw=0.3))
    spec = BlockSpec.from_task(task, offset=(0.02, -0.01), yaw_offset=0.05)
    with World(proto.robot, spec, block_model=model) as w:
        x, y, th = w.block_pose()
        assert (x, y) == pytest.approx((0.02, -0.675), abs=1e-6) and th == pytest.approx(0.35)
        aabb = pb.getAABB(w.body, w.link, physicsClientId=w.client)
        assert aabb[1][2] - aabb[0][2] == pytest.approx(0.29, abs=2e-3)
        # resting on the table (free) or floating 1 mm above it (planar)
        assert -1e-3 < w.block_height() - 0.145 < 2e-3


@pytest.mark.parametrize("model", MODELS)
def test_block_slides_as_coulomb_predicts(proto, model):
    """v0 = 1.2 m/s along the push: stops after v0²/(2 μ g), straight and upright."""
    mu, v0 = 0.13, 1.2
    with World(proto.robot, BlockSpec.from_task(proto.task, mu=0.4), block_model=model) as w:
        w.set_block_properties(mu=mu, mass=2.0)          # per-repetition change, as the runner
        model_ = build_robot(proto.robot)
        hold(w, model_, 0.05)                             # let the box settle on the table
        y0 = w.block_pose()[1]
        w.set_block_velocity((0.0, -v0))
        hold(w, model_, 1.2)
        x, y, th = w.block_pose()
        assert y0 - y == pytest.approx(v0 ** 2 / (2 * mu * GRAVITY), rel=0.01)
        assert abs(x) < 1e-3 and abs(th) < 5e-3 and w.block_tilt() < 1e-3
        assert w.block_speed() < 1e-3


@pytest.mark.parametrize("model", MODELS)
def test_breakaway_at_mu_m_g(proto, model):
    """A horizontal pull at the COM below F_s = μ m g does not move the block, above it does
    with a = (F − F_s)/m."""
    spec = BlockSpec.from_task(proto.task)
    mass = 2.0
    f_s = spec.mu * mass * GRAVITY
    for factor, moves in ((0.9, False), (1.2, True)):
        with World(proto.robot, spec, block_model=model) as w:
            w.set_block_properties(mass=mass)
            model_ = build_robot(proto.robot)
            hold(w, model_, 0.05)
            y0, T = w.block_pose()[1], 0.3
            for _ in range(int(T / w.dt)):
                pos = pb.getLinkState(w.body, w.link, physicsClientId=w.client)[0] \
                    if w.link >= 0 else \
                    pb.getBasePositionAndOrientation(w.body, physicsClientId=w.client)[0]
                pb.applyExternalForce(w.body, w.link, (0, -factor * f_s, 0), pos,
                                      pb.WORLD_FRAME, physicsClientId=w.client)
                q, v, _ = w.joint_state()
                w.set_torques(model_.gravity(q))
                w.step()
            moved = y0 - w.block_pose()[1]
            if moves:
                a = (factor - 1) * f_s / mass
                assert moved == pytest.approx(0.5 * a * T ** 2, rel=0.05)
            else:
                assert abs(moved) < 2e-4


@pytest.mark.parametrize("model", MODELS)
def test_place_remove_and_contact_force_on_the_tool(proto, model):
    """The runner's block handling, and the force a tool sensor would read: the block placed
    2 mm into the tool's head pushes the tool back along +y (the push normal is −y)."""
    with World(proto.robot, BlockSpec.from_task(proto.task), block_model=model) as w:
        w.place_block((0.03, -0.9), 0.2)
        assert w.block_pose() == pytest.approx((0.03, -0.9, 0.2), abs=1e-6)
        w.remove_block()
        assert np.linalg.norm(w.block_pose()[:2] - (0.0, -0.665)) > 5.0
        tool = w.tool_position()
        face_y = tool[1] - proto.robot.tool_radius + 0.002
        w.place_block((tool[0], face_y - proto.task.block.size[0] / 2), 0.0)
        model_ = build_robot(proto.robot)
        w.set_torques(model_.gravity(w.joint_state()[0]))
        w.step()
        f = w.contact_force_on_tool()
        assert w.last_normal_force > 1.0
        assert f[1] == pytest.approx(w.last_normal_force, rel=1e-3)
        assert abs(f[0]) < 1e-3 * f[1] and abs(f[2]) < 1e-3 * f[1]


def test_unknown_block_model_and_locked_joint(proto):
    with pytest.raises(WorldError, match="block_model"):
        World(proto.robot, BlockSpec.from_task(proto.task), block_model="soft")
    bad = replace(proto.robot, locked_joints={"J9": 0.0})
    with pytest.raises(WorldError, match="J9"):
        World(bad, BlockSpec.from_task(proto.task))


def test_the_emulated_rig_drives_the_world(proto):
    """The world sits under drivers.emulators.EmulatedRig like any JointPlant: drives not in
    motor mode give no torque, so the arm falls under gravity while the rig steps it."""
    from drivers.emulators import EmulatedRig
    from drivers.mit_protocol import MINI_CHEETAH

    with World(proto.robot, BlockSpec.from_task(proto.task)) as w, \
            EmulatedRig(w, [(i + 1, MINI_CHEETAH) for i in range(5)],
                        channel="test-sim-world") as rig:
        for _ in range(50):
            rig.step()
        assert w.steps == 50 and not w.joint_state()[2].any()
        assert w.joint_state()[0][1] > proto.robot.q_start[1] + 1e-3     # J2 sags


# -- randomisation and configuration --------------------------------------------------------
def test_randomisation_is_seeded_and_bounded():
    r = S.Randomization(mu_s=0.02, mass=0.2, placement=0.01, yaw=0.05, force_noise=0.5)
    a, b = (r.sample(np.random.default_rng(5), 0.13, 1.4) for _ in range(2))
    assert a == b
    assert a != r.sample(np.random.default_rng(6), 0.13, 1.4)
    for seed in range(50):
        p = r.sample(np.random.default_rng(seed), 0.13, 1.4)
        assert abs(p.mu_s - 0.13) <= 0.02 and abs(p.mass - 1.4) <= 0.2
        assert max(map(abs, p.offset)) <= 0.01 and abs(p.yaw_offset) <= 0.05
    nominal = S.Randomization().sample(np.random.default_rng(1), 0.13, 1.4)
    assert nominal == S.Perturbation(0.13, 1.4, (0.0, 0.0), 0.0, 0.0)


def test_protocol_sim_section(tmp_path, repo):
    shipped = P.load(repo / "protocols" / "exp1.yaml").sim
    assert shipped == S.SimConfig(randomization=S.Randomization(force_noise=0.5))
    data = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    data["sim"] = {"block_model": "planar", "mu_s": 0.2, "physics_rate_hz": 4000,
                   "randomization": {"placement": 0.01, "force_noise": 1.0}}
    (tmp_path / "ok.yaml").write_text(yaml.safe_dump(data))
    sim = P.load(tmp_path / "ok.yaml").sim
    assert sim.block_model == "planar" and sim.mu_s == 0.2
    assert sim.randomization == S.Randomization(placement=0.01, force_noise=1.0)
    for section, field, message in (({"block_model": "soft"}, "sim.block_model", "not allowed"),
                                    ({"physics_rate_hz": 1500}, "sim.physics_rate_hz",
                                     "whole multiple"),
                                    ({"randomization": {"mass": -1}}, "sim.randomization.mass",
                                     "out of range")):
        data["sim"] = section
        path = tmp_path / "bad.yaml"
        path.write_text(yaml.safe_dump(data))
        with pytest.raises(ConfigError) as exc:
            P.load(path)
        assert str(path) in str(exc.value) and f"'{field}'" in str(exc.value)
        assert message in str(exc.value)


# -- the experiments -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def outcomes(solved_plans):
    """Each experiment's plan tracked once per block model, with the protocol's defaults."""
    out = {}
    for name in EXPERIMENTS:
        proto, _, plan = solved_plans[name]
        assert plan.usable, f"{name}: the planner did not solve it ({plan.status})"
        for model in MODELS:
            out[name, model] = S.simulate(plan, proto.robot, proto.task, proto.controller,
                                          replace(proto.sim, block_model=model))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", EXPERIMENTS)
def test_block_comes_to_rest_upright_inside_the_window(outcomes, name):
    out = outcomes[name, "free"]
    assert out.at_rest and out.simulated_time_s < out.horizon_s + 3.0
    assert out.upright, f"block tipped: max tilt {out.max_tilt_rad:.2f} rad"
    assert out.within_target, (f"final {out.final_object_pose.round(3)}, plan "
                               f"{out.planned_final_object_position.round(3)}")


@pytest.mark.slow
@pytest.mark.parametrize("name", EXPERIMENTS)
@pytest.mark.parametrize("model", MODELS)
def test_contact_impulse_within_25_percent_of_the_plan(outcomes, name, model):
    out = outcomes[name, model]
    assert out.impulse_plan_Ns > 1.0
    assert 0.75 <= out.impulse_ratio <= 1.25, (out.impulse_sim_Ns, out.impulse_plan_Ns)
    # the force is measured where the plan has contact, not all along
    assert 0 < np.count_nonzero(out.normal_force) * (out.t[1] - out.t[0]) < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("name", EXPERIMENTS)
def test_planar_block_momentum_equals_the_measured_impulse(outcomes, solved_plans, name):
    """Planar block: m v after the last contact = ∫F_n dt (along n) − μ m g × sliding time
    before; checks the force measurement of getContactPoints against the block's motion."""
    out = outcomes[name, "planar"]
    proto = solved_plans[name][0]
    dt = out.t[1] - out.t[0]
    last = int(np.flatnonzero(out.normal_force)[-1]) + 1
    y = out.object_pose[:, 1]
    v_after = -(y[last + 1] - y[last]) / dt
    moving = np.flatnonzero(np.abs(np.diff(y[:last + 1])) > 1e-7)
    f_s = proto.task.block.mu_s * proto.task.block.mass * GRAVITY
    expected = out.impulse_sim_Ns - f_s * len(moving) * dt
    assert proto.task.block.mass * v_after == pytest.approx(expected, rel=0.05)


@pytest.mark.slow
def test_controller_never_commands_beyond_the_limits(outcomes, solved_plans):
    for out in outcomes.values():
        assert np.all(out.max_abs_torque <= out.torque_limit)
    proto, _, plan = solved_plans["exp2"]
    stiff = ControllerConfig(kp=tuple(10 * k for k in proto.controller.kp),
                             kd=tuple(10 * k for k in proto.controller.kd))
    out = S.simulate(plan, proto.robot, proto.task, stiff, proto.sim)
    assert out.saturated_steps > 0                       # it does saturate ...
    assert np.any(out.max_abs_torque == out.torque_limit)   # ... exactly at the limit
    assert np.all(np.abs(out.tau) <= out.torque_limit)


@pytest.mark.slow
def test_same_seed_same_outcome(solved_plans):
    proto, _, plan = solved_plans["exp3"]
    sim = replace(proto.sim, randomization=S.Randomization(
        mu_s=0.01, mass=0.1, placement=0.005, yaw=0.02, force_noise=0.5))
    a, b, c = (S.simulate(plan, proto.robot, proto.task, proto.controller, sim, seed=s)
               for s in (7, 7, 8))
    assert np.array_equal(a.final_object_pose, b.final_object_pose)       # bitwise
    assert np.array_equal(a.q, b.q) and np.array_equal(a.normal_force_measured,
                                                       b.normal_force_measured)
    assert a.perturbation == b.perturbation != c.perturbation
    assert not np.array_equal(a.final_object_pose, c.final_object_pose)
    noise = a.normal_force_measured - a.normal_force
    assert np.std(noise) == pytest.approx(0.5, rel=0.1)


@pytest.mark.slow
def test_outcome_reports_what_lab_sim_prints(outcomes):
    s = outcomes["exp3", "free"].summary()
    for key in ("final_object_pose", "planned_final_object_position", "error_m", "within_target",
                "impulse_plan_Ns", "impulse_sim_Ns", "max_tracking_error_rad",
                "sim_wall_time_s", "simulated_time_s"):
        assert key in s
    assert len(s["final_object_pose"]) == 3 and len(s["max_tracking_error_rad"]) == 5
    json.dumps(s)
    out = outcomes["exp3", "free"]
    assert out.error_m == pytest.approx(np.linalg.norm(
        out.final_object_pose[:2] - out.planned_final_object_position))
    assert 0 < out.sim_wall_time_s < 30 and out.simulated_time_s >= out.horizon_s


def test_refuses_an_unusable_plan_before_any_motion(solved_plans, monkeypatch):
    proto, _, plan = solved_plans["exp3"]
    import lab.sim.world

    def no_world(*a, **k):
        raise AssertionError("a world was built for a plan that must not run")

    monkeypatch.setattr(lab.sim.world, "World", no_world)
    with pytest.raises(PlanError, match="'status'.*infeasible.*must not be run"):
        S.simulate(replace(plan, status="infeasible"), proto.robot, proto.task)
    moved = replace(proto.task, block=replace(proto.task.block, start=(0.1, -0.665)))
    with pytest.raises(PlanError, match="task.block.start"):
        S.simulate(plan, proto.robot, moved)
    with pytest.raises(PlanError, match="q_start"):
        S.simulate(plan, replace(proto.robot, q_start=(0.0, -1.0, 2.5, -1.05, 0.0)), proto.task)


# -- the command line -------------------------------------------------------------------------
def _lab(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lab.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_lab_sim_json(solved_plans, tmp_path, repo):
    path = plan_file.save(solved_plans["exp3"][2], tmp_path / "exp3.plan.json")
    r = _lab("sim", "protocols/exp3.yaml", "--plan", str(path), "--json", cwd=repo)
    doc = json.loads(r.stdout)                              # exactly one JSON object
    assert r.returncode == (0 if doc["success"] else 1), r.stderr
    for key in ("final_object_pose", "planned_final_object_position", "error_m", "within_target",
                "impulse_plan_Ns", "impulse_sim_Ns", "max_tracking_error_rad",
                "sim_wall_time_s", "simulated_time_s"):
        assert key in doc
    assert doc["plan_status"] == "solved" and doc["restitution"] is True
    assert doc["impulse_plan_Ns"] == pytest.approx(solved_plans["exp3"][2].impulse())


def test_lab_sim_refuses_an_unsolved_plan(solved_plans, tmp_path, repo):
    path = plan_file.save(replace(solved_plans["exp3"][2], status="max_iterations"),
                          tmp_path / "bad.plan.json")
    r = _lab("sim", "protocols/exp3.yaml", "--plan", str(path), "--json", cwd=repo)
    assert r.returncode == 2 and r.stdout == ""
    assert "Traceback" not in r.stderr
    assert str(path) in r.stderr and "'status'" in r.stderr and "max_iterations" in r.stderr
    assert "simulating" not in r.stderr                     # refused before any motion


# -- the ablation of §6.2 ---------------------------------------------------------------------
@pytest.mark.slow
def test_ablation_restitution_plan_is_the_trackable_one(solved_plans):
    """Thesis Figs 6.4/6.5, as pybullet reproduces it: both plans are solved and simulated; the
    plan with Newton's law (4.19) delivers its planned impulse and lands in the window, the plan
    without it is reproduced worse.  (The thesis's stronger outcome — without the law the block
    barely moves — is not what pybullet shows here: bench/RESULTS.md has the numbers.)"""
    proto, _, plan = solved_plans["exp1"]
    ab = experiment.ablation(proto, plans={True: plan})
    (_, with_), (plan_off, without) = ab.with_restitution, ab.without_restitution
    assert plan_off.usable and plan_off.task["restitution"] is False
    assert without is not None and with_ is not None
    assert with_.within_target and abs(with_.impulse_ratio - 1.0) <= 0.25
    assert abs(without.impulse_ratio - 1.0) > abs(with_.impulse_ratio - 1.0)
    assert without.error_m > with_.error_m
    assert [r[0] for r in ab.rows()] == ["with restitution", "without restitution"]
