"""The ordered steps of a protocol (§6.1–6.2) as validated configuration.

In YAML a step is a name or a one-key mapping with its settings::

    steps:
      - friction
      - plan
      - place_block
      - time_scaling: {ladder: [4, 3, 2, 1.5, 1.25, 1], max_tracking_error_rad: 0.25}
      - execute: {repetitions: 5}
      - report
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lab.protocol.config import Randomization
from planners.schema import MAX_SEED, ConfigError, option, parse


@dataclass(frozen=True)
class FrictionStep:
    """Use the calibration file's μ_s (or stop and send the operator to the wizard)."""


@dataclass(frozen=True)
class PlanStep:
    seed: int = option(0, lo=0, hi=MAX_SEED, doc="seed of the planner's random guesses")
    cache: bool = option(True, doc="reuse a solved plan of the same protocol and calibration")


@dataclass(frozen=True)
class Placement:
    """How the block is placed against the tool (§6.2: IK, then the operator places it)."""

    contact_height: float = option(0.12, lo=0.0, hi=2.0,
                                   doc="tool height at the face when placing [m]")
    gap: float = option(0.001, lo=0.0, hi=0.05, doc="clearance tool–face when placed [m]")
    speed_fraction: float = option(0.1, lo=0.01, hi=0.5,
                                   doc="peak joint speed of placement moves, fraction of the limit")


@dataclass(frozen=True)
class PlaceBlockStep:
    placement: Placement = option(default_factory=Placement)


@dataclass(frozen=True)
class TimeScalingStep:
    ladder: tuple[float, ...] = option((4.0, 3.0, 2.0, 1.5, 1.25, 1.0), lo=1.0, hi=100.0,
                                       doc="time-scaling factors k, run in this order (6.6)")
    max_tracking_error_rad: tuple[float, ...] = option(
        (0.25,), lo=1e-6, hi=10.0, doc="per-joint limit (one value = every joint) [rad]")

    def validate(self):
        if not self.ladder or self.ladder[-1] != 1.0:
            return "ladder", "must end at k = 1 (the plan as solved)"
        return None


@dataclass(frozen=True)
class ExecuteStep:
    """R repetitions at k = 1.  In simulation each repetition draws its friction, mass and
    placement error from ``randomization`` (seeded by the protocol's ``seed``); the 'at rest'
    criterion and the sensor noise come from the protocol's ``sim`` section."""

    repetitions: int = option(5, lo=1, hi=1000)
    placement: Placement = option(default_factory=Placement)
    randomization: Randomization = option(default_factory=Randomization)

    def validate(self):
        if self.randomization.force_noise:
            return ("randomization.force_noise", "the F/T sensor's noise is a property of the "
                    "simulated rig: set sim.randomization.force_noise instead")
        return None


@dataclass(frozen=True)
class ReportStep:
    pass


STEPS = {"friction": FrictionStep, "plan": PlanStep, "place_block": PlaceBlockStep,
         "time_scaling": TimeScalingStep, "execute": ExecuteStep, "report": ReportStep}
ORDER = ("friction", "plan", "place_block", "time_scaling", "execute", "report")
DEFAULT_STEPS = ("friction", "plan", "place_block", "time_scaling", "execute", "report")


@dataclass(frozen=True)
class Step:
    name: str
    config: Any


def parse_steps(data: Any, source: str) -> tuple[Step, ...]:
    if data is None:
        data = list(DEFAULT_STEPS)
    if not isinstance(data, list) or not data:
        raise ConfigError(source, "steps", "expected a list of steps: " + ", ".join(STEPS))
    steps = []
    for i, item in enumerate(data):
        where = f"steps[{i}]"
        if isinstance(item, str):
            name, settings = item, {}
        elif isinstance(item, dict) and len(item) == 1:
            name, settings = next(iter(item.items()))
        else:
            raise ConfigError(source, where, "a step is a name or a one-key mapping "
                              "{name: {settings}}")
        if name not in STEPS:
            raise ConfigError(source, where, f"unknown step {name!r}; allowed: " + ", ".join(STEPS))
        steps.append(Step(name, parse(STEPS[name], settings, source, f"{where}.{name}")))
    names = [s.name for s in steps]
    if len(set(names)) != len(names):
        raise ConfigError(source, "steps", "each step may appear once")
    ranks = [ORDER.index(n) for n in names]
    if ranks != sorted(ranks):
        raise ConfigError(source, "steps", "steps must keep the order " + " → ".join(ORDER))
    for need, before in (("execute", "plan"), ("time_scaling", "plan"), ("plan", "friction")):
        if need in names and before not in names:
            raise ConfigError(source, "steps", f"'{need}' needs the '{before}' step before it")
    return tuple(steps)
