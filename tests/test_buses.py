"""Several CAN buses (issue 26, items 2 and 3): the protocol's rig.buses and its bus-load check,
and drivers.drive_group.DriveGroup over python-can virtual buses with the drive emulators."""
import dataclasses
import math

import pytest
import yaml

from drivers.can_timing import MAX_LOAD, bus_load, cycle_bits
from drivers.drive_config import DriveBusConfig
from drivers.drive_group import DriveGroup
from drivers.emulators import EmulatedRig, FaultMode
from drivers.faults import EmergencyStop, StaleSensorFault, WatchdogFault
from drivers.drive_bus import BusState
from drivers.joint_command import JointCommand
from drivers.mit_protocol import EXIT_MOTOR_MODE, MINI_CHEETAH, special_frame_kind, unpack_command
from drivers.plant import IdealJointPlant
from drivers.testing import FrameListener, example_config, unique_channel
from lab import cli
from lab.control.clock import SimClock
from lab.protocol import protocol as P
from lab.protocol.config import BusGroupConfig, RigConfig, bus_groups
from planners.schema import ConfigError

J = ("J1", "J2", "J3", "J4", "J5")


def _exp2(repo):
    return yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())


def _with(data, buses=None, rate_hz=None):
    if buses is not None:
        data["rig"]["buses"] = buses
    if rate_hz is not None:
        data.setdefault("controller", {})["rate_hz"] = rate_hz
        data.setdefault("sim", {})["physics_rate_hz"] = rate_hz
    return data


def _refused(data, field):
    with pytest.raises(ConfigError) as ei:
        P.from_mapping(data, "p.yaml")
    assert ei.value.field == field, str(ei.value)
    return ei.value.message


# ----------------------------------------------------------------------------- the protocol
def test_default_split_first_half_on_can0():
    for n, split in ((5, (3, 2)), (4, (2, 2)), (2, (1, 1)), (1, (1,))):
        names = tuple(f"q{i}" for i in range(n))
        groups = bus_groups(RigConfig(), names)
        assert [g.channel for g in groups] == ["can0", "can1"][:len(split)]
        assert tuple(len(g.drives) for g in groups) == split
        assert sum((g.drives for g in groups), ()) == names
        assert all(g.bitrate == 1e6 and g.reply_bytes == 6 for g in groups)
    given = (BusGroupConfig("x", ("q0",)),)
    assert bus_groups(RigConfig(buses=given), ("q0",)) == given


def test_shipped_protocols_pass_and_split_their_drives(repo):
    for path in sorted((repo / "protocols").glob("*.yaml")):
        proto = P.load(path)
        if proto.robot is None:
            continue
        groups = bus_groups(proto.rig, proto.robot.actuated_joints)
        assert len(groups) == 2 and proto.rig.buses, path.name      # written out, two channels
        for g in groups:
            assert bus_load(len(g.drives), proto.controller.rate_hz, g.bitrate, 8,
                            g.reply_bytes) <= MAX_LOAD


@pytest.mark.parametrize("buses, field, words", [
    ([{"channel": "can0", "drives": ["J1", "J2", "J3"]}, {"channel": "can1", "drives": ["J4"]}],
     "rig.buses", "'J5' is on no channel"),
    ([{"channel": "can0", "drives": ["J1", "J2", "J3"]},
      {"channel": "can1", "drives": ["J3", "J4", "J5"]}], "rig.buses[1].drives",
     "already on rig.buses[0]"),
    ([{"channel": "can0", "drives": ["J1", "J2", "J3"]},
      {"channel": "can1", "drives": ["J4", "J9"]}], "rig.buses[1].drives",
     "'J9' is not an actuated joint"),
    ([{"channel": "can0", "drives": ["J1", "J2", "J3", "J4", "J5"]},
      {"channel": "can1", "drives": []}], "rig.buses[1].drives", "empty bus"),
    ([{"channel": "can0", "drives": ["J1", "J2", "J3"]},
      {"channel": "can0", "drives": ["J4", "J5"]}], "rig.buses[1].channel", "already"),
    ([{"channel": "can0", "drives": ["J1", "J1", "J2"]}], "rig.buses[0].drives", "twice"),
    ([{"channel": "can0", "drives": J[:3], "bitrate": 2e6}, {"channel": "can1", "drives": J[3:]}],
     "rig.buses[0].bitrate", "between 10000.0 and 1000000.0"),
    ([{"channel": "can0", "drives": J[:3], "bitrate": 5e3}, {"channel": "can1", "drives": J[3:]}],
     "rig.buses[0].bitrate", "between 10000.0 and 1000000.0"),
    ([{"channel": "can0", "drives": J[:3], "reply_bytes": 7},
      {"channel": "can1", "drives": J[3:]}], "rig.buses[0].reply_bytes", "6 or 8"),
    ([{"drives": J}], "rig.buses[0].channel", "missing"),
])
def test_bad_splits_are_refused(repo, buses, field, words):
    assert words in _refused(_with(_exp2(repo), buses=[dict(b) for b in buses]), field)


