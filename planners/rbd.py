"""Rigid-body dynamics of a fixed-base kinematic tree of 1-DoF joints, written in CasADi SX.

The pip wheel of pinocchio has no CasADi bindings, so the recursive algorithms are written here
(Featherstone, *Rigid Body Dynamics Algorithms*, 2008) on spatial algebra, with the conventions
of pinocchio so that it can serve as the numeric reference:

* a spatial motion is the 6-vector ``[v; ω]`` (linear first) and a spatial force ``[f; n]``;
* each body ``i`` has a frame at its joint; its pose in the parent's frame is
  ``X_i(q_i) = placement_i · joint_i(q_i)``, a :class:`Pose` ``(R, p)`` with
  ``x_parent = R x_i + p``;
* velocities, accelerations, forces and inertias of body ``i`` are expressed in frame ``i``;
* gravity enters as a fictitious upward acceleration ``-g`` of the fixed base.

Every function takes and returns CasADi SX expressions; :mod:`planners.robot` wraps them into
``casadi.Function`` objects.  The equations of motion are those of thesis (5.9):
``M(q) q̈ + b(q, q̇) + g(q) = τ``.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

# pinocchio joint-model short names this module can represent, and whether each is prismatic.
SUPPORTED_JOINTS: Mapping[str, bool] = {
    "JointModelRX": False, "JointModelRY": False, "JointModelRZ": False,
    "JointModelRevoluteUnaligned": False,
    "JointModelPX": True, "JointModelPY": True, "JointModelPZ": True,
    "JointModelPrismaticUnaligned": True,
}


@dataclass(frozen=True)
class Body:
    """One link of the tree with the 1-DoF joint that connects it to its parent."""

    name: str               # joint name
    parent: int             # index of the parent body in Tree.bodies, -1 for the fixed base
    rotation: np.ndarray    # (3, 3) joint placement in the parent's frame, at q_i = 0
    translation: np.ndarray  # (3,)
    axis: np.ndarray        # (3,) unit joint axis in the body frame
    prismatic: bool
    mass: float
    com: np.ndarray         # (3,) centre of mass in the body frame
    inertia: np.ndarray     # (3, 3) rotational inertia about the centre of mass, body axes

    @property
    def subspace(self) -> np.ndarray:
        """Motion subspace S_i (6,): the spatial velocity produced by a unit joint rate."""
        zero = np.zeros(3)
        return np.concatenate([self.axis, zero] if self.prismatic else [zero, self.axis])

    @property
    def spatial_inertia(self) -> np.ndarray:
        """6x6 spatial inertia about the body-frame origin (maps [v; ω] to [f; n])."""
        c = _skew(self.com)
        m = self.mass
        return np.block([[m * np.eye(3), -m * c], [m * c, self.inertia - m * c @ c]])


@dataclass(frozen=True)
class Tree:
    """Kinematic tree in topological order (parent index < child index); body i owns q_i."""

    bodies: tuple[Body, ...]
    gravity: np.ndarray     # (3,) gravity acceleration in the base frame, e.g. [0, 0, -9.81]

    @property
    def n(self) -> int:
        return len(self.bodies)

    @classmethod
    def from_pinocchio(cls, model) -> Tree:
        """Read a fixed-base pinocchio Model whose joints are all in :data:`SUPPORTED_JOINTS`."""
        q0 = np.zeros(model.nq)
        bodies = []
        for jid in range(1, model.njoints):
            joint = model.joints[jid]
            kind = joint.shortname()
            if kind not in SUPPORTED_JOINTS:
                raise ValueError(f"joint '{model.names[jid]}' has unsupported type {kind}; "
                                 f"supported: {', '.join(SUPPORTED_JOINTS)}")
            if joint.idx_v != jid - 1:
                raise ValueError("joints must be numbered in velocity order")  # pinocchio does
            # The axis comes from the joint's own motion subspace, so unaligned and negative
            # axes are read exactly as pinocchio models them.
            jdata = joint.createData()
            joint.calc(jdata, q0)
            s = np.asarray(jdata.S).reshape(6)
            prismatic = SUPPORTED_JOINTS[kind]
            placement, inertia = model.jointPlacements[jid], model.inertias[jid]
            bodies.append(Body(
                name=model.names[jid], parent=model.parents[jid] - 1,
                rotation=np.array(placement.rotation), translation=np.array(placement.translation),
                axis=s[:3].copy() if prismatic else s[3:].copy(), prismatic=prismatic,
                mass=float(inertia.mass), com=np.array(inertia.lever),
                inertia=np.array(inertia.inertia)))
        return cls(tuple(bodies), np.array(model.gravity.linear))


# --- spatial algebra --------------------------------------------------------------------------

def _skew(p) -> np.ndarray:
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _skew_sx(p: ca.SX) -> ca.SX:
    return ca.vertcat(ca.horzcat(0, -p[2], p[1]), ca.horzcat(p[2], 0, -p[0]),
                      ca.horzcat(-p[1], p[0], 0))


def motion_cross(m: ca.SX, x: ca.SX) -> ca.SX:
    """m × x for two spatial motions."""
    v, w = m[:3], m[3:]
    return ca.vertcat(ca.cross(w, x[:3]) + ca.cross(v, x[3:]), ca.cross(w, x[3:]))


def force_cross(m: ca.SX, f: ca.SX) -> ca.SX:
    """m ×* f: rate of change of a spatial force f carried by a frame moving with motion m."""
    v, w = m[:3], m[3:]
    return ca.vertcat(ca.cross(w, f[:3]), ca.cross(w, f[3:]) + ca.cross(v, f[:3]))


@dataclass(frozen=True)
class Pose:
    """Rigid transform of a child frame in its parent: x_parent = R x_child + p."""

    R: ca.SX
    p: ca.SX

    def compose(self, other: Pose) -> Pose:
        return Pose(ca.mtimes(self.R, other.R), ca.mtimes(self.R, other.p) + self.p)

    def point(self, x) -> ca.SX:
        """Child-frame point expressed in the parent frame."""
        return ca.mtimes(self.R, x) + self.p

    def motion_to_child(self, m: ca.SX) -> ca.SX:
        """Parent-frame spatial motion expressed in the child frame."""
        w = ca.mtimes(self.R.T, m[3:])
        return ca.vertcat(ca.mtimes(self.R.T, m[:3] - ca.cross(self.p, m[3:])), w)

    def force_to_parent(self, f: ca.SX) -> ca.SX:
        """Child-frame spatial force expressed in the parent frame (moment about its origin)."""
        lin = ca.mtimes(self.R, f[:3])
        return ca.vertcat(lin, ca.mtimes(self.R, f[3:]) + ca.cross(self.p, lin))

    def inertia_to_parent(self, inertia: ca.SX) -> ca.SX:
        """Child-frame 6x6 (articulated) inertia expressed in the parent frame, X* I X^-1.

        Block form of the congruence, cheaper than 6x6 products: rotate each 3x3 block,
        then shift the reference point by p (P = [p]x).
        """
        R = self.R
        a, b, c = (ca.mtimes([R, blk, R.T]) for blk in
                   (inertia[:3, :3], inertia[:3, 3:], inertia[3:, 3:]))
        P = _skew_sx(self.p)
        ap = ca.mtimes(a, P)
        b_new = b - ap
        c_new = c - ca.mtimes(b.T, P) + ca.mtimes(P, b) - ca.mtimes(P, ap)
        return ca.vertcat(ca.horzcat(a, b_new), ca.horzcat(b_new.T, c_new))


def _axis_rotation(axis: np.ndarray, angle: ca.SX) -> ca.SX:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues: c I + s [a]x + (1 - c) a aᵀ)."""
    c, s = ca.cos(angle), ca.sin(angle)
    rot = c * ca.DM.eye(3) + s * ca.DM(_skew(axis))
    aligned = np.flatnonzero(axis)
    if len(aligned) == 1:  # axis along ±e_k: the (1 - c) term only restores R_kk = 1
        k = int(aligned[0])
        rot[k, k] = 1
        return rot
    return rot + (1 - c) * ca.DM(np.outer(axis, axis))


