"""The emulated rig (rig.kind emulated): HardwareRig's host side (DriveBus on python-can's slcan
interface, NetFT, RealTimeClock) against the pybullet world in another process, in wall-clock
time.  Waits are bounded: the bus' reply timeout and watchdog, the control socket's timeouts,
the loop clock's periods; the physics is asserted with generous bounds (wall clock)."""

import dataclasses
import os
import select
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from drivers.faults import BusErrorFault, BusSilentFault, OverTemperatureFault, WatchdogFault
from lab.control.controller import DriveCommand
from lab.logs.recorder import Recorder
from lab.planning import preflight
from lab.procedure.motion import min_jerk, placement_target, solve_ik
from lab.protocol.steps import Placement
from lab.rig.emulated import EmulatedRig
from planners.objects.block import push_normal

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

RATE_HZ = 250.0           # one 1 Mbit/s bus carries 5 drives' cycle in ~1.1 ms (of 4 ms)
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _protocol(**rig):
    proto = preflight.protocol(os.path.join(REPO, "protocols", "exp2.yaml"), "emulated")
    return dataclasses.replace(
        proto, controller=dataclasses.replace(proto.controller, rate_hz=RATE_HZ),
        rig=dataclasses.replace(proto.rig, **rig))


@pytest.fixture(scope="module")
def model():
    return preflight.robot_model(_protocol())


@pytest.fixture
def make(model):
    made = []

    def factory(reply_length=6, **rig):
        proto = _protocol(**rig)
        r = EmulatedRig(proto, model, proto.task, reply_length=reply_length)
        made.append(r)
        r.start()
        return r, proto

    yield factory
    for r in made:
        r.close()
        assert r.adapter.proc.poll() is not None          # reaped: no orphan


def _hold(rig, proto, model, q, n):
    c = proto.controller
    out = []
    for _ in range(n):
        out.append(rig.cycle(DriveCommand(np.asarray(q, float), np.zeros(5), np.asarray(c.kp),
                                          np.asarray(c.kd), model.gravity(q)))[0])
    return np.array(out)


# ------------------------------------------------------------------------------- physics
def test_pd_with_gravity_holds_the_arm_and_without_torque_it_falls_as_gravity_says(make, model):
    import gc
    rig, proto = make()
    # the heap was frozen before the world started: arming runs no full collection while the
    # unarmed arm falls (inside the whole suite that collection let J3 reach 20 rad/s)
    assert gc.get_freeze_count() > 0
    q0 = np.asarray(proto.robot.q_start)
    q_read, _ = rig.read()
    rig.arm()
    armed_at = rig.adapter.stats()["physics"]["steps"]
    qs = _hold(rig, proto, model, q0, 300)            # 1.2 s in wall-clock time
    # the world runs at its own 1 kHz in the other process and skips what it could not run (a
    # stall on a loaded machine); unarmed, the arm sagged meanwhile (longer inside a big test
    # process: arming first runs a full garbage collection), and J2's PD (kp 50, kd 15) closes
    # the gap with a 0.3 s time constant: hold until 2.5 s of physics since arming, then judge
    for _ in range(30):
        if rig.adapter.stats()["physics"]["steps"] - armed_at >= 2500:
            break
        qs = np.concatenate([qs, _hold(rig, proto, model, q0, 50)])
    assert rig.adapter.stats()["physics"]["steps"] - armed_at >= 1000
    assert np.abs(qs[-50:] - q0).max() < 0.01        # held against gravity in the other process
    rig.disarm()                                      # zero torque: the arm falls
    q_start, _ = rig.read()
    for _ in range(25):                               # 0.1 s of reads, paced by the loop clock
        q_now, v_now = rig.read()
        rig.clock.wait_next()
    dq = q_now - q_start
    # the first motion of a free fall from rest is along q'' = -M(q)^-1 g(q)
    a = -np.linalg.solve(model.mass(q_start), model.gravity(q_start))
    assert np.linalg.norm(dq) > 0.02
    assert dq @ a / (np.linalg.norm(dq) * np.linalg.norm(a)) > 0.8


