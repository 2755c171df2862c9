"""ANYpulator-door task of thesis §5.3.1: push a hinged door open into a final range of angles.

Stage vector z_k = [q_r, θ, q̇_r, θ̇, τ (robot), λ]: the door is a 1-DOF object (its opening
angle θ about a vertical hinge), pushed by the tool's spherical head on its face.  The
constraints are those of §5.2 and §5.3.1:

* dynamics (5.15) of the arm and (5.22) of the door, coupled by J_Nᵀλ (J_N = ∂φ/∂q by AD; its
  door row is ψ, the moment arm of λ about the hinge), I_door from (5.23);
* φ ≥ 0 ⟂ λ ≥ 0 (4.2), the tool's sphere against the door face (5.20);
* contact only within the door's width (5.24): λ ψ (w − ψ) ≥ 0, and below its top edge;
* Newton's restitution law (4.19) through the transition function, as in push_block;
* tool height ≥ min_tool_height, the other links kept off the door (planners.clearance);
* bounds 0 ≤ θ_k ≤ π/2 − 0.1, |θ̇_k| ≤ 2π, θ̇_N ∈ [0, 0.5] (variable bounds: run-time data),
  θ_N ∈ [π/2 − 0.6, π/2 − 0.1] as |θ_N − target| ≤ window (parameters: `plan(target=...)`),
  and — beyond the thesis — the angle the door coasts to after T, θ_N + I θ̇_N / c, below the
  same upper end: the tracked door keeps turning after the horizon (the simulation runs until
  it rests), and with θ̇_N ≥ 0 it then stays inside the final range all the way;
* at the end the arm is at rest, held against gravity, and the tool no longer pushes.

Everything a user changes between experiments (door size, mass, damping, hinge placement,
target and window, ε_N, the restitution switch, weights, h, tool radius, minimum tool height)
is a run-time parameter; the θ bounds are variable bounds, also run-time data.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from planners.objects.door import (DoorGeometry, coast_angle, door_acceleration, door_axes_np,
                                   door_inertia)
from planners.ocp import (INF, Constraint, Goal, Layout, ParamSet, Stage, bounded, complementarity,
                          eq, stack_bounds)
from planners.robot import RobotModel
from planners.tasks import arm_cost
from planners.tasks.arm import ArmTask
from planners.tasks.open_door_config import DoorConfig, OpenDoorConfig  # noqa: F401


class OpenDoor(ArmTask):
    """The task description consumed by planners.ocp.MultipleShooting."""

    object_coordinates = ("theta",)
    gap_signals = ("phi",)
    staged_switch = "restitution"
    force_name = "lam"
    # the outcome is where the door comes to rest (it coasts on after T, damped): the angle
    # θ_N + I θ̇_N / c it coasts to, which the lab measures once the door is at rest
    goal = Goal(("theta_rest",), ("theta_target",), "theta_window")
    residual_groups = {"complementarity": ("gap_force",), "restitution": ("restitution",),
                       "door_face": ("door_width", "door_height")}

    def __init__(self, robot: RobotModel, config: OpenDoorConfig, q_start, tool_radius: float):
        super().__init__(robot, config, q_start, tool_radius)
        nr = self.nr
        self.layout = Layout(nu=nr, nq=nr + 1, nv=nr + 1, nc=1, ne=0, force_names=("lam",))
        self.params = ParamSet(
            ("mass", "damping", "height", "width", "depth", "hinge_x", "hinge_y", "yaw_closed",
             "eps_n", "restitution", "theta_target", "theta_window", "terminal_weight",
             "force_weight", "h",
             "tool_radius", "min_tool_height")
            + arm_cost.param_names(nr))
        q, p = ca.SX.sym("q", nr + 1), self.params.symbols()
        self.gap_p = ca.Function("phi", [q, p], [self._gap(q, p)])
        self.jn_p = ca.Function("J_N", [q, p], [ca.jacobian(self._gap(q, p), q)])  # ∂φ/∂q, AD

    # -- geometry --------------------------------------------------------------------------
    def _door(self, p) -> DoorGeometry:
        return DoorGeometry(self._p(p, "hinge_x"), self._p(p, "hinge_y"),
                            self._p(p, "yaw_closed"), self._p(p, "width"), self._p(p, "depth"))

    def _inertia(self, p):
        return door_inertia(self._p(p, "mass"), self._p(p, "width"), self._p(p, "depth"))

    def _tool(self, q):
        return self.robot.cs_fk_tool(q[:self.nr])

    def _gap(self, q, p):
        return self._door(p).gap(self._tool(q), q[self.nr], self._p(p, "tool_radius"))

    def _lateral(self, q, p):
        return self._door(p).lateral(self._tool(q), q[self.nr])

    def normal_velocity(self, q, v, p):
        """γ = J_N(q) q̇, the rate of change of the gap."""
        return ca.mtimes(self.jn_p(q, p), v)

    def _coast(self, s: Stage, p):
        return coast_angle(s.q[self.nr], s.v[self.nr], self._p(p, "damping"), self._inertia(p))

    # -- Task protocol ---------------------------------------------------------------------
    def acceleration(self, s: Stage, p):
        """(5.15) for the arm by the articulated-body algorithm, (5.22) for the door; the
        contact force enters both through J_Nᵀλ (its door row is ψλ, the hinge moment)."""
        nr = self.nr
        gen_force = ca.mtimes(self.jn_p(s.q, p).T, s.lam)
        a_r = self.robot.cs_aba(s.q[:nr], s.v[:nr], s.tau + gen_force[:nr])
        a_o = door_acceleration(s.v[nr], gen_force[nr], self._p(p, "damping"), self._inertia(p))
        return ca.vertcat(a_r, a_o)

    def point_constraints(self, s: Stage, p) -> list[Constraint]:
        door, lam = self._door(p), s.lam[0]
        z_e = self._tool(s.q)[2]
        psi = self._lateral(s.q, p)
        r = self._p(p, "tool_radius")
        return [
            bounded("gap", self.gap_p(s.q, p), 0.0, INF),                        # φ ≥ 0 (4.2)
            bounded("tool_height", z_e - self._p(p, "min_tool_height"), 0.0, INF),  # §5.3.1
            complementarity("gap_force", self.gap_p(s.q, p) * lam, ("gap", "lam")),  # φλ = 0
            bounded("door_width", lam * door.within_width(psi), 0.0, INF),             # (5.24)
            bounded("door_height", lam * (self._p(p, "height") - r - z_e), 0.0, INF),
        ] + self._clearance(s.q, p)

    def _door_box(self, theta, p):
        """Footprint centre, face normal and size (d, w, l) of the door as a box on the floor."""
        door = self._door(p)
        n, t = door.axes(theta)
        centre = door.hinge()[:2] - 0.5 * self._p(p, "width") * t[:2]
        return centre, n, (self._p(p, "depth"), self._p(p, "width"), self._p(p, "height"))

    def _clearance(self, q, p) -> list[Constraint]:
        """Minimum distance of the other links from the door slab (none without capsules)."""
        if not self.clearance.capsules:
            return []
        centre, n, size = self._door_box(q[self.nr], p)
        d = self.clearance.distances(q[:self.nr], centre, n, size)
        return [bounded("link_clearance", d, self.clearance.margin, INF)]

    def links_too_close(self, Z: np.ndarray) -> dict[str, float]:
        """Links other than the tool nearer to the door than the margin along the stage values
        Z (N × nz), between the stages too: {link: distance}."""
        d = self.config.door
        q = Z[:, self.layout.slice("q")]
        yaw = d.yaw + q[:, self.nr]
        centres = np.asarray(d.hinge) - 0.5 * d.width * np.c_[np.cos(yaw), np.sin(yaw)]
        return self.clearance.check(q[:, :self.nr], centres, yaw, (d.depth, d.width, d.height))

    def interval_constraints(self, s: Stage, nxt: Stage, p) -> list[Constraint]:
        # Newton's restitution law through the transition function (4.19): γ_{k+1} = J_N(c_1) c_2
        gamma_next = self.normal_velocity(nxt.q, nxt.v, p)
        gamma_now = self.normal_velocity(s.q, s.v, p)
        return self.tool_contact_rows(s, nxt, p, gamma_now, gamma_next)

    def terminal_constraints(self, s: Stage, p) -> list[Constraint]:
        target, window = self._p(p, "theta_target"), self._p(p, "theta_window")
        return [
            bounded("window_low", s.q[self.nr] - (target - window), 0.0, INF),   # relaxed θ_N
            bounded("window_high", target + window - s.q[self.nr], 0.0, INF),    # (§5.3.1)
            bounded("coast_high", target + window - self._coast(s, p), 0.0, INF),
            eq("holding_torque", s.tau - self.robot.cs_gravity(s.q[:self.nr])),  # arm held
        ]

    def stage_cost(self, s: Stage, p):
        """(5.14): normalised torques and wrist velocities (weights/limits² from parameters),
        plus w_λ λ² (not in the thesis): without it, plans that hit the door several times,
        some of them near the hinge where a push turns it little, cost as little as one push,
        and each extra impact is one more the tracked arm must hit as planned."""
        return (arm_cost.effort(self.params, self.nr, s, p)
                + self._p(p, "force_weight") * s.lam[0] ** 2)

    def terminal_cost(self, s: Stage, p):
        """w [(θ_N − target)² + (θ_∞ − target)²], θ_∞ the angle the door coasts to: plans land
        in the middle of the final range, not on its edges, both at T and at rest (a cost on θ_N
        alone would leave θ_∞ on the range's upper end, where any tracking error overshoots)."""
        target = self._p(p, "theta_target")
        d_now, d_rest = s.q[self.nr] - target, self._coast(s, p) - target
        return self._p(p, "terminal_weight") * (d_now * d_now + d_rest * d_rest)

    def signals(self, s: Stage, p) -> dict:
        tool = self._tool(s.q)
        return {"phi": self.gap_p(s.q, p), "psi": self._lateral(s.q, p),
                "gamma": self.normal_velocity(s.q, s.v, p),
                "tool_x": tool[0], "tool_y": tool[1], "tool_z": tool[2],
                "theta": s.q[self.nr], "theta_dot": s.v[self.nr],
                "theta_rest": self._coast(s, p),
                "hinge_moment": s.lam[0] * self._lateral(s.q, p)}

    # -- problem instance ------------------------------------------------------------------
    def inertia(self) -> float:
        """I_door (5.23) of the configured door [kg m²]."""
        d = self.config.door
        return float(door_inertia(d.mass, d.width, d.depth))

    def parameter_values(self, **overrides) -> dict[str, float]:
        c, r, d = self.config, self.robot, self.config.door
        values = {"mass": d.mass, "damping": d.damping, "height": d.height, "width": d.width,
                  "depth": d.depth, "hinge_x": d.hinge[0], "hinge_y": d.hinge[1],
                  "yaw_closed": d.yaw, "eps_n": c.epsilon_n,
                  "restitution": 1.0 if c.restitution else 0.0,
                  "theta_target": c.target(), "theta_window": c.window(),
                  "terminal_weight": c.terminal_weight, "force_weight": c.force_weight,
                  "h": c.horizon / (c.stages - 1),          # thesis §5.2: h = T / (N − 1)
                  "tool_radius": self.tool_radius, "min_tool_height": c.min_tool_height}
        values.update(arm_cost.values(c, r))
        values.update(overrides)
        return values

    def initial_state(self) -> np.ndarray:
        """The arm at q_start, the door closed, everything at rest (§5.3.1)."""
        return np.concatenate([self.q_start, [0.0], np.zeros(self.nr + 1)])

    def variable_bounds(self, N: int, x_init: np.ndarray | None = None):
        """(N, nz) bounds: limits and the θ bounds everywhere, x_init at stage 1; at stage N
        the arm at rest, no contact force, θ̇_N in final_rate."""
        r, c, L = self.robot, self.config, self.layout
        x_init = self.initial_state() if x_init is None else np.asarray(x_init, float)
        lb, ub = stack_bounds(L, N, {
            "tau": (-r.tau_max, r.tau_max),
            "q": (np.r_[r.q_lower, c.theta_range[0]], np.r_[r.q_upper, c.theta_range[1]]),
            "v": (np.r_[-r.v_max, -c.theta_rate_max], np.r_[r.v_max, c.theta_rate_max]),
            "lam": (0.0, c.max_contact_force)})
        xs = slice(L.slice("q").start, L.slice("v").stop)
        lb[0, xs] = ub[0, xs] = x_init
        v = L.slice("v")
        lb[-1, v.start:v.start + self.nr] = ub[-1, v.start:v.start + self.nr] = 0.0
        lb[-1, v.start + self.nr], ub[-1, v.start + self.nr] = c.final_rate
        lb[-1, L.slice("lam")] = ub[-1, L.slice("lam")] = 0.0
        return lb, ub

    def initial_guess(self, N: int, horizon: float, rng: np.random.Generator | None = None,
                      noise: float = 1.0, x_init: np.ndarray | None = None) -> np.ndarray:
        """The thesis's guess (§5.2, §5.3.1): the arm still at its start, holding itself, zero
        velocities and force; the door angle interpolated to the target; seeded noise."""
        L, nr = self.layout, self.nr
        x0 = self.initial_state() if x_init is None else np.asarray(x_init, float)
        qs = L.slice("q").start
        Z = np.zeros((N, L.nz))
        Z[:, L.slice("tau")] = np.asarray(self.robot.gravity(x0[:nr]))
        Z[:, qs:qs + nr] = x0[:nr]
        Z[:, qs + nr] = x0[nr] + np.linspace(0.0, 1.0, N) * (self.config.target() - x0[nr])
        if rng is not None and noise > 0:
            scale = np.zeros(L.nz)
            scale[L.slice("tau")] = 1.0 * noise
            scale[qs:qs + nr] = 0.05 * noise
            scale[L.slice("v").start:L.slice("v").start + nr] = 0.2 * noise
            scale[L.slice("lam")] = 1.0 * noise
            Z = Z + rng.standard_normal(Z.shape) * scale
        lb, ub = self.variable_bounds(N, x0)
        return np.clip(Z, lb, ub)

    def face_normal(self) -> np.ndarray:
        """The closed door's face normal in {I}: the direction the tool pushes at contact."""
        return door_axes_np(self.config.door.yaw)[0]
