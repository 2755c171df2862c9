"""Configuration dataclasses of the drive bus, loaded from a dict / YAML section.

Example (YAML)::

    drive_models:
      mini_cheetah: {p_min: -12.5, p_max: 12.5, v_min: -65, v_max: 65,
                     kp_min: 0, kp_max: 500, kd_min: 0, kd_max: 5,
                     t_min: -18, t_max: 18}
    bus:
      interface: socketcan      # 'virtual' in simulation and tests
      channel: can0
      host_id: 0                # arbitration id the drives reply on (null: any)
      period_s: 0.001           # nominal control period (jitter statistics)
      reply_timeout_s: 0.0008   # reply deadline after the last command is sent
      pipelined: false          # true: a live cycle books the last cycle's replies, then sends
      watchdog_cycles: 5        # K: consecutive missed replies -> fault
      damping_kd: 1.0           # safe state: Kp=0, Kd=damping_kd, tau_ff=0
      safe_damping_cycles: 1
      reply_margin: {position: 0.2, velocity: 5.0, torque: 5.0}
      max_temperature_c: 80     # 8-byte replies: a hotter drive faults the bus
    drives:
      - {name: j1, can_id: 1, model: mini_cheetah, reply_length: 8,
         q_min: -2.9, q_max: 2.9, v_max: 10.0, tau_max: 12.0}

Every number must be finite; limits, gains, margins and times must not be negative.

Units are SI (rad, rad/s, N m, N m/rad, N m s/rad, s).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from .mit_protocol import DriveModel, load_drive_models


class ConfigError(ValueError):
    """Invalid drive-bus configuration."""


def _number(owner: str, name: str, x, *, lo: float | None = None, strict: bool = False,
            optional: bool = False) -> None:
    """Refuse a field that is not a finite number (bool is not one), or lies below ``lo``
    (``strict``: at ``lo`` too)."""
    if x is None and optional:
        return
    ok = isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)
    if ok and lo is not None:
        ok = x > lo if strict else x >= lo
    if not ok:
        need = "a finite number" + ("" if lo is None else f" {'>' if strict else '>='} {lo:g}")
        raise ConfigError(f"{owner}: field {name!r}: must be {need}, got {x!r}")


@dataclass(frozen=True)
class JointLimits:
    """Per-joint command clamps (and, plus :class:`ReplyMargin`, the range a
    reply must lie in).  ``kp_max``/``kd_max`` default to the drive model's."""

    q_min: float
    q_max: float
    v_max: float
    tau_max: float
    kp_max: float | None = None
    kd_max: float | None = None

    def __post_init__(self) -> None:
        who = "joint limits"
        _number(who, "q_min", self.q_min)
        _number(who, "q_max", self.q_max)
        _number(who, "v_max", self.v_max, lo=0.0, strict=True)
        _number(who, "tau_max", self.tau_max, lo=0.0, strict=True)
        _number(who, "kp_max", self.kp_max, lo=0.0, optional=True)
        _number(who, "kd_max", self.kd_max, lo=0.0, optional=True)
        if not self.q_min < self.q_max:
            raise ConfigError(f"{who}: need q_min < q_max, got {self.q_min} and {self.q_max}")


@dataclass(frozen=True)
class ReplyMargin:
    """How far outside the joint limits a decoded reply may be before it is an
    out-of-range fault (the measured torque includes the PD part, so it can
    legitimately exceed ``tau_max``, which only bounds ``tau_ff``)."""

    position: float = 0.2
    velocity: float = 5.0
    torque: float = 5.0

    def __post_init__(self) -> None:
        for k in ("position", "velocity", "torque"):
            _number("bus.reply_margin", k, getattr(self, k), lo=0.0)


@dataclass(frozen=True)
class DriveSpec:
    """One drive on the bus."""

    name: str
    can_id: int
    model: DriveModel
    limits: JointLimits
    damping_kd: float | None = None  # None: BusConfig.damping_kd
    reply_length: int | None = None  # 6 or 8 (8: temperature and error code); None: either

    def __post_init__(self) -> None:
        _number(f"drive {self.name!r}", "damping_kd", self.damping_kd, lo=0.0, optional=True)
        if self.reply_length not in (None, 6, 8):
            raise ConfigError(f"drive {self.name!r}: field 'reply_length': must be 6 or 8, "
                              f"got {self.reply_length!r}")
        if not 1 <= self.can_id <= 0x7FF:
            raise ConfigError(f"drive {self.name!r}: can_id {self.can_id} not in 1..0x7FF")
        if self.can_id > 0xFF:
            raise ConfigError(f"drive {self.name!r}: can_id {self.can_id} does not fit the "
                              "one-byte id of the MIT reply")
        lim, m = self.limits, self.model
        if lim.q_min < m.p_min or lim.q_max > m.p_max or lim.v_max > max(-m.v_min, m.v_max) \
                or lim.tau_max > max(-m.t_min, m.t_max):
            raise ConfigError(f"drive {self.name!r}: joint limits {lim} exceed the ranges of "
                              f"drive model {m.name!r}")

    @property
    def kp_max(self) -> float:
        return self.model.kp_max if self.limits.kp_max is None else min(self.limits.kp_max,
                                                                         self.model.kp_max)

    @property
    def kd_max(self) -> float:
        return self.model.kd_max if self.limits.kd_max is None else min(self.limits.kd_max,
                                                                         self.model.kd_max)


