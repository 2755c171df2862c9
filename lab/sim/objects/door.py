"""The door of thesis §5.3.1 in pybullet: a box slab on a revolute hinge fixed in the world.

One multibody: a massless, shapeless base fixed at the hinge axis (x_h, y_h, 0), turned by the
closed door's yaw θ_0, and one link — the slab, l × w × d, mass m — on a revolute joint about
the vertical axis.  Its link frame is the planner's door frame {O} turned by −π/2 about z
(x_link = t, y_link = −n, planners.objects.door): the slab spans x ∈ [−w, 0] (free edge at
−w t), y ∈ [−d/2, d/2] (the pushed face at y = +d/2, towards the robot) and z ∈ [0, l]; its
centre of mass at (−w/2, 0, l/2), so pybullet's box inertia about the hinge axis is
m (w² + d²)/12 + m (w/2)², exactly (5.23).  Gravity acts along the hinge axis: no moment.

Hinge damping −c θ̇ (5.22) is pybullet's ``jointDamping``: inside every ``stepSimulation`` it adds
the torque −c θ̇_n (the velocity at the start of the step) to the joint, which is what an
explicit per-step torque would do, but it also acts within the world's control period (several
physics steps per ``World.step``) where a torque set once per period could not follow θ̇.
The free swing then decays as θ̇_n = θ̇_0 (1 − c Δt / I)^n, within (c/I)² Δt t / 2 (4.4·10⁻⁴ of
θ̇ per second at 1 kHz) of e^{−c t / I} (tests/test_door.py).  pybullet's default link damping
is removed, the velocity motor disabled, and the slab does not touch the table (the floor of
the door): only the tool pushes it.  Its friction coefficient is 1, so with pybullet's product
rule the tool–door friction is the tool's (SimConfig.tool_friction, 0 as in the plan).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from lab.protocol.config import Perturbation, SimConfig
from lab.sim.objects.base import ObjectSpec, Shape


@dataclass(frozen=True)
class DoorSpec(ObjectSpec):
    """The door as simulated: size (height l, width w, depth d) [m], mass [kg], hinge damping
    c [N·m·s/rad], hinge axis (x, y) in {I} [m] and the closed door's yaw θ_0 [rad]."""

    size: tuple[float, float, float]
    mass: float
    damping: float
    hinge: tuple[float, float]
    yaw: float
    #: body id per world it was built in (the spec is shared, the bodies are the world's)
    _bodies: dict = field(default_factory=dict, compare=False, repr=False)

    #: the hinge damping brings the door to rest after T: the outcome is measured at rest
    settles = True
    start_field = "task.door"
    replay_name = "door"
    replay_signals = ("theta",)

    @classmethod
    def nominal(cls, task) -> tuple[float, float]:
        """(μ_s, mass) the randomisation spreads around: no table friction (the door hangs on
        its hinge; the μ_s drawn is not used), the door's mass."""
        return 0.0, task.door.mass

    @classmethod
    def from_task(cls, task_cfg, sim: SimConfig | None = None,
                  pert: Perturbation | None = None) -> "DoorSpec":
        """From the protocol's ``task.door``; a perturbation (lab.protocol.config.Perturbation)
        moves the hinge by its ``offset``, turns the door by its ``yaw_offset`` and sets the
        ``mass``."""
        d = task_cfg.door
        off, dyaw, mass = (0.0, 0.0), 0.0, d.mass
        if pert is not None:
            off, dyaw, mass = pert.offset, pert.yaw_offset, pert.mass
        return cls(size=tuple(float(s) for s in d.size), mass=float(mass),
                   damping=float(d.damping),
                   hinge=(float(d.hinge[0] + off[0]), float(d.hinge[1] + off[1])),
                   yaw=float(d.yaw + dyaw))

    @property
    def inertia(self) -> float:
        """I_door about the hinge axis (5.23) [kg m²]."""
        _, w, d = self.size
        return self.mass * (d ** 2 + w ** 2) / 12.0 + self.mass * (w / 2.0) ** 2

    @property
    def error_scale(self) -> float:
        """An angle error counts as the arc of the free edge, w Δθ [m]."""
        return float(self.size[1])

    @property
    def push_direction(self) -> tuple[float, float, float]:
        """The closed door's face normal in {I}: the direction the tool pushes at contact."""
        return (math.sin(self.yaw), -math.cos(self.yaw), 0.0)

    def shape(self) -> Shape:
        """The slab in the hinge frame, as :meth:`build` makes it: width along −x, depth y."""
        l, w, d = self.size
        return Shape("box", (w, d, l), (-w / 2, 0.0, l / 2), (0.6, 0.45, 0.3, 0.9))

    def replay_frame(self, values):
        """The hinge frame turned by the opening angle θ [rad]."""
        return (self.hinge[0], self.hinge[1], 0.0), self.yaw + float(values[0])

    def build(self, world) -> tuple[int, int]:
        """Create the hinged slab in ``world``'s client; returns (body, link) the tool touches."""
        call = world.call
        l, w, d = self.size
        centre = [-w / 2, 0.0, l / 2]
        col = call(pb.createCollisionShape, pb.GEOM_BOX, halfExtents=[w / 2, d / 2, l / 2],
                   collisionFramePosition=centre)
        vis = call(pb.createVisualShape, pb.GEOM_BOX, halfExtents=[w / 2, d / 2, l / 2],
                   visualFramePosition=centre, rgbaColor=[0.6, 0.45, 0.3, 1.0])
        body = call(pb.createMultiBody, baseMass=0.0, baseCollisionShapeIndex=-1,
                    baseVisualShapeIndex=-1, basePosition=[self.hinge[0], self.hinge[1], 0.0],
                    baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, self.yaw]),
                    linkMasses=[self.mass], linkCollisionShapeIndices=[col],
                    linkVisualShapeIndices=[vis], linkPositions=[[0.0, 0.0, 0.0]],
                    linkOrientations=[[0.0, 0.0, 0.0, 1.0]],
                    linkInertialFramePositions=[centre],
                    linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]],
                    linkParentIndices=[0], linkJointTypes=[pb.JOINT_REVOLUTE],
                    linkJointAxis=[[0.0, 0.0, 1.0]])
        call(pb.changeDynamics, body, 0, linearDamping=0.0, angularDamping=0.0,
             jointDamping=self.damping, lateralFriction=1.0, rollingFriction=0.0,
             spinningFriction=0.0, restitution=0.0)
        call(pb.setJointMotorControl2, body, 0, pb.VELOCITY_CONTROL, force=0.0)
        call(pb.resetJointState, body, 0, 0.0, 0.0)
        table = getattr(world, "table", None)
        if table is not None:
            call(pb.setCollisionFilterPair, table, body, -1, 0, 0)
        self._bodies[id(world)] = body
        return body, 0

    def _joint(self, world):
        return world.call(pb.getJointState, self._bodies[id(world)], 0)

    def pose(self, world) -> np.ndarray:
        """The plan's final signal: the opening angle θ [rad] (0 = closed); once the door is
        at rest, the angle it came to rest at (the plan's ``theta_rest``)."""
        return np.array([float(self._joint(world)[0])])

    def rate(self, world) -> float:
        """θ̇ [rad/s]."""
        return float(self._joint(world)[1])

    def speed(self, world) -> float:
        """Fastest point of the slab [m/s]: the free edge's outer corner, |θ̇| √(w² + (d/2)²)."""
        _, w, d = self.size
        return abs(self.rate(world)) * math.hypot(w, d / 2)

    def start_pose(self) -> np.ndarray:
        """Where the plan must start: the door closed and at rest, θ = 0."""
        return np.array([0.0])
