"""Drive bus on the virtual CAN bus with emulated drives in lock-step:
lifecycle, clamps, NaN/inf, watchdog, malformed frames, range checks, e-stop."""

import math
import signal
import time
from types import SimpleNamespace

import pytest

from drivers.drive_bus import BusState, DriveBus
from drivers.emulators import EmulatedRig, FaultMode
from drivers.faults import (BusSilentFault, EmergencyStop, InvalidCommandFault, LifecycleError,
                            NonFiniteCommandFault, OutOfRangeFault, WatchdogFault)
from drivers.joint_command import JointCommand
from drivers.mit_protocol import EXIT_MOTOR_MODE, MINI_CHEETAH, special_frame_kind, unpack_command
from drivers.plant import IdealJointPlant
from drivers.testing import FrameListener, example_config
from lab.control.clock import SimClock

DAMPING = 1.5


class Setup:
    def __init__(self, n=5, q0=None, reply_length=6, **bus):
        bus.setdefault("damping_kd", DAMPING)
        self.cfg = example_config(n, **bus)
        self.channel = self.cfg.bus.channel
        self.listener = FrameListener(self.channel)
        self.plant = IdealJointPlant(n, q0=q0)
        self.clock = SimClock()
        self.rig = EmulatedRig.from_config(self.plant, self.cfg, clock=self.clock,
                                           reply_length=reply_length)
        self.bus = DriveBus(self.cfg, on_sent=self.rig.on_sent, time_ns=self.clock.now_ns)
        self.ids = [d.can_id for d in self.cfg.drives]

    def armed(self):
        self.bus.configure()
        self.bus.arm()
        return self

    def hold(self, kp=20.0, kd=1.0):
        n = len(self.ids)
        return [JointCommand(0.0, 0.0, kp, kd, 0.0)] * n

    def host_frames(self):
        """Frames the host sent since the last call: [(can_id, data)]."""
        return [(i, d) for i, d in self.listener.poll() if i in self.ids]

    def close(self):
        self.bus.close()
        self.rig.close()
        self.listener.close()


@pytest.fixture
def make():
    made = []

    def factory(**kw):
        s = Setup(**kw)
        made.append(s)
        return s

    yield factory
    for s in made:
        s.close()


def assert_only_safe_sequence(frames, ids, damping=DAMPING, damping_cycles=1):
    """Every drive got exactly damping x damping_cycles then exit, nothing else."""
    per = {i: [d for j, d in frames if j == i] for i in ids}
    for i, fs in per.items():
        assert len(fs) == damping_cycles + 1, (i, [f.hex() for f in fs])
        for f in fs[:-1]:
            c = unpack_command(f, MINI_CHEETAH)
            assert special_frame_kind(f) is None
            assert c.kp == 0.0
            assert c.kd == pytest.approx(damping, abs=MINI_CHEETAH.kd_step)
            assert abs(c.torque) <= MINI_CHEETAH.t_step
            assert abs(c.velocity) <= MINI_CHEETAH.v_step
        assert fs[-1] == EXIT_MOTOR_MODE


