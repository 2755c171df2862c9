"""Drive bus hardening: only standard-id replies of the expected ids and lengths are taken,
temperature and error code are decoded, recorded and fault the bus, any exception inside a
cycle ends in the safe state, safe damping never exceeds a joint's kd_max, and bad drive
limits are refused."""

import math
import warnings
from dataclasses import replace
from types import SimpleNamespace

import can
import pytest

from drivers.drive_bus import BusState, DriveBus
from drivers.drive_config import (BusConfig, ConfigError, DriveBusConfig, JointLimits,
                                  ReplyMargin)
from drivers.emulators import FaultMode
from drivers.faults import (CycleErrorFault, DriveErrorFault, InvalidCommandFault,
                            NonFiniteCommandFault, OverTemperatureFault, WatchdogFault)
from drivers.mit_protocol import (EXIT_MOTOR_MODE, MINI_CHEETAH, MitReply, ProtocolError,
                                  DriveModel, pack_reply, special_frame_kind, unpack_command)
from drivers.testing import example_config
from lab.logs.recorder import Recorder, read_recording
from test_drivers_bus import DAMPING, Setup, assert_only_safe_sequence, make  # noqa: F401

HOST = 0


def _rx(s):
    """Frames the drives sent on the host id since the last poll: [(extended, data)]."""
    out = []
    while (m := s.listener.bus.recv(timeout=0)) is not None:
        if m.arbitration_id == HOST:
            out.append((m.is_extended_id, bytes(m.data)))
    return out


# ------------------------------------------------------ which frames are replies
def test_extended_id_reply_is_never_taken_and_watchdog_trips(make):
    s = make(watchdog_cycles=3).armed()
    s.bus.cycle(s.hold())
    s.plant.q[1] = 0.25
    s.rig.emulator(2).inject(FaultMode.EXTENDED_ID)
    _rx(s)
    r = s.bus.cycle(s.hold())
    got = dict((data[0], (ext, data)) for ext, data in _rx(s))
    ext, data = got[2]
    # the drive's reply bytes are right, only the frame is 29-bit
    assert ext and data[:3] == pack_reply(MitReply(2, 0.25, 0.0, 0.0), MINI_CHEETAH)[:3]
    assert r.missing == ("j2",) and not r.states[1].fresh
    assert abs(r.states[1].position) < 0.01  # the previous reply's; the 0.25 rad was not taken
    assert s.bus.stats.frames.extended_id == 1
    s.bus.cycle(s.hold())
    s.host_frames()
    with pytest.raises(WatchdogFault, match="j2"):
        s.bus.cycle(s.hold())
    assert s.bus.stats.frames.extended_id == 3 + 2  # three cycles, damping and exit
    assert s.bus.state is BusState.FAULTED and s.rig.all_in_safe_state()


def test_other_nodes_frames_on_the_host_id_are_counted_not_taken(make):
    s = make().armed()
    s.bus.cycle(s.hold())
    good = pack_reply(MitReply(1, 2.5, 0.0, 0.0), MINI_CHEETAH)   # would say j1 is at 2.5 rad
    node = s.listener.bus
    node.send(can.Message(arbitration_id=HOST, data=good, is_extended_id=True))
    node.send(can.Message(arbitration_id=HOST, is_remote_frame=True, dlc=6,
                          is_extended_id=False))
    node.send(can.Message(arbitration_id=HOST, data=good + b"\0", is_extended_id=False))  # DLC 7
    r = s.bus.cycle(s.hold())
    fr = s.bus.stats.frames
    assert (fr.extended_id, fr.remote_frames, fr.malformed_length, fr.stale) == (1, 1, 1, 3)
    assert r.missing == () and abs(r.states[0].position) < 0.01   # the drive's own reply


