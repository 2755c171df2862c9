"""The Net F/T protocol over a real network link (issue 26, items 1 and 5): the emulator in its
own network namespace (drivers.netns), the client in the root namespace on the veth pair's
host end; packet loss and delay made by the emulator (the kernel here has no netem).

Every wait is on a condition with a bounded timeout; wall-clock numbers have generous bounds.
Without root or network namespaces the link tests skip with the reason; the loopback
fallback is tested on every machine.
"""
import os
import re
import socket
import subprocess
import sys
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from drivers import netns
from drivers.ati_emulator_proc import EmulatorProcess, synthetic_wrench
from drivers.ati_emulator_proc import main as emulator_main
from drivers.ati_netft import NetFT, check_sample_age
from drivers.drive_bus import BusState
from drivers.emulators import EmulatedRig
from drivers.faults import StaleSensorFault
from drivers.plant import IdealJointPlant
from drivers.rdt_protocol import RDT_PORT
from drivers.testing import unique_channel
from lab.control.controller import DriveCommand
from lab.protocol.config import BusGroupConfig
from lab.rig.rig import HardwareRig, RigConfig

WAIT_S = 10.0
COUNT = 1e-6            # one count of the default calibration [N] / [N m]


@pytest.fixture(autouse=True)
def nothing_left_behind():
    """After every test: no namespace or interface of this process remains."""
    yield
    assert netns.ours(os.getpid()) == []


@pytest.fixture
def ns():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        link = netns.open_netns()
    if not link.isolated:
        pytest.skip(f"no network namespace: {link.reason}")
    assert caught == []                      # a real namespace warns about nothing
    try:
        yield link
    finally:
        link.close()


@pytest.fixture
def emulator(ns):
    """-> start(**kw): the emulator process inside ``ns``, bound on its address."""
    made = []

    def start(**kw):
        kw.setdefault("rate_hz", 1000.0)
        p = EmulatorProcess(ns.exec_prefix(), bind=ns.rig_ip, timeout_s=WAIT_S, **kw)
        made.append(p)
        return p

    yield start
    for p in made:
        assert p.close() == 0


@pytest.fixture
def client():
    made = []

    def start(address, **kw):
        ft = NetFT(*address, **kw)
        made.append(ft)
        ft.start()
        return ft

    yield start
    for ft in made:
        ft.stop()


def assert_wrenches_right(samples, wave="sine"):
    """Every sample is the wrench the sensor made for its ft_sequence (to one count)."""
    assert samples
    for s in samples:
        np.testing.assert_allclose(s.wrench, synthetic_wrench(s.ft_sequence, wave),
                                   atol=COUNT, rtol=0)


def wait_past(ft, rdt_sequence):
    """Wait (bounded) until the client holds a sample at or after ``rdt_sequence`` on a
    lossless stream: one sample per sequence number from the newest one on."""
    newest = ft.latest().rdt_sequence
    return ft.wait_for_samples(ft.stats.samples + max(rdt_sequence - newest, 0) + 1,
                               timeout=WAIT_S)


# ------------------------------------------------------------------ the namespace
def test_the_namespace_has_a_network_stack_of_its_own(ns):
    assert re.fullmatch(r"ftns-\d+-\d+", ns.name) and len(ns.host_if) <= 15
    assert ns.exec_prefix()[1:] == ["netns", "exec", ns.name]
    inside = subprocess.run(ns.exec_prefix() + ["ip", "-o", "-4", "addr", "show"],
                            capture_output=True, text=True, timeout=WAIT_S).stdout
    assert f"inet {ns.rig_ip}/30" in inside and "inet 127.0.0.1/8" in inside  # lo is up
    assert ns.host_ip not in inside
    # the rig's address belongs to the namespace, not to the host: nothing here can bind it
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s, pytest.raises(OSError):
        s.bind((ns.rig_ip, 0))
    assert sorted(netns.ours(os.getpid())) == sorted([ns.name, ns.host_if])


def test_two_links_at_once_get_distinct_names_and_subnets(ns):
    with netns.open_netns() as other:
        assert other.isolated and other.name != ns.name and other.host_if != ns.host_if
        assert {other.host_ip, other.rig_ip}.isdisjoint({ns.host_ip, ns.rig_ip})
    assert other.name not in netns.ours(os.getpid())       # closed at once
    other.close()                                          # idempotent


def test_leftovers_of_a_dead_process_are_removed(ns):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    name, host_if = f"ftns-{dead}-0", f"fth{dead}n0"
    ip = ns.ip
    with netns._lock():          # another test process's open_netns would clean them too
        subprocess.run([ip, "netns", "add", name], check=True, timeout=WAIT_S)
        subprocess.run([ip, "link", "add", host_if, "type", "veth", "peer", "name",
                        f"ftr{dead}n0"], check=True, timeout=WAIT_S)
        assert len(netns.ours(int(dead))) == 3
        removed = netns.cleanup_stale(ip)
    assert name in removed and host_if in removed
    assert netns.ours(int(dead)) == [] and ns.name in netns.ours(os.getpid())   # ours stays