# ---------------------------------------------------------------- lifecycle
def test_lifecycle_errors(make):
    s = make()
    b = s.bus
    assert b.state is BusState.UNCONFIGURED
    with pytest.raises(LifecycleError, match="UNCONFIGURED"):
        b.cycle(s.hold())
    with pytest.raises(LifecycleError, match="needs CONFIGURED"):
        b.arm()
    with pytest.raises(LifecycleError):
        b.read_states()
    b.configure()
    with pytest.raises(LifecycleError, match="cannot configure"):
        b.configure()
    with pytest.raises(LifecycleError, match="send commands in state CONFIGURED"):
        b.cycle(s.hold())
    res = b.read_states()  # reading allowed when configured
    assert res.missing == () and all(st.fresh for st in res.states)
    assert s.host_frames() == [(i, EXIT_MOTOR_MODE) for i in s.ids]
    b.arm()
    assert b.state is BusState.ARMED
    assert all(e.motor_mode for e in s.rig.emulators)
    with pytest.raises(LifecycleError, match="read states in state ARMED"):
        b.read_states()
    with pytest.raises(LifecycleError, match="arm in state ARMED"):
        b.arm()
    with pytest.raises(InvalidCommandFault, match="need 5 commands"):  # also a ValueError
        b.cycle(s.hold()[:4])
    assert b.state is BusState.FAULTED and s.rig.all_in_safe_state()
    b.reset_fault()
    b.arm()
    with pytest.raises(ValueError, match="unknown"):
        b.cycle({**{n: JointCommand() for n in b.names}, "nope": JointCommand()})
    assert b.state is BusState.FAULTED
    b.reset_fault()
    b.arm()
    b.cycle({n: JointCommand(0.0, 0.0, 5.0, 0.5) for n in b.names})
    b.disarm()
    assert b.state is BusState.CONFIGURED and s.rig.all_in_safe_state()
    with pytest.raises(LifecycleError, match="needs ARMED"):
        b.cycle(s.hold())
    b.close()
    assert b.state is BusState.CLOSED
    with pytest.raises(LifecycleError):
        b.configure()


def test_unavailable_interface_gives_clear_error():
    from drivers.faults import BusErrorFault
    cfg = example_config(2, interface="socketcan", channel="no-such-can-device")
    bus = DriveBus(cfg)
    with pytest.raises(BusErrorFault, match="cannot open CAN bus socketcan:no-such-can-device"):
        bus.configure()
    assert bus.state is BusState.UNCONFIGURED


def test_faulted_state_needs_reset_then_rearms(make):
    s = make(watchdog_cycles=2).armed()
    s.rig.emulator(4).inject(FaultMode.SILENT, count=2)
    s.bus.cycle(s.hold())
    with pytest.raises(WatchdogFault):
        s.bus.cycle(s.hold())
    assert s.bus.state is BusState.FAULTED
    with pytest.raises(WatchdogFault, match="j4"):  # the fault is raised again
        s.bus.cycle(s.hold())
    with pytest.raises(LifecycleError, match="reset_fault"):
        s.bus.arm()
    s.bus.reset_fault()
    assert s.bus.state is BusState.CONFIGURED
    s.bus.arm()
    r = s.bus.cycle(s.hold())
    assert r.missing == ()


# ----------------------------------------------------------------- clamping
def test_commands_clamped_to_joint_limits_before_packing(make):
    s = make().armed()  # limits: q +-3, v +-20, tau +-12, kp/kd model 500/5
    s.host_frames()
    cmds = s.hold()
    cmds[1] = JointCommand(position=5.0, velocity=-100.0, kp=900.0, kd=9.0, torque_ff=50.0)
    s.bus.cycle(cmds)
    frames = dict(s.host_frames())
    c = unpack_command(frames[2], MINI_CHEETAH)
    m = MINI_CHEETAH
    assert c.position == pytest.approx(3.0, abs=m.p_step)
    assert c.velocity == pytest.approx(-20.0, abs=m.v_step)
    assert c.kp == pytest.approx(500.0, abs=m.kp_step)
    assert c.kd == pytest.approx(5.0, abs=m.kd_step)
    assert c.torque == pytest.approx(12.0, abs=m.t_step)
    # the emulated drive received exactly that (clamped, quantised) command
    assert s.rig.emulator(2).command == c
    assert s.bus.stats.frames.clamped == 1
    unclamped = unpack_command(frames[1], m)
    assert unclamped.kp == pytest.approx(20.0, abs=m.kp_step)


