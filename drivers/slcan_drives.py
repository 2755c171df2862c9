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
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .can_wire import WireFrame
from .drive_config import DriveBusConfig
from .emulators import DriveEmulator
from .mit_protocol import MINI_CHEETAH, DriveModel
from .plant import JointPlant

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


@dataclass(frozen=True)
class AdapterConfig:
    """Everything the adapter process needs (JSON-able: :meth:`to_json`)."""

    drives: tuple[AdapterDrive, ...]
    bitrate: float = 1_000_000          # until the host's S / s command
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

    def __init__(self, cfg: AdapterConfig, plant: JointPlant, t0: float):
        self.cfg = cfg
        self.plant = plant
        self.dt = cfg.physics_dt_s
        self.emulators: list[DriveEmulator] = []
        self.temperature: dict[int, float] = {}
        self._heat: dict[int, tuple[float, float]] = {}
        for i, d in enumerate(cfg.drives):
            j = i if d.joint_index is None else d.joint_index
            emu = DriveEmulator(d.can_id, d.model, j, host_id=cfg.host_id,
                                reply_length=d.reply_length, log_size=cfg.emulator_log)
            temp = 25.0 if d.temperature_c is None else d.temperature_c
            emu.set_status(temperature_c=temp)
            self.temperature[d.can_id] = temp
            self.emulators.append(emu)
        self.by_id = {e.can_id: e for e in self.emulators}
        if len(self.by_id) != len(self.emulators):
            raise ValueError("duplicate CAN ids")
        self.t_next = t0 + self.dt
        self.steps = 0
        self.stalls = 0
        self.stall_s = 0.0
        self.stall_log: list[tuple[float, float]] = []  # (monotonic s, lag s) of the first ones
        self.max_lag_s = 0.0
        self.ignored_frames = 0
        self.received: deque[tuple[int, int, str]] = deque(maxlen=cfg.frame_log)

    def receive(self, f: WireFrame) -> list[WireFrame]:
        emu = self.by_id.get(f.can_id)
        if emu is None or f.extended or f.remote:
            self.ignored_frames += 1
            return []
        self.received.append((int(f.t_end * 1e9), f.can_id, f.data.hex()))
        emu.handle(f.data)
        q, v, tau = self.plant.joint_state()
        j = emu.joint_index
        t = f.t_end + self.cfg.drive_latency_s
        return [WireFrame(m.arbitration_id, bytes(m.data), m.is_extended_id, False, None,
                          source=emu.can_id, t_ready=t)
                for m in emu.take_replies(float(q[j]), float(v[j]), float(tau[j]))]

    def step_until(self, now: float) -> None:
        lag = now - self.t_next
        if lag > self.cfg.max_lag_s:      # stopped (SIGSTOP) or starved: resume from here
            self.stalls += 1
            self.stall_s += lag
            if len(self.stall_log) < 20:
                self.stall_log.append((now, lag))
            self.t_next = now
        elif lag > self.max_lag_s:
            self.max_lag_s = lag
        while self.t_next <= now:
            self._step()
            self.t_next += self.dt

    def _step(self) -> None:
        for can_id, (rate, to_c) in list(self._heat.items()):
            t = self.temperature[can_id] + rate * self.dt
            t = min(t, to_c) if rate >= 0 else max(t, to_c)
            self.set_status(can_id, temperature_c=t)
            if t == to_c:
                del self._heat[can_id]
        q, v, _ = self.plant.joint_state()
        tau = np.zeros(self.plant.n_joints)
        for emu in self.emulators:
            j = emu.joint_index
            tau[j] = emu.torque(float(q[j]), float(v[j]))
            emu.step_index = self.steps + 1
        self.plant.set_torques(tau)
        self.plant.step()
        self.steps += 1

    def set_status(self, can_id: int, temperature_c: float | None = None,
                   error_code: int | None = None) -> None:
        self.by_id[can_id].set_status(temperature_c, error_code)
        if temperature_c is not None:
            self.temperature[can_id] = float(temperature_c)

    def heat(self, can_id: int, rate_c_per_s: float, to_c: float) -> None:
        """Temperature ramp of one drive, ``rate_c_per_s`` [°C/s] until ``to_c``."""
        if can_id not in self.by_id:
            raise KeyError(can_id)
        self._heat[can_id] = (float(rate_c_per_s), float(to_c))

    def drives(self) -> list[dict]:
        q, v, _ = self.plant.joint_state()
        return [{"can_id": e.can_id, "motor_mode": e.motor_mode, "in_safe_state": e.in_safe_state,
                 "command": asdict(e.command), "torque": e.last_torque,
                 "q": float(q[e.joint_index]), "v": float(v[e.joint_index]),
                 "temperature_c": self.temperature[e.can_id], "error_code": e.error_code,
                 "frames": len(e.log)} for e in self.emulators]

    def stats(self) -> dict:
        return {"steps": self.steps, "dt_s": self.dt, "stalls": self.stalls,
                "stall_s": self.stall_s, "max_lag_s": self.max_lag_s, "stall_log": self.stall_log,
                "ignored_frames": self.ignored_frames}
