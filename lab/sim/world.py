"""The simulated lab: the arm, the table and the task's object in pybullet, built from the protocol.

One :class:`World` is one pybullet physics client (DIRECT unless ``gui``), holding

* the table: a plane at z = 0 (lateral friction 1.0, so that pybullet's product rule makes an
  object–table coefficient exactly the object's μ);
* the arm: the protocol's URDF with its base fixed at the origin of {I}, the locked joints turned
  into fixed joints at their values (J6 = 0, the 5-DOF model of §5.2), inertias read from the
  file, the tool's spherical head of radius ``tool_radius`` at {E} and whatever collision
  shapes the URDF gives the other links (contacts of those with the object are recorded by link);
  pybullet's default velocity motors are disabled and the actuated joints are torque-driven;
* the task's object, built by its spec (lab.sim.objects, one per task type: the block of chapter 6,
  the ball, the door ...), which also says what to measure of it.

Contact between tool and object is frictionless by default, as in the planner (§6.1: tangential
contact forces are neglected), and pybullet's rigid LCP contact with restitution 0 is the hard,
inelastic contact the plan assumes.  The default link damping of pybullet is removed: the arm's
dynamics then match the planner's pinocchio model to round-off (tests/test_sim.py).

It implements :class:`drivers.plant.JointPlant` for the actuated joints, so the same world can
sit under the emulated CAN rig: ``step()`` advances one control period of ``control_dt`` made of
``physics_dt`` pybullet steps, the torques being held over the period (ZOH, as a drive does).
The block procedure's handling (place, remove, change μ and mass) stays here for the rigs.
"""
from __future__ import annotations

import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet as pb

from planners.constants import GRAVITY
from planners.objects.block import block_axes, body_yaw
from planners.config import RobotConfig
from planners.problem import build_robot

TABLE_FRICTION = 1.0          # pybullet multiplies the two bodies' coefficients


