"""The robot arm: kinematics and dynamics of thesis §5.1, numerically (pinocchio) and in CasADi.

:class:`RobotModel` loads a fixed-base URDF, locks the joints that take no part in the task
(J6 of the ANYpulator, §5.2) with ``pinocchio.buildReducedModel`` and offers

* numeric evaluations through pinocchio (float64 numpy), and
* symbolic ``casadi.Function`` objects built from :mod:`planners.rbd`, created on first use
  and cached, for the trajectory optimiser.

Everything is in SI units and in the base frame {I} (the URDF root link).
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from functools import cached_property
from pathlib import Path
from types import MappingProxyType

import casadi as ca
import numpy as np
import pinocchio as pin

from planners import rbd


class RobotModelError(ValueError):
    """The URDF, a joint or frame name, a joint type or a limit cannot be used; ``option``
    names the constructor argument at fault, if one is."""

    def __init__(self, message: str, option: str | None = None):
        super().__init__(message)
        self.option = option


def _names(names) -> str:
    return ", ".join(names) if names else "(none)"


class RobotModel:
    """Fixed-base arm with ``actuated_joints`` free and ``locked_joints`` held at given values.

    The generalized coordinates are the actuated joints, in the order given (which must be
    pinocchio's kinematic order, parents before children); ``nq == nv``.
    """

    def __init__(self, urdf_path: str | os.PathLike, actuated_joints: Sequence[str],
                 locked_joints: Mapping[str, float] = MappingProxyType({}),
                 tool_frame: str = "tool_frame",
                 velocity_limit: float | Sequence[float] | None = None,
                 torque_limit: float | Sequence[float] | None = None,
                 q_min: Sequence[float] | None = None, q_max: Sequence[float] | None = None):
        self.urdf_path = Path(urdf_path)
        locked = dict(locked_joints)
        full = self._load_urdf()
        self._check_joint_names(full, list(actuated_joints), locked)
        self.pin_model = self._reduce(full, locked)
        self.pin_data = self.pin_model.createData()
        self.joint_names = tuple(actuated_joints)
        self._check_order_and_types()
        self.nq = self.pin_model.nv  # == nq: every joint is 1-DoF

        self.tool_frame = tool_frame
        self._tool_id = self._find_tool_frame(tool_frame)
        tool = self.pin_model.frames[self._tool_id]
        self._tool_body = tool.parentJoint - 1           # index in self._tree.bodies
        self._tool_point = np.array(tool.placement.translation)

        self.q_lower, self.q_upper = self._position_limits(q_min, q_max)
        self.v_max = self._limit(velocity_limit, self.pin_model.velocityLimit, "velocity_limit")
        self.tau_max = self._limit(torque_limit, self.pin_model.effortLimit, "torque_limit")
        self.gravity_vector = np.array(self.pin_model.gravity.linear, dtype=float)
        self._tree = rbd.Tree.from_pinocchio(self.pin_model)

    # --- construction helpers -----------------------------------------------------------------

    def _error(self, message: str, option: str | None = None) -> RobotModelError:
        return RobotModelError(f"{self.urdf_path}: {message}", option)

    def _load_urdf(self):
        if not self.urdf_path.is_file():
            raise self._error("URDF file not found")
        try:
            return pin.buildModelFromUrdf(str(self.urdf_path))
        except (RuntimeError, ValueError) as exc:
            raise self._error(f"cannot parse URDF: {exc}") from exc

    def _check_joint_names(self, full, actuated: list[str], locked: dict[str, float]) -> None:
        known = list(full.names)[1:]  # movable joints; [0] is pinocchio's 'universe'
        for role, names in (("actuated", actuated), ("locked", list(locked))):
            for name in names:
                if name not in known:
                    raise self._error(f"unknown {role} joint '{name}'; joints in this URDF: "
                                      f"{_names(known)}")
        duplicates = sorted({n for n in actuated if actuated.count(n) > 1})
        if duplicates:
            raise self._error(f"joint(s) listed twice in actuated_joints: {_names(duplicates)}")
        both = sorted(set(actuated) & set(locked))
        if both:
            raise self._error(f"joint(s) both actuated and locked: {_names(both)}")
        unassigned = [n for n in known if n not in actuated and n not in locked]
        if unassigned:
            raise self._error(f"joint(s) neither actuated nor locked: {_names(unassigned)}; "
                              f"joints in this URDF: {_names(known)}")

    def _reduce(self, full, locked: dict[str, float]):
        q_ref = pin.neutral(full)
        for name, value in locked.items():
            joint = full.joints[full.getJointId(name)]
            if joint.nq != 1:
                raise self._error(f"locked joint '{name}' has {joint.nq} configuration "
                                  f"variables; only 1-DoF joints can be locked at a value")
            q_ref[joint.idx_q] = float(value)
        return pin.buildReducedModel(full, [full.getJointId(n) for n in locked], q_ref)

    def _check_order_and_types(self) -> None:
        order = tuple(self.pin_model.names)[1:]
        if order != self.joint_names:
            raise self._error(f"actuated_joints must be listed in kinematic order: "
                              f"{_names(order)} (got {_names(self.joint_names)})")
        for name, joint in zip(order, list(self.pin_model.joints)[1:]):
            if joint.shortname() not in rbd.SUPPORTED_JOINTS:
                raise self._error(f"joint '{name}' has unsupported type {joint.shortname()}; "
                                  f"allowed: {_names(rbd.SUPPORTED_JOINTS)} (1-DoF revolute "
                                  f"or prismatic)")

    def _find_tool_frame(self, name: str) -> int:
        frames = [f.name for f in self.pin_model.frames]
        if name not in frames:
            raise self._error(f"unknown tool frame '{name}'; frames in this URDF: "
                              f"{_names(frames)}")
        fid = self.pin_model.getFrameId(name)
        if self.pin_model.frames[fid].parentJoint == 0:
            raise self._error(f"tool frame '{name}' is fixed to the base, it cannot move")
        return fid

    def _per_joint(self, given, option: str) -> np.ndarray:
        values = np.array(given, dtype=float)
        if values.ndim == 0:
            values = np.full(self.nq, float(values))
        if values.shape != (self.nq,):
            raise self._error(f"{option} needs 1 or {self.nq} values (one per joint "
                              f"{_names(self.joint_names)}), got {values.size}", option)
        return values

    def _limit(self, given, from_urdf, option: str) -> np.ndarray:
        """|q̇| or |τ| bound per joint: the URDF's, or a lower one asked for (the URDF's is a
        ceiling wherever it gives one, i.e. is positive and finite)."""
        urdf = np.array(from_urdf, dtype=float)
        if given is None:
            values = urdf
            source = f"URDF limits (pass {option} to override)"
        else:
            values = self._per_joint(given, option)
            source = option
            ceiling = np.isfinite(urdf) & (urdf > 0)
            above = [f"{n} {v:g} > {u:g}" for n, v, u, c in
                     zip(self.joint_names, values, urdf, ceiling) if c and v > u]
            if above:
                raise self._error(f"{option} above the URDF's limit for {', '.join(above)}: "
                                  f"a protocol may only ask for less", option)
        if not np.all(np.isfinite(values) & (values > 0)):
            raise self._error(f"{source} must be positive and finite for every joint, got "
                              f"{dict(zip(self.joint_names, values.tolist()))}", option)
        return values

    def _position_limits(self, q_min, q_max) -> tuple[np.ndarray, np.ndarray]:
        """Joint position range: the URDF's, or a narrower one asked for."""
        lo = np.array(self.pin_model.lowerPositionLimit, dtype=float)
        hi = np.array(self.pin_model.upperPositionLimit, dtype=float)
        for option, given, bound, outside in (("q_min", q_min, lo, np.less),
                                              ("q_max", q_max, hi, np.greater)):
            if given is None:
                continue
            values = self._per_joint(given, option)
            bad = [f"{n} {v:g} vs {u:g}" for n, v, u in zip(self.joint_names, values, bound)
                   if outside(v, u)]
            if bad:
                raise self._error(f"{option} outside the URDF's joint range for "
                                  f"{', '.join(bad)}: a protocol may only narrow it", option)
            bound[:] = values                  # lo / hi narrowed in place
        if not np.all(lo < hi):
            raise self._error(f"position limits need q_min < q_max for every joint, got "
                              f"{lo.tolist()} and {hi.tolist()}", "q_max")
        return lo, hi

    def _vec(self, x, name: str) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.nq,):
            raise ValueError(f"{name} must have shape ({self.nq},), got {x.shape}")
        return x

    # --- numeric, via pinocchio ---------------------------------------------------------------

    def fk_tool(self, q) -> np.ndarray:
        """Position r_E^I of the tool-frame origin in {I} (thesis (5.2))."""
        pin.framesForwardKinematics(self.pin_model, self.pin_data, self._vec(q, "q"))
        return np.array(self.pin_data.oMf[self._tool_id].translation)

    def tool_rotation(self, q) -> np.ndarray:
        """Orientation R_E^I of the tool frame (3x3)."""
        pin.framesForwardKinematics(self.pin_model, self.pin_data, self._vec(q, "q"))
        return np.array(self.pin_data.oMf[self._tool_id].rotation)

    def jac_tool(self, q) -> np.ndarray:
        """Positional tool Jacobian J_P^(E) = ∂r_E^I/∂q (thesis (5.7)), 3 x nq in {I} axes."""
        J = pin.computeFrameJacobian(self.pin_model, self.pin_data, self._vec(q, "q"),
                                     self._tool_id, pin.LOCAL_WORLD_ALIGNED)
        return np.array(J[:3])

    def mass(self, q) -> np.ndarray:
        """Mass matrix M(q) of thesis (5.10), full and symmetric."""
        M = np.array(pin.crba(self.pin_model, self.pin_data, self._vec(q, "q")))
        return np.triu(M) + np.triu(M, 1).T  # pinocchio guarantees only the upper triangle

    def bias(self, q, v) -> np.ndarray:
        """Coriolis and centrifugal terms b(q, q̇) of thesis (5.11), without gravity."""
        q, v = self._vec(q, "q"), self._vec(v, "v")
        nle = pin.nonLinearEffects(self.pin_model, self.pin_data, q, v)
        return np.array(nle) - self.gravity(q)

    def gravity(self, q) -> np.ndarray:
        """Generalized gravity g(q) of thesis (5.12)."""
        return np.array(pin.computeGeneralizedGravity(self.pin_model, self.pin_data,
                                                      self._vec(q, "q")))

    def aba(self, q, v, tau) -> np.ndarray:
        """Forward dynamics q̈ solving (5.9) with no external force."""
        return np.array(pin.aba(self.pin_model, self.pin_data, self._vec(q, "q"),
                                self._vec(v, "v"), self._vec(tau, "tau")))

    def rnea(self, q, v, a) -> np.ndarray:
        """Inverse dynamics τ = M q̈ + b + g of (5.9)."""
        return np.array(pin.rnea(self.pin_model, self.pin_data, self._vec(q, "q"),
                                 self._vec(v, "v"), self._vec(a, "a")))

    def static_gravity_torque_ratio(self, q) -> float:
        """max_i |g_i(q)| / τ_max,i: how much of the torque budget holding still at q takes."""
        return float(np.max(np.abs(self.gravity(q)) / self.tau_max))

    # --- symbolic CasADi functions (SX inside; callable on SX, MX or numbers) -----------------

    def _function(self, name: str, inputs: Sequence[str], output: str, build) -> ca.Function:
        """casadi.Function ``name`` of SX symbols ``inputs`` (f_tool is 3x1, the rest nq x 1)."""
        xs = [ca.SX.sym(n, 3 if n == "f_tool" else self.nq) for n in inputs]
        return ca.Function(name, xs, [build(*xs)], list(inputs), [output], {"cse": True})

    def _tool_position(self, q: ca.SX) -> ca.SX:
        pose = rbd.forward_kinematics(self._tree, q)[self._tool_body]
        return pose.point(ca.DM(self._tool_point))

    def frame_points(self, q: ca.SX, points: Sequence[tuple[str, np.ndarray]]) -> ca.SX:
        """Positions in {I} (3 × k) of points given in the frames of links or frames, at q."""
        poses = rbd.forward_kinematics(self._tree, q)
        cols = []
        for frame, point in points:
            f = self.pin_model.frames[self.pin_model.getFrameId(frame)]
            local = ca.DM(f.placement.act(np.asarray(point, float)))
            cols.append(poses[f.parentJoint - 1].point(local) if f.parentJoint > 0 else local)
        return ca.horzcat(*cols)

    @cached_property
    def cs_fk_tool(self) -> ca.Function:
        """fk_tool(q) -> p: tool-frame origin r_E^I (3x1), thesis (5.1)-(5.2)."""
        return self._function("fk_tool", ["q"], "p", self._tool_position)

    @cached_property
    def cs_jac_tool(self) -> ca.Function:
        """jac_tool(q) -> J: J_P^(E) = ∂r_E^I/∂q (3 x nq), thesis (5.7), differentiated exactly."""
        return self._function("jac_tool", ["q"], "J",
                              lambda q: ca.jacobian(self._tool_position(q), q))

    @cached_property
    def cs_mass(self) -> ca.Function:
        """mass(q) -> M, thesis (5.10)."""
        return self._function("mass", ["q"], "M", lambda q: rbd.crba(self._tree, q))

    @cached_property
    def cs_bias(self) -> ca.Function:
        """bias(q, v) -> b: Coriolis and centrifugal terms, thesis (5.11)."""
        return self._function("bias", ["q", "v"], "b", lambda q, v: rbd.rnea(
            self._tree, q, v, ca.SX.zeros(self.nq), with_gravity=False))

    @cached_property
    def cs_gravity(self) -> ca.Function:
        """gravity(q) -> g, thesis (5.12)."""
        zero = ca.SX.zeros(self.nq)
        return self._function("gravity", ["q"], "g",
                              lambda q: rbd.rnea(self._tree, q, zero, zero))

    @cached_property
    def cs_rnea(self) -> ca.Function:
        """rnea(q, v, a) -> tau = M a + b + g, thesis (5.9)."""
        return self._function("rnea", ["q", "v", "a"], "tau",
                              lambda q, v, a: rbd.rnea(self._tree, q, v, a))

    @cached_property
    def cs_aba(self) -> ca.Function:
        """aba(q, v, tau) -> qdd solving (5.9), articulated-body algorithm."""
        return self._function("aba", ["q", "v", "tau"], "qdd",
                              lambda q, v, tau: rbd.aba(self._tree, q, v, tau))

    @cached_property
    def cs_aba_ext(self) -> ca.Function:
        """aba_ext(q, v, tau, f_tool) -> qdd = M⁻¹ (τ + J_P^(E)ᵀ f_tool − b − g).

        ``f_tool`` (3x1, {I} axes) is a pure force at the tool-frame origin, applied inside the
        articulated-body algorithm as a spatial force on the tool's parent body.
        """
        def build(q, v, tau, f_tool):
            pose = rbd.forward_kinematics(self._tree, q)[self._tool_body]
            wrench = rbd.point_force(pose, self._tool_point, f_tool)
            return rbd.aba(self._tree, q, v, tau, f_ext={self._tool_body: wrench})
        return self._function("aba_ext", ["q", "v", "tau", "f_tool"], "qdd", build)
