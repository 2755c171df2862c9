"""Static friction identification of §6.1: μ_s = F_s / (m g) from repeated breakaway pulls,
and the calibration file the protocol's ``calibration:`` names.

The calibration is a YAML file a person can read (``data/calibration/friction.yaml``):
block mass, the pulls in newtons, μ_s with its spread, date, source and an operator note —
and optionally what `lab identify` finds (issue 25), each absent meaning today's model:

=================  ===================  ===========================================  ============
field              unit                 meaning (planner parameter)                  absent
=================  ===================  ===========================================  ============
``mu_k``           —                    kinetic friction block–table, ≤ mu_s (mu_k)  mu_s
``eps_n``          —                    tool restitution ε_N of (4.19) (eps_n)       protocol's
``joint_coulomb``  N·m, one per joint   drive Coulomb friction τ_c (drive_coulomb_i) 0
``joint_viscous``  N·m·s/rad, per joint drive viscous friction b (drive_viscous_i)   0
``torque_scale``   —, one per joint     applied / commanded torque s (drive_scale_i) 1
``latency_s``      s                    command latency: recorded, not planned       unknown
=================  ===================  ===========================================  ============

The per-joint lists are in the order of the protocol's ``robot.actuated_joints`` and have one
value per actuated joint (an empty list or a missing field: the ideal drive).  The drive model
is planners.tasks.drive (τ_applied = s τ − τ_c tanh(q̇/v_ε) − b q̇, v_ε = drive.V_EPS).
"""
from __future__ import annotations

import math
import statistics
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path

import yaml

from planners.schema import ConfigError, check_field, option, parse
from planners.textfile import load_yaml
from planners.constants import GRAVITY, REPO

DEFAULT_PATH = REPO / "data" / "calibration" / "friction.yaml"


@dataclass(frozen=True)
class FrictionCalibration:
    block_mass: float = option(lo=0.001, hi=1000.0, doc="block mass [kg]")
    mu_s: float = option(lo=0.0, hi=5.0, doc="static friction coefficient")
    mu_s_std: float | None = option(None, lo=0.0, hi=5.0, doc="sample standard deviation of μ_s")
    readings_N: tuple[float, ...] = option((), lo=0.0, hi=5e4,       # μ_s ≤ 5 of m ≤ 1000 kg
                                           doc="breakaway forces F_s of each pull [N]")
    date: str = option("", doc="UTC date of the identification")
    source: str = option("wizard", choices=("wizard", "sim", "thesis"))
    operator_note: str = option("")
    # -- identified beyond μ_s (issue 25); absent: the model as before ----------------------
    mu_k: float | None = option(None, lo=0.0, hi=5.0,
                                doc="kinetic friction coefficient block–table, at most mu_s")
    eps_n: float | None = option(None, lo=0.0, hi=1.0,
                                 doc="restitution coefficient ε_N of the tool on the block")
    joint_coulomb: tuple[float, ...] = option((), lo=0.0, hi=1000.0,
                                              doc="drive Coulomb friction per joint [N·m]")
    joint_viscous: tuple[float, ...] = option((), lo=0.0, hi=1000.0,
                                              doc="drive viscous friction per joint [N·m·s/rad]")
    torque_scale: tuple[float, ...] = option((), lo=0.01, hi=100.0,
                                             doc="applied over commanded torque per joint")
    latency_s: float | None = option(None, lo=0.0, hi=1.0,
                                     doc="command latency [s] (recorded; not planned with)")

    def validate(self):
        if self.mu_k is not None and self.mu_k > self.mu_s:
            return "mu_k", (f"{self.mu_k!r} exceeds mu_s = {self.mu_s!r}: sliding friction is "
                            "at most the breakaway friction")
        lists = [(n, len(getattr(self, n))) for n in DRIVE_FIELDS if getattr(self, n)]
        if len({n for _, n in lists}) > 1:
            return lists[-1][0], (f"{lists[-1][1]} values, {lists[0][0]} has {lists[0][1]}: "
                                  "one value per actuated joint in each")
        return None

    def to_yaml(self) -> str:
        d = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        for name in OPTIONAL_FIELDS:        # absent stays absent: a μ_s-only file as before
            if d[name] in (None, []):
                del d[name]
        return yaml.safe_dump(d, sort_keys=False, allow_unicode=True)


#: the per-joint drive fields, in the order of the protocol's robot.actuated_joints
DRIVE_FIELDS = ("joint_coulomb", "joint_viscous", "torque_scale")
#: the fields a calibration may leave out (each absent: the model as before)
OPTIONAL_FIELDS = ("mu_k", "eps_n") + DRIVE_FIELDS + ("latency_s",)


