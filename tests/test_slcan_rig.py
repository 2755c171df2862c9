"""The hardware path, emulated: the unchanged DriveBus on python-can's ``slcan``
interface over a real pty, the adapter and its drives in their own process
(drivers.slcan_adapter) in wall-clock time.  Every wait is bounded (the bus'
reply timeout, the control socket's timeouts, pytest-timeout)."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import can
import numpy as np
import pytest

from drivers.drive_bus import BusState, DriveBus
from drivers.faults import (BusErrorFault, BusSilentFault, OverTemperatureFault,
                            WatchdogFault)
from drivers.joint_command import JointCommand
from drivers.mit_protocol import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, MINI_CHEETAH, MitCommand,
                                  pack_command, special_frame_kind, unpack_command)
from drivers.slcan_drives import AdapterConfig
from drivers.slcan_rig import (AdapterError, ChunkedSlcanBus, open_host_bus,
                               start_adapter_process)
from drivers.testing import example_config

pytestmark = pytest.mark.timeout(120)

DAMPING = 1.5
REPLY_TIMEOUT = 0.05      # generous: the machine is shared; latencies are asserted apart
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class Rig:
    """An adapter process, the host's slcan bus on its pty, a DriveBus on that bus."""

    def __init__(self, n=5, bitrate=1_000_000, reply_length=6, adapter=None, chunked=False,
                 **bus):
        bus.setdefault("damping_kd", DAMPING)
        bus.setdefault("reply_timeout_s", REPLY_TIMEOUT)
        self.cfg = example_config(n, channel="(pty)", interface="slcan", bitrate=bitrate, **bus)
        acfg = AdapterConfig.from_bus_config(self.cfg, **(adapter or {}))
        acfg = replace(acfg, drives=tuple(replace(d, reply_length=reply_length)
                                          for d in acfg.drives))
        self.adapter = start_adapter_process(acfg)
        self.cfg = replace(self.cfg, bus=replace(self.cfg.bus, channel=self.adapter.slave_path))
        self.host = open_host_bus(self.adapter.slave_path, bitrate, chunked=chunked)
        self.bus = DriveBus(self.cfg, bus=self.host)
        self.ids = [d.can_id for d in self.cfg.drives]

    def armed(self):
        self.bus.configure()
        self.bus.arm()
        return self

    def close(self):
        try:
            self.bus.close()
        except Exception:  # noqa: BLE001 - the port may be gone (that is the test)
            pass
        try:
            self.host.shutdown()
        except can.CanError:
            pass
        self.adapter.close()


@pytest.fixture
def make():
    made = []

    def factory(**kw):
        r = Rig(**kw)
        made.append(r)
        return r

    yield factory
    for r in made:
        r.close()


def frames_by_drive(frames, ids):
    return {i: [d for _, j, d in frames if j == i] for i in ids}


def assert_safe_sequence_last(per_drive, damping=DAMPING):
    """Every drive's last two frames: the damping command, then exit motor mode."""
    for i, fs in per_drive.items():
        assert fs[-1] == EXIT_MOTOR_MODE, (i, [f.hex() for f in fs[-3:]])
        c = unpack_command(fs[-2], MINI_CHEETAH)
        assert special_frame_kind(fs[-2]) is None
        assert c.kp == 0.0 and abs(c.torque) <= MINI_CHEETAH.t_step
        assert c.kd == pytest.approx(damping, abs=MINI_CHEETAH.kd_step)


