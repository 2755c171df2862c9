"""MIT protocol: reference vector, round trips, special frames, replies, config."""

import math

import numpy as np
import pytest

from drivers.drive_config import ConfigError, DriveBusConfig
from drivers.mit_protocol import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, MINI_CHEETAH, ZERO_POSITION,
                                  DriveModel, MitCommand, MitReply, ProtocolError, drive_torque,
                                  float_to_uint, load_drive_models, pack_command, pack_reply,
                                  special_frame_kind, uint_to_float, unpack_command, unpack_reply)

REF = DriveModel("ref", -12.5, 12.5, -65.0, 65.0, 0.0, 500.0, 0.0, 5.0, -18.0, 18.0)
OTHER = DriveModel("other", -4 * math.pi, 4 * math.pi, -30.0, 30.0, 0.0, 250.0, 0.0, 2.5,
                   -48.0, 48.0)


def test_reference_vector_all_zero_command():
    assert pack_command(MitCommand(0, 0, 0, 0, 0), REF) == bytes.fromhex("7f ff 7f f0 00 00 07 ff")
    assert pack_command(MitCommand(), MINI_CHEETAH).hex() == "7fff7ff0000007ff"


def test_field_layout_bit_positions():
    # p = 0xABCD, v = 0x123, kp = 0x456, kd = 0x789, t = 0xABC placed by hand
    m = REF
    cmd = MitCommand(uint_to_float(0xABCD, m.p_min, m.p_max, 16),
                     uint_to_float(0x123, m.v_min, m.v_max, 12),
                     uint_to_float(0x456, m.kp_min, m.kp_max, 12),
                     uint_to_float(0x789, m.kd_min, m.kd_max, 12),
                     uint_to_float(0xABC, m.t_min, m.t_max, 12))
    # decode the hand-built frame and check it is exactly those integers
    frame = bytes((0xAB, 0xCD, 0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC))
    dec = unpack_command(frame, m)
    for a, b in zip((dec.position, dec.velocity, dec.kp, dec.kd, dec.torque),
                    (cmd.position, cmd.velocity, cmd.kp, cmd.kd, cmd.torque)):
        assert a == pytest.approx(b, abs=1e-12)
    # and packing the decoded values gives the frame back (nudged up by a
    # fraction of a step against float truncation)
    nudged = MitCommand(dec.position + m.p_step / 4, dec.velocity + m.v_step / 4,
                        dec.kp + m.kp_step / 4, dec.kd + m.kd_step / 4, dec.torque + m.t_step / 4)
    assert pack_command(nudged, m) == frame


def test_extremes_and_clamping_in_packing():
    top = pack_command(MitCommand(1e3, 1e3, 1e4, 1e3, 1e3), REF)
    assert top == bytes.fromhex("ff ff ff ff ff ff ff ff")
    bottom = pack_command(MitCommand(-1e3, -1e3, -5, -5, -1e3), REF)
    assert bottom == bytes(8)


@pytest.mark.parametrize("model", [REF, OTHER])
def test_command_round_trip_within_one_step(model):
    rng = np.random.default_rng(1)
    steps = np.array([model.p_step, model.v_step, model.kp_step, model.kd_step, model.t_step])
    lo = np.array([model.p_min, model.v_min, model.kp_min, model.kd_min, model.t_min])
    hi = np.array([model.p_max, model.v_max, model.kp_max, model.kd_max, model.t_max])
    worst = np.zeros(5)
    for _ in range(2000):
        x = rng.uniform(lo, hi)
        dec = unpack_command(pack_command(MitCommand(*x), model), model)
        err = np.abs(np.array([dec.position, dec.velocity, dec.kp, dec.kd, dec.torque]) - x)
        worst = np.maximum(worst, err / steps)
    assert np.all(worst <= 1.0 + 1e-9), worst
    assert np.all(worst > 0.5)  # truncation really uses most of the step


@pytest.mark.parametrize("length", [6, 8])
def test_reply_round_trip_6_and_8_bytes(length):
    rng = np.random.default_rng(2)
    for _ in range(500):
        p, v, t = rng.uniform([-12.5, -65, -18], [12.5, 65, 18])
        data = pack_reply(MitReply(7, p, v, t, 71, 3), REF, length)
        assert len(data) == length and data[0] == 7
        r = unpack_reply(data, REF)
        assert r.drive_id == 7
        assert abs(r.position - p) <= REF.p_step
        assert abs(r.velocity - v) <= REF.v_step
        assert abs(r.torque - t) <= REF.t_step
        if length == 8:
            assert (r.temperature_raw, r.error_code) == (71, 3)
        else:
            assert (r.temperature_raw, r.error_code) == (None, None)


