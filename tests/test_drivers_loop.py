"""Full loop: 5 emulated drives on the virtual bus, IdealJointPlant, PD tracking
of a sinusoid; error compared with the closed-loop frequency response."""

import math

import numpy as np
import pytest

from drivers.drive_bus import DriveBus
from drivers.emulators import EmulatedRig
from drivers.mit_protocol import MINI_CHEETAH as M
from drivers.plant import IdealJointPlant
from drivers.testing import example_config
from lab.control.clock import SimClock

I, KP, KD = 0.05, 100.0, 2.0           # kg m^2, N m/rad, N m s/rad
W = 2 * math.pi * 1.0                  # 1 Hz
AMP = 0.1 * (np.arange(5) + 2)         # 0.2 .. 0.6 rad
RATE = 1000.0


def run_loop(seconds: float, feedforward: bool):
    cfg = example_config(5)
    plant = IdealJointPlant(5, inertia=I, dt=1 / RATE)
    clock = SimClock(RATE)
    rig = EmulatedRig.from_config(plant, cfg, clock=clock)
    bus = DriveBus(cfg, on_sent=rig.on_sent, time_ns=clock.now_ns)
    err, q_reply, q_true = [], [], []
    try:
        bus.configure()
        bus.arm()
        for _ in range(int(seconds * RATE)):
            t = clock.now_s()
            q_ref, v_ref = AMP * np.sin(W * t), AMP * W * np.cos(W * t)
            tau_ff = -I * AMP * W * W * np.sin(W * t) if feedforward else 0.0
            q_before = plant.q.copy()
            r = bus.cycle_arrays(q_ref, v_ref, KP, KD, tau_ff)
            q_reply.append(r.q)
            q_true.append(q_before)
            err.append(AMP * np.sin(W * clock.now_s()) - plant.q)
        bus.disarm()
        assert rig.all_in_safe_state()
    finally:
        bus.close()
        rig.close()
    return np.array(err), np.array(q_reply), np.array(q_true)


def test_pd_tracking_matches_closed_loop_response():
    err, q_reply, q_true = run_loop(2.0, feedforward=False)
    # I e'' + KD e' + KP e = I q_ref''  =>  |e| = A I w^2 / |KP - I w^2 + j KD w|
    theory = AMP * I * W**2 / math.hypot(KP - I * W**2, KD * W)      # 4.0e-3 .. 1.2e-2 rad
    quant = M.p_step + KD * M.v_step / KP                              # truncation bias, ~1e-3
    measured = np.abs(err[-1000:]).max(axis=0)                         # last full period
    assert np.all(measured >= 0.97 * theory), (measured, theory)
    assert np.all(measured <= 1.03 * theory + quant), (measured, theory)
    assert measured.max() < 0.0135
    # replies are the pre-step state quantised to one position step
    assert np.abs(q_reply - q_true).max() <= M.p_step


def test_inertia_feedforward_leaves_only_quantisation_error():
    err, _, _ = run_loop(2.0, feedforward=True)
    bound = M.p_step + (KD * M.v_step + M.t_step) / KP                 # 1.1e-3 rad
    measured = np.abs(err[-1000:]).max()
    assert measured <= bound, measured
    pd_theory = AMP[0] * I * W**2 / math.hypot(KP - I * W**2, KD * W)
    assert measured < 0.25 * pd_theory


def test_simulated_rig_is_deterministic():
    a = run_loop(0.3, feedforward=False)
    b = run_loop(0.3, feedforward=False)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_zero_position_frame_shifts_reported_position():
    cfg = example_config(2)
    plant = IdealJointPlant(2, q0=[0.7, -0.2])
    rig = EmulatedRig.from_config(plant, cfg)
    bus = DriveBus(cfg, on_sent=rig.on_sent)
    try:
        bus.configure()
        before = bus.read_states()
        assert before.q == pytest.approx([0.7, -0.2], abs=M.p_step)
        bus.set_zero_position(["j1"])
        after = bus.read_states()
        assert after.q == pytest.approx([0.0, -0.2], abs=M.p_step)
        assert rig.emulator(1).kinds()[-3:] == ["exit_motor_mode", "zero_position",
                                                "exit_motor_mode"]
    finally:
        bus.close()
        rig.close()
