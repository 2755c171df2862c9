"""The ball of thesis §5.3.2 in pybullet: a solid sphere rolling on the table (SPEC10 B).

pybullet gives a sphere collision shape the inertia of a solid sphere, 2/5 m R² (5.29), and its
lateral (Coulomb) friction with the table keeps the contact point at rest (5.26) as long as the
push needs less than μ m g of it: a push F through the centre takes 2F/7 (the rest, 5F/7,
accelerates the ball, (5.34)).  A strike harder than that skids the ball first.  For a given
impulse a skidding ball still ends rolling at 5/7 of its skidding speed whatever μ is, but a
*tracked tool* does not give a given impulse: a skidding ball takes the push as a mass m, not
7m/5, and receives less of it (measured: μ 0.48 against 0.6 left the ball 2 cm short of the
target; bench/RESULTS.md, issue 11).  ``ball.table_friction`` bounds the planned push by
λ ≤ 7/2 μ m g (planners.objects.ball.no_slip_force); protocols/ball.yaml sets it to 0.48 (with
the guess of a stage-12 strike, solver.seed_offset; its comment has the trials), ball_30 leaves
it off.  No
rolling or spinning friction and no damping: the plan has no decelerating force (§5.3.2), so
the ball is still rolling at the plan's horizon (``settles = False``): its outcome is its
pose at t = T, not at rest.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from lab.protocol.config import Perturbation, SimConfig
from lab.sim.objects.base import ObjectSpec, Shape

#: ball–table lateral friction coefficient (pybullet multiplies it with the table's 1.0): a
#: rubber ball on a table; rolls without slip for pushes up to 3.5 μ m g ≈ 8.9 N for the thesis's
#: ball (0.43 kg).  The protocol's ``sim.mu_s`` replaces it (the block's μ_s is not the ball's).
BALL_TABLE_FRICTION = 0.6


@dataclass(frozen=True)
class BallSpec(ObjectSpec):
    """The ball as simulated: radius R [m], mass m [kg], ball–table friction μ, centre (x, y)
    in {I} at the start [m] and travel direction θ_desired [rad] (push along (sin θ, −cos θ))."""

    radius: float
    mass: float
    mu: float
    centre: tuple[float, float]
    direction: float
    planned_centre: tuple[float, float] = (0.0, 0.0)   # where the plan starts it (no offset)

    #: the ball keeps rolling after T (no decelerating force, §5.3.2): compare at the horizon
    settles = False
    start_field = "task.ball.start"
    replay_name = "ball"
    replay_signals = ("ball_x", "ball_y")

    @classmethod
    def nominal(cls, task) -> tuple[float, float]:
        """(μ, mass) the randomisation spreads around: the ball–table μ and the task's mass."""
        return BALL_TABLE_FRICTION, task.ball.mass

    @classmethod
    def draw(cls, task, sim: SimConfig, rng: np.random.Generator) -> Perturbation:
        """Around the ball–table μ (``sim.mu_s`` if set) and the ball's mass."""
        mu, mass = cls.nominal(task)
        return sim.randomization.sample(rng, sim.block_mu(mu), mass)

    @classmethod
    def from_task(cls, task_cfg, sim: SimConfig | None = None,
                  pert: Perturbation | None = None) -> "BallSpec":
        """From the protocol's ``task`` (planners.tasks.push_ball_config.PushBallConfig), the
        ``sim`` section (its ``mu_s``, if set, is the ball–table μ) and a perturbation drawn
        by :meth:`draw` (μ, mass and placement offset apply; yaw has no meaning for a sphere)."""
        b = task_cfg.ball
        if pert is not None:
            mu, mass, (dx, dy) = pert.mu_s, pert.mass, pert.offset
        else:
            mu = BALL_TABLE_FRICTION if sim is None else sim.block_mu(BALL_TABLE_FRICTION)
            mass, dx, dy = b.mass, 0.0, 0.0
        return cls(radius=float(b.radius), mass=float(mass), mu=float(mu),
                   centre=(float(b.start[0] + dx), float(b.start[1] + dy)),
                   direction=float(task_cfg.direction),
                   planned_centre=(float(b.start[0]), float(b.start[1])))

    @property
    def push_direction(self) -> tuple[float, float, float]:
        """Unit vector in {I} along which the tool pushes at contact: the travel direction."""
        return (math.sin(self.direction), -math.cos(self.direction), 0.0)

    def shape(self) -> Shape:
        return Shape("sphere", (2 * self.radius,) * 3, (0.0, 0.0, 0.0), (0.9, 0.3, 0.2, 0.9))

    def replay_frame(self, values):
        """The centre (x, y) on the table, at z = R (its spin is not drawn)."""
        return (float(values[0]), float(values[1]), self.radius), 0.0

    def build(self, world) -> tuple[int, int]:
        """The sphere resting on the table (centre at z = R); returns (body, −1)."""
        c = world.call
        shape = c(pb.createCollisionShape, pb.GEOM_SPHERE, radius=self.radius)
        vis = c(pb.createVisualShape, pb.GEOM_SPHERE, radius=self.radius,
                rgbaColor=(0.9, 0.3, 0.2, 1))
        body = c(pb.createMultiBody, baseMass=self.mass, baseCollisionShapeIndex=shape,
                 baseVisualShapeIndex=vis,
                 basePosition=(self.centre[0], self.centre[1], self.radius))
        c(pb.changeDynamics, body, -1, lateralFriction=self.mu, rollingFriction=0.0,
          spinningFriction=0.0, restitution=0.0, linearDamping=0.0, angularDamping=0.0)
        return body, -1

    @staticmethod
    def _state(world):
        """Centre position, linear and angular velocity of the ball ({I}) in ``world``, whose
        ``body`` is the one :meth:`build` returned (lab.sim.world.World sets it)."""
        pos, _ = world.call(pb.getBasePositionAndOrientation, world.body)
        lin, ang = world.call(pb.getBaseVelocity, world.body)
        return np.asarray(pos, float), np.asarray(lin, float), np.asarray(ang, float)

    def pose(self, world) -> np.ndarray:
        """Measured ball centre (x, y) [m]: the plan's final signals (ball_x, ball_y)."""
        return self._state(world)[0][:2].copy()

    def speed(self, world) -> float:
        """Upper bound of any point's speed [m/s]: |v| + |Ω| R."""
        _, lin, ang = self._state(world)
        return float(np.linalg.norm(lin) + np.linalg.norm(ang) * self.radius)

    def slip_speed(self, world) -> float:
        """Speed of the ball's point touching the table, v_b + Ω × r_bp (0 when rolling (5.26))."""
        _, lin, ang = self._state(world)
        return float(np.linalg.norm(lin + np.cross(ang, [0.0, 0.0, -self.radius])))

    def start_pose(self) -> np.ndarray:
        """Where the plan must start: the configured ball centre (x, y) (no placement offset)."""
        return np.asarray(self.planned_centre, float)

    def check_plan(self, plan, robot_model) -> str | None:
        """Links other than the tool nearer to the ball's bounding cube than their margin."""
        from planners.clearance import Clearance
        centres = np.c_[plan.signals["ball_x"], plan.signals["ball_y"]]
        d = 2.0 * self.radius
        close = Clearance(robot_model).check(plan.q, centres,
                                             np.full(len(centres), self.direction), (d, d, d))
        if close:
            return ("links other than the tool come nearer to the ball than their margin: "
                    + ", ".join(f"{k} {v * 1000:.0f} mm" for k, v in sorted(close.items())))
        return None
