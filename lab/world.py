"""The simulated lab: the arm, the table and the block in pybullet, built from the protocol.

One :class:`World` is one pybullet physics client (DIRECT unless ``gui``), holding

* the table: a plane at z = 0 (lateral friction 1.0, so that pybullet's product rule makes the
  block–table coefficient exactly the block's μ);
* the arm: the protocol's URDF with its base fixed at the origin of {I}, the locked joints turned
  into fixed joints at their values (J6 = 0, the 5-DOF model of §5.2), inertias read from the
  file, the tool's spherical head of radius ``tool_radius`` at {E} and whatever collision
  shapes the URDF gives the other links (contacts of those with the block are recorded by link);
  pybullet's default velocity motors are disabled and the actuated joints are torque-driven;
* the block: a box of the task's size and mass with its footprint centre at the task's start
  (plus an optional placement offset), yawed like {O} (x_O along the push, Fig 5.5), restitution
  0, no rolling or spinning friction (the four corner contacts already resist yaw); either free
  (6 DOF, it can tip) or ``planar``, the planner's 3-DOF block (6.1) (see ``_build_block``).

Contact between tool and block is frictionless by default, as in the planner (§6.1: tangential
contact forces are neglected), and pybullet's rigid LCP contact with restitution 0 is the hard,
inelastic contact the plan assumes.  The default link damping of pybullet is removed: the arm's
dynamics then match the planner's pinocchio model to round-off (tests/test_sim.py).

It implements :class:`drivers.plant.JointPlant` for the actuated joints, so the same world can
sit under the emulated CAN rig: ``step()`` advances one control period of ``control_dt`` made of
``physics_dt`` pybullet steps, the torques being held over the period (ZOH, as a drive does).
"""
from __future__ import annotations

import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb

from planners.constants import GRAVITY
from planners.objects.block import block_axes, body_yaw, yaw_of_body
from planners.config import RobotConfig
from planners.problem import build_robot

TABLE_FRICTION = 1.0          # pybullet multiplies the two bodies' coefficients
BLOCK_MODELS = ("free", "planar")
PLANAR_LIFT = 1e-3            # the planar block floats this far above the table [m]


class WorldError(ValueError):
    """The URDF or the options cannot be turned into a simulated world."""


@dataclass(frozen=True)
class BlockSpec:
    """The block as simulated: size (length along the push, width, height) [m], mass [kg],
    block–table friction μ, footprint centre (x, y) in {I} [m] and yaw θ [rad] of {O}."""

    size: tuple[float, float, float]
    mass: float
    mu: float
    centre: tuple[float, float]
    yaw: float

    @classmethod
    def from_task(cls, task, mu: float | None = None, mass: float | None = None,
                  offset=(0.0, 0.0), yaw_offset: float = 0.0) -> "BlockSpec":
        b = task.block
        return cls(size=tuple(float(s) for s in b.size),
                   mass=float(b.mass if mass is None else mass),
                   mu=float(b.mu_s if mu is None else mu),
                   centre=(float(b.start[0] + offset[0]), float(b.start[1] + offset[1])),
                   yaw=float(b.yaw + yaw_offset))


def mean_footprint_radius(length: float, width: float, n: int = 200) -> float:
    """Mean distance of a uniformly loaded L×W footprint from its centre [m]: the lever of
    the torsional Coulomb friction μ m g r̄ that resists the block's yaw."""
    s = (np.arange(n) + 0.5) / n - 0.5
    X, Y = np.meshgrid(s * length, s * width)
    return float(np.mean(np.hypot(X, Y)))


