"""An independent forward simulation of the planar tasks' plans (issue 10, item 5; thesis §4.2
finger rolls ellipse, §4.4 leg kicks ball), and their strip-of-frames figures (Figs 4.4, 4.8).

Independent of the planner's contact model: only the robot's rigid-body terms M(q), b(q, q̇),
g(q) are taken from :mod:`planners.planar` (the model, not the transcription).  Everything about
contact is this module's own:

- **time-stepping** at ``DT`` = 1 ms, velocity level (Stewart–Trinkle/Anitescu):
  M̃ (v⁺ − v) = Δt (Q − b − g − C v) + Jᵀ p,  q⁺ = q + Δt v⁺, with M̃ = M + Δt C (the viscous
  hinge damping C taken implicitly);
- **contact detection**: ellipse–ellipse by the support-function separation
  s(n) = min_{E_o} n·x − max_{E_l} n·x = (c_o − c_l)·n − ‖A_oᵀn‖ − ‖A_lᵀn‖, maximised over the
  unit normal n (a grid, then a bounded scalar minimisation): for convex bodies max s is the
  distance while they are apart and minus the penetration depth while they overlap — no use of
  the planner's contour parameters (4.7)–(4.11); foot sphere against ground, knee against
  ground, foot sphere against ball by centre distances;
- **contact solver**: the inelastic LCP on the normal impulses, 0 ≤ p ⊥ J v⁺ + β φ/Δt ≥ 0
  (β = 1 for an open gap — speculative contact —, ``BAUMGARTE`` for a penetration), with
  Coulomb friction impulses |p_t| ≤ μ p on the contacts that have it, solved by projected
  Gauss–Seidel.  The finger–ellipse and foot–ball contacts are frictionless as in (4.1).
  The leg's ground has friction (``GROUND_FRICTION``): §4.4 plans on a frictionless ground but
  imposes zero tangential foot velocity while the foot touches it, a condition a frictionless
  ground cannot enforce (nothing holds the foot) — what enforces it physically is a sticking
  contact, i.e. friction, the plan's horizontal ground force being whatever that needs
  (inside the cone for μ = 1 unless the plan leans steeply); a frictionless sim lets the foot
  slide where the plan holds it.

The joints follow the thesis's tracking law (4.13), τ = τ_opt,k + K_p (q_opt − q) + K_d (q̇_opt − q̇)
with τ_opt held over each plan interval (4.14) and q_opt, q̇_opt interpolated linearly (4.15);
gains ``FINGER_GAINS``, ``LEG_GAINS`` (per actuated joint), kept low so that the object
motion comes from the planned torques and the contact, not from a stiff position servo (the
leg's measured against its plans, see ``LEG_GAINS``).  The objects: E3 is a uniform elliptical plate on a damped hinge; the
ball rolls without slip, so its centre moves as a mass 7m/5 under a force through it ((5.26),
planners.objects.ball.effective_mass; it stays on the ground).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from planners.objects.ball import effective_mass

#: simulation step [s]
DT = 1e-3
#: fraction of a penetration removed per step
BAUMGARTE = 0.2
#: projected Gauss–Seidel sweeps per step
PGS_SWEEPS = 60
#: contacts farther apart than this are not passed to the solver [m]
CONTACT_MARGIN = 0.01
#: (K_p [N·m/rad], K_d [N·m·s/rad]) of (4.13) on each finger joint
FINGER_GAINS = (0.5, 0.02)
#: (K_p, K_d) of (4.13) on hip and knee, chosen on the leg_kick protocol's plan (its seed 1, a
#: stance push ≤ 48 N and the kick in flight) with GROUND_FRICTION = 1: it ends 0.02 mm from the
#: plan and stays within 4.7 mm all the way with (50, 1), +6.4 cm with (20, 0.5).  Over K_p
#: 40–60 × K_d 0.8–1.2 it ends −2.2 … +1.9 cm off (5 of 15 grid points within 1 cm: the kick's
#: impulse follows the tracking); seed 0's plan (a 101 N one-interval push-off) is reproduced
#: by no gains (−26.6 cm at (20, 0.5), +8.2 cm at (50, 1), −6.4 … +19.8 cm over ±20 %).
#: bench/RESULTS.md, "The leg kicks the ball".
LEG_GAINS = (50.0, 1.0)
#: Coulomb coefficient of the leg's ground (foot and knee); 0 is §4.4's frictionless ground
GROUND_FRICTION = 1.0
#: match of the simulated final object to the plan's: metres for positions, radians for angles
POSITION_TOL, ANGLE_TOL = 0.01, 0.05
#: std of the initial joint offsets drawn by ``seed`` [rad] (placement error)
START_NOISE = 1e-3


# -- the plan as read here ---------------------------------------------------------------------
def _plan_forces(plan) -> dict[str, np.ndarray]:
    arrays = getattr(plan, "arrays", None) or {}
    out = {k: np.asarray(v, float) for k, v in arrays.items()}
    name = getattr(plan, "force_name", None) or "lam"
    if name not in out and getattr(plan, "lam", None) is not None:
        out[name] = np.asarray(plan.lam, float)
    return out


def _final_signals(plan, measured: tuple[str, ...], task: str) -> tuple[str, ...]:
    """The plan's final signals (``measured`` for plans that name none); ValueError unless they
    are the ones this simulation measures."""
    names = tuple(getattr(plan, "final_signals", ()) or ()) or measured
    if names != measured:
        raise ValueError(f"{task}: cannot measure final signals {names}")
    return names


def _config(plan, cls, task_cfg=None):
    """The task config the plan was solved with (``plan.task``, plain data) unless given."""
    if task_cfg is not None:
        return task_cfg
    data = dict(getattr(plan, "task", {}) or {})
    names = {f.name for f in dataclasses.fields(cls)}
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in names}
    return cls(**kw)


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
def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


class _Chain:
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


# -- outcome ----------------------------------------------------------------------------------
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


def _planned_signal(plan, name: str, t: np.ndarray) -> np.ndarray:
    return np.interp(t, np.asarray(plan.t, float), np.asarray(plan.signals[name], float))


def _target(plan, cfg, attr: str) -> tuple[tuple[float, ...], float]:
    target = tuple(getattr(plan, "target", ()) or ()) or (float(getattr(cfg, attr)),)
    window = float(getattr(plan, "window", 0.0) or cfg.window)
    return tuple(float(x) for x in target), window


def _run(plan, n: int, nr: int, actuated: list[int], gains, q0, v0, step_dynamics, contacts_of,
         measure, final_signals, tolerances, target, window) -> PlanarOutcome:
    """The time-stepping loop shared by both tasks."""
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


def _start(plan, n_robot: int, obj0, rng, noisy: list[int]):
    q0 = np.r_[np.asarray(plan.q, float)[0], np.atleast_1d(np.asarray(obj0, float))]
    v0 = np.r_[np.asarray(plan.v, float)[0], np.zeros(len(q0) - n_robot)]
    v_obj = getattr(plan, "v_obj", None)
    if v_obj is not None and np.size(v_obj):
        v0[n_robot:] = np.asarray(v_obj, float)[0]
    q0[noisy] += START_NOISE * rng.standard_normal(len(noisy))
    return q0, v0


# -- finger rolls ellipse (§4.2) ----------------------------------------------------------------
def _finger_bodies(cfg, frames, q3):
    """(centre, A) of link 1, link 2 and E3: {c + A u : ‖u‖ ≤ 1}."""
    a, b = cfg.link_semi_axes
    out = []
    for i in range(2):
        R = _rot(frames[2, i])
        out.append((frames[:2, i] + R @ [a, 0.0], R @ np.diag([a, b])))
    a3, b3 = cfg.object_semi_axes
    out.append((np.asarray(cfg.object_centre, float), _rot(q3) @ np.diag([a3, b3])))
    return out


def simulate_finger(plan, task_cfg=None, *, seed: int = 0) -> PlanarOutcome:
    """Forward simulation of a finger_ellipse plan (§4.2): the finger under (4.13), both links
    able to touch E3, E3 on its damped hinge."""
    from planners.tasks.finger_ellipse import FingerEllipseConfig, finger_chain
    cfg = _config(plan, FingerEllipseConfig, task_cfg)
    chain = _Chain(finger_chain(cfg))
    a3, b3 = cfg.object_semi_axes
    inertia = cfg.object_mass * (a3 ** 2 + b3 ** 2) / 4        # uniform elliptical plate
    c = cfg.object_damping
    signals = _final_signals(plan, ("theta",), "finger_ellipse")
    q_obj = np.asarray(plan.q_obj, float)
    q0, v0 = _start(plan, 2, q_obj[0], np.random.default_rng(seed), [0, 1])

    def dynamics(q, v, tau):
        Mr, hr = chain.dynamics(q[:2], v[:2], cfg.gravity)
        M = np.zeros((3, 3))
        M[:2, :2] = Mr
        M[2, 2] = inertia + DT * c                            # implicit damping
        return M, np.r_[tau[:2] - hr, -c * v[2]]

    def contacts(q, cache):
        fr = chain.frames(q[:2])
        bodies = _finger_bodies(cfg, fr, q[2])
        c3, A3 = bodies[2]
        out = []
        for i in range(2):
            cl, Al = bodies[i]
            if np.linalg.norm(c3 - cl) - cfg.link_semi_axes[0] - a3 > CONTACT_MARGIN:
                continue
            phi, n, p_l, p_o, alpha = ellipse_separation(cl, Al, c3, A3, cache.get(i))
            cache[i] = alpha
            if phi > CONTACT_MARGIN:
                continue
            J = np.zeros(3)
            J[:2] = -n @ chain.point_jacobian(q[:2], fr, i, p_l)[:, :2]
            r = p_o - c3
            J[2] = n @ np.array([-r[1], r[0]])                # E3 turns about its hinge
            out.append(Contact(phi, J, tool=True, point=p_o, normal=n))
        return out

    return _run(plan, 3, 2, [0, 1], FINGER_GAINS, q0, v0, dynamics, contacts,
                lambda q: np.array([q[2]]), signals, (ANGLE_TOL,),
                *_target(plan, cfg, "target_angle"))


# -- leg kicks ball (§4.4) -----------------------------------------------------------------------


def simulate_leg(plan, task_cfg=None, *, seed: int = 0) -> PlanarOutcome:
    """Forward simulation of a leg_kick plan (§4.4): body free on its vertical rail, hip and knee
    under (4.13), the ground under the foot sphere and the knee with Coulomb friction
    ``GROUND_FRICTION`` (the physical model of §4.4's no-slip foot), the ball rolling."""
    from planners.tasks.leg_kick import LegKickConfig, leg_chain
    cfg = _config(plan, LegKickConfig, task_cfg)
    chain = _Chain(leg_chain(cfg))
    R, rf, mb = cfg.ball_radius, cfg.foot_radius, cfg.ball_mass
    signals = _final_signals(plan, ("ball_x",), "leg_kick")
    q_obj = np.asarray(plan.q_obj, float)
    q0, v0 = _start(plan, 3, q_obj[0], np.random.default_rng(seed), [1, 2])

    def dynamics(q, v, tau):
        Mr, hr = chain.dynamics(q[:3], v[:3], cfg.gravity)
        M = np.zeros((4, 4))
        M[:3, :3] = Mr
        M[3, 3] = effective_mass(mb)                          # rolling, (5.34)
        return M, np.r_[tau[:3] - hr, 0.0]

    def contacts(q, cache):
        fr = chain.frames(q[:3])
        foot, knee = fr[:2, -1], fr[:2, 1]
        Jf = chain.point_jacobian(q[:3], fr, 1, foot)
        out = []
        if foot[1] - rf < CONTACT_MARGIN:                     # foot sphere on the ground
            low = foot - [0, rf]
            Jt = chain.point_jacobian(q[:3], fr, 1, low)[0]   # slip of the sphere's lowest point
            out.append(Contact(foot[1] - rf, np.r_[Jf[1], 0.0], tool=False, point=low,
                               normal=np.array([0.0, 1.0]), Jt=np.r_[Jt, 0.0],
                               mu=GROUND_FRICTION))
        if knee[1] < CONTACT_MARGIN:                          # knee on the ground
            Jk = chain.point_jacobian(q[:3], fr, 0, knee)
            out.append(Contact(knee[1], np.r_[Jk[1], 0.0], tool=False, point=knee,
                               normal=np.array([0.0, 1.0]), Jt=np.r_[Jk[0], 0.0],
                               mu=GROUND_FRICTION))
        centre = np.array([q[3], R])
        d = foot - centre
        dist = float(np.linalg.norm(d))
        if dist - R - rf < CONTACT_MARGIN:                    # foot sphere on the ball
            n = d / dist                                      # from the ball to the foot
            out.append(Contact(dist - R - rf, np.r_[n @ Jf, -n[0]], tool=True,
                               point=centre + R * n, normal=-n))
        return out

    return _run(plan, 4, 3, [1, 2], LEG_GAINS, q0, v0, dynamics, contacts,
                lambda q: np.array([q[3]]), signals, (POSITION_TOL,),
                *_target(plan, cfg, "target_x"))


# -- strips of frames (Figs 4.4, 4.8) -------------------------------------------------------------
def _figure(n_frames: int, width_per: float = 2.2, height: float = 2.6):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width_per * n_frames, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n_frames, squeeze=False)[0]
    return fig, list(axes)