def test_a_tracked_motion_pushes_the_block_and_the_sensor_feels_it(make, model):
    rig, proto = make()
    task = proto.task
    n = push_normal(task.block.yaw)
    q0 = np.asarray(proto.robot.q_start)
    rig.arm()
    _hold(rig, proto, model, q0, 25)
    rig.place_block(task.block.start, task.block.yaw)
    before = rig.block_pose()
    touch = placement_target(proto.robot, task, Placement())
    q1 = solve_ik(model, touch + 0.08 * n, q0).q      # 8 cm beyond touching: a push
    c, forces, T = proto.controller, [], 1.5
    n0 = rig.ft.stats.samples
    for i in range(1, int(T * RATE_HZ) + 1):
        q, v = min_jerk(q0, q1, T, i / RATE_HZ)
        rig.cycle(DriveCommand(q, v, np.asarray(c.kp), np.asarray(c.kd), model.gravity(q)))
        forces.append(-n[:3] @ rig.wrench()[:3])
    _hold(rig, proto, model, q1, 50)
    after = rig.block_pose()
    moved = (after[:2] - before[:2]) @ n[:2]
    assert 0.01 < moved < 0.2                         # pushed along the normal, not thrown
    assert abs((after[:2] - before[:2]) @ np.array([-n[1], n[0]])) < 0.5 * moved
    assert max(forces) > 2.0                          # the F/T stream carried the contact
    # the sensor streams at the physics rate (1 kHz), not the loop's (generous: wall clock)
    assert rig.ft.stats.samples - n0 > 0.5 * T * proto.sim.physics_rate_hz


# -------------------------------------------------------------------------------- faults
def _recorded(rig, tmp_path):
    rec = Recorder(tmp_path / "fault.mcap", time_ns=rig.clock.now_ns)
    rig.attach(rec)
    return rec