# ------------------------------------------------------------------ NaN/inf
@pytest.mark.parametrize("field", ["position", "velocity", "kp", "kd", "torque_ff"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_a_fault_and_never_sent(make, field, bad):
    s = make().armed()
    for _ in range(3):
        s.bus.cycle(s.hold())
    s.host_frames()
    cmds = s.hold()
    # a JointCommand refuses NaN / inf when it is made (test_adversarial_drivers); the bus
    # checks any other command object it is given
    cmds[2] = SimpleNamespace(**{**dict(position=0.0, velocity=0.0, kp=20.0, kd=1.0,
                                        torque_ff=0.0), field: bad})
    with pytest.raises(NonFiniteCommandFault) as ei:
        s.bus.cycle(cmds)
    assert ei.value.drive == "j3" and field in str(ei.value)
    # nothing of that cycle reached the bus: only the safe sequence did
    assert_only_safe_sequence(s.host_frames(), s.ids)
    assert s.rig.all_in_safe_state()
    assert s.bus.state is BusState.FAULTED


# ----------------------------------------------------------------- watchdog
def test_watchdog_fault_after_k_missed_replies_and_safe_state(make):
    K = 4
    s = make(watchdog_cycles=K).armed()
    for _ in range(5):
        s.bus.cycle(s.hold())
    # intermittent misses below K do not fault (counter resets on a reply)
    s.rig.emulator(2).inject(FaultMode.SILENT, count=K - 1)
    for _ in range(K - 1):
        assert s.bus.cycle(s.hold()).missing == ("j2",)
    r = s.bus.cycle(s.hold())
    assert r.missing == () and r.states[1].fresh
    # now it stops answering for good
    s.rig.emulator(2).inject(FaultMode.SILENT)
    for k in range(K - 1):
        r = s.bus.cycle(s.hold())
        assert r.missing == ("j2",) and not r.states[1].fresh
    s.host_frames()
    with pytest.raises(WatchdogFault) as ei:
        s.bus.cycle(s.hold())
    assert ei.value.drive == "j2"
    assert f"no reply for {K} consecutive cycles" in str(ei.value)
    frames = s.host_frames()
    # the faulting cycle's own commands went out, then the safe sequence
    first, rest = frames[:5], frames[5:]
    assert [i for i, _ in first] == s.ids
    assert all(unpack_command(d, MINI_CHEETAH).kp == pytest.approx(20, abs=0.2) for _, d in first)
    assert_only_safe_sequence(rest, s.ids)
    # every emulator (including the silent one) saw damping then exit, and is safe
    for e in s.rig.emulators:
        assert e.kinds()[-2:] == ["command", "exit_motor_mode"]
        damp = e.log[-2].command
        assert damp.kp == 0.0 and damp.kd == pytest.approx(DAMPING, abs=MINI_CHEETAH.kd_step)
        assert e.in_safe_state
    assert s.bus.stats.missed_replies["j2"] == 2 * K - 1


def test_silent_bus_fault(make):
    s = make(watchdog_cycles=5, silent_cycles=2).armed()
    for e in s.rig.emulators:
        e.inject(FaultMode.SILENT)
    assert set(s.bus.cycle(s.hold()).missing) == set(s.bus.names)
    with pytest.raises(BusSilentFault, match="no frame from any drive for 2"):
        s.bus.cycle(s.hold())
    assert s.rig.all_in_safe_state()


def test_arm_fails_if_a_drive_does_not_answer(make):
    s = make()
    s.bus.configure()
    s.rig.emulator(5).inject(FaultMode.SILENT)
    with pytest.raises(WatchdogFault, match="enter-motor-mode.*j5"):
        s.bus.arm()
    assert s.rig.all_in_safe_state()


# ------------------------------------------------------------ range checks
def test_out_of_range_reply_is_a_fault(make):
    s = make().armed()  # q limits +-3, margin 0.2
    for _ in range(3):
        s.bus.cycle(s.hold(kp=0.0, kd=0.0))
    s.plant.q[3] = 3.5  # joint j4 beyond 3 + 0.2
    with pytest.raises(OutOfRangeFault) as ei:
        s.bus.cycle(s.hold(kp=0.0, kd=0.0))
    assert ei.value.drive == "j4" and "position" in str(ei.value)
    assert s.rig.all_in_safe_state()


def test_out_of_range_at_arm(make):
    s = make(q0=[0, 0, -3.4, 0, 0])
    s.bus.configure()
    with pytest.raises(OutOfRangeFault, match="j3"):
        s.bus.arm()


def test_velocity_out_of_range(make):
    s = make().armed()  # v_max 20 + margin 5
    s.plant.v[0] = 30.0
    with pytest.raises(OutOfRangeFault, match="velocity"):
        s.bus.cycle(s.hold(kp=0.0, kd=0.0))


# --------------------------------------------------------- malformed frames
def test_malformed_frames_counted_and_ignored(make):
    s = make(watchdog_cycles=3).armed()
    s.rig.emulator(1).inject(FaultMode.EXTRA_GARBAGE, count=3)  # +1 short, +1 unknown id each
    s.rig.emulator(2).inject(FaultMode.WRONG_LENGTH, count=2)    # reply replaced (missing)
    s.rig.emulator(3).inject(FaultMode.GARBAGE_ID, count=2)      # reply replaced (missing)
    results = [s.bus.cycle(s.hold()) for _ in range(3)]
    # frames from another node: on the host id (bad length, unknown id) and a foreign id
    import can
    s.listener.bus.send(can.Message(arbitration_id=0, data=b"\x01\x02", is_extended_id=False))
    s.listener.bus.send(can.Message(arbitration_id=0, data=bytes(6), is_extended_id=False))
    s.listener.bus.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
    results.append(s.bus.cycle(s.hold()))
    fr = s.bus.stats.frames
    assert fr.malformed_length == 3 + 2 + 1
    assert fr.unknown_id == 3 + 2 + 1  # drive id 0xEE and id 0 are not configured
    assert fr.foreign_id == 1
    assert fr.stale == 3  # the three frames queued between cycles
    assert [r.missing for r in results] == [("j2", "j3"), ("j2", "j3"), (), ()]
    assert results[-1].states[0].fresh and s.bus.state is BusState.ARMED


def test_8_byte_replies_decoded(make):
    s = make(reply_length=8).armed()
    r = s.bus.cycle(s.hold())
    assert all(st.temperature_raw == 65 and st.error_code == 0 for st in r.states)


# ------------------------------------------------------------------ e-stop
def _sine(s, k):
    t = k * 1e-3
    return [JointCommand(0.3 * math.sin(2 * t), 0.6 * math.cos(2 * t), 50.0, 1.0, 0.0)
            for _ in s.ids]


def test_estop_between_cycles(make):
    s = make().armed()
    for k in range(50):
        s.bus.cycle(_sine(s, k))
    s.host_frames()
    s.bus.estop("operator pressed stop")
    assert s.bus.state is BusState.FAULTED
    assert_only_safe_sequence(s.host_frames(), s.ids)
    assert s.rig.all_in_safe_state()
    with pytest.raises(EmergencyStop, match="operator pressed stop"):
        s.bus.cycle(_sine(s, 51))
    assert s.host_frames() == []  # the refused cycle sent nothing
    s.bus.estop("again")  # idempotent
    assert s.host_frames() == []


def test_estop_mid_cycle_from_hook_stops_within_the_cycle(make):
    s = make().armed()
    calls = {"n": 0}

    def hook():
        calls["n"] += 1
        if calls["n"] == 30:
            s.bus.estop("stop from inside the cycle")
        s.rig.on_sent()

    s.bus.on_sent = hook
    n_done = 0
    with pytest.raises(EmergencyStop, match="stop from inside the cycle"):
        for k in range(100):
            s.host_frames() if k == 29 else None
            s.bus.cycle(_sine(s, k))
            n_done += 1
    assert n_done == 29  # cycle 30 (index 29) raised
    frames = s.host_frames()
    assert [i for i, _ in frames[:5]] == s.ids  # cycle 30's own commands (sent before the hook)
    assert_only_safe_sequence(frames[5:], s.ids)
    assert s.rig.all_in_safe_state()
    with pytest.raises(EmergencyStop):
        s.bus.cycle(_sine(s, 0))
    assert s.host_frames() == []


def test_estop_while_packing_sends_no_command(make):
    """An e-stop landing in the same thread before the frames go out (e.g. a
    signal handler running between bytecodes) must stop this cycle's commands."""
    s = make().armed()
    s.bus.cycle(s.hold())
    s.host_frames()

    class Sneaky:
        velocity, kp, kd, torque_ff = 0.0, 20.0, 1.0, 0.0

        @property
        def position(self):
            s.bus.estop("landed while packing")
            return 0.0

    with pytest.raises(EmergencyStop, match="landed while packing"):
        s.bus.cycle([Sneaky()] + s.hold()[1:])
    assert_only_safe_sequence(s.host_frames(), s.ids)
    assert s.rig.all_in_safe_state()


def test_sigint_handler_triggers_estop(make):
    s = make().armed()
    # a process started in the background inherits SIGINT ignored: give it Python's default
    # handler, so that "the previous handler" below is the KeyboardInterrupt one
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)
    prev = signal.getsignal(signal.SIGINT)
    s.bus.install_sigint_handler()
    try:
        def hook():
            if s.rig.steps == 20:
                signal.raise_signal(signal.SIGINT)
            s.rig.on_sent()

        s.bus.on_sent = hook
        with pytest.raises(EmergencyStop, match="SIGINT"):
            for k in range(100):
                s.bus.cycle(_sine(s, k))
        assert s.rig.all_in_safe_state()
        # a second Ctrl-C escalates to the previous handler (KeyboardInterrupt)
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    finally:
        s.bus.uninstall_sigint_handler()
        restored = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, outer)
    assert restored is prev


