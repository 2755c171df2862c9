"""Tracking controller (4.13)–(4.15): the law, ZOH/linear references, saturation, the integral
term, the MIT-mode split, the protocol section, and closed-loop tracking on a JointPlant."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from drivers.mit_protocol import MitCommand, drive_torque
from drivers.plant import IdealJointPlant
from lab.control.controller import GAZEBO_KD, GAZEBO_KP, ControllerConfig, TrackingController
from lab.protocol import protocol as P
from planners.plan import Plan
from planners.schema import ConfigError

N, NR = 6, 5


def synthetic_plan(tau_scale: float = 1.0) -> Plan:
    """A 5-joint plan with distinct values at every stage (sinusoids), 0.1 s stages."""
    t = np.arange(N) * 0.1
    k = np.arange(1, NR + 1)
    q = 0.3 * np.sin(np.outer(t, k))
    v = 0.3 * np.cos(np.outer(t, k)) * k
    tau = tau_scale * (np.outer(np.arange(N), np.ones(NR)) + k)
    z = np.zeros(N)
    return Plan(t=t, tau=tau, q=q, v=v, q_obj=np.zeros((N, 3)), v_obj=np.zeros((N, 3)),
                lam=z, friction=z, phi=z, psi=z, joint_names=tuple(f"J{i}" for i in k),
                object_coordinates=("x", "y", "yaw"), status="solved",
                signals={"block_x": z, "block_y": z})


def test_defaults_are_the_thesis_gazebo_gains():
    c = ControllerConfig()
    assert c.kp == GAZEBO_KP == (20.0, 50.0, 50.0, 50.0, 50.0)
    assert c.kd == GAZEBO_KD == (10.0, 15.0, 15.0, 1.0, 1.0)
    assert c.ki == () and c.rate_hz == 1000.0 and c.dt == pytest.approx(1e-3)


def test_law_4_13_with_zoh_torque_and_linear_references():
    plan = synthetic_plan()
    ctrl = TrackingController(plan, ControllerConfig(), tau_max=1e3)
    kp, kd = np.array(GAZEBO_KP), np.array(GAZEBO_KD)
    rng = np.random.default_rng(1)
    for t in (0.0, 0.05, 0.1, 0.1999, 0.37):
        k = int(np.floor(t / 0.1 + 1e-12))
        s = (t - plan.t[k]) / 0.1
        q_ref = plan.q[k] + s * (plan.q[k + 1] - plan.q[k])                     # (4.15)
        v_ref = plan.v[k] + s * (plan.v[k + 1] - plan.v[k])
        q, v = q_ref + rng.normal(0, 0.01, NR), v_ref + rng.normal(0, 0.1, NR)
        expected = plan.tau[k] + kp * (q_ref - q) + kd * (v_ref - v)          # (4.13), (4.14)
        np.testing.assert_allclose(ctrl.torque(t, q, v), expected, rtol=0, atol=1e-12)


def test_holds_the_last_reference_after_the_horizon():
    plan = synthetic_plan()
    ctrl = TrackingController(plan, ControllerConfig(), tau_max=1e3)
    q = plan.q[-1] + 0.01
    tau = ctrl.torque(plan.horizon + 2.0, q, np.zeros(NR))
    np.testing.assert_allclose(tau, plan.tau[-1] + np.array(GAZEBO_KP) * (-0.01)
                               + np.array(GAZEBO_KD) * plan.v[-1], atol=1e-12)


def test_saturates_and_never_commands_beyond_the_limits():
    plan = synthetic_plan(tau_scale=10.0)               # feed-forward alone up to 60 N·m
    limits = np.array([30.0, 30.0, 20.0, 10.0, 5.0])
    ctrl = TrackingController(plan, ControllerConfig(kp=(1e4,) * NR, kd=(1e3,) * NR), limits)
    rng = np.random.default_rng(0)
    worst = np.zeros(NR)
    for j in range(500):
        t = j * 1e-3
        tau = ctrl.torque(t, rng.normal(0, 1, NR), rng.normal(0, 10, NR))
        assert np.all(np.abs(tau) <= limits)
        worst = np.maximum(worst, np.abs(tau))
    np.testing.assert_array_equal(worst, limits)         # the limit is reached, exactly
    assert ctrl.saturated_steps == 500


def test_integral_term_accumulates_and_is_bounded():
    plan = synthetic_plan()
    ki = (2.0, 0.0, 0.0, 0.0, 0.0)
    cfg = ControllerConfig(kp=(0.0,) * NR, kd=(0.0,) * NR, ki=ki, integral_limit=0.5)
    ctrl = TrackingController(plan, cfg, tau_max=1e3)
    q = plan.q[0] - 0.1                                   # constant error 0.1 rad on J1
    t = 0.0                                               # stage 0 reference, t held
    tau1 = ctrl.torque(t, q, plan.v[0])
    assert tau1[0] - plan.tau[0, 0] == pytest.approx(2.0 * 0.1 * 1e-3)
    for _ in range(10_000):                               # 10 s: 2·0.1·10 = 2 N·m unbounded
        tau = ctrl.torque(t, q, plan.v[0])
    assert tau[0] - plan.tau[0, 0] == pytest.approx(0.5)   # anti-windup bound
    np.testing.assert_allclose(tau[1:], plan.tau[0, 1:])
    ctrl.reset()
    assert ctrl.torque(t, q, plan.v[0])[0] == pytest.approx(tau1[0])


def test_drive_command_split_reproduces_the_torque_law():
    """What a drive computes from (p_ref, v_ref, kp, kd, tau_ff) equals the host's law (4.13),
    integral included, as long as nothing saturates."""
    plan = synthetic_plan()
    cfg = ControllerConfig(ki=(0.5,) * NR)
    host, drive = (TrackingController(plan, cfg, tau_max=1e3) for _ in range(2))
    rng = np.random.default_rng(2)
    for j in range(200):
        t = j * 1e-3
        q, v = plan.q[0] + rng.normal(0, 0.02, NR), rng.normal(0, 0.2, NR)
        cmd = drive.drive_command(t, q)
        on_drive = np.array([drive_torque(MitCommand(cmd.p_ref[i], cmd.v_ref[i], cmd.kp[i],
                                                     cmd.kd[i], cmd.tau_ff[i]), q[i], v[i])
                             for i in range(NR)])
        np.testing.assert_allclose(on_drive, host.torque(t, q, v), atol=1e-10)


def test_drive_command_feed_forward_is_clipped():
    plan = synthetic_plan(tau_scale=10.0)
    ctrl = TrackingController(plan, ControllerConfig(), tau_max=12.0)
    cmd = ctrl.drive_command(0.45, plan.q[4])
    assert np.all(np.abs(cmd.tau_ff) <= 12.0) and np.max(np.abs(cmd.tau_ff)) == 12.0


def test_tracks_a_plan_on_a_joint_plant():
    """Closed loop at 1 kHz on the drivers' IdealJointPlant: the law drives any JointPlant.
    Rest-to-rest cubic on a 21-stage grid, feed-forward τ = I q̈ at the stages."""
    T, n, inertia = 1.0, 21, 0.05
    t = np.linspace(0.0, T, n)
    s = t / T
    A = np.array([0.5, -0.3, 0.8, 0.2, -0.6])
    plan = synthetic_plan()
    plan = Plan(**{**plan.__dict__, "t": t, "q": np.outer(3 * s**2 - 2 * s**3, A),
                   "v": np.outer((6 * s - 6 * s**2) / T, A),
                   "tau": inertia * np.outer((6 - 12 * s) / T**2, A),
                   "q_obj": np.zeros((n, 3)), "v_obj": np.zeros((n, 3)),
                   **{k: np.zeros(n) for k in ("lam", "friction", "phi", "psi")}})
    plan.tau[-1] = 0.0                       # held at rest at the end (no gravity here)
    plant = IdealJointPlant(NR, inertia=inertia, q0=plan.q[0], v0=plan.v[0])
    ctrl = TrackingController(plan, ControllerConfig(), tau_max=30.0)
    err = 0.0
    for j in range(int(1.5 / 1e-3)):
        q, v, _ = plant.joint_state()
        tau = ctrl.torque(j * 1e-3, q, v)
        err = max(err, np.abs(ctrl.last_reference.q - q).max())
        plant.set_torques(tau)
        plant.step()
    assert err < 1e-2          # ZOH τ and chords of the cubic (4.14–4.15): a few mrad
    np.testing.assert_allclose(plant.joint_state()[0], A, atol=1e-3)   # held at the end


def test_gain_count_must_match_the_plan():
    with pytest.raises(ValueError, match="gains are for 3 joints"):
        TrackingController(synthetic_plan(), ControllerConfig(kp=(1, 2, 3), kd=(1, 2, 3)))


# -- protocol section ----------------------------------------------------------------------
def _write(tmp_path, repo, **sections):
    data = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    data.update(sections)
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_protocol_controller_section(tmp_path, repo):
    assert P.load(repo / "protocols" / "exp2.yaml").controller == ControllerConfig()
    path = _write(tmp_path, repo, controller={"kp": [110, 120, 100, 80, 80],
                                              "kd": [0.2, 0.1, 0.05, 0.15, 0.05],
                                              "ki": [0.02, 0.025, 0.015, 0.03, 0.03],
                                              "rate_hz": 500})
    proto = P.load(path)
    assert proto.controller.kp == (110, 120, 100, 80, 80) and proto.controller.rate_hz == 500
    assert proto.to_dict()["controller"]["ki"] == [0.02, 0.025, 0.015, 0.03, 0.03]


@pytest.mark.parametrize("section, field, message", [
    ({"kp": [1, 2, 3], "kd": [1, 2, 3]}, "controller.kp", "one gain per actuated joint"),
    ({"kd": [1, 2]}, "controller.kd", "one gain per joint"),
    ({"ki": [0.1]}, "controller.ki", "one gain per joint"),
    ({"kp": [1, 2, 3, 4, -5]}, "controller.kp[4]", "out of range"),
    ({"rate": 10}, "controller.rate", "unknown field"),
])
def test_protocol_controller_errors_name_file_and_field(tmp_path, repo, section, field, message):
    path = _write(tmp_path, repo, controller=section)
    with pytest.raises(ConfigError) as exc:
        P.load(path)
    assert str(path) in str(exc.value) and f"'{field}'" in str(exc.value)
    assert message in str(exc.value)


def test_integrator_timing_reads_velocity_and_torque_half_a_substep_ahead():
    """Semi-implicit Euler stores q̇_k at t_k − h_s/2 and applies τ_k over [t_k − h_s/2, …):
    with ``integrator`` timing the controller samples q̇ and τ at t + h_s/2, q at t."""
    from planners.plan import Plan, reference

    N, nr = 6, 2
    t = np.linspace(0.0, 0.5, N)
    rng = np.random.default_rng(4)
    plan = Plan(t=t, tau=rng.normal(size=(N, nr)), q=rng.normal(size=(N, nr)),
                v=rng.normal(size=(N, nr)), q_obj=np.zeros((N, 3)), v_obj=np.zeros((N, 3)),
                lam=np.zeros(N), friction=np.zeros(N), phi=np.ones(N), psi=np.zeros(N),
                joint_names=("a", "b"), object_coordinates=("x", "y", "yaw"), status="solved",
                task={"substeps": 2})
    cfg = ControllerConfig(kp=(1.0, 1.0), kd=(1.0, 1.0), ki=(0.0, 0.0))
    lead = plan.h / 4
    ctrl = TrackingController(plan, cfg, tau_max=1e3)
    assert ctrl.lead == pytest.approx(lead)
    for tq in (0.013, 0.2, 0.31):
        cmd = ctrl.drive_command(tq, np.zeros(nr))
        np.testing.assert_allclose(cmd.p_ref, reference(plan, tq).q)
        np.testing.assert_allclose(cmd.v_ref, reference(plan, tq + lead).v)
        np.testing.assert_allclose(cmd.tau_ff, reference(plan, tq + lead).tau)
    literal = TrackingController(plan, ControllerConfig(kp=(1.0, 1.0), kd=(1.0, 1.0),
                                                        ki=(0.0, 0.0), timing="stage"), 1e3)
    assert literal.lead == 0.0
    np.testing.assert_allclose(literal.drive_command(0.2, np.zeros(nr)).v_ref,
                               reference(plan, 0.2).v)