def test_wrong_dlc_and_length_the_drive_is_not_configured_for(make):
    s = make(reply_length=6)
    cfg = replace(s.cfg, drives=tuple(replace(d, reply_length=8) if d.name == "j4" else d
                                      for d in s.cfg.drives))
    bus = DriveBus(cfg, on_sent=s.rig.on_sent, time_ns=s.clock.now_ns)
    try:
        bus.configure()
        with pytest.raises(WatchdogFault, match="enter-motor-mode.*j4"):
            bus.arm()                      # j4 answers with 6 bytes, configured for 8
        # its replies to enter, damping and exit were all refused
        assert bus.stats.frames.malformed_length == 3 and s.rig.all_in_safe_state()
        bus.reset_fault()
        s.rig.emulator(4).reply_length = 8
        s.rig.emulator(3).inject(FaultMode.WRONG_DLC, count=1)   # 7 bytes
        with pytest.raises(WatchdogFault, match="j3"):
            bus.arm()
        bus.reset_fault()
        bus.arm()
        r = bus.cycle(s.hold())
        assert r.missing == () and r.states[3].temperature_raw == 65
        assert r.states[2].temperature_raw is None
    finally:
        bus.close()


# ------------------------------------------------------- temperature, error code
def test_status_bytes_decoded_recorded_and_faults(make, tmp_path):
    s = make(reply_length=8, max_temperature_c=80.0)
    path = tmp_path / "status.mcap"
    rec = Recorder(path, time_ns=s.clock.now_ns)
    s.bus.recorder = rec
    s.armed()
    for _ in range(3):
        r = s.bus.cycle(s.hold())
    assert [st.temperature_c for st in r.states] == [25.0] * 5   # raw 65 - 40
    s.rig.emulator(3).set_status(temperature_c=79.0)
    _rx(s)
    r = s.bus.cycle(s.hold())
    reply = dict((d[0], d) for _, d in _rx(s))[3]
    assert len(reply) == 8 and reply[6] == 119 and reply[7] == 0
    assert r.states[2].temperature_c == 79.0 and s.bus.state is BusState.ARMED
    s.rig.emulator(3).set_status(temperature_c=81.0)
    s.host_frames()
    with pytest.raises(OverTemperatureFault, match=r"81 °C.*limit 80") as ei:
        s.bus.cycle(s.hold())
    assert ei.value.drive == "j3"
    assert_only_safe_sequence(s.host_frames()[5:], s.ids)
    assert s.bus.state is BusState.FAULTED and s.rig.all_in_safe_state()
    rec.close()
    rc = read_recording(path)
    status = [m for t, _, m in rc.messages if t == "/drives/status"]
    assert [m["drives"][2]["temperature_c"] for m in status] == [25.0, 79.0, 81.0]
    assert all(d["error_code"] == 0 for m in status for d in m["drives"])
    events = [m for t, _, m in rc.messages if t == "/events"]
    assert events[-1]["kind"] == "over_temperature" and events[-1]["drive"] == "j3"


def test_error_code_faults_at_once_and_at_arm(make):
    s = make(reply_length=8).armed()
    s.bus.cycle(s.hold())
    s.rig.emulator(5).set_status(error_code=0x11)
    s.host_frames()
    with pytest.raises(DriveErrorFault, match="error code 17 \\(0x11\\)") as ei:
        s.bus.cycle(s.hold())
    assert ei.value.drive == "j5" and s.bus.last_states[4].error_code == 0x11
    assert_only_safe_sequence(s.host_frames()[5:], s.ids)
    s.bus.reset_fault()
    with pytest.raises(DriveErrorFault, match="j5"):
        s.bus.arm()                                  # a drive in error is never armed
    assert s.rig.all_in_safe_state()
    s.rig.emulator(5).set_status(error_code=0)
    s.bus.reset_fault()
    s.bus.arm()
    assert s.bus.cycle(s.hold()).missing == ()


