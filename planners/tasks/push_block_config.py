"""Protocol section ``task`` for ``type: push_block`` (chapter 6): configuration only.

Kept apart from planners.tasks.push_block (CasADi) so that validating a protocol imports only
the schema; planners.tasks.push_block re-exports both classes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.constants import WORKSPACE_M
from planners.schema import option
from planners.tasks.arm_task_config import ArmTaskConfig


@dataclass(frozen=True)
class BlockConfig:
    size: tuple[float, ...] = option((0.23, 0.23, 0.29), length=3, lo=0.01, hi=3.0,
                                     doc="length along the push, width along the face, height [m]")
    mass: float = option(1.4, lo=0.01, hi=100.0, doc="block mass [kg]")
    mu_s: float = option(0.13, lo=0.0, hi=2.0, doc="static friction coefficient block–table")
    start: tuple[float, ...] = option((0.0, -0.665), length=2, lo=-WORKSPACE_M, hi=WORKSPACE_M,
                                      doc="block centre at the start, x y in {I} [m]")
    yaw: float = option(0.0, lo=-math.pi, hi=math.pi,
                        doc="block yaw [rad]; 0 pushes along -y of {I} (Fig 5.5)")


@dataclass(frozen=True)
class PushBlockConfig(ArmTaskConfig):
    type: str = option("push_block", choices=("push_block",))
    block: BlockConfig = option(default_factory=BlockConfig)
    displacement: float = option(0.6, lo=0.0, hi=50.0,
                                 doc="requested travel of the block centre along the push [m]")
    window: float = option(0.10, lo=0.001, hi=5.0,
                           doc="half-width of the target window around the requested position [m]")
    terminal_weight: float = option(
        1000.0, lo=0.0, hi=1e6,
        doc="weight [1/m²] of the squared distance of the final block centre to the target")

    def target(self) -> np.ndarray:
        """Requested final block centre."""
        from planners.objects.block import push_normal      # CasADi: only when asked
        return np.asarray(self.block.start) + self.displacement * push_normal(self.block.yaw)[:2]
