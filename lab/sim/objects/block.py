"""The block of chapter 6 in the pybullet world: a box of the task's size and mass on the
table, its footprint centre at the task's start (plus an optional placement offset), yawed like
{O} (x_O along the push, Fig 5.5), restitution 0, no rolling or spinning friction (the four
corner contacts already resist yaw).  Either ``free`` (6 DOF, it can tip) or ``planar``, the
planner's 3-DOF block (6.1) (see :meth:`BlockSpec.build`); the world's ``block_model`` picks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from lab.protocol.config import Perturbation, SimConfig
from lab.sim.objects.base import ObjectSpec, Shape
from planners.constants import GRAVITY
from planners.objects.block import body_yaw, push_normal, yaw_of_body

BLOCK_MODELS = ("free", "planar")
PLANAR_LIFT = 1e-3            # the planar block floats this far above the table [m]


def mean_footprint_radius(length: float, width: float, n: int = 200) -> float:
    """Mean distance of a uniformly loaded L×W footprint from its centre [m]: the lever of
    the torsional Coulomb friction μ m g r̄ that resists the block's yaw."""
    s = (np.arange(n) + 0.5) / n - 0.5
    X, Y = np.meshgrid(s * length, s * width)
    return float(np.mean(np.hypot(X, Y)))


@dataclass(frozen=True)
class BlockSpec(ObjectSpec):
    """The block as simulated: size (length along the push, width, height) [m], mass [kg],
    block–table friction μ, footprint centre (x, y) in {I} [m] and yaw θ [rad] of {O}."""

    size: tuple[float, float, float]
    mass: float
    mu: float
    centre: tuple[float, float]
    yaw: float
    #: centre of mass from the box's centre, body axes [m] (a reality's; lab.sim.reality)
    com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_field = "task.block.start"
    replay_name = "block"
    replay_signals = ("block_x", "block_y")

    @classmethod
    def from_task(cls, task, sim: SimConfig | None = None, pert: Perturbation | None = None, *,
                  mu: float | None = None, mass: float | None = None,
                  offset=(0.0, 0.0), yaw_offset: float = 0.0) -> "BlockSpec":
        """The task's block; a perturbation (or the explicit keywords) moves it or changes
        its μ and mass."""
        b = task.block
        if pert is not None:
            mu, mass, offset, yaw_offset = pert.mu_s, pert.mass, pert.offset, pert.yaw_offset
        return cls(size=tuple(float(s) for s in b.size),
                   mass=float(b.mass if mass is None else mass),
                   mu=float(b.mu_s if mu is None else mu),
                   centre=(float(b.start[0] + offset[0]), float(b.start[1] + offset[1])),
                   yaw=float(b.yaw + yaw_offset))

    @classmethod
    def nominal(cls, task) -> tuple[float, float]:
        return task.block.mu_s, task.block.mass

    @classmethod
    def draw(cls, task, sim: SimConfig, rng: np.random.Generator) -> Perturbation:
        return sim.randomization.sample(rng, sim.block_mu(task.block.mu_s), task.block.mass)

    @property
    def push_direction(self) -> tuple[float, float, float]:
        return tuple(float(x) for x in push_normal(self.yaw))

    def start_pose(self) -> np.ndarray:
        return np.asarray(self.centre, float)

    def shape(self) -> Shape:
        """The box standing on the table: {O} at the footprint centre, x_O along the push."""
        return Shape("box", tuple(self.size), (0.0, 0.0, self.size[2] / 2), (0.8, 0.6, 0.3, 0.9))

    def replay_frame(self, values):
        """(x, y) of the footprint centre, with the measured yaw θ as a third value if known
        (the plan holds the yaw: (6.1) with q̇_o3 = 0)."""
        yaw = float(values[2]) if len(values) > 2 else self.yaw
        return (float(values[0]), float(values[1]), 0.0), body_yaw(yaw)

    # -- the bodies --------------------------------------------------------------------------
    def build(self, world) -> tuple[int, int]:
        """The block, body frame = {O}: x_O along the push normal (sin θ, −cos θ), z up.

        ``free`` (default): a rigid box resting on the table, 6 DOF, table friction from
        pybullet's contact (it can tip, as a real block does).  ``planar``: the planner's 3-DOF
        block of (6.1)–(6.3): the box on a prismatic x_O – prismatic y_O – revolute z chain, not
        touching the table, its Coulomb friction F_s = μ m g (and the torsional friction of a
        uniformly loaded footprint) applied by velocity-zero joint motors whose force limit is the
        friction bound — pybullet solves those implicitly, so sticking and sliding are exact.
        (A box kept upright *while* resting on the table by contact behaves badly in pybullet:
        the four corner forces become indeterminate and the block spins, so it is not offered.)
        """
        from lab.sim.world import WorldError
        if world.block_model not in BLOCK_MODELS:
            raise WorldError(f"block_model {world.block_model!r}: allowed "
                             f"{', '.join(BLOCK_MODELS)}")
        c = world.call
        half = [s / 2 for s in self.size]
        box = c(pb.createCollisionShape, pb.GEOM_BOX, halfExtents=half)
        vis = c(pb.createVisualShape, pb.GEOM_BOX, halfExtents=half, rgbaColor=(0.8, 0.6, 0.3, 1))
        orn = pb.getQuaternionFromEuler((0, 0, body_yaw(self.yaw)))
        if world.block_model == "free":
            extra = ({"baseInertialFramePosition": self.com_offset} if any(self.com_offset)
                     else {})
            body = c(pb.createMultiBody, baseMass=self.mass, baseCollisionShapeIndex=box,
                     baseVisualShapeIndex=vis, baseOrientation=orn,
                     basePosition=(self.centre[0], self.centre[1], half[2]), **extra)
            link, links = -1, [-1]
        else:
            eps = 1e-4 * self.mass                 # carriage links: negligible but non-zero mass
            body = c(
                pb.createMultiBody, baseMass=0.0, baseOrientation=orn,
                basePosition=(self.centre[0], self.centre[1], half[2] + PLANAR_LIFT),
                linkMasses=[eps, eps, self.mass], linkCollisionShapeIndices=[-1, -1, box],
                linkVisualShapeIndices=[-1, -1, vis], linkPositions=[(0, 0, 0)] * 3,
                linkOrientations=[(0, 0, 0, 1)] * 3, linkInertialFramePositions=[(0, 0, 0)] * 3,
                linkInertialFrameOrientations=[(0, 0, 0, 1)] * 3, linkParentIndices=[0, 1, 2],
                linkJointTypes=[pb.JOINT_PRISMATIC, pb.JOINT_PRISMATIC, pb.JOINT_REVOLUTE],
                linkJointAxis=[(1, 0, 0), (0, 1, 0), (0, 0, 1)])
            link, links = 2, [-1, 0, 1, 2]
            c(pb.setCollisionFilterPair, body, world.table, link, -1, 0)
            self.set_planar_friction(world, body)
        for lk in links:
            c(pb.changeDynamics, body, lk, lateralFriction=self.mu, restitution=0.0,
              rollingFriction=0.0, spinningFriction=0.0, linearDamping=0.0, angularDamping=0.0,
              jointDamping=0.0)
        return body, link

    def set_planar_friction(self, world, body: int, mu: float | None = None,
                            mass: float | None = None) -> None:
        """Coulomb friction of the planar block, (6.1)–(6.3): F_s = μ m g on each carriage axis,
        F_s r̄ on yaw, as velocity-zero motors bounded by those forces (``mu``, ``mass``: a
        reality's values instead of the spec's)."""
        mu = self.mu if mu is None else mu
        mass = self.mass if mass is None else mass
        f_s = mu * mass * GRAVITY
        world.call(pb.setJointMotorControlArray, body, [0, 1, 2], pb.VELOCITY_CONTROL,
                   targetVelocities=[0.0] * 3,
                   forces=[f_s, f_s, f_s * mean_footprint_radius(self.size[0], self.size[1])])

    # -- measurements --------------------------------------------------------------------------
    def com_shift(self, orn) -> np.ndarray:
        """{I} vector from the body frame to the centre of mass at orientation ``orn``
        (pybullet places and reports a base by its centre of mass)."""
        if not any(self.com_offset):
            return np.zeros(3)
        return np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3) @ self.com_offset

    def frame(self, world):
        """Position and orientation of the block's body frame {O}."""
        if world.link < 0:
            pos, orn = world.call(pb.getBasePositionAndOrientation, world.body)
            if any(self.com_offset):
                pos = tuple(np.asarray(pos) - self.com_shift(orn))
            return pos, orn
        st = world.call(pb.getLinkState, world.body, world.link, computeForwardKinematics=1)
        return st[4], st[5]

    def pose(self, world) -> np.ndarray:
        """(x, y, θ): footprint centre in {I} [m] and yaw of {O} [rad], θ wrapped to (−π, π]."""
        pos, orn = self.frame(world)
        return np.array([pos[0], pos[1], yaw_of_body(pb.getEulerFromQuaternion(orn)[2])])

    def tilt(self, world) -> float:
        """Angle between the block's vertical axis and z of {I} [rad] (0 while it slides flat)."""
        R = np.array(pb.getMatrixFromQuaternion(self.frame(world)[1])).reshape(3, 3)
        return float(math.acos(max(-1.0, min(1.0, R[2, 2]))))

    @staticmethod
    def velocity(world) -> tuple[np.ndarray, np.ndarray]:
        """Linear [m/s] and angular [rad/s] velocity of the block, {I} axes."""
        if world.link < 0:
            lin, ang = world.call(pb.getBaseVelocity, world.body)
        else:
            st = world.call(pb.getLinkState, world.body, world.link, computeLinkVelocity=1)
            lin, ang = st[6], st[7]
        return np.array(lin), np.array(ang)

    def speed(self, world) -> float:
        lin, ang = self.velocity(world)
        return float(np.linalg.norm(lin) + np.linalg.norm(ang) * 0.5 * np.linalg.norm(self.size))

    def check_plan(self, plan, robot_model) -> str | None:
        """Other links nearer to the block than their margin along the plan."""
        from planners.clearance import Clearance
        centres = np.c_[plan.signals["block_x"], plan.signals["block_y"]]
        close = Clearance(robot_model).check(plan.q, centres, plan.q_obj[:, 2], self.size)
        if close:
            return ("links other than the tool come nearer to the block than their margin: "
                    + ", ".join(f"{k} {v * 1000:.0f} mm" for k, v in sorted(close.items())))
        return None
