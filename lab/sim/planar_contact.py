"""The contact solver of the independent planar forward simulation (lab.sim.planar_sim): planar
rigid bodies stepped in time with unilateral contacts, no task in it.

Independent of the planner's contact model: a robot's rigid-body terms M(q), b(q, q̇), g(q)
come from a planners.planar.PlanarChain (the model, not the transcription), read numerically by
:class:`Chain`; everything about contact is this module's own:

- **time-stepping** (:func:`run`) at ``DT`` = 1 ms, velocity level (Stewart–Trinkle/Anitescu):
  M̃ (v⁺ − v) = Δt (Q − b − g − C v) + Jᵀ p,  q⁺ = q + Δt v⁺, with M̃ = M + Δt C (the viscous
  hinge damping C taken implicitly), the actuated joints under the thesis's tracking law (4.13),
  τ = τ_opt,k + K_p (q_opt − q) + K_d (q̇_opt − q̇) with τ_opt held over each plan interval
  (4.14) and q_opt, q̇_opt interpolated linearly (4.15), its PD part implicit;
- **separation** of two convex bodies {c + A u : ‖u‖ ≤ 1} by their support functions
  (:func:`ellipse_separation`): s(n) = min_{E_o} n·x − max_{E_l} n·x
  = (c_o − c_l)·n − ‖A_oᵀn‖ − ‖A_lᵀn‖, maximised over the unit normal n (a grid, then a
  bounded scalar minimisation): max s is the distance while they are apart and minus the
  penetration depth while they overlap;
- **contact solver** (:func:`solve_impulses`): the inelastic LCP on the normal impulses,
  0 ≤ p ⊥ J v⁺ + β φ/Δt ≥ 0 (β = 1 for an open gap — speculative contact —, ``BAUMGARTE`` for
  a penetration), with Coulomb impulses |p_t| ≤ μ p on the contacts that have them
  (:class:`Contact`), solved by projected Gauss–Seidel;
- **chain kinematics** (:class:`Chain`): link frames, point Jacobians and the dynamics terms;
- the result (:class:`PlanarOutcome`): per-step series and the object's end against the plan.

A task (lab.sim.planar_sim) gives :func:`run` its bodies' dynamics, its contacts at each step and
what it measures.  This module imports numpy and scipy only: never lab.sim.planar_sim (nor the
planner).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

#: simulation step [s]
DT = 1e-3
#: fraction of a penetration removed per step
BAUMGARTE = 0.2
#: projected Gauss–Seidel sweeps per step
PGS_SWEEPS = 60
#: contacts farther apart than this are not passed to the solver [m]
CONTACT_MARGIN = 0.01


# -- the plan's reference ----------------------------------------------------------------------
def _reference(plan, t: float):
    """(4.14)–(4.15): τ_k by ZOH, q and q̇ linearly interpolated; after T the last stage."""
    ts = np.asarray(plan.t, float)
    tau, q, v = (np.asarray(a, float) for a in (plan.tau, plan.q, plan.v))
    if t >= ts[-1]:
        return tau[-1], q[-1], v[-1]
    k = int(min(max(np.searchsorted(ts, t, side="right") - 1, 0), len(ts) - 2))
    s = (t - ts[k]) / (ts[k + 1] - ts[k])
    return tau[k], q[k] + s * (q[k + 1] - q[k]), v[k] + s * (v[k + 1] - v[k])


# -- contact solver ----------------------------------------------------------------------------
@dataclass
class Contact:
    """One unilateral contact: gap φ [m], normal Jacobian row J (gap rate = J q̇), whether it is
    a tool–object contact (reported as the normal force), and optionally Coulomb friction:
    the tangential Jacobian row Jt (slip rate = Jt q̇) and the coefficient μ."""

    phi: float
    J: np.ndarray
    tool: bool
    point: np.ndarray = field(default_factory=lambda: np.zeros(2))
    normal: np.ndarray = field(default_factory=lambda: np.zeros(2))
    Jt: np.ndarray | None = None
    mu: float = 0.0

    @property
    def frictional(self) -> bool:
        return self.Jt is not None and self.mu > 0.0


def solve_impulses(Minv: np.ndarray, contacts: list[Contact], v_free: np.ndarray,
                   dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(normal, tangential) impulses by projected Gauss–Seidel on the stacked rows
    [J; Jt] (W = [J; Jt] M̃⁻¹ [J; Jt]ᵀ): normal p ≥ 0 ⊥ J v⁺ + β φ/Δt ≥ 0 (inelastic: zero
    separating speed at a closed contact), and for a frictional contact the tangential impulse
    projected on the (planar) Coulomb cone, |p_t| ≤ μ p — maximal dissipation, so a contact
    sticks (Jt v⁺ = 0) whenever the cone allows it and slides at its edge otherwise."""
    m = len(contacts)
    if not m:
        return np.zeros(0), np.zeros(0)
    fric = [i for i, c in enumerate(contacts) if c.frictional]
    J = np.array([c.J for c in contacts] + [contacts[i].Jt for i in fric])
    W = J @ Minv @ J.T
    bias = np.zeros(len(J))
    bias[:m] = [(1.0 if c.phi >= 0 else BAUMGARTE) * c.phi / dt for c in contacts]
    r = J @ v_free + bias
    p = np.zeros(len(J))
    for _ in range(PGS_SWEEPS):
        for i in range(m):
            if W[i, i] > 0:
                p[i] = max(0.0, p[i] - (W[i] @ p + r[i]) / W[i, i])
        for k, i in enumerate(fric):
            row, cap = m + k, contacts[i].mu * p[i]
            if W[row, row] > 0:
                p[row] = min(cap, max(-cap, p[row] - (W[row] @ p + r[row]) / W[row, row]))
    pt = np.zeros(m)
    pt[fric] = p[m:]
    return p[:m], pt


