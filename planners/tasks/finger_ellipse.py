"""Finger rolls ellipse (thesis §4.2): a two-link finger of ellipse-shaped links turns a damped,
unactuated ellipse E3 hinged at its centre.

Stage vector z_k = [q1, q2, q3, q̇1, q̇2, q̇3, τ1, τ2, λ, φ2].  The gap between the distal
link ellipse E2 and E3 is the inner distance (4.8)–(4.9), written with the contour parameter
(4.7) as a decision variable of every stage instead of solving (4.9) inside the NLP — the
alternative the thesis names after (4.11).  With d = P3 − P2 and the outward unit normals
n̂2, n̂3 of (4.10), the stationarity conditions of the inner problem are

    n̂2 + n̂3 = 0        (opposing normals, (4.11)),
    n̂2 × d = 0          (the connecting vector lies along both normals),

and the signed gap is φ = d·n̂2.  (4.11) is met by construction: P3 is the point of E3 whose
normal is −n̂2(φ2), in closed form, and φ3 follows from it.  (With φ3 a free variable too and
(4.11) as n̂2 × n̂3 = 0, n̂2·n̂3 ≤ 0, IPOPT fell on the n̂2 = n̂3 branch — P3 on E3's far
side, where φ = d·n̂2 > 0 while the bodies overlap — and stopped infeasible from every seed
tried.)  These pick the critical points of the separation
s(n) = min_{E3} x·n − max_{E2} x·n; for convex bodies every such point with s ≥ 0 is the
maximum of s, i.e. the distance, and no point with s ≥ 0 exists while they overlap — so
φ ≥ 0 is non-penetration (4.2).

Contacts are frictionless, as in (4.1): λ ≥ 0 acts along n̂2 on E3 at P3 and against it on E2
at P2.  The hinge is damped: I3 q̈3 + c q̇3 = (P3 − c3) × λ n̂2.  Cost (4.6): Σ h τᵀτ.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from planners.ocp import (INF, Constraint, ParamSet, Stage, bounded, complementarity, eq,
                          stack_bounds)
from planners.planar import (Link, PlanarChain, cross2, ellipse_inertia, ellipse_normal,
                             ellipse_point, rotation)
from planners.tasks.finger_ellipse_config import FingerEllipseConfig
from planners.tasks.planar_common import Goal, layout


def finger_chain(cfg: FingerEllipseConfig) -> PlanarChain:
    """The finger: two ellipse links (joint at one end of the major axis), hanging along −y at
    q = 0."""
    a, b = cfg.link_semi_axes
    link = Link(2 * a, cfg.link_mass, a, ellipse_inertia(cfg.link_mass, a, b))
    return PlanarChain((link, link), base=tuple(cfg.base), base_angle=-math.pi / 2)


class FingerEllipse:
    """The task description consumed by planners.ocp.MultipleShooting (SPEC10 A)."""

    nr = 2
    joint_names = ("finger_1", "finger_2")
    object_coordinates = ("theta",)
    force_name = "lam"
    gap_signals = ("phi",)
    residual_groups = {"complementarity": ("gap_force",),
                       "inner_distance": ("parallel",),
                       "restitution": ("restitution",)}
    staged_switch = "restitution"
    goal = Goal(final_signals=("theta",), target_params=("target_angle",),
                window_param="window")

    def __init__(self, robot, config: FingerEllipseConfig, q_start=None, tool_radius=None):
        if robot is not None:
            raise ValueError("finger_ellipse is its own robot: the protocol has no robot section")
        self.config = c = config
        self.chain = finger_chain(c)
        self.layout = layout(nu=2, nq=3, nc=1, extra_names=("varphi2",),
                             force_names=("lam",))
        self.params = ParamSet((
            "h", "gravity", "object_mass", "object_damping", "target_angle", "window",
            "restitution", "link_a", "link_b", "object_a", "object_b", "impact_speed"))
        q, e, p = ca.SX.sym("q", 3), ca.SX.sym("e", 1), self.params.symbols()
        g = self.contact_geometry(q, e, p)
        self._jn = ca.Function("J_N", [q, e, p],
                               [ca.mtimes(g["n2"].T, ca.jacobian(g["P3"] - g["P2"], q))])

    # -- geometry ------------------------------------------------------------------------------
    def _p(self, p, name):
        return p[self.params.index(name)]

    def contact_geometry(self, q, extra, p) -> dict:
        """Contact points P2 (contour parameter φ2, (4.7)) and P3, unit normals n̂2, n̂3 (4.10)
        and d = P3 − P2 (4.8).  P3 is the point of E3 whose outward normal is −n̂2 (closed form
        for an ellipse: the support point A²m/‖Am‖ of m = −R3ᵀn̂2), so (4.11) holds by
        construction and φ3 = atan2 of P3 in {G3} follows from φ2."""
        a2, b2 = self._p(p, "link_a"), self._p(p, "link_b")
        a3, b3 = self._p(p, "object_a"), self._p(p, "object_b")
        o2, th2 = self.chain.poses(q[:2])[1]
        R2, R3 = rotation(th2), rotation(q[2])
        c2 = o2 + ca.mtimes(R2, ca.vertcat(a2, 0))
        c3 = ca.DM(self.config.object_centre)
        P2 = c2 + ca.mtimes(R2, ellipse_point(a2, b2, extra[0]))
        n2 = ca.mtimes(R2, ellipse_normal(a2, b2, extra[0]))
        m = -ca.mtimes(R3.T, n2)
        am = ca.vertcat(a3 * m[0], b3 * m[1])
        p3 = ca.vertcat(a3 * am[0], b3 * am[1]) / ca.norm_2(am)
        varphi3 = ca.atan2(p3[1], p3[0])
        P3 = c3 + ca.mtimes(R3, p3)
        n3 = ca.mtimes(R3, ellipse_normal(a3, b3, varphi3))
        return {"P2": P2, "P3": P3, "n2": n2, "n3": n3, "d": P3 - P2, "c3": c3,
                "varphi3": varphi3}

    def _gap(self, g):
        return ca.dot(g["d"], g["n2"])

    def _contact_jacobian(self, q, extra, p):
        """J_N: ∂/∂q of n̂2·(P3 − P2) with the normal and the contour parameters held — the map
        of the normal force λ n̂2 (on E3 at P3, reversed on E2 at P2) to generalised forces."""
        return self._jn(q, extra, p)

    def normal_velocity(self, q, v, extra, p):
        return ca.mtimes(self._contact_jacobian(q, extra, p), v)

    # -- Task protocol ---------------------------------------------------------------------------
    def acceleration(self, s: Stage, p):
        """(4.1): finger M(q)q̈ + b + g = τ + J_Nᵀλ; object I3 q̈3 + c q̇3 = J_Nᵀλ (hinge)."""
        J = self._contact_jacobian(s.q, s.extra, p)
        gen = ca.mtimes(J.T, s.lam)
        qf, vf = s.q[:2], s.v[:2]
        a_f = self.chain.forward_dynamics(qf, vf, s.tau + gen[:2], self._p(p, "gravity"))
        a3, b3 = self._p(p, "object_a"), self._p(p, "object_b")
        inertia = self._p(p, "object_mass") * (a3 ** 2 + b3 ** 2) / 4
        a_o = (gen[2] - self._p(p, "object_damping") * s.v[2]) / inertia
        return ca.vertcat(a_f, a_o)

    def point_constraints(self, s: Stage, p) -> list[Constraint]:
        g = self.contact_geometry(s.q, s.extra, p)
        phi = self._gap(g)
        return [
            eq("parallel", cross2(g["n2"], g["d"])),                  # d ∥ n̂2 = −n̂3 (4.11)
            bounded("gap", phi, 0.0, INF),                            # φ ≥ 0 (4.2)
            complementarity("gap_force", phi * s.lam[0], ("gap", "lam")),     # φλ = 0 (4.2)
            # impact speed: a gap closing within one step closes at most at v_c (φ + h γ ≥
            # −h v_c), so the plan cannot hide an impact's braking inside one interval
            bounded("approach_speed", phi + self._p(p, "h") * (
                self.normal_velocity(s.q, s.v, s.extra, p) + self._p(p, "impact_speed")),
                0.0, INF),
        ]

    def interval_constraints(self, s: Stage, nxt: Stage, p) -> list[Constraint]:
        # (4.19) with ε_N = 0, the contact points of stage k carried to q_{k+1}; switched off by
        # the parameter "restitution" (§4.2 solved the original CIO without it)
        gamma_next = self.normal_velocity(nxt.q, nxt.v, s.extra, p)
        on = self._p(p, "restitution")
        return [complementarity("restitution", on * s.lam[0] * gamma_next, ("lam",),
                                two_sided=True)]

    def terminal_constraints(self, s: Stage, p) -> list[Constraint]:
        return []                 # q3_N = target and q̇3_N = 0 are bounds (variable_bounds)

    def stage_cost(self, s: Stage, p):
        """(4.6): τᵀτ (times h in the transcription)."""
        return ca.dot(s.tau, s.tau)

    def terminal_cost(self, s: Stage, p):
        return ca.SX(0)

    def signals(self, s: Stage, p) -> dict:
        g = self.contact_geometry(s.q, s.extra, p)
        tip = self.chain.tip(s.q[:2])
        return {"phi": self._gap(g), "theta": s.q[2],
                "normals_sum": ca.norm_2(g["n2"] + g["n3"]),      # (4.11) residual
                "varphi2": s.extra[0], "varphi3": g["varphi3"],
                "gamma": self.normal_velocity(s.q, s.v, s.extra, p),
                "contact_x": g["P3"][0], "contact_y": g["P3"][1],
                "tool_x": tip[0], "tool_y": tip[1]}

    def links_too_close(self, Z) -> dict[str, float]:
        return {}

    # -- problem instance ------------------------------------------------------------------------
    def parameter_values(self, **overrides) -> dict[str, float]:
        c = self.config
        values = {"h": c.h, "gravity": c.gravity, "object_mass": c.object_mass,
                  "object_damping": c.object_damping, "target_angle": c.target_angle,
                  "window": c.window, "restitution": 1.0 if c.restitution else 0.0,
                  "link_a": c.link_semi_axes[0], "link_b": c.link_semi_axes[1],
                  "object_a": c.object_semi_axes[0], "object_b": c.object_semi_axes[1],
                  "impact_speed": c.impact_speed}
        values.update(overrides)
        return values

    def initial_state(self) -> np.ndarray:
        return np.r_[self.config.q_start, 0.0, np.zeros(3)]

    def variable_bounds(self, N: int, x_init=None):
        """(N, nz): joint and torque limits, λ ≥ 0; x_init at stage 1; at stage N the object at
        the target angle and at rest (§4.2), no force."""
        c, L = self.config, self.layout
        x_init = self.initial_state() if x_init is None else np.asarray(x_init, float)
        vmax, tmax = c.velocity_limit, c.torque_limit
        lb, ub = stack_bounds(L, N, {
            "q": ([-math.pi, -math.pi, -2 * math.pi], [math.pi, math.pi, 2 * math.pi]),
            "v": ([-vmax, -vmax, -c.object_velocity_limit],
                  [vmax, vmax, c.object_velocity_limit]),
            "tau": (-tmax, tmax), "lam": (0.0, c.max_contact_force),
            "extra": (-2 * math.pi, 2 * math.pi)})
        xs = slice(L.slice("q").start, L.slice("v").stop)
        lb[0, xs] = ub[0, xs] = x_init
        lb[-1, L.slice("q").start + 2] = ub[-1, L.slice("q").start + 2] = c.target_angle
        lb[-1, L.slice("v").start + 2] = ub[-1, L.slice("v").start + 2] = 0.0
        lb[-1, L.slice("lam")] = ub[-1, L.slice("lam")] = 0.0
        return lb, ub

    def initial_guess(self, N: int, horizon: float, rng=None, noise: float = 1.0,
                      x_init=None) -> np.ndarray:
        """Boundary values interpolated linearly (§5.2), the finger held where it starts, plus
        seeded noise; the contour parameters from the inner problem solved at each guess."""
        L, c = self.layout, self.config
        x0 = self.initial_state() if x_init is None else np.asarray(x_init, float)
        s = np.linspace(0.0, 1.0, N)
        Z = np.zeros((N, L.nz))
        q = L.slice("q")
        Z[:, q.start:q.start + 2] = x0[:2]
        Z[:, q.start + 2] = x0[2] + s * (c.target_angle - x0[2])
        Z[:, L.slice("v").start + 2] = (c.target_angle - x0[2]) / horizon
        if rng is not None and noise > 0:
            Z[:, q.start:q.start + 2] += 0.05 * noise * rng.standard_normal((N, 2))
            Z[:, L.slice("tau")] += 0.01 * noise * rng.standard_normal((N, 2))
        Z[:, L.slice("extra")] = [self._contour_parameters(zq)[:1] for zq in Z[:, q]]
        lb, ub = self.variable_bounds(N, x0)
        return np.clip(Z, lb, ub)

    def _contour_parameters(self, q) -> tuple[float, float]:
        """φ2, φ3 of the stationary pair with opposing normals at q: the direction n maximising
        the separation s(n) by a dense search, then each ellipse's support point (for the guess)."""
        c = self.config
        (a2, b2), (a3, b3) = c.link_semi_axes, c.object_semi_axes
        poses = np.asarray(self.chain.functions()["poses"](q[:2]))
        o2, th2 = poses[:2, 1], poses[2, 1]
        R2, R3 = _rot(th2), _rot(q[2])
        c2, c3 = o2 + R2 @ [a2, 0.0], np.asarray(c.object_centre, float)
        A2, A3 = R2 @ np.diag([a2, b2]), R3 @ np.diag([a3, b3])
        ang = np.linspace(-math.pi, math.pi, 1441)
        n = np.stack([np.cos(ang), np.sin(ang)])
        sep = (c3 @ n - np.linalg.norm(A3.T @ n, axis=0)) - (c2 @ n + np.linalg.norm(A2.T @ n,
                                                                                    axis=0))
        nb = n[:, int(np.argmax(sep))]
        m2, m3 = R2.T @ nb, R3.T @ (-nb)                 # outward normals in each local frame
        p2 = np.array([a2 * a2 * m2[0], b2 * b2 * m2[1]]) / math.hypot(a2 * m2[0], b2 * m2[1])
        p3 = np.array([a3 * a3 * m3[0], b3 * b3 * m3[1]]) / math.hypot(a3 * m3[0], b3 * m3[1])
        return math.atan2(p2[1], p2[0]), math.atan2(p3[1], p3[0])


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])
