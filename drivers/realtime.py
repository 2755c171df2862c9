"""What a wall-clock control loop asks of the interpreter and the kernel, for the host's loop
(:class:`lab.rig.rig.HardwareRig`) and the emulated rig's process
(:mod:`drivers.slcan_adapter`) alike.

* :func:`timer_slack` -- this thread's timer slack (Linux prctl): 1 ns makes a short sleep or a
  select end when asked, not up to 50 µs later.
* :func:`normal_priority` -- the calling thread back to SCHED_OTHER: a helper thread of a
  SCHED_FIFO loop inherits its policy, and a computing FIFO thread of the same priority is
  never preempted by the loop's thread when it wakes (exp2's force estimate in a helper thread
  held the loop off its CPU for 9-21 ms).
* :class:`QuietCollector` -- the cyclic garbage collector out of the loop's way: everything alive
  when the loop starts frozen (never scanned again), automatic collection off while it runs,
  one collection of what the loop allocated when it ends (its count of unreachable objects
  says whether the loop made cyclic garbage at all; tests/test_realtime.py checks that the
  loops make none).  Measured in
  the emulated rig's process at 1 kHz: a young-generation pass every ~4 ms took 0.25 ms (up to
  0.9) and a middle-generation pass every ~40 ms 2.2 ms (up to 4.4): replies that late, five
  cycles in a row now and then, stopped exp2 on the drives' watchdog.  The loops' objects are
  freed by reference count.
* :class:`ShareMeter` and :func:`rt_share_limit` -- the share of its CPU a loop's thread uses,
  per second of wall time, against the kernel's real-time limit: Linux lets SCHED_FIFO threads
  use ``sched_rt_runtime_us`` of every ``sched_rt_period_us`` on a CPU (950 ms of each second by
  default) and then stops them for the rest of that second.  exp2 through the emulated rig
  stopped on ``bus_silent`` when the emulator's loop reached it (the kernel's debugfs showed its
  CPU throttled): its ~50 ms pause is more than any watchdog allows.
"""
from __future__ import annotations

import ctypes
import gc
import os
import time

__all__ = ["QuietCollector", "ShareMeter", "gives_way", "normal_priority", "rt_share_limit",
           "timer_slack", "track_cost"]

_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30


def timer_slack(ns: int) -> int | None:
    """Set this thread's timer slack [ns]; returns the one before (None: not available)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        before = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if before < 0 or libc.prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0, 0) != 0:
            return None
        return int(before)
    except (OSError, AttributeError):
        return None


def normal_priority() -> bool:
    """Put the calling thread under SCHED_OTHER if it runs real-time; True if it did."""
    try:
        if os.sched_getscheduler(0) not in (os.SCHED_FIFO, os.SCHED_RR):
            return False
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return True
    except (AttributeError, OSError):
        return False


class QuietCollector:
    """:meth:`quiet` before a loop, :meth:`loud` after it (idempotent, see the module doc)."""

    def __init__(self) -> None:
        self._enabled: bool | None = None     # the collector's state before quiet()
        self.collected: int | None = None     # unreachable objects the last loud() found

    @property
    def is_quiet(self) -> bool:
        return self._enabled is not None

    def quiet(self) -> None:
        if self._enabled is None:
            self._enabled = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()

    def loud(self) -> int | None:
        """The collector as it was, and one collection: the cyclic garbage the loop left."""
        if self._enabled is None:
            return None
        self.collected = gc.collect()         # the loop's objects only: the rest is frozen
        gc.unfreeze()
        if self._enabled:
            gc.enable()
        self._enabled = None
        return self.collected


def gives_way(now: float, frame: float | None, cost_s: float, waiting_s: float,
              max_wait_s: float) -> bool:
    """Work due at ``now`` that costs ``cost_s`` waits for a frame the wire delivers at
    ``frame`` (None: none) if it would still be running then, unless it has waited
    ``max_wait_s`` already (the emulated rig's physics steps and control requests)."""
    return frame is not None and frame - now < cost_s and waiting_s < max_wait_s


def track_cost(estimate_s: float, measured_s: float) -> float:
    """A work's cost estimate: a dearer run at once, a cheaper one slowly."""
    return max(measured_s, estimate_s * 0.99)


def rt_share_limit(proc: str = "/proc/sys/kernel") -> float | None:
    """The share of each CPU the kernel lets real-time threads use (sched_rt_runtime_us /
    sched_rt_period_us, e.g. 0.95); None: unlimited (-1) or unknown (not Linux)."""
    try:
        with open(os.path.join(proc, "sched_rt_runtime_us")) as f:
            runtime = int(f.read())
        with open(os.path.join(proc, "sched_rt_period_us")) as f:
            period = int(f.read())
    except (OSError, ValueError):
        return None
    return None if runtime < 0 or period <= 0 else runtime / period


class ShareMeter:
    """The calling thread's CPU time over wall time, per window of ``window_s`` (1 s: the
    kernel's real-time period): :meth:`tick` once per loop cycle (a clock read; the thread's CPU
    time is read once a window), :attr:`max` the largest share of a whole window since
    :meth:`reset`, :attr:`windows` how many windows it saw, :meth:`peak` what to report (the
    share so far while no window is whole)."""

    def __init__(self, window_s: float = 1.0, *, clock=time.monotonic, cpu=time.thread_time):
        self.window_s = float(window_s)
        self._clock, self._cpu = clock, cpu
        self.reset()

    def reset(self) -> None:
        """Start over; the first window starts at the next tick (in the loop's own thread)."""
        self.max = 0.0
        self.windows = 0
        self._t0 = 0.0
        self._c0: float | None = None

    def tick(self, now: float | None = None) -> None:
        now = self._clock() if now is None else now
        if self._c0 is None:
            self._t0, self._c0 = now, self._cpu()
            return
        wall = now - self._t0
        if wall < self.window_s:
            return
        cpu = self._cpu()
        share = (cpu - self._c0) / wall
        if share > self.max:
            self.max = share
        self.windows += 1
        self._t0, self._c0 = now, cpu

    def peak(self) -> float:
        """:attr:`max`, or before the first whole window the share since the first tick (call it
        from the loop's thread)."""
        if self.windows or self._c0 is None:
            return self.max
        wall = self._clock() - self._t0
        return (self._cpu() - self._c0) / wall if wall > 0 else 0.0
