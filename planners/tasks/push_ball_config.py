"""Protocol section ``task`` for ``type: push_ball`` (thesis §5.3.2): configuration only.

Kept apart from planners.tasks.push_ball (CasADi) so that validating a protocol imports only
the schema.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.schema import option


@dataclass(frozen=True)
class BallConfig:
    radius: float = option(0.11, lo=0.01, hi=1.0, doc="ball radius R_ball [m] (§5.3.2)")
    mass: float = option(0.43, lo=0.01, hi=100.0, doc="ball mass m [kg] (§5.3.2)")
    start: tuple[float, ...] = option((0.0, -0.665), length=2,
                                      doc="ball centre at the start, x y in {I} [m]")
    table_friction: float | None = option(
        None, lo=0.01, hi=5.0,
        doc="lowest ball–table Coulomb μ the push must roll the ball on: λ ≤ 7/2 μ m g "
            "(planners.objects.ball.no_slip_force); none: no such bound (§5.3.2 has none)")


@dataclass(frozen=True)
class PushBallConfig:
    type: str = option("push_ball", choices=("push_ball",))
    ball: BallConfig = option(default_factory=BallConfig)
    displacement: float = option(0.40, lo=0.0, hi=50.0,
                                 doc="requested travel of the ball centre along θ [m] (§5.3.2)")
    direction: float = option(0.0, lo=-math.pi, hi=math.pi,
                              doc="θ_desired [rad]: travel along (sin θ, −cos θ) of {I} (5.35); "
                                  "0 pushes along −y")
    window: float = option(0.02, lo=0.001, hi=5.0,
                           doc="half-width of the target window around the requested position [m]")
    horizon: float = option(1.5, lo=0.1, hi=20.0, doc="time horizon T [s]")
    stages: int = option(40, lo=3, hi=400, doc="number of stages N")
    substeps: int = option(2, lo=1, hi=20, doc="semi-implicit Euler steps per interval")
    restitution: bool = option(True, doc="Newton's restitution law (4.19) on/off")
    epsilon_n: float = option(0.0, lo=0.0, hi=1.0, doc="restitution coefficient ε_N")
    max_final_speed: float = option(1.0, lo=0.0, hi=100.0,
                                    doc="bound on the ball's speed at T [m/s] (§5.3.2)")
    min_tool_height: float = option(0.05, lo=0.0, hi=2.0, doc="lower bound on z_E [m]")
    terminal_weight: float = option(
        1000.0, lo=0.0, hi=1e6,
        doc="weight [1/m²] of the squared distance of the final ball centre to the target")
    torque_weights: tuple[float, ...] = option((1, 1, 1, 1, 1), lo=0.0, doc="diag R of (5.14)")
    velocity_weights: tuple[float, ...] = option((0, 0, 0, 1, 1), lo=0.0, doc="diag Q of (5.14)")
    max_contact_force: float = option(500.0, lo=1.0, hi=1e5, doc="upper bound on λ [N]")
    substep_gap: bool = option(True, doc="φ ≥ 0 also at the integrator's intermediate sub-step "
                                         "point q_{k+1} − h_s q̇_{k+1}, not only at the stages")

    def validate(self):
        if len(self.torque_weights) != len(self.velocity_weights):
            return "velocity_weights", "needs as many entries as torque_weights"
        if self.min_tool_height > self.ball.radius:
            return "min_tool_height", (f"must not exceed ball.radius ({self.ball.radius} m): the "
                                       "tool strikes the ball at its centre height (5.36)")
        return None

    def target(self) -> np.ndarray:
        """Requested final ball centre: the start moved ``displacement`` along θ_desired."""
        n = np.array([math.sin(self.direction), -math.cos(self.direction)])
        return np.asarray(self.ball.start, float) + self.displacement * n