@dataclass(frozen=True)
class BusConfig:
    interface: str = "virtual"
    channel: str = "can0"
    host_id: int | None = 0
    period_s: float = 0.001
    reply_timeout_s: float = 0.0008
    watchdog_cycles: int = 5
    silent_cycles: int | None = None  # None: watchdog_cycles
    damping_kd: float = 1.0
    safe_damping_cycles: int = 1
    reply_margin: ReplyMargin = field(default_factory=ReplyMargin)
    bitrate: int | None = None  # passed to can.Bus when given (socketcan: set with ip link)
    max_temperature_c: float = 80.0  # a drive reporting more (8-byte replies) faults the bus
    #: without a lock-step hook, a cycle books the previous cycle's replies before it sends
    #: (drivers.drive_lifecycle.DriveLifecycle.cycle): the wire's time overlaps the host's
    pipelined: bool = False

    def __post_init__(self) -> None:
        if self.watchdog_cycles < 1 or self.safe_damping_cycles < 0:
            raise ConfigError("watchdog_cycles >= 1 and safe_damping_cycles >= 0 required")
        _number("bus", "period_s", self.period_s, lo=0.0, strict=True)
        _number("bus", "reply_timeout_s", self.reply_timeout_s, lo=0.0, strict=True)
        _number("bus", "damping_kd", self.damping_kd, lo=0.0)
        _number("bus", "max_temperature_c", self.max_temperature_c)
        if not isinstance(self.pipelined, bool):
            raise ConfigError(f"bus: pipelined must be true or false, got {self.pipelined!r}")

    @property
    def k_silent(self) -> int:
        return self.watchdog_cycles if self.silent_cycles is None else self.silent_cycles


@dataclass(frozen=True)
class DriveBusConfig:
    bus: BusConfig
    drives: tuple[DriveSpec, ...]

    def __post_init__(self) -> None:
        if not self.drives:
            raise ConfigError("no drives configured")
        ids = [d.can_id for d in self.drives]
        names = [d.name for d in self.drives]
        if len(set(ids)) != len(ids) or len(set(names)) != len(names):
            raise ConfigError(f"drive names and CAN ids must be unique: {names} {ids}")
        if self.bus.host_id is not None and self.bus.host_id in ids:
            raise ConfigError(f"host_id {self.bus.host_id} collides with a drive id")

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any],
                  models: Mapping[str, DriveModel] | None = None) -> "DriveBusConfig":
        """Load ``{drive_models: .., bus: .., drives: [..]}`` (see module doc).
        ``models`` adds/overrides drive models defined elsewhere."""
        all_models = dict(load_drive_models(cfg.get("drive_models", {})))
        all_models.update(models or {})
        b = dict(cfg.get("bus", {}))
        try:
            margin = ReplyMargin(**b.pop("reply_margin", {}))
            bus = BusConfig(reply_margin=margin, **b)
        except TypeError as e:
            raise ConfigError(f"bus section: {e}") from None
        drives = []
        for i, d in enumerate(_as_list(cfg.get("drives", []))):
            d = dict(d)
            try:
                model_name = d.pop("model")
                model = all_models[model_name]
            except KeyError:
                raise ConfigError(f"drives[{i}]: unknown or missing model "
                                  f"(known: {sorted(all_models)})") from None
            lim_keys = ("q_min", "q_max", "v_max", "tau_max", "kp_max", "kd_max")
            try:
                lim = JointLimits(**{k: d.pop(k) for k in lim_keys if k in d})
                drives.append(DriveSpec(model=model, limits=lim, **d))
            except (TypeError, ConfigError) as e:
                raise ConfigError(f"drives[{i}]: {e}") from None
        return cls(bus=bus, drives=tuple(drives))

    @classmethod
    def from_yaml(cls, text: str) -> "DriveBusConfig":
        import yaml  # PyYAML, a project dependency

        return cls.from_dict(yaml.safe_load(text))


def _as_list(x: Any) -> Sequence[Mapping[str, Any]]:
    if isinstance(x, Mapping):  # {name: {...}} form
        return [{"name": k, **v} for k, v in x.items()]
    return list(x)
