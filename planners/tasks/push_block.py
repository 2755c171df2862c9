"""ANYpulator-block task of chapter 6: strike a block so that it slides into a target window.

Stage vector z_k = [q_r, q_o, q̇_r, q̇_o, τ (robot), λ, F_f].  The constraints are those of
§5.2 and §6.1; complementarity products are declared as such and relaxed by the transcription.
Beyond the thesis (issue 25): two friction coefficients, μ_s at breakaway and μ_k sliding, and
a drive model (planners.tasks.drive), so τ is the commanded torque; both as run-time
parameters whose defaults (μ_k = μ_s, the ideal drive) give today's constraint values exactly.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from planners.contact import PointPlaneContact
from planners.objects.block import GRAVITY, Block, push_normal
from planners.ocp import (INF, Constraint, Goal, Layout, ParamSet, Stage, bounded,
                          complementarity, eq, stack_bounds)
from planners.robot import RobotModel
from planners.tasks import arm_cost, drive
from planners.tasks.arm import ArmTask
from planners.tasks.push_block_config import BlockConfig, PushBlockConfig  # noqa: F401


class PushBlock(ArmTask):
    """The task description consumed by planners.ocp.MultipleShooting and the generic core
    (the members of planners.ocp.Task)."""

    #: the outcome: the block centre (x, y) at the last stage, against (target_x, target_y)
    #: within ± window on both axes (§6.2)
    goal = Goal(("block_x", "block_y"), ("target_x", "target_y"), "window")
    #: plan residual → constraints it reports (planners.problem.residuals adds dynamics, min_gap,
    #: other, bounds): φλ (4.2), Newton's law (4.19), Coulomb friction (6.3)
    residual_groups = {"complementarity": ("gap_force",), "restitution": ("restitution",),
                       "friction": ("friction", "breakaway", "slide_direction")}
    gap_signals = ("phi",)                 # φ ≥ 0 (4.2)
    staged_switch = "restitution"          # §6.1: solved without (4.19) first, then with it
    force_name = "lam"

    def __init__(self, robot: RobotModel, config: PushBlockConfig, q_start, tool_radius: float):
        super().__init__(robot, config, q_start, tool_radius)
        self.block = Block(*config.block.size)
        self.contact = PointPlaneContact(tool_radius)
        nr = self.nr
        self.object_coordinates = tuple(self.block.q_names)
        # λ is the tool's normal force on the face; the one extra is the table friction F_f
        # (plan array "friction")
        self.layout = Layout(nu=nr, nq=nr + 3, nv=nr + 3, nc=1, ne=1, force_names=("lam",),
                             extra_names=("friction",))
        # Everything a user changes between experiments is a run-time parameter, so one compiled
        # stage library serves every block, target, weight and horizon of this structure; only
        # the robot, N, the sub-steps and which constraints exist are baked into the code.
        self.params = ParamSet(
            ("mu_s", "mass", "eps_n", "restitution", "target_x", "target_y", "window",
             "terminal_weight", "h", "length", "width", "height", "tool_radius",
             "min_tool_height")
            + arm_cost.param_names(nr)
            # appended, so the vector of a plan without them is a prefix of today's
            + ("mu_k",) + drive.param_names(nr))
        q, p = ca.SX.sym("q", nr + 3), self.params.symbols()
        self.gap_p = ca.Function("phi", [q, p], [self._gap(q, p)])
        self.gap_fn = ca.Function("phi", [q], [self.gap_p(q, self.params.vector(
            self.parameter_values()))])                   # numeric: the configured tool radius
        self.jn_fn = ca.Function("J_N", [q], [ca.jacobian(self._gap(q, p), q)])  # ∂φ/∂q by AD

    # -- geometry --------------------------------------------------------------------------
    def _split_q(self, q):
        return q[:self.nr], q[self.nr:]

    def _block(self, p) -> Block:
        """The block with its size from the parameter vector (symbolic in the NLP)."""
        return Block(self._p(p, "length"), self._p(p, "width"), self._p(p, "height"))

    def _gap(self, q, p):
        q_r, q_o = self._split_q(q)
        n, _ = self.block.axes(q_o)
        return PointPlaneContact(self._p(p, "tool_radius")).gap(
            self.robot.cs_fk_tool(q_r), self.block.face_point(q_o), n)

    def lateral(self, q):
        q_r, q_o = self._split_q(q)
        _, t = self.block.axes(q_o)
        return self.contact.lateral(self.robot.cs_fk_tool(q_r), self.block.face_point(q_o), t)

    def normal_velocity(self, q, v):
        """γ = J_N(q) q̇, the rate of change of the gap."""
        return ca.mtimes(self.jn_fn(q), v)

    # -- Task protocol ---------------------------------------------------------------------
    def applied_torque(self, tau, v_r, p):
        """What the drives put on the joints for the commanded τ (planners.tasks.drive)."""
        return drive.applied_torque(self.params, self.nr, tau, v_r, p)

    def acceleration(self, s: Stage, p):
        """(5.15): arm by the articulated-body algorithm, block by (6.1), coupled by J_Nᵀλ;
        the arm's joint torque is the drives' response to the commanded τ."""
        q_r, q_o = self._split_q(s.q)
        v_r, v_o = s.v[:self.nr], s.v[self.nr:]
        gen_force = ca.mtimes(self.jn_fn(s.q).T, s.lam)          # J_Nᵀ λ on [q_r; q_o]
        a_r = self.robot.cs_aba(q_r, v_r, self.applied_torque(s.tau, v_r, p)
                                + gen_force[:self.nr])
        mass = p[self.params.index("mass")]
        a_o = self.block.acceleration(q_o, v_o, gen_force[self.nr:], s.extra[0], mass)
        return ca.vertcat(a_r, a_o)

    def point_constraints(self, s: Stage, p) -> list[Constraint]:
        q_r, q_o = self._split_q(s.q)
        phi = self.gap_p(s.q, p)
        psi = self.lateral(s.q)
        z_e = self.robot.cs_fk_tool(q_r)[2]
        lam, f_f = s.lam[0], s.extra[0]
        mass = p[self.params.index("mass")]
        b, r = self._block(p), self._p(p, "tool_radius")
        # No tipping about the leading bottom edge, moments in the block's accelerating frame:
        # push λ at height z_E against gravity at L/2 and the inertial force m a = λ − F_f at H/2.
        tipping = mass * GRAVITY * b.length / 2 + (lam - f_f) * b.height / 2 - lam * z_e
        return [
            bounded("gap", phi, 0.0, INF),                                   # φ ≥ 0 (4.2)
            bounded("tool_height", z_e - self._p(p, "min_tool_height"), 0.0, INF),  # §5.2
            complementarity("gap_force", phi * lam, ("gap", "lam")),                         # φλ = 0 (4.2)
            # (6.4), with the whole spherical head on the face (not on its top edge)
            bounded("face_height", lam * (b.height - r - z_e), 0.0, INF),
            bounded("face_width", lam * ((b.width / 2) ** 2 - psi ** 2), 0.0, INF),
            bounded("no_tipping", tipping, 0.0, INF),
        ] + self._clearance(q_r, q_o, p)

    def _clearance(self, q_r, q_o, p) -> list[Constraint]:
        """Minimum distance of the other links from the block (none if the URDF gives them no
        collision primitives); the block's size from the parameters."""
        if not self.clearance.capsules:
            return []
        b = self._block(p)
        d = self.clearance.distances(q_r, b.centre(q_o), b.axes(q_o)[0],
                                     (b.length, b.width, b.height))
        return [bounded("link_clearance", d, self.clearance.margin, INF)]

    def links_too_close(self, Z: np.ndarray) -> dict[str, float]:
        """Links other than the tool nearer to the block than the margin along the stage
        values Z (N × nz), between the stages too, by forward kinematics: {link: distance}."""
        L, b = self.layout, self.block
        q = Z[:, L.slice("q")]
        yaw = q[:, self.nr + 2]
        centres = q[:, self.nr:self.nr + 2] + 0.5 * b.length * np.c_[np.sin(yaw), -np.cos(yaw)]
        return self.clearance.check(q[:, :self.nr], centres, yaw, (b.length, b.width, b.height))

    def interval_constraints(self, s: Stage, nxt: Stage, p) -> list[Constraint]:
        q_r, q_o = self._split_q(s.q)
        lam, f_f = s.lam[0], s.extra[0]
        ix = self.params.index
        mass = p[ix("mass")]
        # Newton's restitution law through the transition function (4.19): γ_{k+1} = J_N(c_1) c_2.
        gamma_next = self.normal_velocity(nxt.q, nxt.v)
        gamma_now = self.normal_velocity(s.q, s.v)
        # Coulomb friction (6.3) on the velocity at the end of the interval, the time-stepping form:
        # the block either ends the interval sliding with F_f = μ m g, or at rest with F_f fixed
        # by the dynamics (F_f = λ + m v_k / h ≤ μ m g, so the fourth product of (6.3) is
        # implied).  With two coefficients μ is the one of the interval's start: μ_s from rest
        # (the breakaway of §6.1), μ_k once sliding (Block.friction_coefficient, smoothed over
        # v_ε); so a block at rest breaks away at μ_s m g and then slides at μ_k m g, and a
        # sliding block stops when the force to stop it within h is at most μ_k m g.  The rows,
        # factors and bounds are (6.3)'s as before; μ_k = μ_s gives their values exactly.
        n, t = self.block.axes(q_o)
        v_dir = ca.dot(n[:2], s.v[self.nr:self.nr + 2])
        v_dir_next = ca.dot(n[:2], nxt.v[self.nr:self.nr + 2])
        mu = self.block.friction_coefficient(p[ix("mu_s")], p[ix("mu_k")], v_dir)
        slack = self.block.breakaway_force(mu, mass) - f_f
        # No tangential tool motion while in contact (6.5), along z and along the face.
        v_tool = ca.mtimes(self.robot.cs_jac_tool(q_r), s.v[:self.nr])
        v_face = ca.vertcat(s.v[self.nr:self.nr + 2], 0)
        psi = self.lateral(s.q)
        return self.tool_contact_rows(s, nxt, p, gamma_now, gamma_next) + [
            bounded("slide_direction", v_dir_next, 0.0, INF),
            bounded("breakaway", slack, 0.0, INF),
            complementarity("friction", v_dir_next * slack, ("slide_direction", "breakaway")),
            # (6.1) with q̇_o3 = 0, and no tangential tool motion in contact (6.5)
            complementarity("no_rotation", lam * psi, ("lam",), two_sided=True),
            complementarity("tangential_z", lam * v_tool[2], ("lam",), two_sided=True),
            complementarity("tangential_face", lam * ca.dot(t, v_tool - v_face), ("lam",),
                            two_sided=True),
        ]

    def terminal_constraints(self, s: Stage, p) -> list[Constraint]:
        q_r, q_o = self._split_q(s.q)
        ix = self.params.index
        target = ca.vertcat(p[ix("target_x")], p[ix("target_y")])
        window = p[ix("window")]
        offset = self._block(p).centre(q_o) - target
        return [
            bounded("window_low", offset + window, 0.0, INF),                # relaxed terminal
            bounded("window_high", window - offset, 0.0, INF),               # conditions §5.3.1
            # arm at rest (q̇_N = 0 by its bounds: no drive friction), held by the drives
            eq("holding_torque", self.applied_torque(s.tau, ca.DM.zeros(self.nr), p)
               - self.robot.cs_gravity(q_r)),
        ]

    def stage_cost(self, s: Stage, p):
        """(5.14): normalised torques and wrist velocities (weights/limits² from parameters)."""
        return arm_cost.effort(self.params, self.nr, s, p)

    def terminal_cost(self, s: Stage, p):
        """Where the plan lands: w ‖c_N − target‖², so plans land on the request, not the edge."""
        ix = self.params.index
        target = ca.vertcat(p[ix("target_x")], p[ix("target_y")])
        d = self._block(p).centre(s.q[self.nr:]) - target
        return p[ix("terminal_weight")] * ca.dot(d, d)

    def signals(self, s: Stage, p) -> dict:
        q_r, q_o = self._split_q(s.q)
        tool = self.robot.cs_fk_tool(q_r)
        centre = self._block(p).centre(q_o)
        return {"phi": self.gap_p(s.q, p), "psi": self.lateral(s.q),
                "gamma": self.normal_velocity(s.q, s.v),
                "tool_x": tool[0], "tool_y": tool[1], "tool_z": tool[2],
                "block_x": centre[0], "block_y": centre[1]}

    # -- problem instance ------------------------------------------------------------------
    def face_start(self) -> np.ndarray:
        b = self.config.block
        xy = np.asarray(b.start) - 0.5 * self.block.length * push_normal(b.yaw)[:2]
        return np.array([xy[0], xy[1], b.yaw])

    def parameter_values(self, **overrides) -> dict[str, float]:
        c, r = self.config, self.robot
        target = c.target()
        values = {"mu_s": c.block.mu_s, "mass": c.block.mass, "eps_n": c.epsilon_n,
                  "restitution": 1.0 if c.restitution else 0.0, "target_x": target[0],
                  "target_y": target[1], "window": c.window, "terminal_weight": c.terminal_weight,
                  "h": c.horizon / (c.stages - 1),         # thesis §5.2: h = T / (N − 1)
                  "length": self.block.length, "width": self.block.width,
                  "height": self.block.height, "tool_radius": self.contact.radius,
                  "min_tool_height": c.min_tool_height}
        values.update(arm_cost.values(c, r))
        values["mu_k"] = c.block.kinetic
        values.update(drive.values(c.drive, self.nr))
        values.update(overrides)
        return values

    def implied_parameters(self, given: dict) -> dict[str, float]:
        """The values a plan written before μ_k and the drive model were parameters was solved
        with (planners.verify fills in what such a plan lacks): μ_k = its μ_s, the ideal drive."""
        out = drive.ideal(self.nr)
        if "mu_s" in given:
            out["mu_k"] = given["mu_s"]
        return out

    def initial_state(self) -> np.ndarray:
        return np.concatenate([self.q_start, self.face_start(), np.zeros(self.nr + 3)])

    def variable_bounds(self, N: int, x_init: np.ndarray | None = None):
        """(N, nz) bounds: limits everywhere, x_init at stage 1, rest and no force at stage N."""
        r, c, L = self.robot, self.config, self.layout
        x_init = self.initial_state() if x_init is None else np.asarray(x_init, float)
        yaw = x_init[self.nr + 2]
        q_lo = np.r_[r.q_lower, -INF, -INF, yaw]
        q_hi = np.r_[r.q_upper, INF, INF, yaw]
        v_lo = np.r_[-r.v_max, -INF, -INF, 0.0]
        v_hi = np.r_[r.v_max, INF, INF, 0.0]
        lb, ub = stack_bounds(L, N, {
            "tau": (-r.tau_max, r.tau_max), "q": (q_lo, q_hi), "v": (v_lo, v_hi),
            "lam": (0.0, c.max_contact_force), "extra": (0.0, INF)})
        xs = slice(L.slice("q").start, L.slice("v").stop)
        lb[0, xs] = ub[0, xs] = x_init
        v = L.slice("v")
        lb[-1, v] = ub[-1, v] = 0.0                       # arm and block at rest at the end
        for name in ("lam", "extra"):
            lb[-1, L.slice(name)] = ub[-1, L.slice(name)] = 0.0
        return lb, ub

    def initial_guess(self, N: int, horizon: float, rng: np.random.Generator | None = None,
                      noise: float = 1.0, x_init: np.ndarray | None = None) -> np.ndarray:
        """The thesis's guess: boundary values interpolated linearly, plus seeded noise (§5.2)."""
        L = self.layout
        x0 = self.initial_state() if x_init is None else np.asarray(x_init, float)
        target = self.config.target()
        n = push_normal(x0[self.nr + 2])[:2]
        face_goal = target - 0.5 * self.block.length * n
        s = np.linspace(0.0, 1.0, N)
        Z = np.zeros((N, L.nz))
        Z[:, L.slice("tau")] = np.asarray(self.robot.gravity(self.q_start))
        Z[:, L.slice("q")][:, :self.nr] = self.q_start
        Z[:, L.slice("q").start + self.nr:L.slice("q").start + self.nr + 2] = (
            x0[self.nr:self.nr + 2] + np.outer(s, face_goal - x0[self.nr:self.nr + 2]))
        Z[:, L.slice("q").start + self.nr + 2] = x0[self.nr + 2]
        Z[:, L.slice("extra")] = 0.0
        if rng is not None and noise > 0:
            scale = np.zeros(L.nz)
            scale[L.slice("tau")] = 1.0 * noise
            scale[L.slice("q")][:self.nr] = 0.05 * noise
            scale[L.slice("v")][:self.nr] = 0.2 * noise
            scale[L.slice("lam")] = 1.0 * noise
            # drawn in the stage order of earlier versions ([τ, q, q̇, λ, F_f]): a seed keeps
            # meaning the same guess as in the recorded benchmarks
            draw, noise_z = rng.standard_normal(Z.shape), np.empty(Z.shape)
            noise_z[:, np.concatenate([np.arange(L.nz)[L.slice(b)] for b in
                                       ("tau", "q", "v", "lam", "extra")])] = draw
            Z = Z + noise_z * scale
        lb, ub = self.variable_bounds(N, x0)
        return np.clip(Z, lb, ub)