def test_reply_layout_by_hand():
    # id 3, p = 0x8000, v = 0x800, t = 0x800  -> (about) mid-range everywhere
    r = unpack_reply(bytes((0x03, 0x80, 0x00, 0x80, 0x08, 0x00)), REF)
    assert r.drive_id == 3
    assert r.position == pytest.approx(0x8000 * 25 / 65535 - 12.5)
    assert r.velocity == pytest.approx(0x800 * 130 / 4095 - 65)
    assert r.torque == pytest.approx(0x800 * 36 / 4095 - 18)
    r8 = unpack_reply(bytes((0x03, 0x80, 0x00, 0x80, 0x08, 0x00, 0x2A, 0x01)), REF)
    assert (r8.temperature_raw, r8.error_code) == (0x2A, 0x01)


@pytest.mark.parametrize("n", [0, 1, 5, 7, 9])
def test_reply_wrong_length_refused(n):
    with pytest.raises(ProtocolError, match="6 or 8"):
        unpack_reply(bytes(n), REF)


def test_special_frames():
    assert ENTER_MOTOR_MODE.hex() == "fffffffffffffffc"
    assert EXIT_MOTOR_MODE.hex() == "fffffffffffffffd"
    assert ZERO_POSITION.hex() == "fffffffffffffffe"
    assert special_frame_kind(ENTER_MOTOR_MODE) == "enter_motor_mode"
    assert special_frame_kind(bytearray(EXIT_MOTOR_MODE)) == "exit_motor_mode"
    assert special_frame_kind(ZERO_POSITION) == "zero_position"
    assert special_frame_kind(bytes.fromhex("ffffffffffffffff")) is None
    assert special_frame_kind(pack_command(MitCommand(), REF)) is None


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_refused_by_packer(bad):
    for i in range(5):
        vals = [0.0] * 5
        vals[i] = bad
        with pytest.raises(ProtocolError, match="non-finite"):
            pack_command(MitCommand(*vals), REF)
    with pytest.raises(ProtocolError):
        float_to_uint(bad, -1, 1, 12)


def test_unpack_command_wrong_length():
    with pytest.raises(ProtocolError, match="8 bytes"):
        unpack_command(bytes(6), REF)


def test_drive_torque_law_eq_4_13():
    cmd = MitCommand(position=1.0, velocity=0.5, kp=20.0, kd=2.0, torque=0.3)
    assert drive_torque(cmd, q=0.8, v=0.1) == pytest.approx(20 * 0.2 + 2 * 0.4 + 0.3)


def test_model_from_config_and_validation():
    models = load_drive_models({"ak80": {"p_min": -12.5, "p_max": 12.5, "v_min": -50,
                                         "v_max": 50, "kp_min": 0, "kp_max": 500, "kd_min": 0,
                                         "kd_max": 5, "t_min": -18, "t_max": 18}})
    assert models["ak80"] == DriveModel("ak80", -12.5, 12.5, -50, 50, 0, 500, 0, 5, -18, 18)
    with pytest.raises(ProtocolError, match="missing"):
        DriveModel.from_dict("x", {"p_min": 1})
    with pytest.raises(ProtocolError, match="p_min < p_max"):
        DriveModel("x", 1, -1, -1, 1, 0, 1, 0, 1, -1, 1)


def test_bus_config_from_yaml():
    cfg = DriveBusConfig.from_yaml("""
drive_models:
  mc: {p_min: -12.5, p_max: 12.5, v_min: -65, v_max: 65, kp_min: 0, kp_max: 500,
       kd_min: 0, kd_max: 5, t_min: -18, t_max: 18}
bus: {interface: virtual, channel: test, watchdog_cycles: 3, reply_margin: {position: 0.1}}
drives:
  - {name: shoulder, can_id: 1, model: mc, q_min: -2, q_max: 2, v_max: 8, tau_max: 10}
  - {name: elbow, can_id: 2, model: mc, q_min: -2.5, q_max: 2.5, v_max: 8, tau_max: 6,
     kp_max: 200}
""")
    assert [d.name for d in cfg.drives] == ["shoulder", "elbow"]
    assert cfg.bus.watchdog_cycles == 3 and cfg.bus.reply_margin.position == 0.1
    assert cfg.drives[1].kp_max == 200 and cfg.drives[0].kp_max == 500
    with pytest.raises(ConfigError, match="unknown or missing model"):
        DriveBusConfig.from_dict({"drives": [{"name": "a", "can_id": 1, "model": "nope"}]})
    with pytest.raises(ConfigError, match="exceed"):
        DriveBusConfig.from_dict({"drive_models": {"mc": MINI_CHEETAH.to_dict()},
                                  "drives": [{"name": "a", "can_id": 1, "model": "mc",
                                              "q_min": -20, "q_max": 2, "v_max": 1,
                                              "tau_max": 1}]})
