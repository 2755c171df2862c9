"""lab.control.clock: SimClock and RealTimeClock (fake time for overruns, real time briefly)."""

import time

import pytest

from lab.control.clock import RealTimeClock, SimClock


def test_sim_clock_is_deterministic():
    c = SimClock(rate_hz=1000, start_ns=5)
    assert c.now_ns() == 5 and c.period_ns == 1_000_000
    assert [c.tick() for _ in range(3)] == [1_000_005, 2_000_005, 3_000_005]
    assert c.wait_next() == 4_000_005 and c.cycles == 4 and c.overruns == 0
    assert c.now_s() == pytest.approx(4.000005e-3)
    c.advance(10)
    assert c.now_ns() == 4_000_015 and c.cycles == 4
    with pytest.raises(ValueError):
        c.advance(-1)
    with pytest.raises(ValueError):
        SimClock(rate_hz=0)


class FakeTime:
    def __init__(self):
        self.t = 1_000_000_000
        self.sleeps = []

    def time_ns(self):
        self.t += 1_000  # every read costs 1 us, so the spin loop progresses
        return self.t

    def sleep(self, s):
        self.sleeps.append(s)
        self.t += int(s * 1e9)


def test_real_time_clock_schedule_and_overruns_with_fake_time():
    ft = FakeTime()
    c = RealTimeClock(1000, spin_ns=200_000, time_ns=ft.time_ns, sleep=ft.sleep)
    t0 = c.start()
    deadlines = [c.wait_next() for _ in range(5)]
    assert deadlines == [t0 + k * 1_000_000 for k in range(1, 6)]
    assert c.overruns == 0 and c.cycles == 5
    assert all(0 < s <= 0.8e-3 for s in ft.sleeps)  # sleeps up to spin_ns before the deadline
    assert all(ft.t - d < 1_000_000 for d in deadlines[-1:])
    # the loop body takes 3.5 periods: the next deadline is 2.5 periods late,
    # counted as one overrun; the two deadlines after it are skipped entirely
    ft.t += 3_500_000
    late = c.wait_next()
    assert c.overruns == 1 and c.missed_periods == 2
    assert c.max_lateness_ns >= 2_500_000
    nxt = c.wait_next()
    assert nxt == late + 1_000_000 and c.overruns == 1


def test_real_time_clock_runs_at_rate():
    c = RealTimeClock(1000)
    t0 = time.monotonic_ns()
    c.start()
    for _ in range(20):
        c.wait_next()
    dt = time.monotonic_ns() - t0
    assert 20_000_000 <= dt < 200_000_000
    assert c.cycles == 20 and c.overruns >= 0


def test_next_ns_is_the_deadline_a_live_command_leaves_on():
    """lab.control.tracking evaluates a live rig's reference at the tick its command leaves on
    (the pipelined cycle waits for it), not at the time it was computed."""
    ft = FakeTime()
    c = RealTimeClock(1000, time_ns=ft.time_ns, sleep=ft.sleep)
    before = ft.t
    assert before + 1_000_000 <= c.next_ns() <= before + 1_010_000   # not started: a period on
    t0 = c.start()
    assert c.next_ns() == t0 + 1_000_000
    d = c.wait_next()
    assert d == t0 + 1_000_000 and c.next_ns() == d + 1_000_000


def test_a_live_tracks_plan_time_is_the_next_tick():
    from lab.control import tracking

    ft = FakeTime()
    c = RealTimeClock(1000, time_ns=ft.time_ns, sleep=ft.sleep)
    c.start()
    live = tracking._LiveTime(c, 1000)
    first = live.now()
    assert first == pytest.approx((c.next_ns() - live.t0_ns) * 1e-9)
    c.wait_next()
    assert live.now() == pytest.approx(first + 1e-3, abs=2e-5)
