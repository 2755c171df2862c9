"""The world-side parts of a reality (lab.sim.reality): floor, tool, object, table, applied to a
:class:`lab.sim.world.World` at build and every physics step.

* floor — μ(v) of the object on the table from its slip speed, set each physics step
  (pybullet's changeDynamics lateralFriction; the planar block's friction motors);
* tool — tool–object friction and restitution.  pybullet combines two bodies' coefficients by
  their product (the table's are 1 and 0), so the tool link gets μ_tool / μ_object (updated
  with μ(v)) and the restitution e while the object's restitution is 1 (object–table stays
  1 · 0 = 0);
* object — the mass and inertia (whenever the world sets the object's mass) and the centre of
  mass (at build, lab.sim.objects.block);
* table — gravity's component along the tilted plane, m g (sin β cos β, −sin α cos α, 0),
  applied to the object each physics step; the arm keeps level gravity (its base stands level).

Nothing here runs under the nominal reality: the world is then the planner's, bit for bit.
"""
from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from planners.constants import GRAVITY


def friction(mu_s: float, floor, speed: float) -> float:
    """μ of the floor at slip speed ``speed`` [m/s] for a world μ_s (lab.sim.reality.Floor)."""
    mu_s = floor.mu_s_scale * mu_s
    mu_k = floor.mu_k_ratio * mu_s
    if floor.stribeck_speed > 0:
        return mu_k + (mu_s - mu_k) * math.exp(-(speed / floor.stribeck_speed) ** 2)
    return mu_s if speed < floor.stick_speed else mu_k


class WorldReality:
    """One world's reality: the hooks :class:`lab.sim.world.World` calls."""

    def __init__(self, reality):
        self.reality = reality
        self.floor = reality.changes("floor")
        self.tool = reality.changes("tool")
        self.table = reality.changes("table")
        self.object = reality.changes("object")
        self._mu = None                 # the μ last set on the object

    def object_mass(self, mass: float) -> float:
        o = self.reality.object
        return o.mass_scale * mass + o.mass_offset

    def inertia(self, diagonal) -> list[float]:
        return [self.reality.object.inertia_scale * float(x) for x in diagonal]

    def built(self, world) -> None:
        """After the world's bodies exist (and after every change of the object's μ or mass)."""
        if self.tool and self.reality.tool.restitution is not None:
            # Bullet ignores restitution below a relative speed threshold (0.2 m/s)
            world.call(pb.setPhysicsEngineParameter, restitutionVelocityThreshold=0.0)
            world.call(pb.changeDynamics, world.body, world.link, restitution=1.0)
            world.call(pb.changeDynamics, world.robot, world.tool_link,
                       restitution=float(self.reality.tool.restitution))
        self._mu = None
        self.before_step(world)

    def _slip_speed(self, world) -> float:
        lin, _ = world.obj.velocity(world)
        return float(math.hypot(lin[0], lin[1]))

    def before_step(self, world) -> None:
        """Before each pybullet step: μ(v) of the floor, the tool's μ, the tilt's push."""
        if not (self.floor or self.tool or self.table):
            return
        base_mu = float(world.obj.mu)
        mu = (friction(base_mu, self.reality.floor, self._slip_speed(world)) if self.floor
              else base_mu)
        if mu != self._mu:
            self._set_mu(world, mu)
        if self.table:
            a, b = self.reality.table.tilt
            m = self.object_mass(float(world.obj.mass))
            force = (m * GRAVITY * math.sin(b) * math.cos(b),
                     -m * GRAVITY * math.sin(a) * math.cos(a), 0.0)
            pos = world.obj.frame(world)[0]
            world.call(pb.applyExternalForce, world.body, world.link, force, pos, pb.WORLD_FRAME)

    def _set_mu(self, world, mu: float) -> None:
        self._mu = mu
        if self.floor:
            if world.link < 0:
                world.call(pb.changeDynamics, world.body, -1, lateralFriction=mu)
            else:                        # the planar block: its friction motors
                world.obj.set_planar_friction(world, world.body, mu=mu,
                                              mass=self.object_mass(float(world.obj.mass)))
        mu_tool = self.reality.tool.friction
        if self.tool and mu_tool is not None:
            # tool–object μ = tool's × object's (pybullet's product rule)
            world.call(pb.changeDynamics, world.robot, world.tool_link,
                       lateralFriction=float(mu_tool / mu) if mu > 0 else 0.0)


def tilt_gravity_along(tilt) -> np.ndarray:
    """Gravity's acceleration along the tilted table's plane, horizontal {I} axes [m/s²]."""
    a, b = tilt
    return GRAVITY * np.array([math.sin(b) * math.cos(b), -math.sin(a) * math.cos(a)])