def test_estop_from_another_thread_waits_for_cycle_and_stops_next(make):
    import threading
    s = make().armed()
    started = threading.Event()
    t = threading.Thread(target=lambda: (started.wait(5), s.bus.estop("watchdog thread")))
    t.start()
    with pytest.raises(EmergencyStop, match="watchdog thread"):
        for k in range(100000):
            if k == 10:
                started.set()
            s.bus.cycle(_sine(s, k))
    t.join(5)
    assert s.rig.all_in_safe_state() and s.bus.state is BusState.FAULTED


# ------------------------------------------------------ timing and deadline
def test_stats_and_no_waiting_in_lockstep(make):
    # a long reply deadline: waited on, 200 cycles would take 50 s; in lock-step the replies are
    # there when cycle() looks, so even a loaded machine stays far below (no tight timing)
    s = make(reply_timeout_s=0.25).armed()
    t0 = time.perf_counter()
    for _ in range(200):
        s.bus.cycle(s.hold())
    elapsed = time.perf_counter() - t0
    st = s.bus.stats.summary()
    assert st["cycles"] == 200
    assert st["latency_median_ns"] > 0 and st["latency_p99_ns"] >= st["latency_median_ns"]
    assert "period_std_ns" in st and "jitter_p99_abs_ns" in st
    assert st["frames"]["sent"] == 5 * 201 and st["frames"]["received"] == 5 * 201
    assert elapsed < 200 * s.cfg.bus.reply_timeout_s


