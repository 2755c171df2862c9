"""The drive side of the emulated slcan rig, advanced in wall-clock time:
:class:`AdapterConfig` (what the adapter process emulates: drives, bitrate, wire
model, plant), :class:`DriveSide` (the :class:`~drivers.emulators.DriveEmulator`
objects -- their MIT protocol, state machine and PD law -- acting on a
:class:`~drivers.plant.JointPlant` stepped at a fixed physics step on the
monotonic clock) and :func:`make_plant` (the plant from a ``"module:callable"``
factory, so the lab layer can give it its pybullet world).
"""

from __future__ import annotations

import importlib
import json
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from .can_wire import WireFrame
from .drive_config import DriveBusConfig
from .emulators import DriveEmulator
from .mit_protocol import MINI_CHEETAH, DriveModel
from .plant import JointPlant
from .realtime import gives_way, track_cost

__all__ = ["AdapterConfig", "AdapterDrive", "DriveSide", "make_plant"]


@dataclass(frozen=True)
class AdapterDrive:
    """One emulated drive behind the adapter (acts on plant joint ``joint_index``,
    default its position in the list)."""

    can_id: int
    model: DriveModel = MINI_CHEETAH
    reply_length: int = 6
    joint_index: int | None = None
    temperature_c: float | None = None  # None: the emulator's default (25 °C)
    bus: int = 0                        # which of the adapter's channels (pty) it is on


@dataclass(frozen=True)
class AdapterConfig:
    """Everything the adapter process needs (JSON-able: :meth:`to_json`)."""

    drives: tuple[AdapterDrive, ...]
    bitrate: float = 1_000_000          # until the host's S / s command
    bus_bitrates: tuple[float, ...] = ()  # per channel (one pty each); () : every bus `bitrate`
    host_id: int = 0                    # arbitration id of the replies
    stuffing: str = "exact"             # wire model: "exact", "worst" or "none"
    physics_dt_s: float = 1e-3          # fixed plant step on the monotonic clock
    plant: str = "drivers.plant:IdealJointPlant"  # factory(n_joints=, dt=, **plant_kwargs)
    plant_kwargs: dict = field(default_factory=dict)
    drive_latency_s: float = 0.0        # command delivered -> reply ready on the wire
    tx_ack: bool = True                 # answer z/Z to a transmit (Lawicel); False: \r
    tx_queue: int = 64                  # frames waiting for the wire before BELL
    max_lag_s: float = 0.02             # physics further behind than this: a stall
    frame_log: int = 100000             # frames the drives received, kept for `frames`
    emulator_log: int = 1000            # DriveEmulator.log size (GC-tracked objects: small)
    out_buffer: int = 65536             # bytes to the host kept while it does not read
    realtime_priority: int | None = None  # SCHED_FIFO priority (Linux, needs the right)
    cpu: int | None = None              # the one CPU the process runs on (None: any)
    ft: dict | None = None              # an emulated Net F/T in the process: FTSettings fields

    @property
    def n_buses(self) -> int:
        return max([len(self.bus_bitrates)] + [d.bus + 1 for d in self.drives] + [1])

    def bus_bitrate(self, bus: int) -> float:
        return float(self.bus_bitrates[bus]) if bus < len(self.bus_bitrates) else self.bitrate

    @classmethod
    def from_bus_config(cls, cfg: DriveBusConfig, **overrides: Any) -> "AdapterConfig":
        """The drives of a :class:`DriveBusConfig` (ids, models, reply lengths)."""
        drives = tuple(AdapterDrive(d.can_id, d.model, d.reply_length or 6)
                       for d in cfg.drives)
        kw: dict[str, Any] = {"host_id": cfg.bus.host_id or 0}
        if cfg.bus.bitrate is not None:
            kw["bitrate"] = cfg.bus.bitrate
        kw.update(overrides)
        return cls(drives=drives, **kw)

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> "AdapterConfig":
        d = json.loads(text)
        drives = []
        for x in d.pop("drives"):
            m = x.pop("model")
            model = m if isinstance(m, DriveModel) else DriveModel.from_dict(m["name"], m)
            drives.append(AdapterDrive(model=model, **x))
        d["bus_bitrates"] = tuple(d.get("bus_bitrates", ()))
        return cls(drives=tuple(drives), **d)


def make_plant(cfg: AdapterConfig) -> JointPlant:
    mod, _, name = cfg.plant.partition(":")
    factory = getattr(importlib.import_module(mod), name)
    n = max((d.joint_index if d.joint_index is not None else i)
            for i, d in enumerate(cfg.drives)) + 1
    plant = factory(n_joints=n, dt=cfg.physics_dt_s, **cfg.plant_kwargs)
    if not isinstance(plant, JointPlant):
        raise TypeError(f"{cfg.plant} made {type(plant).__name__}, not a JointPlant")
    if abs(getattr(plant, "dt", cfg.physics_dt_s) - cfg.physics_dt_s) > 1e-12:
        raise ValueError(f"plant step {plant.dt} s != physics_dt_s {cfg.physics_dt_s} s")
    return plant


