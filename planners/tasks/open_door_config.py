"""Protocol section ``task`` for ``type: open_door`` (thesis §5.3.1): configuration only.

Kept apart from planners.tasks.open_door (CasADi) so that validating a protocol imports only
the schema; planners.tasks.open_door re-exports both classes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from planners.constants import WORKSPACE_M
from planners.schema import option
from planners.tasks.arm_task_config import ArmTaskConfig

#: the thesis's bounds (§5.3.1): 0 ≤ θ_k ≤ π/2 − 0.1, |θ̇_k| ≤ 2π,
#: θ_N ∈ [π/2 − 0.6, π/2 − 0.1], θ̇_N ∈ [0, 0.5]
THETA_RANGE = (0.0, math.pi / 2 - 0.1)
THETA_RATE_MAX = 2 * math.pi
FINAL_THETA = (math.pi / 2 - 0.6, math.pi / 2 - 0.1)
FINAL_RATE = (0.0, 0.5)


@dataclass(frozen=True)
class DoorConfig:
    size: tuple[float, ...] = option(
        (2.0, 0.8, 0.05), length=3, lo=0.005, hi=5.0,
        doc="height l (vertical), width w (hinge to free edge), depth d (thickness) [m]")
    mass: float = option(15.0, lo=0.1, hi=500.0, doc="door mass [kg]")
    damping: float = option(3.0, lo=0.01, hi=1000.0, doc="hinge damping c [N·m·s/rad]")
    hinge: tuple[float, ...] = option(
        (0.6, -0.55), length=2, lo=-WORKSPACE_M, hi=WORKSPACE_M,
        doc="hinge axis (mid-thickness of the hinged edge), x y in {I} [m]")
    yaw: float = option(0.0, lo=-math.pi, hi=math.pi,
                        doc="yaw θ_0 of the closed door's frame {O} [rad]: its face normal is "
                            "(sin θ_0, −cos θ_0, 0) and the free edge lies at −w (cos θ_0, "
                            "sin θ_0, 0) from the hinge (Fig 5.5)")

    @property
    def height(self) -> float:
        return self.size[0]

    @property
    def width(self) -> float:
        return self.size[1]

    @property
    def depth(self) -> float:
        return self.size[2]


@dataclass(frozen=True)
class OpenDoorConfig(ArmTaskConfig):
    type: str = option("open_door", choices=("open_door",))
    door: DoorConfig = option(default_factory=DoorConfig)
    stages: int = option(30, lo=3, hi=400, doc="number of stages N")
    theta_range: tuple[float, ...] = option(
        THETA_RANGE, length=2, lo=-math.pi, hi=math.pi,
        doc="bounds on the opening angle θ_k at every stage [rad]")
    theta_rate_max: float = option(THETA_RATE_MAX, lo=0.01, hi=100.0,
                                   doc="bound on |θ̇_k| [rad/s]")
    final_theta: tuple[float, ...] = option(
        FINAL_THETA, length=2, lo=-math.pi, hi=math.pi,
        doc="range of θ_N [rad]; the target is its middle, the window half its width")
    final_rate: tuple[float, ...] = option(FINAL_RATE, length=2, lo=0.0, hi=100.0,
                                           doc="range of θ̇_N [rad/s] (opening, never closing)")
    terminal_weight: float = option(
        100.0, lo=0.0, hi=1e6,
        doc="weight [1/rad²] of the squared distances of θ_N and of the angle the door coasts "
            "to, θ_N + I θ̇_N / c, to the middle of final_theta")
    force_weight: float = option(
        1e-4, lo=0.0, hi=1.0,
        doc="weight [1/N²] of λ² in the stage cost (beyond the thesis's (5.14)): one push "
            "rather than several")

    def validate(self):
        lo, hi = self.theta_range
        if lo >= hi:
            return "theta_range", f"needs lower < upper, got {list(self.theta_range)}"
        if lo > 0.0 or hi < 0.0:
            return "theta_range", "must contain 0, the closed door the plan starts from"
        f_lo, f_hi = self.final_theta
        if f_lo >= f_hi:
            return "final_theta", f"needs lower < upper, got {list(self.final_theta)}"
        if f_lo < lo or f_hi > hi:
            return "final_theta", (f"must lie within theta_range {list(self.theta_range)}, "
                                   f"got {list(self.final_theta)}")
        r_lo, r_hi = self.final_rate
        if r_lo > r_hi:
            return "final_rate", f"needs lower ≤ upper, got {list(self.final_rate)}"
        if r_hi > self.theta_rate_max:
            return "final_rate", f"must lie within ±theta_rate_max ({self.theta_rate_max})"
        if (err := super().validate()) is not None:
            return err
        return None

    def target(self) -> float:
        """Requested final opening angle: the middle of final_theta [rad]."""
        return 0.5 * (self.final_theta[0] + self.final_theta[1])

    def window(self) -> float:
        """Half-width of final_theta [rad]."""
        return 0.5 * (self.final_theta[1] - self.final_theta[0])