def test_deadline_without_hook_reports_missing(make):
    s = make(reply_timeout_s=0.003, watchdog_cycles=10, silent_cycles=10).armed()
    s.bus.on_sent = None  # nobody steps the emulators: no replies come
    t0 = time.perf_counter()
    r = s.bus.cycle(s.hold())
    dt = time.perf_counter() - t0
    assert set(r.missing) == set(s.bus.names)
    assert 0.003 <= dt < 0.2


# ------------------------------------------------------------ pipelined cycles (live rigs)
def test_pipelined_cycle_books_last_cycles_replies_before_it_sends(make):
    """A live bus (no hook; BusConfig.pipelined): cycle k books the replies to cycle k-1's
    commands, calls before_send, then sends; the replies fly while the caller computes."""
    s = make(n=3, reply_timeout_s=0.003, pipelined=True).armed()
    s.bus.on_sent = None                      # the drives answer between cycles, as on a wire
    s.host_frames()
    seen = []

    def before_send():                        # the clock's tick: last replies in, nothing sent
        seen.append((s.bus.stats.frames.received, s.host_frames()))

    r0 = s.bus.cycle(s.hold(kp=30.0), before_send=before_send)
    assert r0.missing == ()                   # first after arming: the arm's states
    assert seen[-1][1] == []                  # before_send ran before the commands went out
    sent = s.host_frames()
    assert [i for i, _ in sent] == s.ids
    assert all(unpack_command(d, MINI_CHEETAH).kp == pytest.approx(30.0, abs=0.2)
               for _, d in sent)
    received = s.bus.stats.frames.received
    s.rig.on_sent()                           # the drives take the commands and reply
    r1 = s.bus.cycle(s.hold(kp=40.0), before_send=before_send)
    assert r1.missing == ()                   # booked: the replies to the kp=30 commands
    assert seen[-1][0] == received + 3 and seen[-1][1] == []
    # no answer before the next cycle: missed, counted, the watchdog's count grows
    r2 = s.bus.cycle(s.hold(kp=40.0))
    assert set(r2.missing) == set(s.bus.names)
    assert sum(s.bus.stats.missed_replies.values()) == 3
    s.rig.on_sent()
    s.bus.disarm()                            # books the last replies: none is called stale
    assert s.bus.stats.frames.stale == 0


