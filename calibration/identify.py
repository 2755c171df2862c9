"""Estimators of the parameters that decide where a pushed object ends, on plain arrays (the run
folders are read into them by :mod:`lab.identify`).  Each returns an
:class:`~calibration.identify_fits.Estimate` (value, 95 % interval, unit, residuals) or a
:class:`~calibration.identify_fits.NotIdentified` saying why.

* :func:`mu_k_from_slides` — contact-free slides: m s̈ = −μ_k m g, so the speed along the push
  falls linearly at μ_k g (the sliding case of (6.2) with a kinetic coefficient);
* :func:`mu_k_from_displacement` — without a pose stream (the real rig): v² = 2 μ_k g d from
  the planned post-contact speed and the measured slide distance;
* :func:`mu_s_from_breakaway` — F_s = μ_s m g (§6.1) at the first motion, when the force at the
  onset is resolved in time;
* :func:`impulse_ratio` — measured ∫F dt per contact against the plan's λ h;
* :func:`restitution` — Newton's law (4.19), γ⁺ = −ε γ⁻, on the normal gap rate γ = (v_O − v_E)·n
  measured around each contact;
* :func:`joint_friction` — RNEA(q, q̇, q̈) = s τ_reported − τ_c sign(q̇) − b q̇ per joint (the
  torque the rigid-body model (5.9) needs equals the delivered torque minus friction);
* :func:`latency` — the delay of the applied references (MIT law (4.13)) against the drive's
  reported torque.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibration.identify_fits import (Estimate, NotIdentified, least_squares, mean_interval)
from planners.constants import GRAVITY

#: a slide counts from this speed up [m/s] (below it the block is stopping: static friction)
SLIDE_MIN_SPEED = 0.05
#: fewest speed samples of a slide segment (100 Hz poses: 50 ms)
SLIDE_MIN_SAMPLES = 5
#: joint samples slower than this carry no sign for Coulomb friction [rad/s]
JOINT_MIN_SPEED = 0.05
JOINT_MIN_SAMPLES = 100
#: a breakaway force counts as resolved when it changes less than this (relative) over the
#: pose interval in which the block first moves
BREAKAWAY_MAX_RISE = 0.2
BREAKAWAY_MOTION_M = 1e-3
#: an ε whose 95 % interval is wider than this says nothing about ε ∈ [0, 1]
EPS_MAX_WIDTH = 0.5


# ============================================================================ the object
@dataclass
class Slide:
    """One contact-free stretch of a repetition: times [s] and block position along the push
    normal [m]."""

    t: np.ndarray
    s: np.ndarray
    label: str = ""


def _speeds(sl: Slide) -> tuple[np.ndarray, np.ndarray]:
    t, s = np.asarray(sl.t, float), np.asarray(sl.s, float)
    dt = np.diff(t)
    ok = dt > 0
    v = np.diff(s)[ok] / dt[ok]
    tm = (0.5 * (t[1:] + t[:-1]))[ok]
    return tm, v


def mu_k_from_slides(slides: list[Slide], g: float = GRAVITY) -> Estimate | NotIdentified:
    """μ_k from the speed along the push over contact-free slides: one line per slide (its own
    intercept), a common slope −μ_k g (pooled least squares)."""
    rows_t, rows_v, rows_g = [], [], []
    for sl in slides:
        tm, v = _speeds(sl)
        # up to the first speed below the threshold: the stop (a later noisy sample above it
        # is no slide — keeping those would flatten the line)
        below = np.flatnonzero(v <= SLIDE_MIN_SPEED)
        keep = np.zeros(len(v), bool)
        keep[:below[0] if len(below) else len(v)] = True
        if keep.sum() < SLIDE_MIN_SAMPLES:
            continue
        rows_t.append(tm[keep]), rows_v.append(v[keep])
        rows_g.append(np.full(int(keep.sum()), len(rows_g)))
    if not rows_t:
        return NotIdentified("mu_k", f"no contact-free slide of at least {SLIDE_MIN_SAMPLES} "
                             f"pose samples faster than {SLIDE_MIN_SPEED} m/s "
                             f"({len(slides)} candidate stretch(es))")
    t, v, grp = np.concatenate(rows_t), np.concatenate(rows_v), np.concatenate(rows_g)
    k = len(rows_t)
    X = np.zeros((len(t), k + 1))
    X[np.arange(len(t)), grp] = 1.0
    X[:, k] = -g * (t - np.array([rows_t[i][0] for i in grp]))
    try:
        fit = least_squares(X, v, grp)
    except ValueError as exc:
        return NotIdentified("mu_k", f"slides do not determine a deceleration: {exc}")
    return Estimate("mu_k", float(fit.coef[k]), fit.ci95(k), "1", fit.rms, t, fit.residual,
                    "m/s", len(t), f"pooled line fit of speed vs time over {k} slide(s)")


def mu_k_from_displacement(v_after: list[float], distance: list[float],
                           g: float = GRAVITY) -> Estimate | NotIdentified:
    """μ_k = v² / (2 g d) per repetition (v: speed along the push at the last contact's end, d:
    the slide from there to rest), mean and t interval over repetitions."""
    mus = [v * v / (2.0 * g * d) for v, d in zip(v_after, distance)
           if v > SLIDE_MIN_SPEED and d > 1e-3 and math.isfinite(v * d)]
    if len(mus) < 2:
        return NotIdentified("mu_k", f"{len(mus)} repetition(s) with a post-contact speed and a "
                             "measured slide: need 2 for an interval")
    m, ci = mean_interval(mus)
    res = np.asarray(mus) - m
    return Estimate("mu_k", m, ci, "1", float(np.sqrt(np.mean(res ** 2))),
                    np.arange(1, len(mus) + 1, dtype=float), res, "1", len(mus),
                    "v²/(2 g d): planned post-contact speed, measured final position")


def mu_s_from_breakaway(t_force: np.ndarray, force: np.ndarray, t_pose: np.ndarray,
                        s_pose: np.ndarray, mass: float, g: float = GRAVITY,
                        label: str = "") -> Estimate | NotIdentified:
    """F_s = μ_s m g at the block's first motion.  The onset t_on is dated back from the first
    two poses past :data:`BREAKAWAY_MOTION_M` assuming a start from rest at constant
    acceleration (s = a (t − t_on)² / 2: √s is linear in t), and F_s is the normal force there.
    Not identified when the force changes by more than :data:`BREAKAWAY_MAX_RISE` of itself
    within one pose interval around t_on (an impact), or when more than that share of it
    accelerates the block (m a: a push — the force then is μ_k m g + m a, not F_s)."""
    t_pose, s_pose = np.asarray(t_pose, float), np.asarray(s_pose, float)
    t_force, force = np.asarray(t_force, float), np.asarray(force, float)
    d = np.abs(s_pose - s_pose[0]) if len(s_pose) else s_pose
    moved = np.flatnonzero(d > BREAKAWAY_MOTION_M)
    if len(moved) == 0 or moved[0] == 0 or moved[0] + 1 >= len(d):
        return NotIdentified("mu_s", f"{label}: the block never moved (or moved at once)")
    i = int(moved[0])
    r1, r2 = math.sqrt(d[i]), math.sqrt(d[i + 1])
    dt = t_pose[i + 1] - t_pose[i]
    t_on = float(t_pose[i] - r1 * dt / (r2 - r1)) if r2 > r1 else float(t_pose[i - 1])
    t_on = min(max(t_on, float(t_pose[0])), float(t_pose[i]))
    m = np.abs(t_force - t_on) <= 0.5 * dt
    if m.sum() < 2:
        return NotIdentified("mu_s", f"{label}: no force samples at the first motion")
    f = force[m]
    lo, hi = float(np.min(f)), float(np.max(f))
    if hi <= 0 or (hi - lo) > BREAKAWAY_MAX_RISE * hi:
        return NotIdentified("mu_s", f"{label}: the force goes from {lo:.2f} to {hi:.2f} N within "
                             f"the {1e3 * dt:.0f} ms around the block's first motion (an "
                             "impact, not a breakaway pull)")
    accel = 2.0 * ((r2 - r1) / dt) ** 2          # of s = a (t − t_on)² / 2
    if mass * accel > BREAKAWAY_MAX_RISE * float(np.mean(f)):
        return NotIdentified("mu_s", f"{label}: the block starts at {accel:.2f} m/s²: m a = "
                             f"{mass * accel:.2f} N of the {np.mean(f):.2f} N at first motion "
                             "accelerates it (a push, not a slow breakaway pull)")
    mg = mass * g
    return Estimate("mu_s", float(np.mean(f)) / mg, (lo / mg, hi / mg), "1", float(np.std(f)),
                    t_force[m], f - np.mean(f), "N", int(m.sum()),
                    "force at the first motion (dated back from the poses) / m g")


def impulse_ratio(measured: list[float], planned: list[float]) -> Estimate | NotIdentified:
    """J_measured ≈ r J_plan over the contacts (least squares through the origin)."""
    pairs = [(mj, pj) for mj, pj in zip(measured, planned)
             if math.isfinite(mj) and math.isfinite(pj) and pj > 0]
    if len(pairs) < 2:
        return NotIdentified("impulse_ratio", f"{len(pairs)} contact(s) with a measured and a "
                             "planned impulse: need 2")
    m, p = (np.array(x, float) for x in zip(*pairs))
    fit = least_squares(p[:, None], m)
    return Estimate("impulse_ratio", float(fit.coef[0]), fit.ci95(0), "1", fit.rms,
                    np.arange(1, len(m) + 1, dtype=float), fit.residual, "N s", len(m),
                    "∫F dt per contact against the plan's Σ λ h")


def restitution(tool_before, tool_after, obj_before, obj_after,
                min_approach: float = 0.05) -> Estimate | NotIdentified:
    """ε of (4.19) from normal speeds [m/s] around each contact: (v_O⁺ − v_E⁺) ≈ ε (v_E⁻ − v_O⁻),
    least squares through the origin over the contacts approaching faster than
    ``min_approach``."""
    tb, ta, ob, oa = (np.asarray(x, float) for x in (tool_before, tool_after, obj_before,
                                                      obj_after))
    approach, sep = tb - ob, oa - ta
    ok = np.isfinite(approach) & np.isfinite(sep) & (approach > min_approach)
    if ok.sum() < 2:
        return NotIdentified("eps_n", f"{int(ok.sum())} contact(s) approaching faster than "
                             f"{min_approach} m/s with the speeds after it: need 2")
    fit = least_squares(approach[ok][:, None], sep[ok])
    lo, hi = fit.ci95(0)
    if hi - lo > EPS_MAX_WIDTH:
        return NotIdentified("eps_n", f"ε = {fit.coef[0]:.3g} with a 95 % interval [{lo:.3g}, "
                             f"{hi:.3g}] wider than {EPS_MAX_WIDTH} ({int(ok.sum())} contacts "
                             "that disagree: the tool keeps pushing, no free impact)")
    return Estimate("eps_n", float(fit.coef[0]), fit.ci95(0), "1", fit.rms,
                    np.arange(1, int(ok.sum()) + 1, dtype=float), fit.residual, "m/s",
                    int(ok.sum()), "separation / approach speed along the push (4.19)")


# ============================================================================ the arm
def joint_friction(tau_model: np.ndarray, tau_reported: np.ndarray, v: np.ndarray,
                   names: tuple[str, ...], t: np.ndarray | None = None,
                   groups: np.ndarray | None = None, sign: np.ndarray | None = None,
                   ) -> tuple[list[Estimate], list[NotIdentified]]:
    """Per joint j, least squares of RNEA_j = s_j τ_j − τ_c,j sign(q̇_j) − b_j q̇_j over the
    samples moving faster than :data:`JOINT_MIN_SPEED` (all arrays (n, nj), already filtered
    alike; ``sign``: the Coulomb regressor sign(q̇) filtered like the torque, default sign(v)).
    Gives ``torque_scale.<j>`` [1], ``joint_coulomb.<j>`` [N m], ``joint_viscous.<j>``
    [N m s/rad]."""
    tau_model, tau_reported, v = (np.asarray(x, float) for x in (tau_model, tau_reported, v))
    n = len(v)
    t = np.arange(n, dtype=float) if t is None else np.asarray(t, float)
    groups = np.zeros(n, int) if groups is None else np.asarray(groups)
    sign = np.sign(v) if sign is None else np.asarray(sign, float)
    found, missing = [], []
    for j, name in enumerate(names):
        m = (np.abs(v[:, j]) > JOINT_MIN_SPEED) & np.isfinite(tau_model[:, j]) & \
            np.isfinite(tau_reported[:, j])
        if m.sum() < JOINT_MIN_SAMPLES:
            for p in ("torque_scale", "joint_coulomb", "joint_viscous"):
                missing.append(NotIdentified(f"{p}.{name}", f"{int(m.sum())} samples moving "
                                             f"faster than {JOINT_MIN_SPEED} rad/s: need "
                                             f"{JOINT_MIN_SAMPLES} (no free motion of {name})"))
            continue
        X = np.column_stack([tau_reported[m, j], -sign[m, j], -v[m, j]])
        try:
            fit = least_squares(X, tau_model[m, j], groups[m])
        except ValueError as exc:
            for p in ("torque_scale", "joint_coulomb", "joint_viscous"):
                missing.append(NotIdentified(f"{p}.{name}", f"{name}: {exc}"))
            continue
        for i, (p, unit) in enumerate((("torque_scale", "1"), ("joint_coulomb", "N m"),
                                       ("joint_viscous", "N m s/rad"))):
            found.append(Estimate(f"{p}.{name}", float(fit.coef[i]), fit.ci95(i), unit, fit.rms,
                                  t[m], fit.residual, "N m", int(m.sum()),
                                  "RNEA vs reported torque, per-joint least squares"))
    return found, missing


@dataclass
class Commands:
    """Host-side MIT references and drive replies on one time axis [s] ((n, nj) arrays)."""

    t_ref: np.ndarray
    p_ref: np.ndarray
    v_ref: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    ff: np.ndarray
    t_js: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    tau_max: np.ndarray | None = None
    group: int = 0


def _interp(t_new, t, x):
    return np.column_stack([np.interp(t_new, t, x[:, j]) for j in range(x.shape[1])])


def _law_residual(c: Commands, d_ref: float, d_state: float, t: np.ndarray) -> np.ndarray:
    """τ_reported(t) − [kp (p_ref − q) + kd (v_ref − v) + ff], references at t − d_ref, the
    state at t − d_state (all interpolated)."""
    tr = t - d_ref
    ts = t - d_state
    law = (_interp(tr, c.t_ref, c.kp) * (_interp(tr, c.t_ref, c.p_ref) - _interp(ts, c.t_js, c.q))
           + _interp(tr, c.t_ref, c.kd) * (_interp(tr, c.t_ref, c.v_ref)
                                           - _interp(ts, c.t_js, c.v))
           + _interp(tr, c.t_ref, c.ff))
    if c.tau_max is not None:
        law = np.clip(law, -c.tau_max, c.tau_max)
    return (_interp(t, c.t_js, c.tau) - law).ravel()


def latency(runs: list[Commands], period: float, max_delay: float = 0.01,
            min_samples: int = 200, search_samples: int = 4000
            ) -> tuple[Estimate | NotIdentified, float]:
    """The command latency L = d_ref − d_state [s]: the reported torque is the MIT law of the
    references d_ref ago and the state d_state ago (the reply's own bookkeeping, one period in
    the emulated drives, cancels in the difference).  Grid search of the squared residual in
    both delays (on at most ``search_samples`` replies), refined to a twentieth of ``period``
    and then by a parabola through the last grid's neighbours; the interval is the linearised
    fit's (all replies) widened by that grid's resolution.  Also returns d_state (where in time
    the reported torque belongs to the state)."""
    data = []
    for c in runs:
        lo = max(c.t_ref[0], c.t_js[0]) + max_delay + period
        hi = min(c.t_ref[-1], c.t_js[-1])
        t = c.t_js[(c.t_js >= lo) & (c.t_js <= hi)]
        if len(t):
            data.append((c, t))
    n = sum(len(t) for _, t in data)
    if n < min_samples:
        return NotIdentified("latency_s", f"{n} joint-state samples with references around "
                             f"them: need {min_samples}"), period / 2
    stride = max(1, n // search_samples)
    coarse = [(c, t[::stride]) for c, t in data]

    def sse(dr, ds, sets=coarse):
        return sum(float(np.sum(_law_residual(c, dr, ds, t) ** 2)) for c, t in sets)

    grid = np.arange(0.0, max_delay + 1e-12, period)
    _, dr, ds = min((sse(a, b), a, b) for a in grid for b in grid)
    step = period
    for step in (period / 4, period / 20):
        local = np.arange(-4, 5) * step
        _, dr, ds = min((sse(dr + a, ds + b), dr + a, ds + b) for a in local for b in local
                        if dr + a >= 0 and ds + b >= 0)
    dr, ds = _parabola(lambda x: sse(x, ds), dr, step), _parabola(lambda x: sse(dr, x), ds, step)
    r = np.concatenate([_law_residual(c, dr, ds, t) for c, t in data])
    h = period / 20
    J = np.column_stack([
        (np.concatenate([_law_residual(c, dr + h, ds, t) for c, t in data]) - r) / h,
        (np.concatenate([_law_residual(c, dr, ds + h, t) for c, t in data]) - r) / h])
    groups = np.concatenate([np.full(len(t) * c.p_ref.shape[1], i) for i, (c, t) in
                             enumerate(data)])
    try:      # the linearised problem r ≈ r0 + J δ: its LS covariance is that of the delays
        fit = least_squares(J, r, groups)
    except ValueError as exc:
        return NotIdentified("latency_s", f"the references do not excite a delay: {exc}"), ds
    a = np.array([1.0, -1.0])
    value = dr - ds
    half = math.hypot(1.96 * math.sqrt(max(float(a @ fit.cov @ a), 0.0)), step)
    t_all = np.concatenate([np.repeat(t, c.p_ref.shape[1]) for c, t in data])
    return (Estimate("latency_s", float(value), (value - half, value + half), "s",
                     float(np.sqrt(np.mean(r ** 2))), t_all, r, "N m", len(r),
                     f"MIT-law delay fit (references {dr * 1e3:.3f} ms, state "
                     f"{ds * 1e3:.3f} ms before the reported torque)"), float(ds))


def _parabola(f, x0: float, h: float) -> float:
    """The vertex of the parabola through f(x0 − h), f(x0), f(x0 + h), kept within ±h."""
    if x0 - h < 0:
        return x0
    a, b, c = f(x0 - h), f(x0), f(x0 + h)
    den = a - 2 * b + c
    if den <= 0:
        return x0
    return float(x0 + np.clip(0.5 * h * (a - c) / den, -h, h))
