"""The one control loop: a plan tracked on a plant, for `lab sim`, the simulated rig and the arm.

:func:`track` runs the tracking controller (4.13)–(4.15) at the controller's rate on anything
with the small :class:`Plant` interface — ``read()``, ``cycle(DriveCommand)``, ``wrench()`` —
which a :class:`lab.rig.rig.Rig` has (MIT-mode drives close the PD loop) and which
:class:`lab.sim.sim.DirectPlant` gives a bare pybullet world (the same law evaluated on the host,
torques applied directly).  It returns the time series as :class:`Tracked`.

The plan's time: on a lock-step plant the reference of cycle i is read at t = i / rate (the
simulated clock's time, exactly); on a real-time rig (``plant.realtime``: the drives and the
world move on in wall-clock time) it is read at the rig clock's time since the motion started,
so a late cycle skips ahead in the plan as the arm has moved on — it does not replay the plan
slowed down — and the periods no cycle started in are counted (:attr:`Tracked.missed_cycles`);
the horizon then ends by that clock too.

:func:`settled` is the one "object at rest" test: speed below a bound for a hold time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from lab.control.controller import ControllerConfig, DriveCommand, TrackingController
from planners.plan import Plan


class Plant(Protocol):
    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Latest measured joint positions [rad] and velocities [rad/s]."""
        ...

    def cycle(self, cmd: DriveCommand) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control period under ``cmd``: (q, q̇, τ applied) at its end."""
        ...

    def wrench(self) -> np.ndarray:
        """The force/torque sensor's latest reading on the tool, {I} axes [N, N·m]."""
        ...


@dataclass
class Tracked:
    """Per control tick t_j: q, q̇ measured at t_j, the reference q_opt(t_j), the torque applied
    over [t_j, t_j+1) and the contact force along the push normal measured at its end."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    q_ref: np.ndarray
    tau: np.ndarray
    force: np.ndarray
    missed_cycles: int = 0      # control periods in which no cycle started (real-time rigs)

    @property
    def max_tracking_error(self) -> np.ndarray:
        """max_j |q_opt(t_j) − q(t_j)| per joint [rad]."""
        return np.abs(self.q_ref - self.q).max(axis=0)


def track(plant: Plant, plan: Plan, controller: ControllerConfig, tau_max,
          normal: np.ndarray, *, extra_s: float = 0.0, until: Callable[[], bool] | None = None,
          timeout_s: float = 0.0, on_cycle: Callable[[int], None] | None = None) -> Tracked:
    """Track ``plan`` on ``plant``: the horizon plus ``extra_s``, then while ``until`` is false
    up to ``timeout_s`` more (``until`` is asked once per period from then on).  ``normal`` is
    the push direction: the measured contact force is −n·F of the wrench on the tool."""
    rate = controller.rate_hz
    ctrl = TrackingController(plan, controller, tau_max)
    steps = int(round((plan.horizon + extra_s) * rate))
    cap = steps + int(round(timeout_s * rate))
    n3 = -np.asarray(normal, float)[:3]
    q, v = plant.read()
    rows: dict[str, list] = {k: [] for k in ("t", "q", "v", "q_ref", "tau", "force")}
    clock = plant.clock if getattr(plant, "realtime", False) else None
    live = _LiveTime(clock, rate) if clock is not None else None
    i = 0
    while True:
        if on_cycle is not None:
            on_cycle(i)
        t = i / rate if live is None else live.now()   # live: the tick the command leaves on
        cmd = ctrl.drive_command(t, q)
        rows["t"].append(t), rows["q"].append(q), rows["v"].append(v)
        rows["q_ref"].append(cmd.p_ref)
        q, v, tau = plant.cycle(cmd)
        rows["tau"].append(tau)
        rows["force"].append(float(n3 @ plant.wrench()[:3]))
        i += 1
        done = i if live is None else live.cycles_elapsed()   # periods since the start
        if done >= steps and (until is None or until() or done >= cap):
            break
    if live is not None and len(rows["q_ref"]) > LIVE_STATE_LAG:
        # a live cycle returns the state the drives measured when the command two cycles back
        # reached them (pipelined booking: drivers.drive_lifecycle), so row j's q is compared
        # with the reference sent two cycles before it, not with the one computed from it
        refs = rows["q_ref"]
        rows["q_ref"] = [refs[0]] * LIVE_STATE_LAG + refs[:-LIVE_STATE_LAG]
    return Tracked(**{k: np.asarray(x, float) for k, x in rows.items()},
                   missed_cycles=0 if live is None else live.missed)


#: cycles between a live rig's command and the state it returns: its replies are booked by the
#: next cycle, and appear as the measured state of the one after
LIVE_STATE_LAG = 2


class _LiveTime:
    """The plan's time on a real-time rig: the clock's time since the first cycle, and the
    periods skipped between two cycles (Σ round(Δt / period) − 1)."""

    def __init__(self, clock, rate_hz: float):
        self.clock, self.period_ns = clock, 1e9 / rate_hz
        self.t0_ns = self.last_ns = None
        self.missed = 0

    def now(self) -> float:
        """The plan's time of the command being computed: the clock's next tick, when a live
        cycle sends it (it books the last replies and waits for the tick first)."""
        now = self.clock.now_ns()
        if self.t0_ns is None:
            self.t0_ns = now
        else:
            self.missed += max(0, int(round((now - self.last_ns) / self.period_ns)) - 1)
        self.last_ns = now
        leaves = getattr(self.clock, "next_ns", None)
        return ((leaves() if leaves is not None else now) - self.t0_ns) * 1e-9

    def cycles_elapsed(self) -> int:
        """Whole periods since the first cycle started (the cycle just done included)."""
        return int(round((self.clock.now_ns() - self.t0_ns) / self.period_ns))


class settled:
    """A predicate for :func:`track`'s ``until``: true once ``speed()`` has stayed below
    ``rest_speed`` for ``rest_time`` (counted in calls, one per control period); ``done``
    says whether it has been."""

    def __init__(self, speed: Callable[[], float], rest_speed: float, rest_time: float,
                 rate_hz: float):
        self.speed, self.rest_speed = speed, rest_speed
        self.needed = max(1, int(math.ceil(rest_time * rate_hz - 1e-9)))
        self.still, self.done = 0, False

    def __call__(self) -> bool:
        self.still = self.still + 1 if self.speed() < self.rest_speed else 0
        self.done = self.done or self.still >= self.needed
        return self.done