class WorldError(ValueError):
    """The URDF or the options cannot be turned into a simulated world."""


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
    """Arm + table + one task object in one pybullet client; a :class:`drivers.plant.JointPlant`.

    ``obj`` is the task's :class:`lab.sim.objects.base.ObjectSpec` (lab.sim.objects: one per task
    type); the world touches it only through that interface.  ``block_model`` is read by the
    block's spec (lab.sim.objects.block)."""

    def __init__(self, robot: RobotConfig, obj, *, q0=None, v0=None,
                 physics_dt: float = 1e-3, control_dt: float | None = None,
                 tool_friction: float = 0.0, solver_iterations: int = 50,
                 block_model: str = "free", gui: bool = False, source: str = "<protocol>",
                 tau_max=None, reality=None):
        # reality: a lab.sim.reality.Reality the world plays (floor, tool, object, table);
        # None or nominal: the planner's world, untouched
        if reality is not None and not reality.nominal:
            from lab.sim.world_reality import WorldReality
            self._reality = WorldReality(reality)
            if reality.changes("object") and hasattr(obj, "com_offset"):
                from dataclasses import replace
                obj = replace(obj, com_offset=tuple(reality.object.com_offset))
        else:
            self._reality = None
        # tau_max: the robot model's per-joint limits when the caller has the model already
        self._tau_max = tau_max
        control_dt = physics_dt if control_dt is None else control_dt
        ratio = control_dt / physics_dt
        if physics_dt <= 0 or ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise WorldError(f"the control period ({control_dt} s) must be a whole multiple of "
                             f"the physics step ({physics_dt} s)")
        self.physics_dt, self.substeps = float(physics_dt), int(round(ratio))
        self.dt = self.physics_dt * self.substeps             # one JointPlant period
        self.robot_cfg, self.obj, self.block_model = robot, obj, block_model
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
    def call(self, fn, *args, **kw):
        """A pybullet function run in this world's physics client."""
        return fn(*args, physicsClientId=self.client, **kw)


    def _build(self, source: str, tool_friction: float, solver_iterations: int) -> None:
        c = self.call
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
        # the task's object: the body and link the tool touches
        self.body, self.link = self.obj.build(self)
        if self._reality is not None:
            if self._reality.object:
                self.set_block_properties()          # the real mass and inertia
            self._reality.built(self)

    def reset(self, q=None, v=None) -> None:
        """Arm to (q, v) (default: the protocol's q_start at rest), torques, clock and impulse
        to zero; the object is left where it is."""
        q = np.asarray(self.robot_cfg.q_start if q is None else q, float)
        v = np.zeros(self.n_joints) if v is None else np.asarray(v, float)
        for j, qi, vi in zip(self.joint_ids, q, v):
            self.call(pb.resetJointState, self.robot, j, float(qi), float(vi))
        self._tau = np.zeros(self.n_joints)
        self._tau_list = self._tau.tolist()           # what pybullet is sent each step
        self._tau_applied = np.zeros(self.n_joints)
        self.t = 0.0
        self.steps = 0
        self.impulse = 0.0                 # ∫ F_n dt of the tool–object contact since reset [N·s]
        self.last_normal_force = 0.0       # mean F_n over the last period [N]
        self.last_contact_force = np.zeros(3)   # mean force on the tool, {I} [N]
        self.other_link_impulse: dict[str, float] = {}   # link -> ∫ F_n dt with the object [N·s]

    # -- JointPlant ------------------------------------------------------------------------
    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q [rad], q̇ [rad/s] of the actuated joints, and the torque applied in the last step."""
        states = self.call(pb.getJointStates, self.robot, self.joint_ids)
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
        self._tau_list = self._tau.tolist()

    def set_joint_friction(self, coulomb) -> None:
        """Coulomb friction τ_c per actuated joint [N·m]: velocity-zero motors bounded by τ_c,
        which pybullet solves with the contacts (a joint sticks exactly; drivers.real_drives)."""
        self.call(pb.setJointMotorControlArray, self.robot, self.joint_ids, pb.VELOCITY_CONTROL,
                  targetVelocities=[0.0] * self.n_joints,
                  forces=[float(x) for x in np.broadcast_to(coulomb, (self.n_joints,))])

    def step(self) -> None:
        """Advance one control period (``substeps`` physics steps), accumulating ∫F_n dt."""
        force, fx, fy, fz = 0.0, 0.0, 0.0, 0.0
        c, robot, client = self.call, self.robot, self.client
        for _ in range(self.substeps):
            # TORQUE_CONTROL forces are consumed by each stepSimulation: send them every step
            c(pb.setJointMotorControlArray, robot, self.joint_ids, pb.TORQUE_CONTROL,
              forces=self._tau_list)
            if self._reality is not None:
                self._reality.before_step(self)
            pb.stepSimulation(physicsClientId=client)
            # one query for the tool's contact and the other links' (the emulated rig steps
            # this at 1 kHz in wall-clock time: every call counts)
            pts = pb.getContactPoints(bodyA=robot, bodyB=self.body, physicsClientId=client)
            if pts:
                fn, fv = self._tool_force(pts)
                force, fx, fy, fz = force + fn, fx + fv[0], fy + fv[1], fz + fv[2]
                self._record_other_contacts(pts)
        self._tau_applied = self._tau
        n = self.substeps
        self.last_normal_force = force / n
        self.last_contact_force = np.array((fx / n, fy / n, fz / n))
        self.impulse += force * self.physics_dt
        self.steps += 1
        self.t = self.steps * self.dt

    # -- measurements ----------------------------------------------------------------------
    def normal_force(self) -> float:
        """Tool–object normal force of the last physics step, summed over the contact points [N]."""
        return self._contact_force_now()[0]

    def object_pose(self) -> np.ndarray:
        """The object's measured pose, in the units of the plan's final signals."""
        return self.obj.pose(self)

    def object_speed(self) -> float:
        """An upper bound of the speed of any point of the object [m/s] (rest detection)."""
        return self.obj.speed(self)

    def object_tilt(self) -> float:
        """How far the object is from upright [rad] (0 for objects that cannot tip)."""
        return self.obj.tilt(self)

    # the block procedure's names (lab.rig.rig, lab.procedure.runner)
    block_pose, block_speed, block_tilt = object_pose, object_speed, object_tilt

    def block_height(self) -> float:
        """z of the block's centre [m]: half its height while it stands on the table."""
        return float(self.obj.frame(self)[0][2])

    def block_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear [m/s] and angular [rad/s] velocity of the block, {I} axes."""
        return self.obj.velocity(self)

    def contact_force_on_tool(self) -> np.ndarray:
        """Mean contact force the object exerted on the tool over the last period, {I} axes [N]
        (normal part: the tool contact is frictionless unless ``tool_friction`` is set).  What
        a force sensor on the tool measures, less gravity and inertia of the tool head."""
        return self.last_contact_force.copy()

    def _contact_force_now(self) -> tuple[float, np.ndarray]:
        return self._tool_force(self.call(pb.getContactPoints, bodyA=self.robot,
                                          bodyB=self.body))

    def _tool_force(self, pts) -> tuple[float, np.ndarray]:
        """Normal force [N] and force vector {I} of the tool's contact points among ``pts``
        (the robot's contacts with the object)."""
        fn, vec = 0.0, np.zeros(3)
        for p in pts:
            if p[3] == self.tool_link and p[4] == self.link:
                fn += p[9]
                # contactNormalOnB points from the object to the tool: the push on the tool
                vec += p[9] * np.asarray(p[7])
        return float(fn), vec

    def _record_other_contacts(self, pts) -> None:
        """Every contact of the object with a link other than the tool: the plan never has one,
        so each is a failure of the run, kept by link name with its impulse."""
        for p in pts:
            if p[3] != self.tool_link:
                name = self.link_names.get(p[3], str(p[3]))
                self.other_link_impulse[name] = (self.other_link_impulse.get(name, 0.0)
                                                 + p[9] * self.physics_dt)

    # -- block handling (the runner's placement procedure) ---------------------------------
    def _block_joint_targets(self, centre, yaw) -> list[float]:
        """Carriage joint values (planar model) that put the block at (centre, yaw)."""
        b = self.obj
        th = b.yaw
        n, t = block_axes(th)
        d = np.asarray(centre, float) - np.asarray(b.centre, float)
        return [float(n @ d), float(t @ d), float(yaw) - th]

    def place_block(self, centre, yaw: float) -> None:
        """Put the block, at rest, with its footprint centre at ``centre`` (x, y) [m] and yaw
        θ [rad] of {O}."""
        half_h = self.obj.size[2] / 2
        if self.link < 0:
            orn = pb.getQuaternionFromEuler((0.0, 0.0, body_yaw(yaw)))
            pos = np.array([float(centre[0]), float(centre[1]), half_h])
            if any(getattr(self.obj, "com_offset", ())):       # pybullet places the COM
                pos = pos + self.obj.com_shift(orn)
            self.call(pb.resetBasePositionAndOrientation, self.body, tuple(pos), orn)
            self.call(pb.resetBaseVelocity, self.body, (0, 0, 0), (0, 0, 0))
        else:
            for j, x in enumerate(self._block_joint_targets(centre, yaw)):
                self.call(pb.resetJointState, self.body, j, x, 0.0)

    def remove_block(self) -> None:
        """Take the block off the working area (10 m away, at rest), e.g. while the arm shows
        where it goes."""
        c = self.obj.centre
        self.place_block((c[0] + 10.0, c[1] + 10.0), self.obj.yaw)

    def set_block_properties(self, mu: float | None = None, mass: float | None = None) -> None:
        """Change the block's friction coefficient with the table and/or its mass (uniform box
        inertia follows the mass), e.g. per repetition."""
        from dataclasses import replace
        b = replace(self.obj, mu=float(self.obj.mu if mu is None else mu),
                    mass=float(self.obj.mass if mass is None else mass))
        if b.mu < 0 or b.mass <= 0:
            raise WorldError(f"block needs μ ≥ 0 and mass > 0, got μ = {b.mu}, m = {b.mass}")
        self.obj = b
        L, W, H = b.size
        real = self._reality if self._reality is not None and self._reality.object else None
        mass = b.mass if real is None else real.object_mass(b.mass)   # the world's, as it is
        if mass <= 0:
            raise WorldError(f"the reality's object mass is {mass:g} kg for a {b.mass:g} kg "
                             "block: object.mass_scale, object.mass_offset must leave it > 0")
        inertia = [mass / 12 * (W * W + H * H), mass / 12 * (L * L + H * H),
                   mass / 12 * (L * L + W * W)]
        inertia = inertia if real is None else real.inertia(inertia)
        self.call(pb.changeDynamics, self.body, self.link, mass=mass,
                   localInertiaDiagonal=inertia, lateralFriction=b.mu)
        if self.link >= 0:
            b.set_planar_friction(self, self.body, mass=mass)
        if self._reality is not None:
            self._reality.built(self)

    def set_block_velocity(self, v_xy, omega: float = 0.0) -> None:
        """Give the block a planar velocity [m/s] in {I} and a yaw rate [rad/s] (for tests and
        pull experiments)."""
        vx, vy = (float(x) for x in v_xy)
        if self.link < 0:
            self.call(pb.resetBaseVelocity, self.body, (vx, vy, 0.0), (0.0, 0.0, float(omega)))
            return
        th = self.obj.yaw                      # the carriage axes are x_O, y_O at the start
        n, t = block_axes(th)
        for j, rate in enumerate((n[0] * vx + n[1] * vy, t[0] * vx + t[1] * vy, float(omega))):
            pos = self.call(pb.getJointState, self.body, j)[0]
            self.call(pb.resetJointState, self.body, j, pos, rate)

    def tool_position(self) -> np.ndarray:
        """Origin of the tool frame {E} (the head's centre) in {I} [m]."""
        st = self.call(pb.getLinkState, self.robot, self.tool_link, computeForwardKinematics=1)
        R = np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return np.asarray(st[4]) + R @ self.tool_offset

    def inverse_dynamics(self, q, v, a) -> np.ndarray:
        """pybullet's τ = M(q) a + b(q, v) + g(q), for checking the model against the planner's."""
        return np.array(self.call(pb.calculateInverseDynamics, self.robot,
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
