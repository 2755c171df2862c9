"""The robot arm: kinematics and dynamics of thesis §5.1, numerically (pinocchio) and in CasADi.

:class:`RobotModel` loads a fixed-base URDF, locks the joints that take no part in the task
(J6 of the ANYpulator, §5.2) with ``pinocchio.buildReducedModel`` and offers

* numeric evaluations through pinocchio (float64 numpy), and
* symbolic ``casadi.Function`` objects built from :mod:`planners.rbd`, created on first use
  and cached, for the trajectory optimiser.

Everything is in SI units and in the base frame {I} (the URDF root link).
"""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from functools import cached_property
from pathlib import Path
from types import MappingProxyType

import casadi as ca
import numpy as np
import pinocchio as pin

from planners import rbd
from planners.textfile import read_bytes

#: Ceilings on an actuated joint's URDF limits, per joint type (revolute: N·m and rad/s;
#: prismatic: N and m/s).  Above them the number is a placeholder for "unbounded" (1e308, 1e30),
#: not a drive, and as a bound of the NLP it is worse than none: IPOPT takes |bound| ≥ 1e19 as
#: infinite and squares of 1e308 overflow.  Physics, with a factor of 5-10 to spare:
#: * effort, revolute: the heaviest serial arm (FANUC M-2000iA/2300: 2.3 t payload at 3.7 m
#:   reach, ~11 t of arm) needs ~2e5 N·m at its shoulder (2300 kg · 9.81 m/s² · 3.7 m = 8e4 N·m
#:   for the payload alone); the ANYpulator's joints give 30 N·m, the UR5's 150 N·m;
#: * effort, prismatic: 1e6 N is a 100-tonne press cylinder; gantry axes give ~1e5 N;
#: * velocity, revolute: 1e3 rad/s is ~9500 rpm at the joint output, a bare motor shaft before
#:   its gearbox; the fastest arms (delta pickers) move their joints at ~30 rad/s;
#: * velocity, prismatic: linear motors reach ~10 m/s; 100 m/s is a bullet train.
MAX_EFFORT = {"revolute": 1e6, "prismatic": 1e6}
MAX_VELOCITY = {"revolute": 1e3, "prismatic": 1e2}
LIMIT_UNITS = {"revolute": ("N·m", "rad/s", "rad"), "prismatic": ("N", "m/s", "m")}
#: slack of the triangle inequality I_a ≤ I_b + I_c of the principal moments, relative to the
#: trace: a thin disc or a point mass off the axis meets it with equality, and a URDF writing
#: the moments to 3–4 significant digits may then exceed it by ~1e-4 of the trace (the UR5
#: wrist links of example-robot-data are 0.7 % inside it; garbage misses it by far more)
INERTIA_TOL = 1e-3
#: a RobotModelError's message is at most this long (UTF-8 bytes)
MAX_MESSAGE_BYTES = 1024
#: a URDF is read only if at most this large: the biggest of example-robot-data (a humanoid,
#: meshes referenced, not inlined) is ~0.3 MB
MAX_URDF_BYTES = 16 << 20


class RobotModelError(ValueError):
    """The URDF, a joint or frame name, a joint type or a limit cannot be used; ``option``
    names the constructor argument at fault, if one is."""

    def __init__(self, message: str, option: str | None = None):
        super().__init__(message)
        self.option = option


def _names(names) -> str:
    return ", ".join(names) if names else "(none)"


def _clip(text, n: int = 80) -> str:
    """A name or value from the URDF, as written but at most ``n`` characters."""
    text = str(text)
    return text if len(text) <= n else text[:n - 1] + "…"