class DriveSide:
    """The drives and the plant, advanced on the monotonic clock at a fixed step.

    :meth:`receive` hands a command frame the wire delivered to its drive and
    returns the reply frames (state measured at delivery); :meth:`step_until`
    runs the physics steps due by ``now`` (each: every drive's torque from its
    last command and the joint state, then one plant step)."""

    #: how late a due step may run to let a frame be delivered first, in steps
    DEFER_FRACTION = 0.75

    def __init__(self, cfg: AdapterConfig, plant: JointPlant, t0: float):
        self.cfg = cfg
        self.plant = plant
        self.dt = cfg.physics_dt_s
        self.emulators: list[DriveEmulator] = []
        self.buses: list[int] = []              # each emulator's bus (channel)
        self.temperature: dict[tuple[int, int], float] = {}
        self._heat: dict[tuple[int, int], tuple[float, float]] = {}
        for i, d in enumerate(cfg.drives):
            j = i if d.joint_index is None else d.joint_index
            emu = DriveEmulator(d.can_id, d.model, j, host_id=cfg.host_id,
                                reply_length=d.reply_length, log_size=cfg.emulator_log)
            temp = 25.0 if d.temperature_c is None else d.temperature_c
            emu.set_status(temperature_c=temp)
            self.temperature[(d.bus, d.can_id)] = temp
            self.emulators.append(emu)
            self.buses.append(d.bus)
        # one CAN id per bus: two buses may each have a drive 1
        self.by_key = {(b, e.can_id): e for b, e in zip(self.buses, self.emulators)}
        if len(self.by_key) != len(self.emulators):
            raise ValueError("duplicate CAN ids on one bus")
        self.on_step: Callable[[], None] | None = None   # after each plant step (F/T sample)
        self.t_next = t0 + self.dt
        self.steps = 0
        self.stalls = 0
        self.stall_s = 0.0
        self.stall_log: list[tuple[float, float]] = []  # (monotonic s, lag s) of the first ones
        self.max_lag_s = 0.0
        self.step_cost_s = 1e-4        # what a physics step costs (see step_until)
        self.deferred = 0              # steps put after a frame's delivery
        self.ignored_frames = 0
        self.received: deque[tuple[float, int, bytes, int]] = deque(maxlen=cfg.frame_log)
        self._state = None   # the plant's joint state since its last step (see joint_state)

    def key(self, can_id: int, bus: int | None = None) -> tuple[int, int]:
        """(bus, can_id) of a drive; ``bus`` None: the one drive with that id on any bus."""
        keys = [k for k in self.by_key if k[1] == int(can_id) and bus in (None, k[0])]
        if len(keys) != 1:
            raise KeyError(f"drive {can_id}" + ("" if bus is None else f" on bus {bus}") +
                           (": on several buses, name the bus" if keys else ": none"))
        return keys[0]

    def drive(self, can_id: int, bus: int | None = None) -> DriveEmulator:
        return self.by_key[self.key(can_id, bus)]

    def receive(self, f: WireFrame, bus: int = 0) -> list[WireFrame]:
        emu = self.by_key.get((bus, f.can_id))
        if emu is None or f.extended or f.remote:
            self.ignored_frames += 1
            return []
        self.received.append((f.t_end, f.can_id, f.data, bus))   # as `frames` wants: frame_log
        emu.handle(f.data)
        q, v, tau = self.joint_state()
        j = emu.joint_index
        t = f.t_end + self.cfg.drive_latency_s
        host = emu.host_id
        return [WireFrame(host, data, extended, False, None, emu.can_id, t)
                for data, extended in emu.take_reply_data(q[j], v[j], tau[j])]

    def frame_log(self, bus: int | None = None, clear: bool = True) -> list[tuple]:
        """The frames the drives received (on ``bus``, None: all): (wire time [ns], CAN id,
        data as hex, bus) each, oldest first; ``clear``: forget them."""
        out = [(int(t * 1e9), can_id, data.hex(), b) for t, can_id, data, b in self.received
               if bus is None or b == int(bus)]
        if clear:
            self.received.clear()
        return out

    def joint_state(self):
        """The plant's (q, q̇, τ), read once per physics step: a cycle's five replies and the
        next step's torques see the same state, and pybullet is asked once, not six times."""
        if self._state is None:     # as lists: a drive's reply packs floats, not numpy scalars
            q, v, tau = self.plant.joint_state()
            self._state = (np.asarray(q, float).tolist(), np.asarray(v, float).tolist(),
                           np.asarray(tau, float).tolist())
        return self._state

    def changed(self) -> None:
        """The plant was changed from outside (a control request): read its state afresh."""
        self._state = None

    def step_until(self, now: float, next_frame: float | None = None) -> None:
        """Run the physics steps due by ``now``.  ``next_frame``: when the wire next delivers
        something; a step that would still be running then waits until after it (up to
        ``DEFER_FRACTION`` of a step late): a step costs 0.05-0.3 ms here, and a reply due
        while one runs reached the host that much late -- with the host's period and the
        physics' both 1 ms, in the same phase for many cycles in a row, a burst of missed
        replies (exp2 through the emulated rig stopped on the watchdog).  A step a fraction of
        a step late changes nothing the drives measure: their replies carry the last step's
        state either way."""
        lag = now - self.t_next
        if lag > self.cfg.max_lag_s:      # stopped (SIGSTOP) or starved: resume from here
            self.stalls += 1
            self.stall_s += lag
            if len(self.stall_log) < 20:
                self.stall_log.append((now, lag))
            self.t_next = now
        elif lag > self.max_lag_s:
            self.max_lag_s = lag
        clock = time.monotonic
        while self.t_next <= now:
            if next_frame is not None and self._waits(clock(), next_frame):
                self.deferred += 1
                return
            t0 = clock()
            self._step()
            self.step_cost_s = track_cost(self.step_cost_s, clock() - t0)
            self.t_next += self.dt

    def step_due(self, now: float, next_frame: float | None) -> float:
        """When the event loop must next call :meth:`step_until`: the next step's time, or, a
        due step waiting for a frame (see there), the frame's time or the latest the step may
        wait, whichever comes first."""
        t = self.t_next
        if t > now or not self._waits(now, next_frame):
            return t
        return min(next_frame, t + self.DEFER_FRACTION * self.dt)

    def _waits(self, now: float, next_frame: float | None) -> bool:
        """A step due at ``now`` waits for the frame: it ends within the step's cost and the
        step is not yet a DEFER_FRACTION late."""
        return gives_way(now, next_frame, self.step_cost_s, now - self.t_next,
                         self.DEFER_FRACTION * self.dt)

    def _step(self) -> None:
        if self._heat:
            self._heat_step()
        q, v, _ = self.joint_state()
        tau = [0.0] * self.plant.n_joints
        step = self.steps + 1
        for emu in self.emulators:
            j = emu.joint_index
            tau[j] = emu.torque(q[j], v[j])
            emu.step_index = step
        self.plant.set_torques(tau)
        self.plant.step()
        self._state = None
        self.steps += 1
        if self.on_step is not None:
            self.on_step()

    def _heat_step(self) -> None:
        for key, (rate, to_c) in list(self._heat.items()):
            t = self.temperature[key] + rate * self.dt
            t = min(t, to_c) if rate >= 0 else max(t, to_c)
            self.set_status(key[1], temperature_c=t, bus=key[0])
            if t == to_c:
                del self._heat[key]

    def set_status(self, can_id: int, temperature_c: float | None = None,
                   error_code: int | None = None, bus: int | None = None) -> None:
        key = self.key(can_id, bus)
        self.by_key[key].set_status(temperature_c, error_code)
        if temperature_c is not None:
            self.temperature[key] = float(temperature_c)

    def heat(self, can_id: int, rate_c_per_s: float, to_c: float,
             bus: int | None = None) -> None:
        """Temperature ramp of one drive, ``rate_c_per_s`` [°C/s] until ``to_c``."""
        self._heat[self.key(can_id, bus)] = (float(rate_c_per_s), float(to_c))

    def drives(self) -> list[dict]:
        q, v, _ = self.plant.joint_state()
        return [{"can_id": e.can_id, "bus": b, "motor_mode": e.motor_mode, "in_safe_state": e.in_safe_state,
                 "command": asdict(e.command), "torque": e.last_torque,
                 "q": float(q[e.joint_index]), "v": float(v[e.joint_index]),
                 "temperature_c": self.temperature[(b, e.can_id)], "error_code": e.error_code,
                 "frames": len(e.log)} for b, e in zip(self.buses, self.emulators)]

    def stats(self) -> dict:
        return {"steps": self.steps, "dt_s": self.dt, "stalls": self.stalls,
                "deferred": self.deferred, "step_cost_s": self.step_cost_s,
                "stall_s": self.stall_s, "max_lag_s": self.max_lag_s, "stall_log": self.stall_log,
                "ignored_frames": self.ignored_frames}