# -- planar kinematics of the robot's chain ----------------------------------------------------
class Chain:
    """Numeric frames and point Jacobians of a planners.planar.PlanarChain."""

    def __init__(self, chain):
        self.chain = chain
        f = chain.functions()
        self._M, self._b, self._g, self._poses = f["M"], f["b"], f["g"], f["poses"]

    def frames(self, q) -> np.ndarray:
        """3 × (n_links + 1): (o_x, o_y, θ) of every link, then the tip."""
        return np.asarray(self._poses(q), float)

    def point_jacobian(self, q, frames, i: int, point) -> np.ndarray:
        """2 × n: ∂p/∂q of a point fixed in link i (revolute joints ẑ × (p − o_j), the rail
        along y)."""
        n = self.chain.n
        J = np.zeros((2, n))
        off = 1 if self.chain.vertical_base else 0
        if off:
            J[1, 0] = 1.0
        for j in range(i + 1):
            d = np.asarray(point) - frames[:2, j]
            J[:, off + j] = (-d[1], d[0])
        return J

    def dynamics(self, q, v, gravity):
        return (np.asarray(self._M(q), float),
                np.asarray(self._b(q, v), float).ravel() + np.asarray(self._g(q, gravity),
                                                                      float).ravel())


def ellipse_separation(c_l, A_l, c_o, A_o, alpha0: float | None = None):
    """max over unit n of s(n) = (c_o − c_l)·n − ‖A_oᵀn‖ − ‖A_lᵀn‖ (support functions of the
    ellipses {c + A u : ‖u‖ ≤ 1}); returns (s, n, point on E_l, point on E_o, α).  n points from
    E_l to E_o.  Dense grid (or the previous α) then a bounded Brent refinement."""
    d = np.asarray(c_o) - np.asarray(c_l)

    def s(alpha):
        n = np.array([math.cos(alpha), math.sin(alpha)])
        return d @ n - np.linalg.norm(A_o.T @ n) - np.linalg.norm(A_l.T @ n)

    ang = np.linspace(-math.pi, math.pi, 96, endpoint=False)
    ns = np.stack([np.cos(ang), np.sin(ang)])
    vals = d @ ns - np.linalg.norm(A_o.T @ ns, axis=0) - np.linalg.norm(A_l.T @ ns, axis=0)
    a0 = ang[int(np.argmax(vals))]
    if alpha0 is not None and s(alpha0) > vals.max():
        a0 = alpha0
    step = 2 * math.pi / 96
    res = minimize_scalar(lambda a: -s(a), bounds=(a0 - step, a0 + step), method="bounded",
                          options={"xatol": 1e-10})
    alpha = float(res.x)
    n = np.array([math.cos(alpha), math.sin(alpha)])
    u_l, u_o = A_l.T @ n, A_o.T @ n
    p_l = c_l + A_l @ (u_l / np.linalg.norm(u_l))          # support point of E_l along n
    p_o = c_o - A_o @ (u_o / np.linalg.norm(u_o))          # support point of E_o along −n
    return float(-res.fun), n, p_l, p_o, alpha