# --------------------------------------------------------------------- cycles
def test_configure_arm_cycles_follow_the_pd_law_and_the_bytes_are_packed_commands(make):
    q0 = [0.5, -0.4, 0.3, 0.2, -0.3]
    ref = [0.1, 0.0, -0.1, -0.2, 0.05]
    kp, kd, inertia = 20.0, 1.0, 0.05
    r = make(adapter={"plant_kwargs": {"q0": q0, "inertia": inertia}})
    ad = r.adapter
    r.bus.configure()
    st = r.bus.read_states()
    assert st.missing == ()
    assert st.q == pytest.approx(q0, abs=MINI_CHEETAH.p_step)
    r.bus.arm()
    cmds = [JointCommand(p, 0.0, kp, kd, 0.0) for p in ref]
    qs, t_end = [], time.monotonic() + 1.2        # ~6 settling time constants
    while time.monotonic() < t_end:
        res = r.bus.cycle(cmds)
        assert res.missing == ()
        qs.append(res.q)
    r.bus.disarm()
    ad.sync()
    qs = np.array(qs)
    n = len(qs)
    assert n > 100
    # the drive's law I q'' = kp (ref - q) - kd q': converged, with the
    # underdamped overshoot exp(-pi zeta / sqrt(1 - zeta^2)) of zeta = kd / (2 sqrt(kp I))
    e = (qs - ref) / (np.array(q0) - ref)
    assert np.abs(qs[-1] - ref) == pytest.approx(0, abs=5e-3)
    zeta = kd / (2 * math.sqrt(kp * inertia))
    overshoot = math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    assert -e.min(axis=0) == pytest.approx([overshoot] * 5, abs=0.03)
    # what the drives received, byte for byte
    per = frames_by_drive(ad.frames(), r.ids)
    for i, (d, p) in enumerate(zip(r.cfg.drives, ref)):
        fs = per[d.can_id]
        want = pack_command(MitCommand(p, 0.0, kp, kd, 0.0), d.model)
        assert fs[0] == EXIT_MOTOR_MODE and fs[1] == ENTER_MOTOR_MODE
        assert fs[2:2 + n] == [want] * n
        assert len(fs) == 2 + n + 2                 # disarm: damping, exit
    assert_safe_sequence_last(per)
    assert all(d["in_safe_state"] for d in ad.drives())
    s = ad.stats()
    assert s["module"].startswith(REPO)
    assert s["wire"]["frames_by_source"]["host"] == 5 * (n + 4)