@pytest.mark.parametrize("how", ["env", "argument", "no-ip", "not-root"])
def test_without_a_namespace_the_link_is_loopback_with_one_warning(monkeypatch, how, client):
    if how == "env":
        monkeypatch.setenv(netns.ENV, "off")
    if how == "not-root":
        monkeypatch.setattr(os, "geteuid", lambda: 1000)
    with pytest.warns(RuntimeWarning) as caught:
        link = netns.open_netns(loopback_only=how == "argument",
                                ip="/nonexistent/ip" if how == "no-ip" else "ip")
    assert len(caught) == 1
    expected = {"env": "LAB_NETNS=off", "argument": "asked", "no-ip": "/nonexistent/ip",
                "not-root": "not root"}[how]
    assert expected in link.reason and expected in str(caught[0].message)
    assert "loopback 127.0.0.1" in str(caught[0].message)
    assert (link.name, link.host_ip, link.rig_ip, link.exec_prefix()) == (
        None, "127.0.0.1", "127.0.0.1", [])
    link.close()
    if how == "env":        # what the fallback gives still carries the protocol
        with EmulatorProcess(link.exec_prefix(), bind=link.rig_ip, port=0,
                             timeout_s=WAIT_S) as p:
            ft = client(p.address)
            assert ft.wait_for_samples(50, timeout=WAIT_S)
            assert_wrenches_right(ft.read_samples())