# -- outcome -----------------------------------------------------------------------------------
@dataclass
class PlanarOutcome:
    """A forward simulation of a plan: per-step series and the object's end against the plan."""

    t: np.ndarray                   # (S,) [s]
    q: np.ndarray                   # (S, nr) robot joints
    q_ref: np.ndarray               # (S, nr) the plan's joints, interpolated (4.15)
    objects: np.ndarray             # (S, m) measured final_signals
    planned_objects: np.ndarray     # (S, m) the plan's final_signals, interpolated
    normal_force: np.ndarray        # (S,) tool–object contact force [N]
    final_signals: tuple[str, ...]
    tolerances: tuple[float, ...]   # per final signal: 1 cm or 0.05 rad
    planned_final: np.ndarray       # the plan's last stage values of final_signals
    target: tuple[float, ...]
    window: float
    gains: tuple[float, float]

    @property
    def final(self) -> np.ndarray:
        return self.objects[-1]

    @property
    def final_error(self) -> np.ndarray:
        return self.final - self.planned_final

    @property
    def max_deviation(self) -> np.ndarray:
        return np.max(np.abs(self.objects - self.planned_objects), axis=0)

    @property
    def matches_plan(self) -> bool:
        return bool(np.all(np.abs(self.final_error) <= np.asarray(self.tolerances)))

    @property
    def within_target(self) -> bool:
        if not self.target:
            return False
        return bool(np.all(np.abs(self.final - np.asarray(self.target)) <= self.window + 1e-9))

    @property
    def ok(self) -> bool:
        """Ends within 1 cm / 0.05 rad of the plan and inside the task's window."""
        return self.matches_plan and self.within_target

    def summary(self) -> dict:
        return {
            "within_target": self.within_target,
            "final_object_position": self.final.tolist(),
            "planned_final_object_position": self.planned_final.tolist(),
            "target": list(self.target), "window": float(self.window),
            "final_error": self.final_error.tolist(),
            "max_deviation": self.max_deviation.tolist(),
            "tolerance": list(self.tolerances), "matches_plan": self.matches_plan,
            "success": self.ok, "final_signals": list(self.final_signals),
            "max_normal_force_N": float(self.normal_force.max(initial=0.0)),
            "impulse_Ns": float(np.sum(self.normal_force) * DT),
            "dt_s": DT, "gains": {"kp": self.gains[0], "kd": self.gains[1]},
        }

    def series(self) -> dict[str, np.ndarray]:
        out = {"t": self.t}
        for i in range(self.q.shape[1]):
            out[f"q_{i}"] = self.q[:, i]
        for i in range(self.q_ref.shape[1]):
            out[f"q_ref_{i}"] = self.q_ref[:, i]
        for i in range(self.objects.shape[1]):
            out[f"object_{i}"] = self.objects[:, i]
        out["normal_force"] = self.normal_force
        return out


# -- time-stepping -----------------------------------------------------------------------------
def _planned_signal(plan, name: str, t: np.ndarray) -> np.ndarray:
    return np.interp(t, np.asarray(plan.t, float), np.asarray(plan.signals[name], float))


def run(plan, n: int, nr: int, actuated: list[int], gains, q0, v0, step_dynamics, contacts_of,
        measure, final_signals, tolerances, target, window) -> PlanarOutcome:
    """The time-stepping loop shared by the tasks: ``n`` coordinates, the first ``nr`` the
    robot's, the ``actuated`` ones under (4.13) with ``gains`` (K_p, K_d); from (q0, v0),
    ``step_dynamics(q, v, τ)`` gives (M̃, Q − b − g − C v), ``contacts_of(q, cache)`` the
    :class:`Contact` list of a step (``cache``: the task's own, kept across steps),
    ``measure(q)`` the object's ``final_signals``."""
    kp, kd = gains
    T = float(np.asarray(plan.t)[-1])
    steps = int(round(T / DT))
    q, v = np.array(q0, float), np.array(v0, float)
    rows = {"t": [], "q": [], "q_ref": [], "obj": [], "fn": []}

    def record(t, fn):
        _, q_ref, _ = _reference(plan, t)
        rows["t"].append(t)
        rows["q"].append(q[:nr].copy())
        rows["q_ref"].append(np.asarray(q_ref, float)[:nr])
        rows["obj"].append(measure(q))
        rows["fn"].append(fn)

    record(0.0, 0.0)
    cache: dict = {}
    for k in range(steps):
        t = k * DT
        tau_ff, q_ref, v_ref = _reference(plan, t)
        tau = np.zeros(n)
        for i, j in enumerate(actuated):                    # (4.13) at the step's end
            tau[j] = tau_ff[i] + kp * (q_ref[j] - q[j] - DT * v[j]) + kd * (v_ref[j] - v[j])
        M, rhs = step_dynamics(q, v, tau)                     # M̃, Q − b − g − C v
        M[actuated, actuated] += DT * (kd + DT * kp)          # its implicit part
        Minv = np.linalg.inv(M)
        v_free = v + DT * (Minv @ rhs)
        contacts = contacts_of(q, cache)
        p, pt = solve_impulses(Minv, contacts, v_free, DT)
        gen = np.zeros(n)
        for pi, ti, c in zip(p, pt, contacts):
            gen += pi * c.J + (ti * c.Jt if c.frictional else 0.0)
        v = v_free + Minv @ gen
        q = q + DT * v
        fn = sum(pi for pi, c in zip(p, contacts) if c.tool) / DT
        record(t + DT, float(fn))
    ts = np.array(rows["t"])
    planned = np.stack([_planned_signal(plan, s, ts) for s in final_signals], axis=1)
    return PlanarOutcome(
        t=ts, q=np.array(rows["q"]), q_ref=np.array(rows["q_ref"]), objects=np.array(rows["obj"]),
        planned_objects=planned, normal_force=np.array(rows["fn"]),
        final_signals=final_signals, tolerances=tolerances,
        planned_final=np.array([float(np.asarray(plan.signals[s])[-1]) for s in final_signals]),
        target=target, window=window, gains=tuple(gains))
