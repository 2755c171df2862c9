"""The pull test of §6.1 on the simulated block: a slowly rising horizontal force until it slides.

It stands in for the operator's luggage scale when the wizard runs with ``--rig sim``; the
reading is the force at which the block has moved 0.3 mm, with the scale's reading noise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from planners.constants import GRAVITY


@dataclass(frozen=True)
class PullTest:
    mu_s: float = 0.13                 # the simulated table's true coefficient
    mass: float = 1.4
    size: tuple[float, float, float] = (0.23, 0.23, 0.29)
    rate_N_per_s: float = 0.5          # "slowly and gradually" (step 3)
    step_s: float = 1e-3
    reading_noise_N: float = 0.02      # resolution of a luggage scale
    slip_m: float = 3e-4

    def run(self, rng: np.random.Generator) -> float:
        """One pull; returns the breakaway reading in N."""
        cid = pb.connect(pb.DIRECT)
        try:
            pb.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
            pb.setTimeStep(self.step_s, physicsClientId=cid)
            plane = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid),
                                       physicsClientId=cid)
            half = [s / 2 for s in self.size]
            box = pb.createMultiBody(self.mass, pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=half, physicsClientId=cid),
                basePosition=[0, 0, half[2]], physicsClientId=cid)
            # pybullet multiplies the two lateral frictions: the table is 1, the block is μ
            pb.changeDynamics(plane, -1, lateralFriction=1.0, restitution=0.0, physicsClientId=cid)
            pb.changeDynamics(box, -1, lateralFriction=self.mu_s, restitution=0.0,
                              physicsClientId=cid)
            for _ in range(200):                                   # settle on the table
                pb.stepSimulation(physicsClientId=cid)
            x0 = np.array(pb.getBasePositionAndOrientation(box, physicsClientId=cid)[0])
            limit = 3.0 * max(self.mu_s, 0.05) * self.mass * GRAVITY
            force, t = 0.0, 0.0
            while force < limit:
                t += self.step_s
                force = self.rate_N_per_s * t
                # pulled low (1 cm above the table) so that the block slides rather than tips
                pb.applyExternalForce(box, -1, [0, -force, 0], [0, -half[1], -half[2] + 0.01],
                                      pb.LINK_FRAME, physicsClientId=cid)
                pb.stepSimulation(physicsClientId=cid)
                x = np.array(pb.getBasePositionAndOrientation(box, physicsClientId=cid)[0])
                if np.linalg.norm((x - x0)[:2]) > self.slip_m:
                    return float(force + rng.normal(0.0, self.reading_noise_N))
            raise RuntimeError(f"the simulated block did not slide below {limit:.1f} N")
        finally:
            pb.disconnect(cid)
