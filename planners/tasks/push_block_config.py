"""Protocol section ``task`` for ``type: push_block`` (chapter 6): configuration only.

Kept apart from planners.tasks.push_block (CasADi) so that validating a protocol imports only
the schema; planners.tasks.push_block re-exports both classes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.schema import option


@dataclass(frozen=True)
class BlockConfig:
    size: tuple[float, ...] = option((0.23, 0.23, 0.29), length=3, lo=0.01, hi=3.0,
                                     doc="length along the push, width along the face, height [m]")
    mass: float = option(1.4, lo=0.01, hi=100.0, doc="block mass [kg]")
    mu_s: float = option(0.13, lo=0.0, hi=2.0, doc="static friction coefficient block–table")
    start: tuple[float, ...] = option((0.0, -0.665), length=2,
                                      doc="block centre at the start, x y in {I} [m]")
    yaw: float = option(0.0, lo=-math.pi, hi=math.pi,
                        doc="block yaw [rad]; 0 pushes along -y of {I} (Fig 5.5)")


@dataclass(frozen=True)
class PushBlockConfig:
    type: str = option("push_block", choices=("push_block",))
    block: BlockConfig = option(default_factory=BlockConfig)
    displacement: float = option(0.6, lo=0.0, hi=50.0,
                                 doc="requested travel of the block centre along the push [m]")
    window: float = option(0.10, lo=0.001, hi=5.0,
                           doc="half-width of the target window around the requested position [m]")
    horizon: float = option(1.5, lo=0.1, hi=20.0, doc="time horizon T [s]")
    stages: int = option(40, lo=3, hi=400, doc="number of stages N")
    substeps: int = option(2, lo=1, hi=20, doc="semi-implicit Euler steps per interval")
    restitution: bool = option(True, doc="Newton's restitution law (4.19) on/off")
    epsilon_n: float = option(0.0, lo=0.0, hi=1.0, doc="restitution coefficient ε_N")
    min_tool_height: float = option(0.05, lo=0.0, hi=2.0, doc="lower bound on z_E [m]")
    terminal_weight: float = option(
        1000.0, lo=0.0, hi=1e6,
        doc="weight [1/m²] of the squared distance of the final block centre to the target")
    torque_weights: tuple[float, ...] = option((1, 1, 1, 1, 1), lo=0.0, doc="diag R of (5.14)")
    velocity_weights: tuple[float, ...] = option((0, 0, 0, 1, 1), lo=0.0, doc="diag Q of (5.14)")
    max_contact_force: float = option(500.0, lo=1.0, hi=1e5, doc="upper bound on λ [N]")
    substep_gap: bool = option(True, doc="φ ≥ 0 also at the integrator's intermediate sub-step "
                                         "point q_{k+1} − h_s q̇_{k+1}, not only at the stages")

    def validate(self):
        if len(self.torque_weights) != len(self.velocity_weights):
            return "velocity_weights", "needs as many entries as torque_weights"
        return None

    def target(self) -> np.ndarray:
        """Requested final block centre."""
        from planners.objects.block import push_normal      # CasADi: only when asked
        return np.asarray(self.block.start) + self.displacement * push_normal(self.block.yaw)[:2]