def to_newton(value: float, unit: str) -> float:
    """A scale reading in N, or in kg (luggage scales show mass: F = m·g)."""
    if unit == "N":
        return float(value)
    if unit == "kg":
        return float(value) * GRAVITY
    raise ValueError(f"unit must be 'N' or 'kg', got {unit!r}")


@dataclass
class PullSeries:
    """Running statistics of the pulls, as the wizard shows them after each one."""

    block_mass: float
    forces: list[float] = field(default_factory=list)

    def add(self, force_N: float) -> float:
        if not (force_N > 0 and math.isfinite(force_N)):
            raise ValueError(f"a breakaway force must be positive, got {force_N}")
        self.forces.append(float(force_N))
        return self.mu_of(force_N)

    def mu_of(self, force_N: float) -> float:
        return force_N / (self.block_mass * GRAVITY)          # μ_s = F_s / (m g), step 4

    @property
    def mus(self) -> list[float]:
        return [self.mu_of(f) for f in self.forces]

    @property
    def mean(self) -> float:
        return statistics.fmean(self.mus)                     # step 5: the average

    @property
    def std(self) -> float | None:
        return statistics.stdev(self.mus) if len(self.forces) > 1 else None

    def spread_ok(self, max_relative_std: float, min_pulls: int) -> bool:
        """Enough pulls, and the spread small relative to the mean."""
        return (len(self.forces) >= min_pulls and self.std is not None
                and self.std <= max_relative_std * self.mean)

    def calibration(self, source: str, note: str = "") -> FrictionCalibration:
        return FrictionCalibration(
            block_mass=self.block_mass, mu_s=round(self.mean, 6),
            mu_s_std=None if self.std is None else round(self.std, 6),
            readings_N=tuple(round(f, 6) for f in self.forces),
            date=datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            source=source, operator_note=note)


def save(cal: FrictionCalibration, path: str | Path = DEFAULT_PATH) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("# Static friction block–table, identified as in thesis §6.1\n" + cal.to_yaml())
    return path


def load(path: str | Path = DEFAULT_PATH) -> FrictionCalibration:
    path = Path(path)
    if not path.exists():            # (a directory, a device, a FIFO: load_yaml says what it is)
        raise ConfigError(str(path), "<file>", "no friction calibration here: run `lab friction-id`"
                          " (or `lab friction-id --rig sim` on the simulated rig)")
    return parse(FrictionCalibration, load_yaml(path, "friction calibration"), str(path))


def _checked(cls, name: str, value, source: str, cal_field: str, where: str):
    try:
        return check_field(cls, name, value, source, cal_field)
    except ConfigError as exc:
        raise ConfigError(source, exc.field, f"{exc.message} (the range of the protocol's "
                          f"{where})") from None


def calibrated_task(task, cal: FrictionCalibration, source: str, n_joints: int | None = None):
    """The task with the block's μ_s, mass and (if the calibration has them) μ_k, ε_N and the
    drive model from the calibration, each inside the range the task allows; ``n_joints``: the
    protocol's actuated joints, the length of each per-joint list (an error names the
    calibration file and its field).  A field the calibration lacks keeps the protocol's value
    (μ_k: null, equal to μ_s; the ideal drive)."""
    block, values = task.block, {}
    for name, cal_field in (("mu_s", "mu_s"), ("mass", "block_mass"), ("mu_k", "mu_k")):
        if getattr(cal, cal_field) is not None:
            values[name] = _checked(type(block), name, getattr(cal, cal_field), source,
                                    cal_field, f"task.block.{name}")
    block = replace(block, **values)
    if block.mu_k is not None and block.mu_k > block.mu_s:
        raise ConfigError(source, "mu_k" if cal.mu_k is not None else "mu_s",
                          f"μ_k = {block.mu_k!r} (task.block.mu_k) exceeds μ_s = "
                          f"{block.mu_s!r}: sliding friction is at most the breakaway friction")
    changes = {"block": block}
    if cal.eps_n is not None:
        changes["epsilon_n"] = _checked(type(task), "epsilon_n", cal.eps_n, source, "eps_n",
                                        "task.epsilon_n")
    drive_given = {n: getattr(cal, n) for n in DRIVE_FIELDS if getattr(cal, n)}
    if drive_given:
        if not hasattr(task, "drive"):
            raise ConfigError(source, next(iter(drive_given)), f"task type {task.type!r} has "
                              "no drive model: leave the drive fields out")
        for name, value in drive_given.items():
            if n_joints is not None and len(value) != n_joints:
                raise ConfigError(source, name, f"{len(value)} values: expected one per "
                                  f"actuated joint of the protocol's robot ({n_joints})")
            _checked(type(task.drive), name, value, source, name, f"task.drive.{name}")
        changes["drive"] = replace(task.drive, **drive_given)
    return replace(task, **changes)