def joint_pose(body: Body, qi: ca.SX) -> Pose:
    """Pose X_i(q_i) of body i's frame in its parent's frame (one factor of thesis (5.1))."""
    R0, p0 = ca.DM(body.rotation), ca.DM(body.translation)
    if body.prismatic:
        return Pose(ca.SX(R0), p0 + ca.mtimes(R0, ca.DM(body.axis)) * qi)
    return Pose(ca.mtimes(R0, _axis_rotation(body.axis, qi)), ca.SX(p0))


def _poses(tree: Tree, q: ca.SX) -> list[Pose]:
    return [joint_pose(body, q[i]) for i, body in enumerate(tree.bodies)]


# --- algorithms -------------------------------------------------------------------------------

def forward_kinematics(tree: Tree, q: ca.SX) -> list[Pose]:
    """Pose of every body frame in the base frame {I}: T_k^I of thesis (5.1)."""
    world: list[Pose] = []
    for body, pose in zip(tree.bodies, _poses(tree, q)):
        world.append(pose if body.parent < 0 else world[body.parent].compose(pose))
    return world


def point_force(pose_world: Pose, point: Sequence[float], f_world: ca.SX) -> ca.SX:
    """Spatial force, in a body's frame, of a pure force ``f_world`` ({I} axes) at ``point``.

    ``point`` is given in the body frame; the moment is taken about the body-frame origin.
    """
    f = ca.mtimes(pose_world.R.T, f_world)
    return ca.vertcat(f, ca.cross(ca.DM(point), f))


