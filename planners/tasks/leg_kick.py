"""Leg kicks ball (thesis §4.4): a Capler-Leg-like planar leg kicks a ball to a target.

q = [y_body, q_hip, q_knee, x_ball]: the body slides on a vertical rail (free, unactuated),
hip and knee are actuated (τ ∈ R²), the ball rolls on the ground without slipping, so a
horizontal force F moves its centre with ẍ = F / (7m/5) (the rolling factor of (5.26)–(5.35)).
Stage vector z_k = [q, q̇, τ, λ_ground, λ_ball].

Two frictionless contacts, each with φ ≥ 0, λ ≥ 0, φλ = 0 (4.2) and Newton's law (4.19) with
ε_N = 0 (the modified CIO of §4.3):
- foot–ground: φ_g = y_foot − r_foot ("simply the height of the foot", §4.4);
- foot–ball: φ_b = ‖p_foot − c_ball‖ − R − r_foot, the force along the centre line.
The ground has no friction, and the foot must keep a zero tangential velocity while it
touches the ground (§4.4): λ_g ẋ_foot = 0 at both ends of every interval.  The ball may not be
lifted by the kick (its vertical push at most its weight).  Cost: Σ h τᵀτ/τ_max² (energy) and
w (x_ball,N − x_target)², x_ball,N within ± window of the target.

§4.4 integrated with one explicit-Euler step per interval; the transcription's step
(planners.ocp.MultipleShooting.transition) is semi-implicit Euler (5.16), with substeps = 1
by default: the same order, and the contact conditions (4.19) keep their meaning.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from planners.ocp import INF, Constraint, ParamSet, Stage, bounded, complementarity, stack_bounds
from planners.planar import Link, PlanarChain
from planners.tasks.leg_kick_config import LegKickConfig
from planners.tasks.planar_common import Goal, layout

#: rolling without slip: a force through the centre accelerates a solid ball as 7m/5 (5.26),
#: planners.objects.ball.effective_mass's number.  Not that function: it computes m/(5/7),
#: which rounds differently in the generated code, and from the guess the protocol planned
#: then (seed 0, before its solver.seed_offset) IPOPT found no feasible leg plan
#: (tests/test_planar.py, measured 2026-12-15) — the plan is that fragile; not re-tried since
ROLLING_MASS_FACTOR = 7.0 / 5.0


def leg_chain(cfg: LegKickConfig) -> PlanarChain:
    """Body on a vertical rail at x = 0, thigh and shank hanging along −y at q = 0."""
    links = tuple(Link(l, m, l / 2, m * l * l / 12) for l, m in
                  zip(cfg.segment_lengths, cfg.segment_masses))
    return PlanarChain(links, base=(0.0, 0.0), base_angle=-math.pi / 2, vertical_base=True,
                       base_mass=cfg.body_mass)


class LegKick:
    """The task description consumed by planners.ocp.MultipleShooting (SPEC10 A)."""

    nr = 3
    joint_names = ("body_y", "hip", "knee")
    object_coordinates = ("ball_x",)
    force_name = "lam_ball"
    gap_signals = ("phi", "phi_ground")
    residual_groups = {"complementarity": ("gap_force_ground", "gap_force_ball"),
                       "restitution": ("restitution_ground", "restitution_ball"),
                       "no_slip": ("no_slip", "no_slip_next")}
    staged_switch = "restitution"
    goal = Goal(final_signals=("ball_x",), target_params=("target_x",), window_param="window")

    def __init__(self, robot, config: LegKickConfig, q_start=None, tool_radius=None):
        if robot is not None:
            raise ValueError("leg_kick is its own robot: the protocol has no robot section")
        self.config = c = config
        self.chain = leg_chain(c)
        self.layout = layout(nu=2, nq=4, nc=2, extra_names=(),
                             force_names=("lam_ground", "lam_ball"))
        self.params = ParamSet(("h", "gravity", "ball_mass", "ball_radius", "foot_radius",
                                "target_x", "window", "terminal_weight", "restitution",
                                "ground_restitution", "torque_cost", "impact_speed"))
        q, p = ca.SX.sym("q", 4), self.params.symbols()
        gaps = self._gaps(q, p)
        self._gap_fn = ca.Function("phi", [q, p], [gaps])
        self._jn = ca.Function("J_N", [q, p], [ca.jacobian(gaps, q)])
        self._foot_jac = ca.Function("J_foot", [q], [ca.jacobian(self.chain.tip(q[:3]), q)])

    def _p(self, p, name):
        return p[self.params.index(name)]

    # -- geometry ------------------------------------------------------------------------------
    def foot(self, q):
        return self.chain.tip(q[:3])

    def _gaps(self, q, p):
        foot, r_f = self.foot(q), self._p(p, "foot_radius")
        centre = ca.vertcat(q[3], self._p(p, "ball_radius"))
        phi_g = foot[1] - r_f
        phi_b = ca.norm_2(foot - centre) - self._p(p, "ball_radius") - r_f
        return ca.vertcat(phi_g, phi_b)

    def _ball_normal(self, q, p):
        """Unit vector from the ball centre to the foot."""
        d = self.foot(q) - ca.vertcat(q[3], self._p(p, "ball_radius"))
        return d / ca.norm_2(d)

    def foot_velocity(self, q, v):
        return ca.mtimes(self._foot_jac(q), v)

    # -- Task protocol ---------------------------------------------------------------------------
    def acceleration(self, s: Stage, p):
        """(4.1): M(q)q̈ + b + g = Sᵀτ + J_Nᵀλ for the leg; 7m/5 ẍ_ball = J_Nᵀλ for the ball."""
        gen = ca.mtimes(self._jn(s.q, p).T, s.lam)
        Q = gen[:3] + ca.vertcat(0, s.tau)
        a_leg = self.chain.forward_dynamics(s.q[:3], s.v[:3], Q, self._p(p, "gravity"))
        a_ball = gen[3] / (ROLLING_MASS_FACTOR * self._p(p, "ball_mass"))
        return ca.vertcat(a_leg, a_ball)

    def point_constraints(self, s: Stage, p) -> list[Constraint]:
        phi = self._gap_fn(s.q, p)
        lam_g, lam_b = s.lam[0], s.lam[1]
        knee = self.chain.poses(s.q[:3])[1][0]
        n = self._ball_normal(s.q, p)
        return [
            bounded("gap_ground", phi[0], 0.0, INF),
            bounded("gap_ball", phi[1], 0.0, INF),
            complementarity("gap_force_ground", phi[0] * lam_g, ("gap_ground", "lam")),
            complementarity("gap_force_ball", phi[1] * lam_b, ("gap_ball", "lam")),
            bounded("knee_height", knee[1], 0.0, INF),
            # the kick may press the ball down, not lift it: −λ_b n_y ≤ m g
            bounded("ball_not_lifted", self._p(p, "ball_mass") * self._p(p, "gravity")
                    + lam_b * n[1], 0.0, INF),
            # impact speed: a gap closing within one step closes at most at v_c (the gap
            # predicted by an explicit step, φ + h γ, stays ≥ −h v_c) — the plan may not hide an
            # impact's braking inside one interval, which a time-stepping simulation cannot
            bounded("approach_speed", phi + self._p(p, "h") * (
                ca.mtimes(self._jn(s.q, p), s.v) + self._p(p, "impact_speed")), 0.0, INF),
            complementarity("no_slip", lam_g * self.foot_velocity(s.q, s.v)[0], ("lam",),
                            two_sided=True),
        ]

    def interval_constraints(self, s: Stage, nxt: Stage, p) -> list[Constraint]:
        gamma_next = ca.mtimes(self._jn(nxt.q, p), nxt.v)
        on = self._p(p, "restitution")
        on_ground = on * self._p(p, "ground_restitution")
        return [
            complementarity("restitution_ground", on_ground * s.lam[0] * gamma_next[0], ("lam",),
                            two_sided=True),
            complementarity("restitution_ball", on * s.lam[1] * gamma_next[1], ("lam",),
                            two_sided=True),
            complementarity("no_slip_next", s.lam[0] * self.foot_velocity(nxt.q, nxt.v)[0],
                            ("lam",), two_sided=True),
        ]

    def terminal_constraints(self, s: Stage, p) -> list[Constraint]:
        off = s.q[3] - self._p(p, "target_x")
        w = self._p(p, "window")
        return [bounded("window_low", off + w, 0.0, INF),
                bounded("window_high", w - off, 0.0, INF)]

    def stage_cost(self, s: Stage, p):
        return self._p(p, "torque_cost") * ca.dot(s.tau, s.tau)

    def terminal_cost(self, s: Stage, p):
        off = s.q[3] - self._p(p, "target_x")
        return self._p(p, "terminal_weight") * off * off

    def signals(self, s: Stage, p) -> dict:
        phi = self._gap_fn(s.q, p)
        foot = self.foot(s.q)
        vf = self.foot_velocity(s.q, s.v)
        gamma = ca.mtimes(self._jn(s.q, p), s.v)
        return {"phi": phi[1], "phi_ground": phi[0], "gamma": gamma[1],
                "gamma_ground": gamma[0], "foot_x": foot[0], "foot_y": foot[1],
                "foot_vx": vf[0], "tool_x": foot[0], "tool_y": foot[1],
                "body_y": s.q[0], "ball_x": s.q[3]}

    def links_too_close(self, Z) -> dict[str, float]:
        return {}

    # -- problem instance ------------------------------------------------------------------------
    def parameter_values(self, **overrides) -> dict[str, float]:
        c = self.config
        values = {"h": c.h, "gravity": c.gravity, "ball_mass": c.ball_mass,
                  "ball_radius": c.ball_radius, "foot_radius": c.foot_radius,
                  "target_x": c.target_x, "window": c.window,
                  "terminal_weight": c.terminal_weight,
                  "restitution": 1.0 if c.restitution else 0.0,
                  "ground_restitution": 1.0 if c.ground_restitution else 0.0,
                  "torque_cost": 1.0 / c.torque_limit ** 2,
                  "impact_speed": c.impact_speed}
        values.update(overrides)
        return values

    def standing_height(self, q_joints) -> float:
        """Body height with the foot on the ground at the given hip and knee angles."""
        l1, l2 = self.config.segment_lengths
        q1, q2 = q_joints
        return l1 * math.cos(q1) + l2 * math.cos(q1 + q2) + self.config.foot_radius

    def initial_state(self) -> np.ndarray:
        c = self.config
        return np.r_[self.standing_height(c.q_start), c.q_start, c.ball_start, np.zeros(4)]

    def variable_bounds(self, N: int, x_init=None):
        c, L = self.config, self.layout
        x_init = self.initial_state() if x_init is None else np.asarray(x_init, float)
        vm = c.velocity_limit
        lb, ub = stack_bounds(L, N, {
            "q": ([c.body_height_range[0], *c.q_min, -INF],
                  [c.body_height_range[1], *c.q_max, INF]),
            "v": ([-INF, -vm, -vm, -INF], [INF, vm, vm, INF]),
            "tau": (-c.torque_limit, c.torque_limit), "lam": (0.0, c.max_contact_force)})
        xs = slice(L.slice("q").start, L.slice("v").stop)
        lb[0, xs] = ub[0, xs] = x_init
        ball = L.slice("lam").start + 1
        ub[:, ball] = min(c.max_contact_force, c.max_ball_force)
        lb[-1, L.slice("lam")] = ub[-1, L.slice("lam")] = 0.0
        return lb, ub

    def initial_guess(self, N: int, horizon: float, rng=None, noise: float = 1.0,
                      x_init=None) -> np.ndarray:
        """Standing still on the ground carrying the weight, the ball interpolated linearly to
        the target (§4.4: "a linear interpolation of the boundary variables"), seeded noise."""
        c, L = self.config, self.layout
        x0 = self.initial_state() if x_init is None else np.asarray(x_init, float)
        s = np.linspace(0.0, 1.0, N)
        Z = np.zeros((N, L.nz))
        q, v, lam = L.slice("q"), L.slice("v"), L.slice("lam")
        Z[:, q.start:q.start + 3] = x0[:3]
        Z[:, q.start + 3] = x0[3] + s * (c.target_x - x0[3])
        Z[:, v.start + 3] = (c.target_x - x0[3]) / horizon
        weight = (c.body_mass + sum(c.segment_masses)) * c.gravity
        Z[:, lam.start] = weight
        if rng is not None and noise > 0:
            Z[:, q.start + 1:q.start + 3] += 0.05 * noise * rng.standard_normal((N, 2))
            Z[:, L.slice("tau")] += 0.2 * noise * rng.standard_normal((N, 2))
        lb, ub = self.variable_bounds(N, x0)
        return np.clip(Z, lb, ub)