def test_pipelined_watchdog_counts_cycles_without_replies(make):
    s = make(n=2, reply_timeout_s=0.002, pipelined=True, watchdog_cycles=3,
             silent_cycles=3).armed()
    s.bus.on_sent = None
    s.host_frames()
    s.bus.cycle(s.hold())                     # nothing in flight yet: no miss
    s.bus.cycle(s.hold())                     # 1st cycle without replies
    s.bus.cycle(s.hold())                     # 2nd
    with pytest.raises((WatchdogFault, BusSilentFault)):
        s.bus.cycle(s.hold())                 # 3rd: the safe state, nothing more is sent
    assert s.bus.state is BusState.FAULTED
    frames = s.host_frames()
    assert_only_safe_sequence(frames[-2 * 2:], s.ids)


class _PolledBus:
    """A python-can bus stand-in that answers nothing and keeps the timeouts it was asked."""

    def __init__(self):
        self.timeouts = []

    def recv(self, timeout=None):
        self.timeouts.append(timeout)
        return None


def test_a_collect_past_its_deadline_waits_the_grace_once_then_books_the_misses():
    # a real-time loop that reaches its collect late has not blocked since its send: the
    # serial port's replies may sit in the kernel until it does, so it waits grace_s once
    from drivers.bus_stats import FrameCounters
    from drivers.frame_io import FrameIO
    cfg = example_config(3)
    io = FrameIO(cfg.drives, cfg.bus, FrameCounters(), time.monotonic_ns)
    bus = _PolledBus()
    t0 = time.monotonic_ns() - int(10 * cfg.bus.reply_timeout_s * 1e9)   # long past
    replies, latency = io.collect(bus, t0, hooked=False)
    assert replies == {} and latency is None
    assert bus.timeouts == [0, pytest.approx(FrameIO.grace_s)]
    assert 0 < FrameIO.grace_s <= 1e-4                  # a tenth of a 1 kHz period at most
    bus.timeouts.clear()
    io.collect(bus, t0, hooked=True)                    # lock-step: what is queued, no wait
    assert bus.timeouts == [0]