@pytest.mark.parametrize("bitrate", [1_000_000, 125_000])
def test_latency_is_at_least_the_wire_time_of_the_cycle(make, bitrate):
    r = make(bitrate=bitrate, reply_length=8, adapter={"stuffing": "worst"}).armed()
    hold = [JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5
    for _ in range(60):
        assert r.bus.cycle(hold).missing == ()
    lat = r.bus.stats.latencies_ns() * 1e-9
    assert lat.size == 60
    # 5 commands + 5 replies, 8 bytes each, worst-case stuffing: computed here
    # from the frame format (34 + 8n stuffable bits, 13 more, floor((34+8n-1)/4) stuff)
    frame = (34 + 64) + 13 + (34 + 64 - 1) // 4
    wire_s = 10 * frame / bitrate
    assert lat.min() >= wire_s
    assert np.median(lat) < wire_s + 0.4 * REPLY_TIMEOUT   # and well inside the timeout
    s = r.adapter.stats()["wire"]
    assert s["bitrate"] == bitrate and s["stuffing"] == "worst"
    assert s["bits"] == s["frames"] * frame


# -------------------------------------------------------------------- faults
def test_sigstop_trips_the_watchdog_and_the_drives_end_in_the_safe_state(make):
    k = 5
    r = make(watchdog_cycles=k).armed()
    hold = [JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5
    for _ in range(20):
        r.bus.cycle(hold)
    r.adapter.frames()
    t0 = time.monotonic()
    r.adapter.stop()                                  # returns once it is stopped
    with pytest.raises(BusSilentFault) as ei:
        for i in range(1, k + 1):
            res = r.bus.cycle(hold)
            assert set(res.missing) == set(r.bus.names)
    assert i == k                                     # within the watchdog's K cycles
    assert r.bus.state is BusState.FAULTED
    assert isinstance(r.bus.fault, BusSilentFault)
    assert ei.value.safe_state_reached is True        # the frames were written to the port
    # stopped for 1 s in all: nothing comes from it meanwhile
    assert r.host.recv(timeout=max(0.0, 1.0 - (time.monotonic() - t0))) is None
    r.adapter.cont()
    r.adapter.sync()                                  # the backlog went over the wire
    assert all(d["in_safe_state"] for d in r.adapter.drives())
    per = frames_by_drive(r.adapter.frames(), r.ids)
    assert all(len(fs) == k + 2 for fs in per.values())
    assert_safe_sequence_last(per)
    phys = r.adapter.stats()["physics"]
    assert phys["stalls"] >= 1 and phys["stall_s"] >= 0.9


def test_sigkill_faults_the_bus_within_the_watchdog_cycles(make):
    k = 5
    r = make(watchdog_cycles=k).armed()
    hold = [JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5
    r.bus.cycle(hold)
    r.adapter.kill()
    t0 = time.monotonic()
    with pytest.raises((BusErrorFault, BusSilentFault, WatchdogFault)) as ei:
        for _ in range(k):
            r.bus.cycle(hold)
    assert time.monotonic() - t0 < k * (REPLY_TIMEOUT + 0.1)
    # the port vanished with the process: the first write fails, the bus faults at
    # once and says the safe-state frames could not be sent
    assert isinstance(ei.value, BusErrorFault)
    assert ei.value.safe_state_reached is False
    assert r.bus.state is BusState.FAULTED


def test_the_adapter_closing_its_pty_is_a_fault_not_a_hang(make):
    r = make().armed()
    hold = [JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5
    r.bus.cycle(hold)
    r.adapter.close_pty()
    t0 = time.monotonic()
    with pytest.raises(BusErrorFault):
        for _ in range(r.cfg.bus.watchdog_cycles):
            r.bus.cycle(hold)
    assert time.monotonic() - t0 < 1.0
    assert r.bus.state is BusState.FAULTED
    assert r.adapter.stats()["connected"] is False    # the process lives on
    with pytest.raises(can.CanError):
        r.host.recv(timeout=0.1)


def test_the_chunked_host_reader_runs_the_same_cycles_and_faults_the_same_way(make):
    r = make(chunked=True, reply_length=8).armed()
    assert isinstance(r.host, ChunkedSlcanBus)
    hold = [JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5
    for _ in range(50):
        assert r.bus.cycle(hold).missing == ()
    assert r.host.recv(timeout=0) is None             # nothing left over, and no wait
    assert r.bus.stats.frames.stale == 0
    want = pack_command(MitCommand(0.0, 0.0, 5.0, 0.5, 0.0), MINI_CHEETAH)
    per = frames_by_drive(r.adapter.frames(), r.ids)
    assert all(fs[-50:] == [want] * 50 for fs in per.values())
    r.adapter.close_pty()
    with pytest.raises(BusErrorFault):
        for _ in range(r.cfg.bus.watchdog_cycles):
            r.bus.cycle(hold)
    assert r.bus.state is BusState.FAULTED


def test_a_silent_drive_trips_its_watchdog(make):
    r = make(watchdog_cycles=3).armed()
    hold = [JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5
    r.adapter.inject(4, "silent")
    with pytest.raises(WatchdogFault) as ei:
        for _ in range(3):
            assert r.bus.cycle(hold).missing == ("j4",)
    assert ei.value.drive == "j4"
    r.adapter.sync()
    assert all(d["in_safe_state"] for d in r.adapter.drives())


def test_a_drive_heating_past_its_limit_is_an_over_temperature_fault(make):
    r = make(reply_length=8, max_temperature_c=80.0).armed()
    hold = [JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5
    temps = [r.bus.cycle(hold).states[2].temperature_c]
    assert temps[0] == 25.0
    r.adapter.heat(3, rate_c_per_s=300.0, to_c=120.0)   # 25 -> 80 °C in ~0.18 s
    t_end = time.monotonic() + 5.0
    with pytest.raises(OverTemperatureFault) as ei:
        while time.monotonic() < t_end:
            temps.append(r.bus.cycle(hold).states[2].temperature_c)
    assert ei.value.drive == "j3"
    assert "above the limit 80" in ei.value.reason
    assert temps == sorted(temps) and 25.0 < temps[-1] <= 80.0   # rising until it tripped
    assert r.bus.state is BusState.FAULTED
    r.adapter.sync()
    assert all(d["in_safe_state"] for d in r.adapter.drives())


# ----------------------------------------------------------------- lifecycle
def test_the_host_closing_the_port_and_opening_it_again(make):
    r = make().armed()
    hold = [JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5
    r.bus.cycle(hold)
    r.bus.close()                     # disarms: damping, exit
    r.host.shutdown()                 # python-can writes C and closes the port
    r.adapter.sync()
    s = r.adapter.stats()
    assert s["adapter"]["hangups"] == 1 and s["slcan"]["open"] is False
    r.host = open_host_bus(r.adapter.slave_path, 1_000_000)
    r.bus = DriveBus(r.cfg, bus=r.host)
    r.armed()
    assert r.bus.cycle(hold).missing == ()
    s = r.adapter.stats()["adapter"]
    assert s["opens"] == 2 and s["hangups"] == 1


def test_sigterm_is_a_clean_exit_with_the_statistics(make):
    r = make().armed()
    r.bus.cycle([JointCommand(0.0, 0.0, 5.0, 0.5, 0.0)] * 5)
    r.bus.disarm()
    r.adapter.sync()
    stats = r.adapter.terminate()
    assert r.adapter.proc.returncode == 0
    assert stats["stop_reason"] == "SIGTERM"
    w = stats["wire"]
    assert w["frames_by_source"]["host"] == 5 * 4       # exit, enter, command, damping+exit
    assert w["frames"] == 2 * w["frames_by_source"]["host"]
    assert 0 < w["busy_fraction"] < 1 and w["data_bytes"] == 20 * 8 + 20 * 6


def test_command_line_entry_point_with_a_ready_fd(tmp_path):
    rd, wr = os.pipe()
    stats_file = tmp_path / "stats.json"
    env = dict(os.environ, PYTHONPATH=REPO)
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.slcan_adapter", "--drives", "1,2", "--bitrate",
         "500000", "--reply-length", "8", "--ready-fd", str(wr), "--stats-file",
         str(stats_file)], pass_fds=(wr,), cwd=REPO, env=env)
    os.close(wr)
    try:
        with os.fdopen(rd) as fh:              # the ready line, then EOF: no sleep
            ready = json.loads(fh.readline())
        assert ready["event"] == "ready" and ready["pid"] == proc.pid
        bus = open_host_bus(ready["slave"], 500_000)
        try:
            assert bus.get_version(timeout=2.0) == (10, 13)
            assert bus.get_serial_number(timeout=2.0) == "EMU1"
            bus.send(can.Message(arbitration_id=2, data=EXIT_MOTOR_MODE, is_extended_id=False))
            msg = bus.recv(timeout=2.0)
            while msg is not None and msg.arbitration_id != 0:
                msg = bus.recv(timeout=2.0)
            assert msg is not None and msg.dlc == 8 and msg.data[0] == 2
        finally:
            bus.shutdown()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stats = json.loads(stats_file.read_text())
    assert stats["wire"]["bitrate"] == 500_000 and stats["wire"]["frames"] == 2
    assert stats["slcan"]["commands"]["V"] == 1


def test_start_failure_is_reported(monkeypatch):
    bad = AdapterConfig(drives=(), plant="no_such_module:nothing")
    with pytest.raises(AdapterError):
        start_adapter_process(bad, timeout=30.0)


# ------------------------------------------------------------------ several buses
def test_two_buses_in_one_process_each_its_own_wire_on_one_plant():
    """Drives 1-3 on bus 0 at 1 Mbit/s, drives 1-2 (the same ids) on bus 1 at 500 kbit/s: one
    pty and one wire each, all five on one plant's joints 0..4."""
    from drivers.slcan_drives import AdapterDrive
    drives = (AdapterDrive(1, bus=0), AdapterDrive(2, bus=0), AdapterDrive(3, bus=0),
              AdapterDrive(1, bus=1), AdapterDrive(2, bus=1))
    q0 = [0.1, 0.2, 0.3, 0.4, 0.5]
    acfg = AdapterConfig(drives=drives, bus_bitrates=(1_000_000, 500_000), stuffing="worst",
                         plant_kwargs={"q0": q0})
    ad = start_adapter_process(acfg)
    hosts = []
    try:
        assert len(ad.slave_paths) == 2 and ad.slave_paths[0] == ad.slave_path
        rates = (1_000_000, 500_000)
        cfgs = [example_config(n, channel=p, interface="slcan", bitrate=r,
                               reply_timeout_s=REPLY_TIMEOUT)
                for n, p, r in zip((3, 2), ad.slave_paths, rates)]
        hosts = [open_host_bus(p, r, chunked=True) for p, r in zip(ad.slave_paths, rates)]
        buses = [DriveBus(c, bus=h) for c, h in zip(cfgs, hosts)]
        for b in buses:
            b.configure()
        states = [b.read_states() for b in buses]
        # each bus reads its own joints of the one plant
        assert states[0].q == pytest.approx(q0[:3], abs=MINI_CHEETAH.p_step)
        assert states[1].q == pytest.approx(q0[3:], abs=MINI_CHEETAH.p_step)
        for b in buses:
            b.arm()
        ref = [-0.2] * 5
        for _ in range(40):
            buses[0].cycle([JointCommand(p, 0.0, 20.0, 1.0, 0.0) for p in ref[:3]])
            buses[1].cycle([JointCommand(p, 0.0, 20.0, 1.0, 0.0) for p in ref[3:]])
        for b in buses:
            b.disarm()
        ad.sync()
        s = ad.stats()["buses"]
        assert [w["wire"]["bitrate"] for w in s] == list(rates)
        # 44 transactions per bus (exit, enter, 40 commands, damping, exit): frames per wire
        assert s[0]["wire"]["frames_by_source"]["host"] == 3 * 44
        assert s[1]["wire"]["frames_by_source"]["host"] == 2 * 44
        # the same CAN id on both buses is two drives: each bus' frames reached its own
        per = {bus: frames_by_drive(ad.frames(clear=False, bus=bus), [1, 2]) for bus in (0, 1)}
        assert len(per[0][1]) == len(per[1][1]) == 44
        # worst-case stuffing: each wire's busy time is its own frames' bits at its own rate
        frame8, frame6 = (34 + 64) + 13 + (34 + 64 - 1) // 4, (34 + 48) + 13 + (34 + 48 - 1) // 4
        for w, n, r in zip(s, (3, 2), rates):
            assert w["wire"]["bits"] == 44 * n * (frame8 + frame6)
            assert w["wire"]["busy_s"] == pytest.approx(44 * n * (frame8 + frame6) / r, rel=1e-6)
        # the drives moved the plant toward the reference on both buses
        assert all(d["q"] < 0.0 for d in ad.drives())
    finally:
        for h in hosts:
            h.shutdown()
        ad.close()


@pytest.mark.parametrize("realtime", [True, False])
def test_a_real_time_writer_naps_after_a_write_so_the_pty_hands_the_bytes_on(make, monkeypatch,
                                                                             realtime):
    # a pty passes written bytes on from a kernel worker of normal priority: a SCHED_FIFO loop
    # that computes on after writing starves it (bench/bench_pty_handoff.py); a normal thread
    # is preempted by it and must not pay the nap
    import drivers.slcan_rig as slcan_rig
    r = make(chunked=True).armed()
    naps = []
    monkeypatch.setattr(slcan_rig, "_realtime_thread", lambda: realtime)
    monkeypatch.setattr(slcan_rig.time, "sleep", naps.append)
    frames = [pack_command(MitCommand(0.0, 0.0, 5.0, 0.5, 0.0), MINI_CHEETAH)] * 5
    r.host.send_many([can.Message(arbitration_id=i, data=f, is_extended_id=False)
                      for i, f in zip(r.ids, frames)])
    monkeypatch.undo()
    assert naps == ([ChunkedSlcanBus.handoff_s] if realtime else [])
    assert 0 < ChunkedSlcanBus.handoff_s <= 1e-4       # far below a 1 kHz period
    r.adapter.sync()
    per = frames_by_drive(r.adapter.frames(), r.ids)
    assert all(fs[-1] == frames[0] for fs in per.values())   # one write, all five delivered

