"""Static friction identification of §6.1: μ_s = F_s / (m g) from repeated breakaway pulls.

The calibration is a YAML file a person can read (``data/calibration/friction.yaml``):
block mass, the pulls in newtons, μ_s with its spread, date, source and an operator note.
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

    def to_yaml(self) -> str:
        d = asdict(self)
        d["readings_N"] = list(self.readings_N)
        return yaml.safe_dump(d, sort_keys=False, allow_unicode=True)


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


def calibrated_task(task, cal: FrictionCalibration, source: str):
    """The task with the block's μ_s and mass from the calibration, each inside the range the
    task allows (an error names the calibration file and its field)."""
    block, values = task.block, {}
    for name, cal_field in (("mu_s", "mu_s"), ("mass", "block_mass")):
        try:
            values[name] = check_field(type(block), name, getattr(cal, cal_field), source,
                                       cal_field)
        except ConfigError as exc:
            raise ConfigError(source, cal_field, f"{exc.message} (the range of the protocol's "
                              f"task.block.{name})") from None
    return replace(task, block=replace(block, **values))