# ---------------------------------------------------- exceptions inside a cycle
@pytest.mark.parametrize("field", ["position", "kp", "torque_ff"])
@pytest.mark.parametrize("bad", [None, "1.0", object(), 1j, True])
def test_command_field_that_is_no_number_faults_to_safe_state(make, field, bad):
    s = make().armed()
    s.bus.cycle(s.hold())
    s.host_frames()
    cmds = s.hold()
    # a JointCommand refuses these when it is made (test_adversarial_drivers); the bus checks
    # any other command object it is given
    cmds[1] = SimpleNamespace(**{**dict(position=0.0, velocity=0.0, kp=20.0, kd=1.0,
                                        torque_ff=0.0), field: bad})
    with pytest.raises(InvalidCommandFault, match=f"{field}=") as ei:
        s.bus.cycle(cmds)
    assert ei.value.drive == "j2"
    assert_only_safe_sequence(s.host_frames(), s.ids)    # nothing of the cycle went out
    assert s.bus.state is BusState.FAULTED and s.rig.all_in_safe_state()


def test_bad_arrays_and_non_commands_fault(make):
    s = make().armed()
    s.host_frames()
    with pytest.raises(InvalidCommandFault, match="command arrays"):
        s.bus.cycle_arrays([0.0, "x", 0.0, 0.0, 0.0], kp=20.0)
    assert_only_safe_sequence(s.host_frames(), s.ids)
    assert s.bus.state is BusState.FAULTED
    s.bus.reset_fault()
    s.bus.arm()
    with pytest.raises(NonFiniteCommandFault, match="j2"):    # numpy reads None as NaN
        s.bus.cycle_arrays([0.0, None, 0.0, 0.0, 0.0], kp=20.0)
    assert s.rig.all_in_safe_state()
    s.bus.reset_fault()
    s.bus.arm()
    with pytest.raises(InvalidCommandFault, match="float"):
        s.bus.cycle([0.0] * 5)                   # floats, not JointCommands
    assert s.rig.all_in_safe_state()


def test_exception_in_hook_or_recorder_faults_to_safe_state(make):
    s = make().armed()
    calls = {"n": 0}

    def hook():                                   # the simulated world breaks once
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("physics exploded")
        s.rig.on_sent()

    s.bus.on_sent = hook
    s.bus.cycle(s.hold())
    s.host_frames()
    with pytest.raises(CycleErrorFault, match="physics exploded") as ei:
        s.bus.cycle(s.hold())
    assert isinstance(ei.value.__cause__, RuntimeError)
    frames = s.host_frames()
    assert [i for i, _ in frames[:5]] == s.ids    # the cycle's commands, then the safe sequence
    assert_only_safe_sequence(frames[5:], s.ids)
    assert s.bus.state is BusState.FAULTED and s.rig.all_in_safe_state()

    s.bus.reset_fault()

    def broken():                                 # the hook breaks while arming
        raise OSError("udp gone")

    s.bus.on_sent = broken
    with pytest.raises(CycleErrorFault, match="udp gone"):
        s.bus.arm()
    assert s.bus.state is BusState.FAULTED
    s.rig.on_sent()            # the emulators read what went out: enter, damping, exit
    assert s.rig.all_in_safe_state() and s.rig.emulator(1).kinds()[-3:] == [
        "enter_motor_mode", "command", "exit_motor_mode"]
    s.bus.on_sent = s.rig.on_sent

    class BrokenRecorder:
        def log_can_frame(self, *a):
            pass

        def log_reference(self, *a, **k):
            raise TypeError("disk full")

        def log_event(self, *a, **k):
            pass

    s.bus.reset_fault()
    s.bus.arm()
    s.bus.recorder = BrokenRecorder()
    with pytest.raises(CycleErrorFault, match="disk full"):
        s.bus.cycle(s.hold())
    assert s.bus.state is BusState.FAULTED and s.rig.all_in_safe_state()


