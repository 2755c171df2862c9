"""lab.rig.holding.while_holding: a live, armed arm is cycled with the hold command while work
runs in another thread (an operator's prompt, the force estimate); a lock-step or unarmed rig
just runs the work."""
from __future__ import annotations

import threading

import pytest

from lab.rig.holding import while_holding


class FakeRig:
    """Counts cycles; its ``release_after``-th cycle lets the work finish (no sleeps)."""

    def __init__(self, realtime=True, armed=True, release_after=25, fault_at=None):
        self.realtime, self.armed = realtime, armed
        self.cycles, self.commands = 0, []
        self.release_after, self.fault_at = release_after, fault_at
        self.released = threading.Event()

    def cycle(self, cmd):
        self.cycles += 1
        self.commands.append(cmd)
        if self.cycles == self.fault_at:
            raise RuntimeError("watchdog")
        if self.cycles >= self.release_after:
            self.released.set()


def test_a_live_armed_arm_is_held_every_cycle_until_the_work_is_done():
    rig = FakeRig()
    checks = []
    out = while_holding(rig, lambda: rig.released.wait(10.0) and "answer", "HOLD",
                        each_cycle=checks.append)
    assert out == "answer"
    assert rig.cycles >= 25 and set(rig.commands) == {"HOLD"}
    assert checks == list(range(rig.cycles))           # the runner's checks before each cycle


@pytest.mark.parametrize("realtime, armed", [(False, True), (True, False)])
def test_a_lock_step_or_unarmed_rig_just_runs_the_work(realtime, armed):
    rig = FakeRig(realtime=realtime, armed=armed)
    assert while_holding(rig, lambda: 42, "HOLD") == 42 and rig.cycles == 0


def test_the_works_exception_is_raised_in_the_loops_thread():
    rig = FakeRig()

    def work():
        rig.released.wait(10.0)
        raise EOFError("stdin closed")

    with pytest.raises(EOFError, match="stdin closed"):
        while_holding(rig, work, "HOLD")
    assert rig.cycles >= 25


def test_a_fault_while_holding_stops_at_once():
    rig = FakeRig(release_after=10 ** 9, fault_at=7)
    gate = threading.Event()
    with pytest.raises(RuntimeError, match="watchdog"):
        while_holding(rig, gate.wait, "HOLD")            # the work never ends by itself
    assert rig.cycles == 7
    gate.set()                                           # (let the worker go)


def test_the_work_runs_at_normal_priority_under_a_real_time_loop():
    # a helper thread inherits SCHED_FIFO; computing at the loop's priority it kept the loop's
    # thread off the CPU for 9-21 ms (exp2's force estimate): the work drops to SCHED_OTHER
    import os
    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("no sched_setscheduler")
    before = (os.sched_getscheduler(0), os.sched_getparam(0))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        pytest.skip("SCHED_FIFO not permitted here")
    try:
        rig = FakeRig(release_after=3)
        policy = while_holding(rig, lambda: rig.released.wait(10.0) and os.sched_getscheduler(0),
                               "HOLD")
        assert policy == os.SCHED_OTHER
        assert os.sched_getscheduler(0) == os.SCHED_FIFO     # the loop's thread keeps its own
    finally:
        os.sched_setscheduler(0, *before)