def _number(raw) -> float:
    """A URDF attribute's number (NaN when missing or not a number: never allowed)."""
    try:
        return float(raw)
    except (TypeError, ValueError):
        return math.nan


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
        # the URDF's numbers first: pinocchio takes a negative mass, a NaN inertia or a zero
        # velocity limit without a word, and refuses an infinite one with no word of where
        self._check_urdf_values(list(actuated_joints))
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
        text = f"{self.urdf_path}: {message}"
        if len(text.encode()) > MAX_MESSAGE_BYTES:
            text = text.encode()[:MAX_MESSAGE_BYTES - 3].decode(errors="ignore") + "…"
        return RobotModelError(text, option)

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

    def _check_urdf_values(self, actuated: list[str]) -> None:
        """The URDF's numbers, before anything is built from them: every link's inertial and
        every actuated joint's limits (a name that is no joint is refused after loading)."""
        if not self.urdf_path.exists():
            raise self._error("URDF file not found")
        data = read_bytes(self.urdf_path, "URDF", MAX_URDF_BYTES,         # a file, bounded
                          lambda _src, _field, message: self._error(message))
        try:
            root = ET.fromstring(data)
        except ET.ParseError as exc:
            raise self._error(f"cannot parse URDF: {exc}") from None
        for link in root.findall("link"):       # urdfdom reads the <robot>'s children only
            inertial = link.find("inertial")
            if inertial is not None:
                self._check_inertial(_clip(link.get("name")), inertial)
        joints = {j.get("name"): j for j in root.findall("joint")}
        for name in actuated:
            joint = joints.get(name)
            kind = None if joint is None else joint.get("type")
            if kind in LIMIT_UNITS:             # other types are refused by their type later
                self._check_limits(name, kind, joint.find("limit"))

    def _check_inertial(self, link: str, inertial) -> None:
        """Mass finite and > 0; inertia finite, positive definite, principal moments meeting
        the triangle inequality.  Mass 0 with a zero inertia is a massless frame (the tool0 and
        ee_link of example-robot-data's UR5), as a link without <inertial> is."""
        mass_el = inertial.find("mass")
        raw_mass = None if mass_el is None else mass_el.get("value")
        mass = _number(raw_mass)
        el = inertial.find("inertia")
        keys = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
        raw = {k: None if el is None else el.get(k) for k in keys}
        v = {k: _number(raw[k]) for k in keys}
        written = " ".join(f"{k}={_clip(raw[k], 24)}" for k in keys)
        where = f"link '{link}' <inertial>"
        massless = "a link without <inertial>, or mass 0 with a zero inertia, is a massless frame"
        if not math.isfinite(mass) or mass < 0:
            raise self._error(f"{where} <mass value>: {_clip(raw_mass, 40)!r}; allowed: a finite "
                              f"number > 0 kg ({massless})")
        if not all(math.isfinite(x) for x in v.values()):
            raise self._error(f"{where} <inertia>: {written}; allowed: six finite numbers "
                              "[kg·m²]")
        if mass == 0:
            if any(x != 0 for x in v.values()):
                raise self._error(f"{where} <mass value>: 0 with a non-zero inertia ({written});"
                                  f" allowed: a finite number > 0 kg ({massless})")
            return
        inertia = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]],
                            [v["ixz"], v["iyz"], v["izz"]]])
        moments = np.linalg.eigvalsh(inertia)               # ascending
        shown = ", ".join(f"{m:.4g}" for m in moments)
        if not moments[0] > 0:
            raise self._error(f"{where} <inertia>: {written} is not positive definite "
                              f"(principal moments {shown}); allowed: a tensor with every "
                              "principal moment > 0 kg·m²")
        if moments[2] > moments[0] + moments[1] + INERTIA_TOL * moments.sum():
            raise self._error(f"{where} <inertia>: {written} has principal moments {shown}, "
                              "breaking the triangle inequality; allowed: each at most the sum "
                              "of the other two (no rigid body has a larger one)")

    def _check_limits(self, joint: str, kind: str, limit) -> None:
        """Effort and velocity finite, > 0 and below the ceiling of the joint type; position
        limits finite with lower < upper."""
        torque, speed, length = LIMIT_UNITS[kind]
        where = f"joint '{_clip(joint)}' ({kind}) <limit"
        if limit is None:
            raise self._error(f"{where}>: missing; allowed: <limit lower upper effort velocity> "
                              "with finite numbers")
        for attr, ceiling, unit in (("effort", MAX_EFFORT[kind], torque),
                                    ("velocity", MAX_VELOCITY[kind], speed)):
            raw = limit.get(attr)
            x = _number(raw)
            if not (math.isfinite(x) and 0 < x <= ceiling):
                raise self._error(f"{where} {attr}>: {_clip(raw, 40)!r}; allowed: a finite "
                                  f"number > 0 and ≤ {ceiling:g} {unit} (above it, a placeholder "
                                  "for unbounded, not a drive)")
        raw_lo, raw_hi = limit.get("lower"), limit.get("upper")
        lo, hi = _number(raw_lo), _number(raw_hi)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise self._error(f"{where} lower upper>: {_clip(raw_lo, 40)!r}, "
                              f"{_clip(raw_hi, 40)!r}; allowed: finite numbers [{length}] with "
                              "lower < upper")

    def _reduce(self, full, locked: dict[str, float]):
        q_ref = pin.neutral(full)
        for name, value in locked.items():
            joint = full.joints[full.getJointId(name)]
            if joint.nq != 1:
                raise self._error(f"locked joint '{name}' has {joint.nq} configuration "
                                  f"variables; only 1-DoF joints can be locked at a value")
            lo, hi = full.lowerPositionLimit[joint.idx_q], full.upperPositionLimit[joint.idx_q]
            if not lo <= float(value) <= hi:
                unit = LIMIT_UNITS["prismatic" if joint.shortname().startswith("JointModelP")
                                   else "revolute"][2]
                raise self._error(f"locked joint '{name}' at {float(value):g} {unit} is outside "
                                  f"its URDF limits ({lo:g} … {hi:g} {unit})", "locked_joints")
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