def _velocities(tree: Tree, poses: list[Pose], v: ca.SX) -> tuple[list[ca.SX], list[ca.SX]]:
    """Body velocities v_i and velocity-product accelerations c_i = v_i × S_i q̇_i."""
    vel: list[ca.SX] = []
    bias: list[ca.SX] = []
    for i, (body, pose) in enumerate(zip(tree.bodies, poses)):
        vj = ca.DM(body.subspace) * v[i]
        if body.parent < 0:
            vel.append(vj)
            bias.append(ca.SX.zeros(6))  # v_i = vj, and vj × vj = 0
        else:
            vel.append(pose.motion_to_child(vel[body.parent]) + vj)
            bias.append(motion_cross(vel[i], vj))
    return vel, bias


def _base_acceleration(tree: Tree, with_gravity: bool) -> ca.SX:
    g = tree.gravity if with_gravity else np.zeros(3)
    return ca.SX(ca.DM(np.concatenate([-g, np.zeros(3)])))


def rnea(tree: Tree, q: ca.SX, v: ca.SX, a: ca.SX, with_gravity: bool = True) -> ca.SX:
    """Inverse dynamics τ = M(q) q̈ + b(q, q̇) + g(q) (thesis (5.9)), recursive Newton-Euler.

    With ``with_gravity=False`` and ``a = 0`` it returns b(q, q̇) of (5.11); with ``v = a = 0`` it
    returns g(q) of (5.12).
    """
    poses = _poses(tree, q)
    vel, bias = _velocities(tree, poses, v)
    a0 = _base_acceleration(tree, with_gravity)
    acc: list[ca.SX] = []
    force: list[ca.SX] = []
    for i, (body, pose) in enumerate(zip(tree.bodies, poses)):
        parent_acc = a0 if body.parent < 0 else acc[body.parent]
        acc.append(pose.motion_to_child(parent_acc) + ca.DM(body.subspace) * a[i] + bias[i])
        inertia = ca.DM(body.spatial_inertia)
        force.append(ca.mtimes(inertia, acc[i]) + force_cross(vel[i], ca.mtimes(inertia, vel[i])))
    tau = [None] * tree.n
    for i in reversed(range(tree.n)):
        body = tree.bodies[i]
        tau[i] = ca.dot(ca.DM(body.subspace), force[i])
        if body.parent >= 0:
            force[body.parent] = force[body.parent] + poses[i].force_to_parent(force[i])
    return ca.vertcat(*tau)


