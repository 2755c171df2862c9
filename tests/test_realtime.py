"""The wall-clock loops' interpreter policy (drivers.realtime) and the emulated rig's physics
steps put after a frame's delivery (drivers.slcan_drives.DriveSide.step_until)."""
from __future__ import annotations

import gc
import sys
import time

import pytest

from drivers.can_wire import WireFrame
from drivers.mit_protocol import MINI_CHEETAH, ENTER_MOTOR_MODE, MitCommand, pack_command
from drivers.realtime import QuietCollector, ShareMeter, rt_share_limit, timer_slack
from drivers.slcan_drives import AdapterConfig, AdapterDrive, DriveSide, make_plant
from drivers.slcan_port import SlcanPort


def test_the_quiet_collector_stops_collection_and_counts_the_loops_cyclic_garbage():
    enabled = gc.isenabled()
    qc = QuietCollector()
    qc.quiet()
    try:
        assert not gc.isenabled() and gc.get_freeze_count() > 0 and qc.is_quiet
        a, b = [], []
        a.append(b)
        b.append(a)                      # a cycle made "in the loop"
        del a, b
    finally:
        found = qc.loud()
    assert found >= 2 and qc.collected == found and not qc.is_quiet
    assert gc.isenabled() == enabled and gc.get_freeze_count() == 0
    assert qc.loud() is None             # idempotent


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")
def test_timer_slack_is_set_and_the_one_before_returned():
    before = timer_slack(1)
    assert before is not None and before >= 1
    assert timer_slack(before) == 1


def _side(dt=1e-3):
    cfg = AdapterConfig(drives=(AdapterDrive(1),), physics_dt_s=dt)
    return DriveSide(cfg, make_plant(cfg), time.monotonic())


def test_a_due_step_waits_for_a_frame_due_before_it_would_end_but_never_too_long():
    ds = _side()
    ds.step_cost_s = 2e-4
    now = ds.t_next                      # the step is due now
    ds.step_until(now, next_frame=time.monotonic() + 5e-5)   # a frame ends within the step
    assert ds.steps == 0 and ds.deferred == 1
    # the loop wakes at the frame, or at the latest a DEFER_FRACTION of a step late
    assert ds.step_due(now, now + 5e-5) == pytest.approx(now + 5e-5)
    ds.step_cost_s = 1.0                 # the frame is within the step: at the latest then
    assert ds.step_due(now, now + 0.9 * ds.dt) == pytest.approx(now + ds.DEFER_FRACTION * ds.dt)
    ds.step_cost_s = 2e-4
    assert ds.step_due(now, now + 0.01) == ds.t_next       # a frame far off: the step's time
    assert ds.step_due(now, None) == ds.t_next
    assert ds.step_due(now - 0.01, now) == ds.t_next       # not due yet: its own time
    ds.step_until(ds.t_next + 1e-4, next_frame=time.monotonic() + 0.01)   # time for it
    assert ds.steps == 1
    late = _side()
    late.step_cost_s = 1.0               # every frame "due within the step"
    late.t_next = time.monotonic() - 0.8 * late.dt          # already too late to wait
    late.step_until(time.monotonic(), next_frame=time.monotonic())
    assert late.steps >= 1 and late.deferred == 0          # it runs all the same


def test_the_step_cost_estimate_follows_a_dearer_step_at_once_and_a_cheaper_one_slowly():
    ds = _side()
    ds.step_cost_s = 1e-9
    ds.step_until(ds.t_next + 1e-4)
    assert ds.steps == 1 and ds.step_cost_s > 1e-9       # took the measured cost
    ds.step_cost_s = 1.0
    ds.step_until(ds.t_next + 1e-4)
    assert ds.step_cost_s == pytest.approx(0.99)


def test_the_emulated_drives_wire_loop_makes_no_cyclic_garbage():
    # the emulated rig's process runs without the collector (QuietCollector): its loop's
    # objects must all be freed by reference count.  Commands in as slcan lines, the wire
    # played out, replies formatted, physics stepped: 300 cycles, nothing left unreachable
    cfg = AdapterConfig(drives=tuple(AdapterDrive(i, bus=0) for i in (1, 2, 3)))
    ds = DriveSide(cfg, make_plant(cfg), time.monotonic())
    port = SlcanPort(0, cfg.bus_bitrate(0), stuffing=cfg.stuffing, tx_queue=cfg.tx_queue,
                     tx_ack=cfg.tx_ack, out_buffer=cfg.out_buffer,
                     on_command=lambda bus, f: ds.receive(f, bus), steps=lambda: ds.steps)
    try:
        port.connected = True

        def feed(frames) -> None:
            port.take("".join(f"t{can_id:03X}{len(data)}{data.hex().upper()}\r"
                              for can_id, data in frames).encode())
            while (t := port.wire.next_event()) is not None:
                port.wire.advance(t)
            port.outbuf.clear()

        port.channel.command("O", port._transmit)
        feed([(i, ENTER_MOTOR_MODE) for i in (1, 2, 3)])
        cmd = pack_command(MitCommand(0.1, 0.0, 5.0, 0.5, 0.0), MINI_CHEETAH)
        qc = QuietCollector()
        qc.quiet()
        try:
            for _ in range(300):
                feed([(i, cmd) for i in (1, 2, 3)])
                ds.step_until(ds.t_next)
        finally:
            garbage = qc.loud()
        assert port.counters["frames_to_host"] == 3 * 301     # every command answered
        assert garbage == 0
    finally:
        port.close_pty()