# ------------------------------------------------------------------ the protocol
def test_samples_arrive_over_the_veth_pair(emulator, client):
    p = emulator()
    assert p.address == (p.address[0], RDT_PORT)          # the sensor's own port, in its ns
    ft = client(p.address)
    assert ft.wait_for_samples(300, timeout=WAIT_S)
    samples = ft.read_samples()
    seqs = [s.rdt_sequence for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert (ft.lost, ft.stats.foreign, ft.stats.malformed) == (0, 0, 0)
    assert_wrenches_right(samples)
    # the sine is there: samples 1..300 take Fx from its mean to its crest, 5 N above
    fx = [s.wrench[0] for s in samples]
    assert 4.5 < max(fx) - min(fx) <= 5.0 + COUNT
    ft.bias()                              # the request reaches the sensor across the link
    assert wait_past(ft, p.counters()["next_rdt_sequence"])
    assert p.counters()["commands"] == 2


def test_30_percent_loss_is_counted_from_the_sequence_gaps(emulator, client):
    p = emulator(loss=0.3, seed=11)
    ft = client(p.address)
    assert ft.wait_for_samples(700, timeout=WAIT_S)
    at_change = p.set_link(loss=0.0)
    # the last gap shows once a record after it arrives: wait past the lossy part
    assert wait_past(ft, at_change["next_rdt_sequence"])
    final = p.counters()
    n_lossy = at_change["next_rdt_sequence"] - 1
    assert final["dropped"] in (at_change["dropped"], at_change["dropped"] + 1)
    assert ft.lost == final["dropped"]
    assert 0.25 < final["dropped"] / n_lossy < 0.35, (final, n_lossy)
    samples = ft.read_samples()
    first, last = samples[0].rdt_sequence, samples[-1].rdt_sequence
    assert first == 1 and ft.stats.samples + ft.lost == last - first + 1
    assert ft.stats.out_of_order == 0
    assert_wrenches_right(samples)         # the wrench stays right across every gap


def test_total_loss_trips_the_stale_sensor_check(emulator, client):
    p = emulator()
    ft = client(p.address)
    assert ft.wait_for_samples(50, timeout=WAIT_S)
    assert check_sample_age(ft, 0.25) < 0.25
    p.set_link(loss=1.0)
    assert not ft.wait_for_samples(ft.stats.samples + 50, timeout=0.5)   # silence
    with pytest.raises(StaleSensorFault, match=r"rig.ft_max_age_s 0.25 s") as ei:
        check_sample_age(ft, 0.25)
    assert ei.value.safe_state_reached is None            # no bus was there to damp
    assert p.counters()["dropped"] > 0


def test_total_loss_puts_the_hardware_rig_in_the_safe_state(ns, emulator):
    p = emulator()
    robot = SimpleNamespace(nq=2, joint_names=("j1", "j2"), q_lower=[-2.0, -2.0],
                            q_upper=[2.0, 2.0], v_max=[5.0, 5.0], tau_max=[10.0, 10.0])
    hold = DriveCommand(p_ref=np.zeros(2), v_ref=np.zeros(2), kp=np.full(2, 20.0),
                        kd=np.full(2, 1.0), tau_ff=np.zeros(2))
    cfg = RigConfig(kind="hardware", drive_ids=(1, 2), can_interface="virtual",
                    buses=(BusGroupConfig(unique_channel(), ("j1", "j2")),),
                    ft_address=ns.rig_ip, ft_max_age_s=0.25)
    rig = HardwareRig(robot, cfg, rate_hz=500.0)     # its NetFT: rig_ip, port 49152
    drives = EmulatedRig.from_configs(IdealJointPlant(2), [m.config for m in rig.bus.members])
    rig.bus.on_sent = drives.on_sent
    try:
        rig.start()
        assert rig.ft.wait_for_samples(20, timeout=WAIT_S)
        rig.arm()
        for _ in range(100):                            # streaming: no fault
            rig.cycle(hold)
        assert rig.bus.state is BusState.ARMED and rig.ft.lost == 0
        p.set_link(loss=1.0)
        with pytest.raises(StaleSensorFault, match="rig.ft_max_age_s 0.25 s") as ei:
            for k in range(10_000):                     # 2 ms a cycle: at most 20 s
                rig.cycle(hold)
        age = float(re.search(r"sample is (\d+\.\d+) s old", str(ei.value)).group(1))
        assert 0.25 <= age < 1.25 and k >= 1
        assert rig.bus.state is BusState.FAULTED and drives.all_in_safe_state()
    finally:
        rig.close()
        drives.close()


@pytest.mark.parametrize("delay_s,jitter_s", [(0.05, 0.0), (0.04, 0.04)])
def test_delay_shows_as_latency_and_does_not_hold_up_the_stream(emulator, client, delay_s,
                                                                  jitter_s):
    p = emulator(delay_s=delay_s, jitter_s=jitter_s, seed=5)
    ft = client(p.address)
    assert ft.wait_for_samples(400, timeout=WAIT_S)
    latency = ft.start_latency_s()
    # the round trip: the start request, one sensor period at most, the delay and jitter
    assert delay_s - 0.01 <= latency <= delay_s + jitter_s + 0.1, latency
    samples = ft.read_samples()
    # delayed datagrams keep their order, and the stream keeps its rate: a queue, not a
    # 50 ms stall per datagram (that would be 20 samples a second)
    seqs = [s.rdt_sequence for s in samples]
    assert seqs == list(range(1, len(seqs) + 1)) and ft.stats.out_of_order == 0
    gaps = np.diff([s.t_ns for s in samples]) * 1e-9
    assert np.median(gaps) < 0.005, np.median(gaps)
    c = p.counters()
    assert c["delayed"] == c["sent"] + c["pending"] and c["pending"] >= 1
    assert_wrenches_right(samples)
    # settable at run time: once the queued ones have left, a fresh start without the
    # delay answers within a few periods, below the delayed bound above
    # (the least of three starts: scheduling on a loaded machine only ever adds)
    p.set_link(delay_s=0.0, jitter_s=0.0)
    fresh = []
    for _ in range(3):
        ft.stop()
        assert p.drain(WAIT_S)
        ft.start()
        assert ft.wait_for_samples(ft.stats.samples + 10, timeout=WAIT_S)
        fresh.append(ft.start_latency_s())
    assert min(fresh) < delay_s - 0.01, fresh


def test_bad_link_settings_are_refused_naming_the_field(emulator):
    p = emulator()
    with pytest.raises(ValueError, match="loss must be"):
        p.set_link(loss=1.5)
    with pytest.raises(ValueError, match="delay_s must be"):
        p.set_link(delay_s=-0.01)
    assert "unknown fields" in p.request({"cmd": "set", "lossy": 1})["error"]
    c = p.counters()
    assert (c["loss"], c["delay_s"], c["jitter_s"]) == (0.0, 0.0, 0.0)   # nothing changed


@pytest.mark.parametrize("args,option", [(["--loss", "1.5"], "--loss"),
                                         (["--rate", "0"], "--rate"),
                                         (["--delay-ms", "nan"], "--delay-ms"),
                                         (["--port", "70000"], "--port"),
                                         (["--wave", "square"], "--wave")])
def test_the_process_refuses_bad_options_with_exit_2(args, option, capsys):
    with pytest.raises(SystemExit) as ei:
        emulator_main(args)                 # what `python -m drivers.ati_emulator_proc` runs
    err = capsys.readouterr().err
    assert ei.value.code == 2 and option in err and ("must be" in err or "choice" in err)


def test_the_module_runs_as_the_process():
    r = subprocess.run([sys.executable, "-m", "drivers.ati_emulator_proc", "--loss", "-1"],
                       capture_output=True, text=True, timeout=WAIT_S, stdin=subprocess.DEVNULL,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert r.returncode == 2 and "--loss: must be a number in [0, 1]" in r.stderr