def test_overloaded_bus_names_the_load_and_the_ways_out(repo):
    msg = _refused(_with(_exp2(repo), buses=[{"channel": "can0", "drives": list(J)}]),
                   "rig.buses[0]")
    load = bus_load(5, 1000.0, 1e6, 8, 6, "worst")
    assert load > 1.0                                   # more than the whole wire
    assert f"{load:.2f} of the wire at 1000 Hz" in msg, msg
    assert f"{cycle_bits(5, 8, 6, 'worst')} bits per cycle" in msg
    fit = math.floor(MAX_LOAD * 1e6 / (cycle_bits(1, 8, 6, "worst") * 1000.0))
    assert f"({fit} per channel at most" in msg and "CAN FD" in msg
    max_rate = MAX_LOAD * 1e6 / cycle_bits(5, 8, 6, "worst")
    assert f"lower controller.rate_hz to {max_rate:.0f} Hz" in msg


def test_load_limit_is_the_can_timing_number(repo):
    """On one bus the five drives fit up to MAX_LOAD · bitrate / bits-per-cycle, not above;
    three drives with 8-byte replies just miss 1 Mbit/s at 1 kHz, with 6-byte ones they fit."""
    one = [{"channel": "can0", "drives": list(J)}]
    top = MAX_LOAD * 1e6 / cycle_bits(5, 8, 6, "worst")
    P.from_mapping(_with(_exp2(repo), buses=one, rate_hz=math.floor(top)), "p.yaml")
    _refused(_with(_exp2(repo), buses=one, rate_hz=math.floor(top) + 1), "rig.buses[0]")
    eight = [{"channel": "can0", "drives": list(J[:3]), "reply_bytes": 8},
             {"channel": "can1", "drives": list(J[3:]), "reply_bytes": 8}]
    assert bus_load(3, 1000.0, 1e6, 8, 8) > MAX_LOAD >= bus_load(3, 1000.0, 1e6, 8, 6)
    _refused(_with(_exp2(repo), buses=eight), "rig.buses[0]")
    eight[0]["reply_bytes"] = 6
    P.from_mapping(_with(_exp2(repo), buses=eight), "p.yaml")
    slow = [{"channel": "can0", "drives": list(J[:3]), "bitrate": 500e3},
            {"channel": "can1", "drives": list(J[3:]), "bitrate": 500e3}]
    assert "at 0.5 Mbit/s" in _refused(_with(_exp2(repo), buses=slow), "rig.buses[0]")


@pytest.fixture
def nothing_built(monkeypatch):
    """The check comes before any planning, world or rig: building one fails the test."""
    def refuse(*a, **k):
        raise AssertionError("built something for a protocol with an overloaded bus")
    import lab.rig.rig
    import lab.sim.world
    import planners.problem
    monkeypatch.setattr(lab.sim.world.World, "__init__", refuse)
    monkeypatch.setattr(lab.rig.rig.Rig, "__init__", refuse)
    monkeypatch.setattr(planners.problem, "build_robot", refuse)


@pytest.mark.parametrize("command", [["plan"], ["sim"], ["run"], ["mpc"],
                                     ["sweep", "--mode", "predict"]])