def _frame_stages(plan, n_frames: int) -> list[int]:
    if n_frames < 1:
        raise ValueError("n_frames must be ≥ 1")
    N = len(plan.t)
    return [int(round(k)) for k in np.linspace(0, N - 1, n_frames)]


def _arrow(ax, point, direction, force, scale, color):
    if force <= 1e-3:
        return
    d = np.asarray(direction) * force * scale
    ax.annotate("", xy=(point[0] + d[0], point[1] + d[1]), xytext=(point[0], point[1]),
                arrowprops={"arrowstyle": "->", "color": color, "lw": 1.5})


def frames_finger(plan, n_frames: int = 6, task_cfg=None):
    """Fig 4.4: the finger's ellipse links, E3 (its major axis marked) and the contact force on
    E3 (arrow along the normal, length ∝ λ) at n_frames evenly spaced stages."""
    from matplotlib.patches import Ellipse
    from planners.tasks.finger_ellipse import FingerEllipseConfig, finger_chain
    cfg = _config(plan, FingerEllipseConfig, task_cfg)
    chain = _Chain(finger_chain(cfg))
    lam = _plan_forces(plan).get(getattr(plan, "force_name", None) or "lam",
                               np.zeros(len(plan.t)))
    q, q_obj = np.asarray(plan.q, float), np.asarray(plan.q_obj, float)
    scale = 0.08 / max(float(np.max(lam, initial=0.0)), 1e-9)
    fig, axes = _figure(n_frames)
    a3 = cfg.object_semi_axes[0]
    for ax, k in zip(axes, _frame_stages(plan, n_frames)):
        fr = chain.frames(q[k])
        bodies = _finger_bodies(cfg, fr, q_obj[k, 0])
        for i, (c, A) in enumerate(bodies):
            ang = math.degrees(math.atan2(A[1, 0], A[0, 0]))
            w, h = 2 * np.linalg.norm(A[:, 0]), 2 * np.linalg.norm(A[:, 1])
            ax.add_patch(Ellipse(c, w, h, angle=ang, fc="#c44e52" if i == 2 else "#4c72b0",
                                 ec="k", alpha=0.8))
        c3, A3 = bodies[2]
        ax.plot(*np.c_[c3, c3 + A3[:, 0]], "k-", lw=0.8)      # E3's major axis
        ax.plot(fr[0, :2], fr[1, :2], "ko", ms=3)               # joints
        if lam[k] > 1e-3:
            phi, n, p_l, p_o, _ = ellipse_separation(*bodies[1], c3, A3)
            _arrow(ax, p_o, n, lam[k], scale, "#dd8452")
        ax.set_title(f"t = {float(plan.t[k]):.2f} s\nλ = {max(lam[k], 0.0):.2f} N", fontsize=8)
        ax.set_aspect("equal")
        r = max(cfg.base[1] + 0.05, a3 + 0.05, 4 * cfg.link_semi_axes[0])
        ax.set_xlim(-r, r)
        ax.set_ylim(-a3 - 0.05, cfg.base[1] + 0.05)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("finger rolls ellipse: plan (§4.2, Fig 4.4)", fontsize=9)
    return fig