# ------------------------------------------------------------------------------ URDF editing
def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def _axis_rotation(axis, angle: float) -> np.ndarray:
    k = np.asarray(axis, float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _floats(text: str | None, default) -> list[float]:
    return [float(x) for x in text.split()] if text else list(default)


def prepare_urdf(cfg: RobotConfig, source: str = "<protocol>") -> tuple[str, dict]:
    """The protocol's URDF as pybullet should load it, and facts about the tool.

    * locked joints become fixed joints at their locked value (the rotation is folded into
      the joint origin), exactly what pinocchio's reduced model does for the planner;
    * leaf links without an ``<inertial>`` behind fixed joints (the tool frame) are removed
      — pybullet would give them 1 kg — and their offset from the parent is returned instead;
    * the tool head's collision sphere gets the protocol's ``tool_radius`` (a tool link
      without one gets a sphere of that radius at the tool frame).
    """
    path = cfg.urdf_path()
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise WorldError(f"{path}: cannot read the URDF: {exc}") from None
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {lk.get("name"): lk for lk in root.findall("link")}
    for name, value in cfg.locked_joints.items():
        j = joints.get(name)
        if j is None:
            raise WorldError(f"{source}: field 'robot.locked_joints': no joint {name!r} in {path}")
        if j.get("type") not in ("revolute", "continuous"):
            raise WorldError(f"{source}: field 'robot.locked_joints': joint {name!r} is "
                             f"{j.get('type')}, only revolute joints can be locked here")
        origin = j.find("origin")
        if origin is None:
            origin = ET.SubElement(j, "origin")
        axis = j.find("axis")
        R = _rpy_matrix(_floats(origin.get("rpy"), (0, 0, 0))) @ _axis_rotation(
            _floats(axis.get("xyz") if axis is not None else None, (1, 0, 0)), float(value))
        origin.set("rpy", " ".join(f"{a:.17g}" for a in _matrix_rpy(R)))
        j.set("type", "fixed")
        for tag in ("axis", "limit", "dynamics"):
            for el in j.findall(tag):
                j.remove(el)
    parents = {j.find("parent").get("link") for j in joints.values()}
    # the frame of the tool: a massless leaf link, or a link of its own
    tool = {"link": cfg.tool_frame, "offset": np.zeros(3)}
    for jname, j in list(joints.items()):
        child = j.find("child").get("link")
        if (j.get("type") == "fixed" and child not in parents
                and links[child].find("inertial") is None):
            origin = j.find("origin")
            xyz = np.array(_floats(origin.get("xyz") if origin is not None else None, (0, 0, 0)))
            if child == cfg.tool_frame:
                tool = {"link": j.find("parent").get("link"), "offset": xyz}
            root.remove(j)
            root.remove(links[child])
    if tool["link"] not in links:
        raise WorldError(f"{source}: field 'robot.tool_frame': no link {cfg.tool_frame!r} "
                         f"in {path}")
    spheres = links[tool["link"]].findall("collision/geometry/sphere")
    if not spheres:
        # the URDF gives no head: the protocol's tool_radius declares it, centred at {E}
        col = ET.SubElement(links[tool["link"]], "collision")
        ET.SubElement(col, "origin", xyz=" ".join(f"{v:.17g}" for v in tool["offset"]))
        spheres = [ET.SubElement(ET.SubElement(col, "geometry"), "sphere")]
    for s in spheres:
        s.set("radius", repr(float(cfg.tool_radius)))
    return ET.tostring(root, encoding="unicode"), tool


# ------------------------------------------------------------------------------------ world
class World:
    """Arm + table + block in one pybullet client; a :class:`drivers.plant.JointPlant`."""

    def __init__(self, robot: RobotConfig, block: BlockSpec, *, q0=None, v0=None,
                 physics_dt: float = 1e-3, control_dt: float | None = None,
                 tool_friction: float = 0.0, solver_iterations: int = 50,
                 block_model: str = "free", gui: bool = False, source: str = "<protocol>",
                 tau_max=None):
        # tau_max: the robot model's per-joint limits when the caller has the model already
        self._tau_max = tau_max
        control_dt = physics_dt if control_dt is None else control_dt
        ratio = control_dt / physics_dt
        if physics_dt <= 0 or ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise WorldError(f"the control period ({control_dt} s) must be a whole multiple of "
                             f"the physics step ({physics_dt} s)")
        self.physics_dt, self.substeps = float(physics_dt), int(round(ratio))
        self.dt = self.physics_dt * self.substeps             # one JointPlant period
        if block_model not in BLOCK_MODELS:
            raise WorldError(f"block_model {block_model!r}: allowed {', '.join(BLOCK_MODELS)}")
        self.robot_cfg, self.block_spec, self.block_model = robot, block, block_model
        self.joint_names = tuple(robot.actuated_joints)
        self.n_joints = len(self.joint_names)
        if gui and sys.platform.startswith("linux") and not (
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            # pybullet's GUI would exit() the whole process without an X server
            raise WorldError("the pybullet GUI needs a display (DISPLAY is not set)")
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise WorldError("pybullet could not open a physics client" + (" (GUI)" if gui else ""))
        try:
            self._build(source, tool_friction, solver_iterations)
            self.reset(q0, v0)
        except Exception:
            self.close()
            raise

    # -- construction ----------------------------------------------------------------------
    def _call(self, fn, *args, **kw):
        return fn(*args, physicsClientId=self.client, **kw)

    def _build(self, source: str, tool_friction: float, solver_iterations: int) -> None:
        c = self._call
        c(pb.resetSimulation)
        c(pb.setPhysicsEngineParameter, fixedTimeStep=self.physics_dt, numSubSteps=0,
          numSolverIterations=int(solver_iterations), deterministicOverlappingPairs=1)
        c(pb.setGravity, 0.0, 0.0, -GRAVITY)
        # table
        plane = c(pb.createCollisionShape, pb.GEOM_PLANE)
        self.table = c(pb.createMultiBody, baseMass=0.0, baseCollisionShapeIndex=plane)
        c(pb.changeDynamics, self.table, -1, lateralFriction=TABLE_FRICTION, restitution=0.0,
          rollingFriction=0.0, spinningFriction=0.0)
        # arm
        text, tool = prepare_urdf(self.robot_cfg, source)
        self.tau_max = (build_robot(self.robot_cfg, source).tau_max if self._tau_max is None
                        else np.asarray(self._tau_max, float))  # per joint; URDF's default
        with tempfile.TemporaryDirectory() as tmp:
            urdf = Path(tmp) / "robot.urdf"
            urdf.write_text(text)
            self.robot = c(pb.loadURDF, str(urdf), basePosition=(0, 0, 0), useFixedBase=True,
                           flags=pb.URDF_USE_INERTIA_FROM_FILE)
        names = {}
        for i in range(c(pb.getNumJoints, self.robot)):
            info = c(pb.getJointInfo, self.robot, i)
            names[info[1].decode()] = i
            names["link:" + info[12].decode()] = i
        missing = [n for n in self.joint_names if n not in names]
        if missing:
            raise WorldError(f"{source}: field 'robot.actuated_joints': {missing} not in the URDF")
        self.joint_ids = [names[n] for n in self.joint_names]
        self.tool_link = names.get("link:" + tool["link"], -1)
        self.link_names = {i: n[5:] for n, i in names.items() if n.startswith("link:")}
        self.link_names[-1] = c(pb.getBodyInfo, self.robot)[0].decode()
        self.tool_offset = np.asarray(tool["offset"], float)
        for link in range(-1, c(pb.getNumJoints, self.robot)):
            # the rigid-body model of the planner has no link damping (pybullet's default 0.04)
            c(pb.changeDynamics, self.robot, link, linearDamping=0.0, angularDamping=0.0,
              jointDamping=0.0, restitution=0.0, rollingFriction=0.0, spinningFriction=0.0,
              lateralFriction=float(tool_friction))
        # default joint motors off: the joints are driven by torque only
        c(pb.setJointMotorControlArray, self.robot, self.joint_ids, pb.VELOCITY_CONTROL,
          forces=[0.0] * self.n_joints)
        self._build_block()

    def _build_block(self) -> None:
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
        c, b = self._call, self.block_spec
        half = [s / 2 for s in b.size]
        box = c(pb.createCollisionShape, pb.GEOM_BOX, halfExtents=half)
        vis = c(pb.createVisualShape, pb.GEOM_BOX, halfExtents=half, rgbaColor=(0.8, 0.6, 0.3, 1))
        orn = pb.getQuaternionFromEuler((0, 0, body_yaw(b.yaw)))
        if self.block_model == "free":
            self.block = c(pb.createMultiBody, baseMass=b.mass, baseCollisionShapeIndex=box,
                           baseVisualShapeIndex=vis,
                           basePosition=(b.centre[0], b.centre[1], half[2]), baseOrientation=orn)
            self.block_link, links = -1, [-1]
        else:
            eps = 1e-4 * b.mass                 # carriage links: negligible but non-zero mass
            self.block = c(
                pb.createMultiBody, baseMass=0.0, baseOrientation=orn,
                basePosition=(b.centre[0], b.centre[1], half[2] + PLANAR_LIFT),
                linkMasses=[eps, eps, b.mass], linkCollisionShapeIndices=[-1, -1, box],
                linkVisualShapeIndices=[-1, -1, vis], linkPositions=[(0, 0, 0)] * 3,
                linkOrientations=[(0, 0, 0, 1)] * 3, linkInertialFramePositions=[(0, 0, 0)] * 3,
                linkInertialFrameOrientations=[(0, 0, 0, 1)] * 3, linkParentIndices=[0, 1, 2],
                linkJointTypes=[pb.JOINT_PRISMATIC, pb.JOINT_PRISMATIC, pb.JOINT_REVOLUTE],
                linkJointAxis=[(1, 0, 0), (0, 1, 0), (0, 0, 1)])
            self.block_link, links = 2, [-1, 0, 1, 2]
            c(pb.setCollisionFilterPair, self.block, self.table, self.block_link, -1, 0)
            self._set_planar_friction()
        for link in links:
            c(pb.changeDynamics, self.block, link, lateralFriction=b.mu, restitution=0.0,
              rollingFriction=0.0, spinningFriction=0.0, linearDamping=0.0, angularDamping=0.0,
              jointDamping=0.0)

    def _set_planar_friction(self) -> None:
        """Coulomb friction of the planar block, (6.1)–(6.3): F_s = μ m g on each carriage axis,
        F_s r̄ on yaw, as velocity-zero motors bounded by those forces."""
        b = self.block_spec
        f_s = b.mu * b.mass * GRAVITY
        self._call(pb.setJointMotorControlArray, self.block, [0, 1, 2], pb.VELOCITY_CONTROL,
                   targetVelocities=[0.0] * 3,
                   forces=[f_s, f_s, f_s * mean_footprint_radius(b.size[0], b.size[1])])

    def reset(self, q=None, v=None) -> None:
        """Arm to (q, v) (default: the protocol's q_start at rest), torques, clock and impulse
        to zero; the block is left where it is."""
        q = np.asarray(self.robot_cfg.q_start if q is None else q, float)
        v = np.zeros(self.n_joints) if v is None else np.asarray(v, float)
        for j, qi, vi in zip(self.joint_ids, q, v):
            self._call(pb.resetJointState, self.robot, j, float(qi), float(vi))
        self._tau = np.zeros(self.n_joints)
        self._tau_applied = np.zeros(self.n_joints)
        self.t = 0.0
        self.steps = 0
        self.impulse = 0.0                 # ∫ F_n dt of the tool–block contact since reset [N·s]
        self.last_normal_force = 0.0       # mean F_n over the last period [N]
        self.last_contact_force = np.zeros(3)   # mean force on the tool, {I} [N]
        self.other_link_impulse: dict[str, float] = {}   # link -> ∫ F_n dt with the block [N·s]

    # -- JointPlant ------------------------------------------------------------------------
    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q [rad], q̇ [rad/s] of the actuated joints, and the torque applied in the last step."""
        states = self._call(pb.getJointStates, self.robot, self.joint_ids)
        q = np.array([s[0] for s in states])
        v = np.array([s[1] for s in states])
        return q, v, self._tau_applied.copy()

    def set_torques(self, tau) -> None:
        """Joint torques [N·m] held over the next period; clipped at the robot's limit, as the
        actuators would."""
        tau = np.asarray(tau, float)
        if tau.shape != (self.n_joints,):
            raise ValueError(f"need {self.n_joints} torques, got shape {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise ValueError(f"non-finite torque {tau}")
        self._tau = np.clip(tau, -self.tau_max, self.tau_max)

    def step(self) -> None:
        """Advance one control period (``substeps`` physics steps), accumulating ∫F_n dt."""
        force, vec = 0.0, np.zeros(3)
        for _ in range(self.substeps):
            # TORQUE_CONTROL forces are consumed by each stepSimulation: send them every step
            self._call(pb.setJointMotorControlArray, self.robot, self.joint_ids,
                       pb.TORQUE_CONTROL, forces=self._tau.tolist())
            self._call(pb.stepSimulation)
            fn, fv = self._contact_force_now()
            force, vec = force + fn, vec + fv
            self._record_other_contacts()
        self._tau_applied = self._tau.copy()
        self.last_normal_force = force / self.substeps
        self.last_contact_force = vec / self.substeps
        self.impulse += force * self.physics_dt
        self.steps += 1
        self.t = self.steps * self.dt

    # -- measurements ----------------------------------------------------------------------
    def normal_force(self) -> float:
        """Tool–block normal force of the last physics step, summed over the contact points [N]."""
        return self._contact_force_now()[0]

    def _block_frame(self):
        if self.block_link < 0:
            return self._call(pb.getBasePositionAndOrientation, self.block)
        st = self._call(pb.getLinkState, self.block, self.block_link, computeForwardKinematics=1)
        return st[4], st[5]

    def block_pose(self) -> np.ndarray:
        """(x, y, θ): footprint centre in {I} [m] and yaw of {O} [rad], θ wrapped to (−π, π]."""
        pos, orn = self._block_frame()
        return np.array([pos[0], pos[1], yaw_of_body(pb.getEulerFromQuaternion(orn)[2])])

    def block_height(self) -> float:
        """z of the block's centre [m]: half its height while it stands on the table."""
        return float(self._block_frame()[0][2])

    def block_tilt(self) -> float:
        """Angle between the block's vertical axis and z of {I} [rad] (0 while it slides flat)."""
        orn = self._block_frame()[1]
        R = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return float(math.acos(max(-1.0, min(1.0, R[2, 2]))))

    def block_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear [m/s] and angular [rad/s] velocity of the block, {I} axes."""
        if self.block_link < 0:
            lin, ang = self._call(pb.getBaseVelocity, self.block)
        else:
            st = self._call(pb.getLinkState, self.block, self.block_link, computeLinkVelocity=1)
            lin, ang = st[6], st[7]
        return np.array(lin), np.array(ang)

    def block_speed(self) -> float:
        """An upper bound of the speed of any point of the block [m/s]."""
        lin, ang = self.block_velocity()
        return float(np.linalg.norm(lin) + np.linalg.norm(ang) * 0.5 * np.linalg.norm(
            self.block_spec.size))

    def contact_force_on_tool(self) -> np.ndarray:
        """Mean contact force the block exerted on the tool over the last period, {I} axes [N]
        (normal part: the tool contact is frictionless unless ``tool_friction`` is set).  What
        a force sensor on the tool measures, less gravity and inertia of the tool head."""
        return self.last_contact_force.copy()

    def _contact_force_now(self) -> tuple[float, np.ndarray]:
        pts = self._call(pb.getContactPoints, bodyA=self.robot, bodyB=self.block,
                         linkIndexA=self.tool_link, linkIndexB=self.block_link)
        fn = sum(p[9] for p in pts)
        # contactNormalOnB points from the block to the tool: the push on the tool
        vec = sum((p[9] * np.asarray(p[7]) for p in pts), np.zeros(3))
        return float(fn), vec

    def _record_other_contacts(self) -> None:
        """Every contact of the block with a link other than the tool: the plan never has one,
        so each is a failure of the run, kept by link name with its impulse."""
        for p in self._call(pb.getContactPoints, bodyA=self.robot, bodyB=self.block):
            if p[3] != self.tool_link:
                name = self.link_names.get(p[3], str(p[3]))
                self.other_link_impulse[name] = (self.other_link_impulse.get(name, 0.0)
                                                 + p[9] * self.physics_dt)

    # -- block handling (the runner's placement procedure) ---------------------------------
    def _block_joint_targets(self, centre, yaw) -> list[float]:
        """Carriage joint values (planar model) that put the block at (centre, yaw)."""
        b = self.block_spec
        th = b.yaw
        n, t = block_axes(th)
        d = np.asarray(centre, float) - np.asarray(b.centre, float)
        return [float(n @ d), float(t @ d), float(yaw) - th]

    def place_block(self, centre, yaw: float) -> None:
        """Put the block, at rest, with its footprint centre at ``centre`` (x, y) [m] and yaw
        θ [rad] of {O}."""
        half_h = self.block_spec.size[2] / 2
        if self.block_link < 0:
            orn = pb.getQuaternionFromEuler((0.0, 0.0, body_yaw(yaw)))
            self._call(pb.resetBasePositionAndOrientation, self.block,
                       (float(centre[0]), float(centre[1]), half_h), orn)
            self._call(pb.resetBaseVelocity, self.block, (0, 0, 0), (0, 0, 0))
        else:
            for j, x in enumerate(self._block_joint_targets(centre, yaw)):
                self._call(pb.resetJointState, self.block, j, x, 0.0)

    def remove_block(self) -> None:
        """Take the block off the working area (10 m away, at rest), e.g. while the arm shows
        where it goes."""
        c = self.block_spec.centre
        self.place_block((c[0] + 10.0, c[1] + 10.0), self.block_spec.yaw)

    def set_block_properties(self, mu: float | None = None, mass: float | None = None) -> None:
        """Change the block's friction coefficient with the table and/or its mass (uniform box
        inertia follows the mass), e.g. per repetition."""
        from dataclasses import replace
        b = replace(self.block_spec, mu=float(self.block_spec.mu if mu is None else mu),
                    mass=float(self.block_spec.mass if mass is None else mass))
        if b.mu < 0 or b.mass <= 0:
            raise WorldError(f"block needs μ ≥ 0 and mass > 0, got μ = {b.mu}, m = {b.mass}")
        self.block_spec = b
        L, W, H = b.size
        inertia = [b.mass / 12 * (W * W + H * H), b.mass / 12 * (L * L + H * H),
                   b.mass / 12 * (L * L + W * W)]
        self._call(pb.changeDynamics, self.block, self.block_link, mass=b.mass,
                   localInertiaDiagonal=inertia, lateralFriction=b.mu)
        if self.block_link >= 0:
            self._set_planar_friction()

    def set_block_velocity(self, v_xy, omega: float = 0.0) -> None:
        """Give the block a planar velocity [m/s] in {I} and a yaw rate [rad/s] (for tests and
        pull experiments)."""
        vx, vy = (float(x) for x in v_xy)
        if self.block_link < 0:
            self._call(pb.resetBaseVelocity, self.block, (vx, vy, 0.0), (0.0, 0.0, float(omega)))
            return
        th = self.block_spec.yaw                      # the carriage axes are x_O, y_O at the start
        n, t = block_axes(th)
        for j, rate in enumerate((n[0] * vx + n[1] * vy, t[0] * vx + t[1] * vy, float(omega))):
            pos = self._call(pb.getJointState, self.block, j)[0]
            self._call(pb.resetJointState, self.block, j, pos, rate)

    def tool_position(self) -> np.ndarray:
        """Origin of the tool frame {E} (the head's centre) in {I} [m]."""
        st = self._call(pb.getLinkState, self.robot, self.tool_link, computeForwardKinematics=1)
        R = np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return np.asarray(st[4]) + R @ self.tool_offset

    def inverse_dynamics(self, q, v, a) -> np.ndarray:
        """pybullet's τ = M(q) a + b(q, v) + g(q), for checking the model against the planner's."""
        return np.array(self._call(pb.calculateInverseDynamics, self.robot,
                                   [float(x) for x in q], [float(x) for x in v],
                                   [float(x) for x in a]))

    # -- lifetime --------------------------------------------------------------------------
    def close(self) -> None:
        if getattr(self, "client", -1) >= 0:
            try:
                pb.disconnect(physicsClientId=self.client)
            except pb.error:
                pass
            self.client = -1

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        self.close()