def test_every_command_refuses_an_overloaded_bus(repo, tmp_path, capsys, nothing_built, command):
    path = tmp_path / "one_bus.yaml"
    path.write_text(yaml.safe_dump(_with(_exp2(repo), buses=[{"channel": "can0",
                                                               "drives": list(J)}])))
    code = cli.main([*command, str(path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"{path}: field 'rig.buses[0]'" in err and "of the wire at 1000 Hz" in err, err
    assert "Traceback" not in err


# ------------------------------------------------------------------- DriveGroup on two buses
DAMPING = 1.5
#: bus A carries j2 and j4, bus B j1, j3 and j5: the joint order is not the buses' order
SPLIT = ((1, 3), (0, 2, 4))


class Two:
    """Five emulated drives on two virtual CAN buses behind one DriveGroup, in lock-step."""

    def __init__(self):
        base = example_config(5, damping_kd=DAMPING)
        self.names = tuple(d.name for d in base.drives)
        self.cfgs = [DriveBusConfig(dataclasses.replace(base.bus, channel=unique_channel()),
                                    tuple(base.drives[j] for j in idx)) for idx in SPLIT]
        self.channels = [c.bus.channel for c in self.cfgs]
        self.listeners = [FrameListener(ch) for ch in self.channels]
        self.plant = IdealJointPlant(5)
        self.clock = SimClock()
        self.rig = EmulatedRig.from_configs(self.plant, self.cfgs, joint_names=self.names,
                                            clock=self.clock)
        self.group = DriveGroup(self.cfgs, joint_names=self.names, on_sent=self.rig.on_sent,
                                time_ns=self.clock.now_ns)

    def armed(self):
        self.group.configure()
        self.group.arm()
        return self

    def host_frames(self, k):
        """Frames the host sent on bus k since the last call: [(can_id, data)]."""
        ids = {d.can_id for d in self.cfgs[k].drives}
        return [(i, d) for i, d in self.listeners[k].poll() if i in ids]

    def close(self):
        self.group.close()
        self.rig.close()
        for li in self.listeners:
            li.close()


@pytest.fixture
def two():
    t = Two()
    yield t
    t.close()


def test_commands_and_results_in_joint_order(two):
    two.armed()
    for k in range(2):
        two.host_frames(k)
    targets = [0.1 * (j + 1) for j in range(5)]
    r = two.group.cycle([JointCommand(p, 0.0, 20.0, 1.0, 0.0) for p in targets])
    assert [s.name for s in r.states] == list(two.names) and not r.missing
    for k, idx in enumerate(SPLIT):                 # each bus carried its own joints' commands
        sent = {i: unpack_command(d, MINI_CHEETAH).position for i, d in two.host_frames(k)}
        assert sent == pytest.approx({j + 1: targets[j] for j in idx}, abs=MINI_CHEETAH.p_step)
    by_name = {n: JointCommand(p, 0.0, 20.0, 1.0, 0.0) for n, p in zip(two.names, targets)}
    for _ in range(999):                           # 1 s: each joint near its own target
        r = two.group.cycle(by_name)
    assert [s.name for s in r.states] == list(two.names)
    assert r.q == pytest.approx(targets, abs=0.02)    # (0.1 apart) joint j answers for j
    q, _, _ = two.plant.joint_state()
    assert r.q == pytest.approx(q, abs=1e-3)
    # lock-step: the world stepped once per transaction (arm + 1000 cycles), not once per bus
    assert two.rig.steps == 1001


def _assert_safe_sequence(frames, ids):
    """The last frames to each drive: the damping command (Kp 0, Kd damping, τ 0), then exit."""
    for i in ids:
        mine = [d for cid, d in frames if cid == i]
        assert len(mine) >= 2 and mine[-1] == EXIT_MOTOR_MODE, (i, mine)
        damp = unpack_command(mine[-2], MINI_CHEETAH)
        assert special_frame_kind(mine[-2]) is None
        assert (damp.kp, damp.torque) == (0.0, pytest.approx(0.0, abs=MINI_CHEETAH.t_step))
        assert damp.kd == pytest.approx(DAMPING, abs=MINI_CHEETAH.kd_step)


def test_watchdog_on_one_bus_puts_both_buses_in_the_safe_state(two):
    two.armed()
    hold = [JointCommand(0.0, 0.0, 20.0, 1.0, 0.0)] * 5
    two.group.cycle(hold)
    silent = two.cfgs[1].drives[0]                 # j1 on bus B
    two.rig.emulator(silent.can_id).inject(FaultMode.SILENT)
    k_watch = two.cfgs[1].bus.watchdog_cycles
    with pytest.raises(WatchdogFault) as ei:
        for _ in range(k_watch + 1):
            two.group.cycle(hold)
    assert f"on {two.channels[1]}" in str(ei.value) and ei.value.drive == silent.name
    assert ei.value.safe_state_reached
    for k in range(2):                             # bus A's drives were damped too
        _assert_safe_sequence(two.host_frames(k), [d.can_id for d in two.cfgs[k].drives])
    assert two.rig.all_in_safe_state()
    assert two.group.state is BusState.FAULTED
    assert all(m.state is BusState.FAULTED for m in two.group.members)
    with pytest.raises(WatchdogFault):             # and again while FAULTED, nothing sent
        two.group.cycle(hold)
    assert two.host_frames(0) == [] and two.host_frames(1) == []
    stats = two.group.bus_stats()                  # per bus: only B's silent drive missed
    assert stats[two.channels[1]]["missed_replies"][silent.name] == k_watch
    assert set(stats[two.channels[0]]["missed_replies"].values()) == {0}


@pytest.mark.parametrize("stop", ["estop", "trip"])
def test_estop_and_trip_act_on_every_bus(two, stop):
    two.armed()
    two.group.cycle([JointCommand(0.2, 0.0, 20.0, 1.0, 0.0)] * 5)
    if stop == "estop":
        two.group.estop("operator")
        with pytest.raises(EmergencyStop):
            two.group.cycle([JointCommand()] * 5)
    else:
        with pytest.raises(StaleSensorFault, match="F/T"):
            two.group.trip(StaleSensorFault("F/T sample too old"))
    for k in range(2):
        _assert_safe_sequence(two.host_frames(k), [d.can_id for d in two.cfgs[k].drives])
    assert two.rig.all_in_safe_state()
    two.group.reset_fault()
    assert two.group.state is BusState.CONFIGURED
    two.group.arm()                                 # re-arms on both buses
    assert all(e.motor_mode for e in two.rig.emulators)


def test_bad_command_faults_every_bus_and_sends_none(two):
    two.armed()
    for k in range(2):
        two.host_frames(k)
    with pytest.raises(ValueError):
        two.group.cycle_arrays([0.0, 0.0, float("nan"), 0.0, 0.0], kp=20.0)
    for k in range(2):                              # only the safe sequence went out
        frames = two.host_frames(k)
        ids = [d.can_id for d in two.cfgs[k].drives]
        assert len(frames) == 2 * len(ids)
        _assert_safe_sequence(frames, ids)


def test_per_bus_statistics_and_their_recording(two, tmp_path):
    from lab.logs.recorder import Recorder
    from lab.logs.recording import read_messages
    rec = Recorder(tmp_path / "x.mcap", time_ns=two.clock.now_ns)
    two.group.recorder = rec
    two.armed()
    n = 7
    for _ in range(n):
        two.group.cycle([JointCommand(0.0, 0.0, 20.0, 1.0, 0.0)] * 5)
    two.group.disarm()
    two.group.log_stats()
    rec.close()
    stats = two.group.bus_stats()
    assert sorted(stats) == sorted(two.channels)
    for k, ch in enumerate(two.channels):
        n_d = len(SPLIT[k])
        s = stats[ch]
        assert s["cycles"] == n and s["latency_max_ns"] > 0
        # arm + n cycles + damping + exit, one frame per drive each; every one answered
        assert s["frames"]["sent"] == n_d * (1 + n + 1 + 1) == s["frames"]["received"]
    msgs = list(read_messages(tmp_path / "x.mcap"))
    recorded = {m["channel"]: m for topic, _, m in msgs if topic == "/bus/stats"}
    assert sorted(recorded) == sorted(two.channels)
    assert all(recorded[ch]["cycles"] == n for ch in two.channels)
    assert {m["name"] for m in recorded[two.channels[0]]["missed_replies"]} == {"j2", "j4"}
    joints = [m for topic, _, m in msgs if topic == "/joint_states"]
    assert len(joints) == n + 1                     # one message per cycle (and arm), all joints
    assert all([j["name"] for j in m["joints"]] == list(two.names) for m in joints)
    refs = [m for topic, _, m in msgs if topic == "/controller/reference"]
    assert len(refs) == n and [j["name"] for j in refs[0]["joints"]] == list(two.names)
    tx = {m["id"] for topic, _, m in msgs if topic == "/can/tx"}
    assert tx == {1, 2, 3, 4, 5}                    # both buses' frames


def test_group_refuses_what_does_not_fit():
    a = example_config(2)
    with pytest.raises(ValueError, match="distinct"):
        DriveGroup([a, a])
    b = DriveBusConfig(dataclasses.replace(a.bus, channel=unique_channel()), a.drives[:1])
    with pytest.raises(ValueError, match="once"):
        DriveGroup([a, b])                          # j1 on both buses
    with pytest.raises(ValueError, match="once"):
        DriveGroup([a], joint_names=["j1", "j3"])