def test_a_frame_is_parsed_as_before_and_malformed_lines_are_refused():
    from drivers.slcan_protocol import parse_frame
    f = parse_frame("t12380102030405060708")
    assert (f.can_id, f.data, f.extended, f.remote, f.dlc) == (0x123, bytes(range(1, 9)), False,
                                                               False, 8)
    f = parse_frame("T01ABCDEF2beef")
    assert (f.can_id, f.data, f.extended) == (0x1ABCDEF, b"\xbe\xef", True)
    assert parse_frame("r7FF0").remote and parse_frame("R000000013").dlc == 3
    for bad in ("t12", "t1238", "t1232 0102", "t0x12ab", "t12320_02", "t1239" + "00" * 9,
                "t80000", "T200000000", "r1231ab", "x123101", "t12+101", "t1231ag"):
        assert parse_frame(bad) is None, bad


def test_a_reply_is_packed_from_its_values_as_from_a_reply():
    from drivers.mit_protocol import MitReply, pack_reply, pack_reply_values, unpack_reply
    r = MitReply(3, 0.5, -1.25, 2.0, 70, 4)
    for n in (6, 8):
        assert pack_reply(r, MINI_CHEETAH, n) == pack_reply_values(3, 0.5, -1.25, 2.0, 70, 4,
                                                                   MINI_CHEETAH, n)
    back = unpack_reply(pack_reply(r, MINI_CHEETAH, 8), MINI_CHEETAH)
    assert back.temperature_raw == 70 and back.error_code == 4
    assert abs(back.position - 0.5) <= MINI_CHEETAH.p_step


def test_a_control_request_waits_for_a_frame_due_before_its_answer_would_end_but_not_long():
    from drivers.slcan_adapter import CONTROL_WAIT_MAX_S, SlcanAdapter
    ad = SlcanAdapter(AdapterConfig(drives=(AdapterDrive(1),)))
    try:
        now = 12345.0        # (a fixed clock: (t + max) − t rounds by t's size, a machine's uptime)
        assert not ad._control_waits(now, now + 1e-5)        # nothing waiting
        ad._control_since, ad._control_cost_s = now, 2e-4
        assert ad._control_waits(now, now + 1e-4)            # a frame within the answer: wait
        assert not ad._control_waits(now, now + 1e-3)        # time enough
        assert not ad._control_waits(now, None)              # the wires idle
        almost = now + CONTROL_WAIT_MAX_S - 1e-6
        assert ad._control_waits(almost, almost + 1e-5)      # not yet waited long enough
        late = now + CONTROL_WAIT_MAX_S + 1e-6
        assert not ad._control_waits(late, late + 1e-5)      # waited long enough: answer now
    finally:
        for p in ad.ports:
            p.close_pty()


class _Clocks:
    """A wall clock and a thread CPU clock the test advances."""

    def __init__(self):
        self.wall = self.cpu = 0.0


def test_the_share_meter_reports_the_busiest_whole_second():
    c = _Clocks()
    m = ShareMeter(1.0, clock=lambda: c.wall, cpu=lambda: c.cpu)
    m.tick()                                   # the first window starts here
    dt = 1 / 1024                               # (exact in binary: whole windows stay whole)
    for busy in (0.5, 0.97, 0.3):              # three seconds of ~1 ms cycles
        for _ in range(1024):
            c.wall += dt
            c.cpu += busy * dt
            m.tick()
    assert m.windows == 3 and m.max == pytest.approx(0.97)
    assert m.peak() == m.max
    m.reset()
    assert m.max == 0.0 and m.peak() == 0.0    # nothing since the reset
    m.tick()
    c.wall += 0.2                              # no whole window yet: the share so far
    c.cpu += 0.16
    assert m.windows == 0 and m.peak() == pytest.approx(0.8)


def test_the_real_time_limit_is_read_from_the_kernel(tmp_path):
    (tmp_path / "sched_rt_runtime_us").write_text("950000\n")
    (tmp_path / "sched_rt_period_us").write_text("1000000\n")
    assert rt_share_limit(str(tmp_path)) == pytest.approx(0.95)
    (tmp_path / "sched_rt_runtime_us").write_text("-1\n")          # unlimited
    assert rt_share_limit(str(tmp_path)) is None
    assert rt_share_limit(str(tmp_path / "missing")) is None