def _read_mcap(path):
    topics = {}
    with open(path, "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages():
            topics.setdefault(channel.topic, []).append(message)
    return topics


#: cycles held before a fault is made: the MCAP must then hold >= 20 joint states (a cycle
#: whose replies all came too late logs none: CI's loaded machine lost 9 of 25)
BEFORE_FAULT = 100


def _closed_recording(rig, rec, path, fault=True):
    """The MCAP is readable up to the end: the states, and the fault's event if one came."""
    rig.attach(None)
    rec.close()
    topics = _read_mcap(path)
    assert len(topics["/joint_states"]) >= 20
    if fault:
        assert any(rig.bus.fault.kind.encode() in m.data for m in topics.get("/events", []))
    return topics


@pytest.mark.parametrize("watchdog, stop_s", [(5, 0.05), (100, 0.05), (5, 1.0)])
def test_sigstop_of_the_emulator_against_the_watchdog(make, model, tmp_path, watchdog, stop_s):
    rig, proto = make(watchdog_cycles=watchdog)
    q0 = np.asarray(proto.robot.q_start)
    rig.arm()
    rec = _recorded(rig, tmp_path)
    _hold(rig, proto, model, q0, BEFORE_FAULT)
    period = 1.0 / RATE_HZ
    # the bus faults when K cycles pass without a frame; each cycle takes at least its period
    must_fault = stop_s > watchdog * period
    rig.adapter.stop()
    t0, cycles = time.monotonic(), 0
    try:
        while time.monotonic() - t0 < stop_s:
            _hold(rig, proto, model, q0, 1)
            cycles += 1
        rig.adapter.cont()
        _hold(rig, proto, model, q0, 25)              # and the loop goes on
        fault = None
    except (BusSilentFault, WatchdogFault) as exc:
        # all drives fall silent: the bus is (BusSilentFault) — unless the adapter wrote one
        # drive's reply just before it stopped and the host read it in the first silent cycle:
        # then the others' watchdogs reach K a cycle before the bus' count (WatchdogFault)
        fault = exc
    finally:
        rig.adapter.cont()
    if must_fault:
        # the K-th silent cycle faults (the first after the stop may still get a reply the
        # adapter wrote before it stopped; a live cycle books its replies in the next one)
        assert fault is not None and watchdog - 1 <= cycles <= watchdog + 1
        assert fault.safe_state_reached is True        # written to the pty, read after SIGCONT
        rig.adapter.sync()
        assert all(d["in_safe_state"] for d in rig.adapter.drives())
    else:
        assert fault is None and rig.armed
        assert rig.adapter.stats()["physics"]["stalls"] >= 1
    _closed_recording(rig, rec, tmp_path / "fault.mcap", fault=must_fault)


def test_sigkill_of_the_emulator_is_a_bus_error_within_the_watchdog_cycles(make, model,
                                                                          tmp_path):
    rig, proto = make()
    q0 = np.asarray(proto.robot.q_start)
    rig.arm()
    rec = _recorded(rig, tmp_path)
    _hold(rig, proto, model, q0, BEFORE_FAULT)
    rig.adapter.kill()
    with pytest.raises(BusErrorFault) as ei:
        _hold(rig, proto, model, q0, proto.rig.watchdog_cycles)
    assert ei.value.safe_state_reached is False        # the port went with the process
    topics = _closed_recording(rig, rec, tmp_path / "fault.mcap")
    assert any(b"bus_error" in m.data for m in topics["/events"])


def test_the_emulator_closing_its_ptys_is_a_bus_error(make, model, tmp_path):
    rig, proto = make()
    q0 = np.asarray(proto.robot.q_start)
    rig.arm()
    rec = _recorded(rig, tmp_path)
    _hold(rig, proto, model, q0, BEFORE_FAULT)
    rig.adapter.close_pty()
    with pytest.raises(BusErrorFault):
        _hold(rig, proto, model, q0, proto.rig.watchdog_cycles)
    assert rig.adapter.stats()["connected"] is False   # the process and its world live on
    _closed_recording(rig, rec, tmp_path / "fault.mcap")


def test_a_drive_heating_past_the_limit_ends_in_the_safe_state(make, model, tmp_path):
    rig, proto = make(reply_length=8, max_temperature_c=60.0)
    q0 = np.asarray(proto.robot.q_start)
    rig.arm()
    rec = _recorded(rig, tmp_path)
    _hold(rig, proto, model, q0, BEFORE_FAULT)
    rig.adapter.heat(3, rate_c_per_s=200.0, to_c=100.0)   # 25 -> 60 °C in ~0.18 s
    with pytest.raises(OverTemperatureFault) as ei:
        _hold(rig, proto, model, q0, int(2.0 * RATE_HZ))
    assert ei.value.drive == "J3" and ei.value.safe_state_reached is True
    rig.adapter.sync()
    assert all(d["in_safe_state"] for d in rig.adapter.drives())
    _closed_recording(rig, rec, tmp_path / "fault.mcap")


# ------------------------------------------------------------------------------ lifetime
_HOST = textwrap.dedent("""
    import dataclasses, sys, time
    from lab.planning import preflight
    from lab.rig.emulated import EmulatedRig
    proto = preflight.protocol("protocols/exp2.yaml", "emulated")
    model = preflight.robot_model(proto)
    rig = EmulatedRig(proto, model, proto.task)
    print(rig.adapter.pid, flush=True)
    sys.stdin.read()            # until killed
""")


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_the_emulator_does_not_outlive_its_host(sig):
    host = subprocess.Popen([sys.executable, "-c", _HOST], cwd=REPO, stdout=subprocess.PIPE,
                            stdin=subprocess.PIPE, env=dict(os.environ, PYTHONPATH=REPO))
    try:
        pid = int(host.stdout.readline())
        fd = os.pidfd_open(pid)                       # readable once that process has exited
        try:
            assert not select.select([fd], [], [], 0)[0]
            host.send_signal(sig)                     # no clean-up code runs on the host
            host.wait(timeout=30)
            assert select.select([fd], [], [], 10.0)[0], "the emulator outlived its host"
        finally:
            os.close(fd)
    finally:
        if host.poll() is None:
            host.kill()
            host.wait()


def test_a_failure_after_the_emulator_started_stops_it(model, monkeypatch):
    import lab.rig.emulated as emulated
    started = []
    real = emulated.start_adapter_process

    def spy(*a, **kw):
        started.append(real(*a, **kw))
        return started[-1]

    def broken(*a, **kw):
        raise OSError("no such port")

    monkeypatch.setattr(emulated, "start_adapter_process", spy)
    monkeypatch.setattr(emulated, "open_host_bus", broken)
    proto = _protocol()
    with pytest.raises(OSError):
        EmulatedRig(proto, model, proto.task)
    assert started and started[0].proc.poll() == 0    # SIGTERM: a clean exit, reaped


# ------------------------------------------------------------------------ the F/T link
def _hold_for(rig, proto, model, q, seconds):
    return _hold(rig, proto, model, q, int(round(seconds * RATE_HZ)))


def _events(topics):
    return [m.data.decode(errors="replace") for m in topics.get("/events", [])]


def test_ft_packets_lost_30_percent_the_run_goes_on_and_the_losses_are_counted(make, model,
                                                                              tmp_path):
    rig, proto = make()
    assert rig.netns.isolated == (os.geteuid() == 0 and os.environ.get("LAB_NETNS") != "off")
    q0 = np.asarray(proto.robot.q_start)
    rig.arm()
    rec = _recorded(rig, tmp_path)
    rig.mark_bus_stats()
    before = rig.adapter.ft("stats")
    rig.set_ft_link(loss=0.3)
    _hold_for(rig, proto, model, q0, 1.5)             # ~1500 samples at the physics rate
    assert rig.armed and rig.bus.fault is None        # 30 % loss never leaves a 0.1 s gap
    after = rig.adapter.ft("stats")
    made = after["sent"] + after["dropped"] - before["sent"] - before["dropped"]
    dropped = after["dropped"] - before["dropped"]
    assert made > 500
    assert 0.3 - 5 * np.sqrt(0.21 / made) < dropped / made < 0.3 + 5 * np.sqrt(0.21 / made)
    report = rig.ft_report()
    # the client sees each drop as a gap in rdt_sequence (the last ones once a sample follows:
    # under load the client's reader can be a few ms — a few drops — behind the emulator)
    assert dropped - max(5, 0.05 * dropped) <= report["lost"] <= dropped
    assert report["age_max_s"] < proto.rig.ft_max_age_s
    topics = _closed_recording(rig, rec, tmp_path / "fault.mcap", fault=False)
    assert any("ft_link" in e and "loss 0.3" in e for e in _events(topics))
    import re                                         # counted in the file (a bit later)
    logged = [int(m.group(1)) for e in _events(topics) if (m := re.search(r"(\d+) lost", e))]
    assert logged and report["lost"] <= logged[-1] <= report["lost"] + 0.5 * made


def test_ft_link_dead_is_a_stale_sensor_fault_within_the_max_age(make, model, tmp_path):
    from drivers.faults import StaleSensorFault
    rig, proto = make()
    q0 = np.asarray(proto.robot.q_start)
    rig.arm()
    rec = _recorded(rig, tmp_path)
    _hold_for(rig, proto, model, q0, 0.2)
    rig.set_ft_link(loss=1.0)
    t0 = time.monotonic()
    with pytest.raises(StaleSensorFault) as ei:
        _hold_for(rig, proto, model, q0, 2.0)
    waited = time.monotonic() - t0
    max_age, period = proto.rig.ft_max_age_s, 1.0 / RATE_HZ
    # not before the newest sample is that old, and within a few periods after (wall clock)
    assert max_age - period <= waited <= max_age + 0.15
    assert ei.value.safe_state_reached is True
    rig.adapter.sync()
    assert all(d["in_safe_state"] for d in rig.adapter.drives())
    topics = _closed_recording(rig, rec, tmp_path / "fault.mcap")
    assert any("sensor_stale" in e for e in _events(topics))


def test_ft_delay_is_recorded_as_the_samples_age_and_past_the_max_age_faults(make, model,
                                                                            tmp_path):
    from drivers.faults import StaleSensorFault
    rig, proto = make()
    q0 = np.asarray(proto.robot.q_start)
    max_age = proto.rig.ft_max_age_s
    rig.arm()
    rec = _recorded(rig, tmp_path)
    rig.mark_bus_stats()
    _hold_for(rig, proto, model, q0, 0.2)
    quiet = rig.ft_report()["age_max_s"]
    rig.set_ft_link(delay_s=0.5 * max_age)            # the stream pauses that long, then goes on
    _hold_for(rig, proto, model, q0, 0.6)
    assert rig.armed
    stats = rig.adapter.ft("stats")
    assert stats["delayed"] > 100 and stats["delay_s"] == pytest.approx(0.5 * max_age)
    age = rig.ft_report()["age_max_s"]
    assert quiet < 0.4 * max_age and 0.4 * max_age < age < max_age
    rig.set_ft_link(delay_s=3.0 * max_age)            # later than the rig accepts
    with pytest.raises(StaleSensorFault):
        _hold_for(rig, proto, model, q0, 2.0)
    assert rig.ft_report()["age_max_s"] > max_age
    topics = _closed_recording(rig, rec, tmp_path / "fault.mcap")
    assert len(topics["/ft/wrench"]) > 300
    assert any("sensor_stale" in e for e in _events(topics))


# ------------------------------------------------------------- a fault in a lab run
def _emulated_protocol(tmp_path, repo, steps=None):
    import yaml
    from lab.protocol import protocol as P
    data = yaml.safe_load((repo / "protocols" / "exp3.yaml").read_text())
    data["rig"]["kind"] = "emulated"
    data.setdefault("controller", {})["rate_hz"] = RATE_HZ
    data["steps"] = steps or ["friction", "plan", {"execute": {"repetitions": 1}}]
    path = tmp_path / "emulated.yaml"
    path.write_text(yaml.safe_dump(data))
    return P.load(path)


@pytest.mark.parametrize("fault", ["drive", "ft"])
def test_a_fault_during_execute_is_named_in_summary_json_with_its_channel(tmp_path, repo,
                                                                          fault):
    import json

    from drivers.faults import DriveFault
    from lab.procedure.runner import Runner
    proto = _emulated_protocol(tmp_path, repo)
    last = proto.rig.buses[-1]
    joint = last.drives[0]
    can_id = proto.rig.drive_ids[list(proto.robot.actuated_joints).index(joint)]

    def on_cycle(runner, step, i):
        if step == "execute" and i == 50:
            if fault == "drive":             # that drive stops answering
                runner.rig.adapter.inject(can_id, "silent", bus=len(proto.rig.buses) - 1)
            else:                            # the F/T link dies
                runner.rig.set_ft_link(loss=1.0)

    runner = Runner(proto, runs_dir=tmp_path / "runs", quiet=True, on_cycle=on_cycle)
    with pytest.raises(DriveFault):
        runner.run()
    doc = json.loads((runner.run_dir / "summary.json").read_text())
    assert doc["status"] == "fault" and doc["rig"] == "emulated"
    if fault == "drive":
        assert doc["fault"]["kind"] == "watchdog"
        assert doc["fault"]["channel"] == last.channel and doc["fault"]["drive"] == joint
    else:
        assert doc["fault"]["kind"] == "sensor_stale" and doc["fault"]["device"] == "ft"
    assert doc["fault"]["safe_state_reached"] is True and "damped" in doc["safe_state"]
    # per bus over the execute step, up to the fault
    assert set(doc["buses"]) == {g.channel for g in proto.rig.buses}
    assert all(b["cycles"] > 40 and "load" in b for b in doc["buses"].values())
    # each loop's share of its CPU (a real-time thread past the kernel's limit is stopped)
    from drivers.realtime import rt_share_limit
    for b in doc["buses"].values():
        assert 0 < b["host_cpu_share_max"] <= 1.05 and 0 < b["emulator_cpu_share_max"] <= 1.05
        assert b["rt_share_limit"] == rt_share_limit()
    # the recording is complete up to the fault and readable
    topics = _read_mcap(runner.run_dir / "execute_rep01.mcap")
    assert len(topics["/joint_states"]) > 50
    assert any(doc["fault"]["kind"] in e for e in _events(topics))


@pytest.mark.slow
def test_a_live_repetition_is_commanded_throughout_and_its_force_estimate_comes_after(
        tmp_path, repo):
    # the force estimate (seconds of Kalman smoothing) once ran between the trajectory and the
    # move back, the live arm armed and uncommanded for 0.5-1.7 s: now every period of the
    # repetition's recording is a few cycles at most, and summary.json has the estimate
    import json

    from lab.procedure.runner import Runner
    proto = _emulated_protocol(tmp_path, repo)
    runner = Runner(proto, runs_dir=tmp_path / "runs", quiet=True)
    runner.run()
    doc = json.loads((runner.run_dir / "summary.json").read_text())
    assert doc["status"] == "completed", doc["message"]
    rep = doc["repetitions"][0]
    assert rep["impulse_measured_Ns"] is not None and rep["impulse_measured_Ns"] > 0
    assert rep["peak_force_N"] is not None and rep["peak_force_N"] > 0
    topics = _read_mcap(runner.run_dir / "execute_rep01.mcap")
    sent = np.unique([m.log_time for m in topics["/can/tx"]]) * 1e-9
    period = 1.0 / proto.controller.rate_hz
    assert len(sent) > 1000 and np.max(np.diff(sent)) < 25 * period


@pytest.mark.slow
def test_the_arm_time_scaling_left_armed_is_held_while_the_prediction_is_looked_up(
        tmp_path, repo, monkeypatch):
    # after time scaling the live arm stays armed; the execute step then looked up its
    # predicted distribution in data/sweeps (0.3 s here) with no cycle running: a real drive
    # with a CAN timeout drops out meanwhile.  The lookup is made slow on purpose here.
    import json

    from lab.procedure.runner import Runner
    from lab.sweep import sweep
    slow_s = 0.6

    def slow_lookup(*args, **kw):
        time.sleep(slow_s)                    # stands for the file reads of a real lookup
        return None

    monkeypatch.setattr(sweep, "prediction_for_run", slow_lookup)
    proto = _emulated_protocol(tmp_path, repo, steps=[
        "friction", "plan", {"time_scaling": {"ladder": [1.0], "max_tracking_error_rad": [0.25]}},
        {"execute": {"repetitions": 1}}])
    runner = Runner(proto, runs_dir=tmp_path / "runs", quiet=True)
    runner.run()
    doc = json.loads((runner.run_dir / "summary.json").read_text())
    assert doc["status"] == "completed", doc["message"]
    for ch, b in doc["buses"].items():     # the execute step's longest period, from its start
        assert b["period_ms"]["max"] < 0.4 * slow_s * 1e3, (ch, b["period_ms"])


# ---------------------------------------------------------------------------- bring-up
def test_check_rig_on_the_emulated_rig_reads_every_drive_bus_and_the_sensor(tmp_path, repo):
    """`lab check-rig --rig emulated --json`: each drive by id and bus with its position,
    temperature and error code (8-byte replies), its reply latency; each bus's load; the F/T
    stream's rate, age and bias; the limits — from the emulator process, nothing armed."""
    import json

    import yaml

    from drivers.can_timing import bus_load
    data = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    data.setdefault("controller", {})["rate_hz"] = RATE_HZ
    for b in data["rig"]["buses"]:
        b["reply_bytes"] = 8
    path = tmp_path / "bringup.yaml"
    path.write_text(yaml.safe_dump(data))
    r = subprocess.run([sys.executable, "-m", "lab.cli", "check-rig", str(path), "--rig",
                        "emulated", "--json"], capture_output=True, text=True, cwd=repo,
                       timeout=120, env=dict(os.environ, PYTHONPATH=REPO))
    doc = json.loads(r.stdout)
    assert r.returncode == 0 and doc["ready"] and doc["rig"] == "emulated", doc["problems"]
    groups = {d: b["channel"] for b in data["rig"]["buses"] for d in b["drives"]}
    ids = dict(zip(groups, data["rig"].get("drive_ids", [1, 2, 3, 4, 5])))
    assert [d["name"] for d in doc["drives"]] == list(groups)
    for d in doc["drives"]:
        assert d["bus"] == groups[d["name"]] and d["can_id"] == ids[d["name"]]
        lo, hi = d["range_rad"]
        assert lo <= d["position_rad"] <= hi
        assert d["temperature_c"] == pytest.approx(25.0, abs=0.5) and d["error_code"] == 0
        assert d["answered"] >= 0.9 * d["reads"] and 0 < d["latency_ms"]["p50"] < 1e3 / RATE_HZ
    for b in data["rig"]["buses"]:
        got = doc["buses"][b["channel"]]
        assert got["drives"] == b["drives"]
        assert got["load"] == pytest.approx(bus_load(len(b["drives"]), RATE_HZ, 1e6, 8, 8))
    ft = doc["ft"]                                    # one sample per physics step (1 kHz)
    assert 500 < ft["rate_hz"] < 2000 and ft["age_s"] < data["rig"].get("ft_max_age_s", 0.1)
    assert np.all(np.isfinite(ft["bias"]["force_N"])) and ft["lost"] == 0
    assert doc["limits"] and all(x["ok"] for x in doc["limits"])
