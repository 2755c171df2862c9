"""ANYpulator-ball task of thesis §5.3.2: strike a ball so that it rolls to a target in the plane.

Stage vector z_k = [q_r, q_o, q̇_r, q̇_o, τ (robot), λ] with q_o = (x_o, y_o) the ball's point
on the separating plane (§5.3.2).  The ball rolls without slip (5.26)–(5.35): pushed through
its centre by the normal force λ along n = (sin θ, −cos θ), its plane point accelerates by
5/(7m) λ n.  The tool may touch it at one point only, the back of its equator (5.36):
λψ = 0, λ(z_E − R) = 0.  No force decelerates the ball, so it is still rolling at T: the
terminal conditions put its centre in the target window with a bounded speed (≤ 1 m/s in
the thesis) and the arm at rest, held against gravity.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from planners.contact import PointPlaneContact
from planners.objects import ball as B
from planners.ocp import (INF, Constraint, Goal, Layout, ParamSet, Stage, bounded,
                          complementarity, eq, stack_bounds)
from planners.robot import RobotModel
from planners.tasks import arm_cost
from planners.tasks.arm import ArmTask
from planners.tasks.push_ball_config import BallConfig, PushBallConfig  # noqa: F401


class PushBall(ArmTask):
    """The task description consumed by planners.ocp.MultipleShooting (SPEC10 A)."""

    object_coordinates = ("x", "y")        # the ball's plane point (§5.3.2)
    goal = Goal(final_signals=("ball_x", "ball_y"), target_params=("target_x", "target_y"),
                window_param="window")
    residual_groups = {"complementarity": ("gap_force",), "restitution": ("restitution",),
                       "single_contact": ("contact_lateral", "contact_height",
                                          "contact_lateral_end", "contact_height_end")}
    gap_signals = ("phi",)
    staged_switch = "restitution"
    force_name = "lam"

    def __init__(self, robot: RobotModel, config: PushBallConfig, q_start, tool_radius: float):
        super().__init__(robot, config, q_start, tool_radius)
        nr = self.nr
        self.layout = Layout(nu=nr, nq=nr + 2, nv=nr + 2, nc=1, ne=0, force_names=("lam",))
        # Everything a user changes between experiments is a run-time parameter — ball, target,
        # direction θ, window, weights, horizon, tool radius, ε_N and the restitution switch —
        # so both protocols of §5.3.2 (θ = 0 and −π/6) share one compiled stage library.
        self.params = ParamSet(
            ("mass", "radius", "direction", "eps_n", "restitution", "target_x", "target_y",
             "window", "terminal_weight", "h", "tool_radius", "min_tool_height",
             "max_final_speed")
            + arm_cost.param_names(nr))
        q, p = ca.SX.sym("q", nr + 2), self.params.symbols()
        self.gap_p = ca.Function("phi", [q, p], [self._gap(q, p)])
        self.jn_p = ca.Function("J_N", [q, p], [ca.jacobian(self._gap(q, p), q)])  # ∂φ/∂q, AD

    # -- geometry --------------------------------------------------------------------------
    def _axes(self, p):
        """n and t of the separating plane in {I} (3-vectors), from the parameter θ."""
        theta = self._p(p, "direction")
        return (ca.vertcat(B.travel_normal(theta), 0), ca.vertcat(B.travel_tangent(theta), 0))

    def _gap(self, q, p):
        """φ of (5.19)–(5.20): the tool sphere's distance from the plane tangent to the ball."""
        q_r, q_o = q[:self.nr], q[self.nr:]
        n, _ = self._axes(p)
        return PointPlaneContact(self._p(p, "tool_radius")).gap(
            self.robot.cs_fk_tool(q_r), ca.vertcat(q_o, 0), n)

    def lateral(self, q, p):
        """ψ: the tool's offset along the plane from the ball's plane point (5.25)."""
        _, t = self._axes(p)
        return PointPlaneContact.lateral(self.robot.cs_fk_tool(q[:self.nr]),
                                         ca.vertcat(q[self.nr:], 0), t)

    def centre(self, q_o, p):
        return B.centre(q_o, self._p(p, "direction"), self._p(p, "radius"))

    def normal_velocity(self, q, v, p):
        """γ = J_N(q) q̇, the rate of change of the gap."""
        return ca.mtimes(self.jn_p(q, p), v)

    # -- Task protocol ---------------------------------------------------------------------
    def acceleration(self, s: Stage, p):
        """(5.15) for the arm by the articulated-body algorithm, (5.35) for the ball, coupled
        by J_Nᵀλ (its ball rows are n λ: the push along θ_desired)."""
        q_r, v_r = s.q[:self.nr], s.v[:self.nr]
        gen_force = ca.mtimes(self.jn_p(s.q, p).T, s.lam)       # J_Nᵀ λ on [q_r; q_o]
        a_r = self.robot.cs_aba(q_r, v_r, s.tau + gen_force[:self.nr])
        a_o = B.acceleration(gen_force[self.nr:], self._p(p, "mass"))
        return ca.vertcat(a_r, a_o)

    def point_constraints(self, s: Stage, p) -> list[Constraint]:
        q_r = s.q[:self.nr]
        phi, psi = self.gap_p(s.q, p), self.lateral(s.q, p)
        z_e = self.robot.cs_fk_tool(q_r)[2]
        lam = s.lam[0]
        return [
            bounded("gap", phi, 0.0, INF),                                   # φ ≥ 0 (4.2)
            bounded("tool_height", z_e - self._p(p, "min_tool_height"), 0.0, INF),  # §5.2
            complementarity("gap_force", phi * lam, ("gap", "lam")),         # φλ = 0 (4.2)
            # (5.36): one contact point only, on the ball's equator straight behind its centre
            complementarity("contact_lateral", lam * psi, ("lam",), two_sided=True),
            complementarity("contact_height", lam * (z_e - self._p(p, "radius")), ("lam",),
                            two_sided=True),
        ] + self._clearance(q_r, s.q[self.nr:], p)

    def _ball_box(self, p):
        r = self._p(p, "radius")
        return (2 * r, 2 * r, 2 * r)

    def _clearance(self, q_r, q_o, p) -> list[Constraint]:
        """The other links kept off the ball's bounding cube (conservative; none if the URDF
        gives them no collision primitives)."""
        if not self.clearance.capsules:
            return []
        n, _ = self._axes(p)
        d = self.clearance.distances(q_r, self.centre(q_o, p), n, self._ball_box(p))
        return [bounded("link_clearance", d, self.clearance.margin, INF)]

    def links_too_close(self, Z: np.ndarray) -> dict[str, float]:
        """Links other than the tool nearer to the ball's bounding cube than the margin along
        the stage values Z (N × nz), between the stages too: {link: distance}."""
        L, c = self.layout, self.config
        q = Z[:, L.slice("q")]
        R, theta = c.ball.radius, c.direction
        centres = q[:, self.nr:self.nr + 2] + R * B.travel_normal(theta)
        return self.clearance.check(q[:, :self.nr], centres, np.full(len(Z), theta),
                                    (2 * R, 2 * R, 2 * R))

    def interval_constraints(self, s: Stage, nxt: Stage, p) -> list[Constraint]:
        lam = s.lam[0]
        # Newton's restitution law through the transition function (4.19): γ_{k+1} = J_N(c_1) c_2.
        gamma_next = self.normal_velocity(nxt.q, nxt.v, p)
        gamma_now = self.normal_velocity(s.q, s.v, p)
        # (5.36) at the interval's end too: λ_k acts over [t_k, t_k+1] (zero-order hold) and
        # (4.19) keeps the tool on the ball until t_k+1 (γ_k+1 = 0), so the one contact point
        # must not wander off the equator behind the centre within the push (it would steer
        # the ball sideways, or strike above its centre and spin it)
        z_next = self.robot.cs_fk_tool(nxt.q[:self.nr])[2]
        return self.tool_contact_rows(s, nxt, p, gamma_now, gamma_next) + [
            complementarity("contact_lateral_end", lam * self.lateral(nxt.q, p), ("lam",),
                            two_sided=True),
            complementarity("contact_height_end", lam * (z_next - self._p(p, "radius")),
                            ("lam",), two_sided=True),
        ]

    def terminal_constraints(self, s: Stage, p) -> list[Constraint]:
        q_r, v_o = s.q[:self.nr], s.v[self.nr:]
        target = ca.vertcat(self._p(p, "target_x"), self._p(p, "target_y"))
        window = self._p(p, "window")
        offset = self.centre(s.q[self.nr:], p) - target
        v_max = self._p(p, "max_final_speed")
        return [
            bounded("window_low", offset + window, 0.0, INF),                # the ball in its
            bounded("window_high", window - offset, 0.0, INF),               # target window
            bounded("final_speed", v_max ** 2 - ca.dot(v_o, v_o), 0.0, INF),  # ‖v_N‖ ≤ 1 m/s
            eq("holding_torque", s.tau - self.robot.cs_gravity(q_r)),        # arm at rest, held
        ]

    def stage_cost(self, s: Stage, p):
        """(5.14): normalised torques and wrist velocities (weights/limits² from parameters)."""
        return arm_cost.effort(self.params, self.nr, s, p)

    def terminal_cost(self, s: Stage, p):
        """w ‖c_N − target‖²: the plan lands on the request, not on the window's edge."""
        target = ca.vertcat(self._p(p, "target_x"), self._p(p, "target_y"))
        d = self.centre(s.q[self.nr:], p) - target
        return self._p(p, "terminal_weight") * ca.dot(d, d)

    def signals(self, s: Stage, p) -> dict:
        tool = self.robot.cs_fk_tool(s.q[:self.nr])
        c = self.centre(s.q[self.nr:], p)
        v_o = s.v[self.nr:]
        return {"phi": self.gap_p(s.q, p), "psi": self.lateral(s.q, p),
                "gamma": self.normal_velocity(s.q, s.v, p),
                "tool_x": tool[0], "tool_y": tool[1], "tool_z": tool[2],
                "contact_height": tool[2] - self._p(p, "radius"),
                "ball_x": c[0], "ball_y": c[1], "ball_vx": v_o[0], "ball_vy": v_o[1],
                "ball_speed": ca.sqrt(ca.dot(v_o, v_o) + 1e-18)}

    def aim_from_start(self, values: dict, start_centre, stages: list[np.ndarray]) -> dict:
        """The push direction for a ball measured at rest at ``start_centre`` (e.g. displaced
        after planning): θ from there to the target (5.26)–(5.35) push the ball along n(θ)
        only, so with the planned θ its offset across n could not be undone), returned as the
        parameter override {"direction": θ}; the plane-point coordinates of every stage array
        in ``stages`` (N, nz) are re-expressed for that θ in place (the same centres, (5.36)'s
        separating plane turned with it)."""
        L, nr, R = self.layout, self.nr, values["radius"]
        th0 = values["direction"]
        d = np.array([values["target_x"], values["target_y"]]) - np.asarray(start_centre)[:2]
        if np.linalg.norm(d) < 1e-9:
            return {}
        th1 = float(np.arctan2(d[0], -d[1]))           # n(θ) = (sin θ, −cos θ) along d
        o = slice(L.slice("q").start + nr, L.slice("q").start + nr + 2)
        for Z in stages:
            c = Z[:, o] + R * B.travel_normal(th0)
            Z[:, o] = c - R * B.travel_normal(th1)
        return {"direction": th1}

    # -- problem instance ------------------------------------------------------------------
    def plane_start(self) -> np.ndarray:
        b = self.config.ball
        return B.plane_point(b.start, self.config.direction, b.radius)

    def parameter_values(self, **overrides) -> dict[str, float]:
        c, r = self.config, self.robot
        target = c.target()
        values = {"mass": c.ball.mass, "radius": c.ball.radius, "direction": c.direction,
                  "eps_n": c.epsilon_n, "restitution": 1.0 if c.restitution else 0.0,
                  "target_x": target[0], "target_y": target[1], "window": c.window,
                  "terminal_weight": c.terminal_weight,
                  "h": c.horizon / (c.stages - 1),         # thesis §5.2: h = T / (N − 1)
                  "tool_radius": self.tool_radius, "min_tool_height": c.min_tool_height,
                  "max_final_speed": c.max_final_speed}
        values.update(arm_cost.values(c, r))
        values.update(overrides)
        return values

    def initial_state(self) -> np.ndarray:
        return np.concatenate([self.q_start, self.plane_start(), np.zeros(self.nr + 2)])

    def max_force(self) -> float:
        """Upper bound on λ: the protocol's, or the push the ball takes without skidding on
        the slipperiest table it names (ball.table_friction), if lower."""
        c = self.config
        mu = c.ball.table_friction
        return c.max_contact_force if mu is None else min(
            c.max_contact_force, B.no_slip_force(c.ball.mass, mu))

    def variable_bounds(self, N: int, x_init: np.ndarray | None = None):
        """(N, nz) bounds: limits everywhere, x_init at stage 1; at stage N the arm at rest and
        no force (the ball's final speed is bounded by a terminal constraint instead)."""
        r, c, L = self.robot, self.config, self.layout
        x_init = self.initial_state() if x_init is None else np.asarray(x_init, float)
        lb, ub = stack_bounds(L, N, {
            "tau": (-r.tau_max, r.tau_max),
            "q": (np.r_[r.q_lower, -INF, -INF], np.r_[r.q_upper, INF, INF]),
            "v": (np.r_[-r.v_max, -INF, -INF], np.r_[r.v_max, INF, INF]),
            "lam": (0.0, self.max_force())})
        xs = slice(L.slice("q").start, L.slice("v").stop)
        lb[0, xs] = ub[0, xs] = x_init
        v_arm = slice(L.slice("v").start, L.slice("v").start + self.nr)
        lb[-1, v_arm] = ub[-1, v_arm] = 0.0
        lb[-1, L.slice("lam")] = ub[-1, L.slice("lam")] = 0.0
        return lb, ub

    def initial_guess(self, N: int, horizon: float, rng: np.random.Generator | None = None,
                      noise: float = 1.0, x_init: np.ndarray | None = None) -> np.ndarray:
        """The thesis's guess: boundary values interpolated linearly, plus seeded noise (§5.2)."""
        L, c = self.layout, self.config
        x0 = self.initial_state() if x_init is None else np.asarray(x_init, float)
        goal = B.plane_point(c.target(), c.direction, c.ball.radius)
        s = np.linspace(0.0, 1.0, N)
        Z = np.zeros((N, L.nz))
        qs = L.slice("q").start
        Z[:, L.slice("tau")] = np.asarray(self.robot.gravity(self.q_start))
        Z[:, qs:qs + self.nr] = x0[:self.nr]
        Z[:, qs + self.nr:qs + self.nr + 2] = (x0[self.nr:self.nr + 2]
                                               + np.outer(s, goal - x0[self.nr:self.nr + 2]))
        if rng is not None and noise > 0:
            scale = np.zeros(L.nz)
            scale[L.slice("tau")] = 1.0 * noise
            scale[qs:qs + self.nr] = 0.05 * noise
            scale[L.slice("v").start:L.slice("v").start + self.nr] = 0.2 * noise
            scale[L.slice("lam")] = 1.0 * noise
            Z = Z + rng.standard_normal(Z.shape) * scale
        lb, ub = self.variable_bounds(N, x0)
        return np.clip(Z, lb, ub)
