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
from planners.tasks.arm_task_config import ArmTaskConfig, DriveConfig


@dataclass(frozen=True)
class BlockConfig:
    size: tuple[float, ...] = option((0.23, 0.23, 0.29), length=3, lo=0.01, hi=3.0,
                                     doc="length along the push, width along the face, height [m]")
    mass: float = option(1.4, lo=0.01, hi=100.0, doc="block mass [kg]")
    mu_s: float = option(0.13, lo=0.0, hi=2.0, doc="static friction coefficient block–table")
    mu_k: float | None = option(None, lo=0.0, hi=2.0,
                                doc="kinetic (sliding) friction coefficient, at most mu_s; "
                                    "null: equal to mu_s (one coefficient, as in the thesis)")
    start: tuple[float, ...] = option((0.0, -0.665), length=2, lo=-WORKSPACE_M, hi=WORKSPACE_M,
                                      doc="block centre at the start, x y in {I} [m]")
    yaw: float = option(0.0, lo=-math.pi, hi=math.pi,
                        doc="block yaw [rad]; 0 pushes along -y of {I} (Fig 5.5)")

    @property
    def kinetic(self) -> float:
        """μ_k: the sliding coefficient (μ_s unless set)."""
        return self.mu_s if self.mu_k is None else self.mu_k

    def validate(self):
        if self.mu_k is not None and self.mu_k > self.mu_s:
            return "mu_k", (f"{self.mu_k!r} exceeds mu_s = {self.mu_s!r}: sliding friction is at "
                            "most the breakaway friction")
        return None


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
    drive: DriveConfig = option(default_factory=DriveConfig,
                                doc="the drives' torque scale and joint friction (the calibration's)")

    def validate(self):
        if (err := super().validate()) is not None:
            return err
        if (err := self.drive.lengths_error(len(self.torque_weights))) is not None:
            return f"drive.{err[0]}", err[1] + " (as many as torque_weights)"
        return None

    def target(self) -> np.ndarray:
        """Requested final block centre."""
        from planners.objects.block import push_normal      # CasADi: only when asked
        return np.asarray(self.block.start) + self.displacement * push_normal(self.block.yaw)[:2]