def frames_leg(plan, n_frames: int = 6, task_cfg=None):
    """Fig 4.8: body, thigh, shank and foot, the ball and the ground, with the ground and ball
    contact forces (arrows, length ∝ λ) at n_frames evenly spaced stages."""
    from matplotlib.patches import Circle
    from planners.tasks.leg_kick import LegKickConfig, leg_chain
    cfg = _config(plan, LegKickConfig, task_cfg)
    chain = _Chain(leg_chain(cfg))
    forces = _plan_forces(plan)
    N = len(plan.t)
    lam_g = forces.get("lam_ground", np.zeros(N))
    lam_b = forces.get("lam_ball", forces.get(getattr(plan, "force_name", "") or "", np.zeros(N)))
    q, q_obj = np.asarray(plan.q, float), np.asarray(plan.q_obj, float)
    scale = 0.15 / max(float(np.max(np.r_[lam_g, lam_b], initial=0.0)), 1e-9)
    R, rf = cfg.ball_radius, cfg.foot_radius
    x_hi = max(float(q_obj[:, 0].max()), cfg.target_x) + R + 0.05
    fig, axes = _figure(n_frames, height=2.4)
    for ax, k in zip(axes, _frame_stages(plan, n_frames)):
        fr = chain.frames(q[k])
        ax.axhline(0.0, color="0.4", lw=1)
        ax.plot(fr[0], fr[1], "-o", color="#4c72b0", lw=3, ms=3)
        ax.add_patch(_body_box(fr[:2, 0]))
        foot = fr[:2, -1]
        ax.add_patch(Circle(foot, rf, fc="#4c72b0", ec="k"))
        centre = np.array([q_obj[k, 0], R])
        ax.add_patch(Circle(centre, R, fc="#c44e52", ec="k", alpha=0.8))
        ax.axvline(cfg.target_x, color="#55a868", ls="--", lw=0.8)
        _arrow(ax, foot - [0, rf], (0.0, 1.0), lam_g[k], scale, "#8172b2")
        n = (centre - foot) / max(np.linalg.norm(centre - foot), 1e-12)
        _arrow(ax, centre - R * n, n, lam_b[k], scale, "#dd8452")
        ax.set_title(f"t = {float(plan.t[k]):.2f} s\nλ_b = {max(lam_b[k], 0.0):.1f} N", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlim(-0.25, x_hi)
        ax.set_ylim(-0.02, cfg.body_height_range[1] + 0.05)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("leg kicks ball: plan (§4.4, Fig 4.8)", fontsize=9)
    return fig


def _body_box(centre, w: float = 0.08, h: float = 0.05):
    """The body on its rail, drawn as a box around the hip."""
    from matplotlib.patches import Rectangle
    return Rectangle((centre[0] - w / 2, centre[1]), w, h, fc="0.6", ec="k")
