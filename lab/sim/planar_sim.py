"""An independent forward simulation of the planar tasks' plans (issue 10, item 5; thesis §4.2
finger rolls ellipse, §4.4 leg kicks ball), and their strip-of-frames figures (Figs 4.4, 4.8).

The two tasks: their bodies, their contacts, what they measure, their gains; the time-stepping,
the contact solver (the inelastic LCP by projected Gauss–Seidel), the support-function
separation and the chain kinematics are :mod:`lab.sim.planar_contact`'s, independent of the
planner's contact model: only the robot's rigid-body terms M(q), b(q, q̇), g(q) are taken from
:mod:`planners.planar` (the model, not the transcription).  Per task:

- **contact detection**: each finger link against E3, ellipse–ellipse by the support-function
  separation (:func:`lab.sim.planar_contact.ellipse_separation`) — no use of the planner's contour
  parameters (4.7)–(4.11); foot sphere against ground, knee against ground, foot sphere against
  ball by centre distances;
- **friction**: the finger–ellipse and foot–ball contacts are frictionless as in (4.1).
  The leg's ground has friction (``GROUND_FRICTION``): §4.4 plans on a frictionless ground but
  imposes zero tangential foot velocity while the foot touches it, a condition a frictionless
  ground cannot enforce (nothing holds the foot) — what enforces it physically is a sticking
  contact, i.e. friction, the plan's horizontal ground force being whatever that needs
  (inside the cone for μ = 1 unless the plan leans steeply); a frictionless sim lets the foot
  slide where the plan holds it.

The joints follow the thesis's tracking law (4.13) (:func:`lab.sim.planar_contact.run`) with gains
``FINGER_GAINS``, ``LEG_GAINS`` (per actuated joint), kept low so that the object
motion comes from the planned torques and the contact, not from a stiff position servo (the
leg's measured against its plans, see ``LEG_GAINS``).  The objects: E3 is a uniform elliptical
plate on a damped hinge; the ball rolls without slip, so its centre moves as a mass 7m/5 under
a force through it ((5.26), planners.objects.ball.effective_mass; it stays on the ground).

This module imports lab.sim.planar_contact, planners.objects.ball and, on use, the tasks' configs
and chains (planners.tasks.finger_ellipse, planners.tasks.leg_kick) and matplotlib;
lab.sim.planar_contact never imports it.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from lab.sim.planar_contact import (CONTACT_MARGIN, DT, Chain, Contact, PlanarOutcome,
                                    ellipse_separation, run)
from planners.objects.ball import effective_mass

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


def _target(plan, cfg, attr: str) -> tuple[tuple[float, ...], float]:
    target = tuple(getattr(plan, "target", ()) or ()) or (float(getattr(cfg, attr)),)
    window = float(getattr(plan, "window", 0.0) or cfg.window)
    return tuple(float(x) for x in target), window


def _start(plan, n_robot: int, obj0, rng, noisy: list[int]):
    q0 = np.r_[np.asarray(plan.q, float)[0], np.atleast_1d(np.asarray(obj0, float))]
    v0 = np.r_[np.asarray(plan.v, float)[0], np.zeros(len(q0) - n_robot)]
    v_obj = getattr(plan, "v_obj", None)
    if v_obj is not None and np.size(v_obj):
        v0[n_robot:] = np.asarray(v_obj, float)[0]
    q0[noisy] += START_NOISE * rng.standard_normal(len(noisy))
    return q0, v0


# -- finger rolls ellipse (§4.2) ----------------------------------------------------------------
def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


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
    chain = Chain(finger_chain(cfg))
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

    return run(plan, 3, 2, [0, 1], FINGER_GAINS, q0, v0, dynamics, contacts,
                lambda q: np.array([q[2]]), signals, (ANGLE_TOL,),
                *_target(plan, cfg, "target_angle"))


# -- leg kicks ball (§4.4) -----------------------------------------------------------------------


def simulate_leg(plan, task_cfg=None, *, seed: int = 0) -> PlanarOutcome:
    """Forward simulation of a leg_kick plan (§4.4): body free on its vertical rail, hip and knee
    under (4.13), the ground under the foot sphere and the knee with Coulomb friction
    ``GROUND_FRICTION`` (the physical model of §4.4's no-slip foot), the ball rolling."""
    from planners.tasks.leg_kick import LegKickConfig, leg_chain
    cfg = _config(plan, LegKickConfig, task_cfg)
    chain = Chain(leg_chain(cfg))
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

    return run(plan, 4, 3, [1, 2], LEG_GAINS, q0, v0, dynamics, contacts,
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
    chain = Chain(finger_chain(cfg))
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
    chain = Chain(leg_chain(cfg))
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