def crba(tree: Tree, q: ca.SX) -> ca.SX:
    """Joint-space mass matrix M(q) of thesis (5.10), composite-rigid-body algorithm (symmetric)."""
    poses = _poses(tree, q)
    composite = [ca.SX(ca.DM(body.spatial_inertia)) for body in tree.bodies]
    for i in reversed(range(tree.n)):
        parent = tree.bodies[i].parent
        if parent >= 0:
            composite[parent] = composite[parent] + poses[i].inertia_to_parent(composite[i])
    M = ca.SX.zeros(tree.n, tree.n)
    for i, body in enumerate(tree.bodies):
        f = ca.mtimes(composite[i], ca.DM(body.subspace))
        M[i, i] = ca.dot(ca.DM(body.subspace), f)
        j = i
        while tree.bodies[j].parent >= 0:  # walk to the root: M_ij = S_jᵀ (X* f)
            f = poses[j].force_to_parent(f)
            j = tree.bodies[j].parent
            M[i, j] = M[j, i] = ca.dot(ca.DM(tree.bodies[j].subspace), f)
    return M


def aba(tree: Tree, q: ca.SX, v: ca.SX, tau: ca.SX,
        f_ext: Mapping[int, ca.SX] | None = None) -> ca.SX:
    """Forward dynamics q̈ = M⁻¹ (τ + Jᵀ f_ext − b − g), O(n) articulated-body algorithm.

    Solves thesis (5.9) for q̈ without forming or inverting M.  ``f_ext`` maps a body index to
    a spatial force in that body's frame.
    """
    f_ext = f_ext or {}
    poses = _poses(tree, q)
    vel, bias = _velocities(tree, poses, v)
    art_inertia: list[ca.SX] = []
    art_bias: list[ca.SX] = []
    for i, body in enumerate(tree.bodies):
        inertia = ca.DM(body.spatial_inertia)
        art_inertia.append(ca.SX(inertia))
        p = force_cross(vel[i], ca.mtimes(inertia, vel[i]))
        art_bias.append(p - f_ext[i] if i in f_ext else p)

    # Backward pass: fold each subtree into an articulated inertia seen by its parent.
    U, D, u = [None] * tree.n, [None] * tree.n, [None] * tree.n
    for i in reversed(range(tree.n)):
        body = tree.bodies[i]
        s = ca.DM(body.subspace)
        U[i] = ca.mtimes(art_inertia[i], s)
        D[i] = ca.dot(s, U[i])
        u[i] = tau[i] - ca.dot(s, art_bias[i])
        if body.parent >= 0:
            ia = art_inertia[i] - ca.mtimes(U[i], U[i].T) / D[i]
            pa = art_bias[i] + ca.mtimes(ia, bias[i]) + U[i] * (u[i] / D[i])
            art_inertia[body.parent] = art_inertia[body.parent] + poses[i].inertia_to_parent(ia)
            art_bias[body.parent] = art_bias[body.parent] + poses[i].force_to_parent(pa)

    # Forward pass: accelerations from the root outwards.
    a0 = _base_acceleration(tree, with_gravity=True)
    acc: list[ca.SX] = []
    qdd = [None] * tree.n
    for i, (body, pose) in enumerate(zip(tree.bodies, poses)):
        parent_acc = a0 if body.parent < 0 else acc[body.parent]
        a = pose.motion_to_child(parent_acc) + bias[i]
        qdd[i] = (u[i] - ca.dot(U[i], a)) / D[i]
        acc.append(a + ca.DM(body.subspace) * qdd[i])
    return ca.vertcat(*qdd)