# ----------------------------------------------------------- safe-state damping
def test_safe_damping_clamped_to_the_joints_kd_max(make):
    lim = JointLimits(q_min=-3.0, q_max=3.0, v_max=20.0, tau_max=12.0, kd_max=0.8)
    s = make()
    cfg = replace(s.cfg, drives=tuple(replace(d, limits=lim) if d.name == "j2" else d
                                      for d in s.cfg.drives))
    assert cfg.bus.damping_kd == DAMPING
    with pytest.warns(UserWarning, match=r"j2 1.5 -> 0.8"):
        bus = DriveBus(cfg, on_sent=s.rig.on_sent, time_ns=s.clock.now_ns)
    try:
        bus.configure()
        bus.arm()
        s.host_frames()
        bus.estop("test")
        frames = s.host_frames()
        per = {i: [d for j, d in frames if j == i] for i in s.ids}
        kd = {i: unpack_command(fs[0], MINI_CHEETAH).kd for i, fs in per.items()}
        assert kd[2] == pytest.approx(0.8, abs=MINI_CHEETAH.kd_step) and kd[2] <= 0.8
        assert all(kd[i] == pytest.approx(DAMPING, abs=MINI_CHEETAH.kd_step) for i in (1, 3, 4, 5))
        assert all(special_frame_kind(fs[-1]) == "exit_motor_mode" for fs in per.values())
        assert per[2][-1] == EXIT_MOTOR_MODE
    finally:
        bus.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # no clamp, no warning
        DriveBus(s.cfg).close()


# ------------------------------------------------------------------ bad limits
@pytest.mark.parametrize("field,value", [
    ("v_max", -1.0), ("v_max", math.nan), ("tau_max", 0.0), ("tau_max", math.inf),
    ("q_min", math.nan), ("kp_max", -5.0), ("kd_max", math.nan), ("kd_max", "2"),
    ("tau_max", True)])
def test_joint_limits_refuse_negative_and_non_finite(field, value):
    kw = dict(q_min=-1.0, q_max=1.0, v_max=10.0, tau_max=5.0)
    with pytest.raises(ConfigError, match=f"field '{field}': must be a finite number"):
        JointLimits(**{**kw, field: value})


def test_bus_and_drive_config_refuse_bad_numbers():
    with pytest.raises(ConfigError, match="'damping_kd': must be a finite number >= 0"):
        BusConfig(damping_kd=math.nan)
    with pytest.raises(ConfigError, match="'period_s'"):
        BusConfig(period_s=-0.001)
    with pytest.raises(ConfigError, match="'max_temperature_c'"):
        BusConfig(max_temperature_c=math.nan)
    for careless in ("yes", 1, None):                  # a YAML typo must not mean "true"
        with pytest.raises(ConfigError, match="pipelined must be true or false"):
            BusConfig(pipelined=careless)
    with pytest.raises(ConfigError, match="reply_margin: field 'torque'"):
        ReplyMargin(torque=-1.0)
    d = example_config(1).drives[0]
    with pytest.raises(ConfigError, match="'damping_kd'"):
        replace(d, damping_kd=-0.5)
    with pytest.raises(ConfigError, match="'reply_length': must be 6 or 8"):
        replace(d, reply_length=7)
    base = {"drive_models": {"m": {**{k: v for k, v in MINI_CHEETAH.to_dict().items()
                                      if k != "name"}}},
            "drives": [{"name": "j1", "can_id": 1, "model": "m", "q_min": -1, "q_max": 1,
                        "v_max": 10, "tau_max": "lots"}]}
    with pytest.raises(ConfigError, match=r"drives\[0\]: joint limits: field 'tau_max'"):
        DriveBusConfig.from_dict(base)
    base["drives"][0]["tau_max"] = 5
    base["bus"] = {"reply_margin": {"position": math.nan}}
    with pytest.raises(ConfigError, match="field 'position'"):
        DriveBusConfig.from_dict(base)
    base["bus"] = {}
    assert DriveBusConfig.from_dict(base).drives[0].limits.tau_max == 5
    base["drive_models"]["m"]["t_max"] = "x"
    with pytest.raises(ProtocolError, match="field 't_max': must be a number"):
        DriveBusConfig.from_dict(base)


def test_temperature_encoding_of_the_model():
    m = replace(MINI_CHEETAH, temperature_offset_c=40.0)
    assert m.temperature_raw(25.0) == 65 and m.temperature_c(65) == 25.0
    assert m.temperature_raw(300.0) == 255 and m.temperature_raw(-100.0) == 0
    assert m.temperature_c(None) is None
    with pytest.raises(ProtocolError, match="temperature_offset_c"):
        DriveModel("x", -1, 1, -1, 1, 0, 1, 0, 1, -1, 1, math.nan)
