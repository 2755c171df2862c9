"""Packet loss and delay made by the emulator (drivers.link_impairment), lock-step on a
simulated clock: exact numbers, independent of the machine's speed."""
import math

import numpy as np
import pytest

from drivers.ati_emulator import AtiEmulator
from drivers.ati_netft import NetFT
from drivers.link_impairment import ImpairedSender, Impairment
from lab.control.clock import SimClock

WAIT_S = 5.0


class FakeClock:
    """Seconds in ``t``; the sender reads integer ns."""

    def __init__(self):
        self.t = 0.0

    def __call__(self) -> int:
        return round(self.t * 1e9)


def sender(seed=0, **imp):
    clock, out = FakeClock(), []
    s = ImpairedSender(lambda d, a: out.append((clock.t, d)), seed, Impairment(**imp), clock)
    return s, clock, out


@pytest.mark.parametrize("field,value,exc", [
    ("loss", -0.1, ValueError), ("loss", 1.01, ValueError), ("loss", math.nan, ValueError),
    ("loss", True, TypeError), ("delay_s", -1e-3, ValueError), ("delay_s", 11.0, ValueError),
    ("delay_s", "0.05", TypeError), ("jitter_s", math.inf, ValueError)])
def test_bad_settings_are_refused_naming_the_field(field, value, exc):
    with pytest.raises(exc, match=rf"Impairment: {field} must be "):
        Impairment(**{field: value})


def test_loss_is_a_seeded_fraction_whatever_the_delay():
    patterns = []
    for delay in (0.0, 0.02):
        s, clock, out = sender(seed=3, loss=0.3, delay_s=delay, jitter_s=delay)
        kept = [s.submit(bytes([k % 256]), ("h", 1)) for k in range(10_000)]
        patterns.append(kept)
        assert s.dropped == kept.count(False) and s.sent + s.pending == kept.count(True)
    assert patterns[0] == patterns[1]           # the same datagrams lost: one draw each
    # 10 000 draws: the fraction within 4 sigma (0.0046) of 0.3
    assert abs(patterns[0].count(False) / 10_000 - 0.3) < 0.02
    other, _, _ = sender(seed=4, loss=0.3)
    assert [other.submit(b"x", ("h", 1)) for _ in range(10_000)] != patterns[0]
    edge, _, _ = sender(loss=1.0)
    assert not any(edge.submit(b"x", ("h", 1)) for _ in range(100)) and edge.sent == 0


def test_delayed_datagrams_leave_in_order_when_due():
    s, clock, out = sender(delay_s=0.05)
    for k in range(3):                          # at 0, 10, 20 ms
        clock.t = 0.01 * k
        assert s.submit(bytes([k]), ("h", 1))
    assert out == [] and (s.pending, s.delayed, s.sent) == (3, 3, 0)
    clock.t = 0.049
    assert s.pump() == pytest.approx(0.001) and out == []
    clock.t = 0.05
    assert s.pump() == pytest.approx(0.01) and out == [(0.05, b"\x00")]
    clock.t = 0.2
    assert s.pump() is None and [d for _, d in out] == [b"\x00", b"\x01", b"\x02"]
    assert (s.pending, s.sent) == (0, 3) and s.wait_empty(0.0)
    s.impairment = Impairment()                 # no delay, queue empty: straight out
    assert s.submit(b"\x03", ("h", 1)) and out[-1] == (0.2, b"\x03") and s.delayed == 3


def test_jitter_delays_but_never_reorders():
    s, clock, out = sender(seed=9, delay_s=0.01, jitter_s=0.05)
    for k in range(1000):                       # one datagram a millisecond, pumped each
        clock.t = 1e-3 * k
        s.submit(k.to_bytes(2, "big"), ("h", 1))
        s.pump()
    while s.pending:                            # and on, a millisecond a pump
        clock.t += 1e-3
        s.pump()
    order = [int.from_bytes(d, "big") for _, d in out]
    assert order == list(range(1000))
    lag = np.array([t for t, _ in out]) - 1e-3 * np.arange(1000)
    assert lag.min() >= 0.01 - 1e-12            # never earlier than the fixed delay
    # in order: each waits for the one ahead, so the lag is the running maximum of
    # (delay + jitter draw) minus the time since; it stays within delay + jitter
    assert lag.max() <= 0.06 + 1e-12 and lag.mean() > 0.01 + 0.05 / 2


@pytest.fixture
def lockstep():
    made = []

    def make(**kw):
        clock = SimClock(rate_hz=1000.0)
        emu = AtiEmulator(lambda: np.array([0.0, 0.0, 9.81, 0.0, 0.0, 0.0]), seed=2,
                          time_ns=clock.now_ns, **kw)
        ft = NetFT(*emu.address, time_ns=clock.now_ns)
        made.append((emu, ft))
        ft.start(reader=False)
        assert emu.wait_streaming(True, timeout=WAIT_S)
        return emu, ft, clock

    yield make
    for emu, ft in made:
        ft.stop()
        emu.close()


def test_a_delay_on_the_simulated_clock_is_exact(lockstep):
    emu, ft, clock = lockstep(delay_s=0.010)
    for k in range(1, 201):                     # sample k made at k ms, received at once
        clock.tick()
        emu.emit(1)
        assert ft.wait_for_samples(max(k - 10, 0), timeout=WAIT_S)
    assert (emu.sent, emu.delayed, emu.counters()["pending"]) == (190, 200, 10)
    samples = ft.read_samples()
    # received 10 ms after it was made, every one; the first 11 ms after the start request
    assert {s.t_ns - s.ft_sequence * clock.period_ns for s in samples} == {10_000_000}
    assert ft.start_latency_s() == pytest.approx(0.011, abs=1e-12)
    emu.set_link(delay_s=0.0)                   # at run time: the queue drains first
    clock.tick()
    emu.emit(1)
    # 191 left, due; 192..200 still queued and 201 behind them (it never overtakes)
    assert emu.counters()["pending"] == 10 and ft.wait_for_samples(191, timeout=WAIT_S)
    clock.advance(10_000_000)
    emu.emit(0)                                 # lock-step: the queue drains at emit
    assert emu.wait_link_empty(0.0) and ft.wait_for_samples(201, timeout=WAIT_S)
    assert ft.lost == 0 and ft.latest().ft_sequence == 201


def test_loss_in_lockstep_is_what_the_client_counts(lockstep):
    emu, ft, clock = lockstep(loss=0.3)
    for _ in range(1000):
        clock.tick()
        emu.emit(1)
    emu.set_link(loss=0.0)
    emu.emit(1)                                 # the gap before the last one shows
    assert ft.wait_for_samples(emu.sent, timeout=WAIT_S)
    assert ft.lost == emu.dropped and emu.sent + emu.dropped == 1001
    assert 0.25 < emu.dropped / 1000 < 0.35
    with pytest.raises(ValueError, match="loss must be"):
        emu.set_link(loss=2.0)
    assert emu.link == Impairment()             # unchanged by the refused setting
