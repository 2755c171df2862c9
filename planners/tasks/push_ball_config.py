"""Protocol section ``task`` for ``type: push_ball`` (thesis §5.3.2): configuration only.

Kept apart from planners.tasks.push_ball (CasADi) so that validating a protocol imports only
the schema.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.constants import WORKSPACE_M
from planners.schema import option
from planners.tasks.arm_task_config import ArmTaskConfig


@dataclass(frozen=True)
class BallConfig:
    radius: float = option(0.11, lo=0.01, hi=1.0, doc="ball radius R_ball [m] (§5.3.2)")
    mass: float = option(0.43, lo=0.01, hi=100.0, doc="ball mass m [kg] (§5.3.2)")
    start: tuple[float, ...] = option((0.0, -0.665), length=2, lo=-WORKSPACE_M, hi=WORKSPACE_M,
                                      doc="ball centre at the start, x y in {I} [m]")
    table_friction: float | None = option(
        None, lo=0.01, hi=5.0,
        doc="lowest ball–table Coulomb μ the push must roll the ball on: λ ≤ 7/2 μ m g "
            "(planners.objects.ball.no_slip_force); none: no such bound (§5.3.2 has none)")


@dataclass(frozen=True)
class PushBallConfig(ArmTaskConfig):
    type: str = option("push_ball", choices=("push_ball",))
    ball: BallConfig = option(default_factory=BallConfig)
    displacement: float = option(0.40, lo=0.0, hi=50.0,
                                 doc="requested travel of the ball centre along θ [m] (§5.3.2)")
    direction: float = option(0.0, lo=-math.pi, hi=math.pi,
                              doc="θ_desired [rad]: travel along (sin θ, −cos θ) of {I} (5.35); "
                                  "0 pushes along −y")
    window: float = option(0.02, lo=0.001, hi=5.0,
                           doc="half-width of the target window around the requested position [m]")
    max_final_speed: float = option(1.0, lo=0.0, hi=100.0,
                                    doc="bound on the ball's speed at T [m/s] (§5.3.2)")
    terminal_weight: float = option(
        1000.0, lo=0.0, hi=1e6,
        doc="weight [1/m²] of the squared distance of the final ball centre to the target")

    def validate(self):
        if (err := super().validate()) is not None:
            return err
        if self.min_tool_height > self.ball.radius:
            return "min_tool_height", (f"must not exceed ball.radius ({self.ball.radius} m): the "
                                       "tool strikes the ball at its centre height (5.36)")
        return None

    def target(self) -> np.ndarray:
        """Requested final ball centre: the start moved ``displacement`` along θ_desired."""
        n = np.array([math.sin(self.direction), -math.cos(self.direction)])
        return np.asarray(self.ball.start, float) + self.displacement * n
