"""The estimators' inputs taken from recorded runs: contact windows and impulses
(lab.report.force: the F/T force Kalman/RTS-smoothed, a contact where it stands above the
noise), the contact-free slides of the block and its speeds around each contact, the tool's
speed along the push (J_P(q) q̇ · n, (5.7)), the free-space joint samples with the model's
inverse dynamics, and the commands against the replies.

Filtering for the joint fit: the recorded positions and the reported torques pass through the
same zero-phase low-pass (Butterworth, :data:`LOWPASS_HZ`, forward and backward), then q̇ and q̈
are central differences of the smoothed positions — so that both sides of
RNEA(q, q̇, q̈) = s τ − τ_c sign q̇ − b q̇ see one filter.  (A Savitzky–Golay second derivative
would not do: its response falls off sooner than its smoothing's, which biased s low by up
to 10 % on the inertia-dominated joints.)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt

from calibration.identify import Commands, Slide
from lab.identify.recorded import Recorded
from lab.report.force import force_estimate
from planners.objects.block import push_normal

LOWPASS_HZ = 20.0
#: samples this many filter time constants (1 / LOWPASS_HZ) from a recording's ends are left out
EDGE_PERIODS = 3.0
#: joint samples within this of a contact window are not free motion [s]
CONTACT_GUARD_S = 0.05
#: the tracked trajectory plus the tracking's extra time [s]
AFTER_END_S = 0.5


@dataclass
class Contact:
    rep: str
    t0: float
    t1: float
    impulse_Ns: float            # ‖∫F dt‖ over the window (smoothed force)
    impulse_plan_Ns: float       # Σ λ h of the matched planned contact (NaN if none)
    tool_before: float           # speeds along the push normal [m/s]
    tool_after: float
    obj_before: float
    obj_after: float


@dataclass
class RepetitionData:
    label: str
    contacts: list[Contact]
    slides: list[Slide]
    t_force: np.ndarray
    force_n: np.ndarray          # smoothed normal force magnitude [N]
    t_pose: np.ndarray
    s_pose: np.ndarray           # block position along the push [m]


def normal_of(plan) -> np.ndarray:
    return push_normal(float((plan.task.get("block") or {}).get("yaw", 0.0))) if plan else \
        push_normal(0.0)


def planned_contacts(plan) -> list[tuple[float, float, float]]:
    """(start, end, Σ λ h) of each run of consecutive contact stages of the plan."""
    stages = plan.contact_stages
    out: list[list[int]] = []
    for k in stages:
        if out and k == out[-1][-1] + 1:
            out[-1].append(k)
        else:
            out.append([k])
    return [(float(plan.t[g[0]]), float(plan.t[min(g[-1] + 1, plan.N - 1)]),
             float(np.sum(plan.lam[g]) * plan.h)) for g in out]


def _speed_at(t: np.ndarray, s: np.ndarray, at: float, side: str) -> float:
    """Speed from the two pose samples just before (side "before") or after ``at``."""
    if len(t) < 2:
        return float("nan")
    i = int(np.searchsorted(t, at))
    i = min(max(i, 1), len(t) - 1) if side == "before" else min(max(i, 0), len(t) - 2)
    a, b = (i - 1, i) if side == "before" else (i, i + 1)
    return float((s[b] - s[a]) / (t[b] - t[a])) if t[b] > t[a] else float("nan")


def tool_speed(model, f: Recorded, n: np.ndarray, at: float) -> float:
    """The tool's speed along ``n`` at time ``at`` (nearest joint state)."""
    if model is None or not len(f.t_js):
        return float("nan")
    i = int(np.clip(np.searchsorted(f.t_js, at), 0, len(f.t_js) - 1))
    q, v = f.q[i], f.v[i]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
        return float("nan")
    return float(n @ (model.jac_tool(q) @ v))


def repetition(f: Recorded, model) -> RepetitionData | None:
    """Contacts, slides and breakaway signals of one execute recording (None without force)."""
    est = force_estimate(f.run_file())
    if est is None:
        return None
    n = normal_of(f.plan)
    label = f.path.name
    # from the trajectory start on: before it the block is being placed (or off the table)
    on = (f.t_block >= 0.0) & np.all(np.isfinite(f.block[:, :2]), axis=1) if len(f.block) else \
        np.zeros(0, bool)
    tp, xy = f.t_block[on], f.block[on, :2]
    s = (xy - xy[:1]) @ n[:2] if len(xy) else np.zeros(0)
    planned = planned_contacts(f.plan) if f.plan is not None else []
    used: set[int] = set()
    contacts = []
    for a, b in est.windows:
        m = (est.t >= a) & (est.t <= b)
        J = float(np.linalg.norm(np.trapezoid(est.smooth[m], est.t[m], axis=0))) \
            if m.sum() >= 2 else float("nan")
        match = [i for i, (pa, pb, _) in enumerate(planned) if i not in used
                 and pa <= b + 0.1 and pb >= a - 0.1]
        jp = float("nan")
        if match:
            i = min(match, key=lambda i: abs(0.5 * (planned[i][0] + planned[i][1]) - 0.5 * (a + b)))
            used.add(i)
            jp = planned[i][2]
        contacts.append(Contact(label, a, b, J, jp, tool_speed(model, f, n, a),
                                tool_speed(model, f, n, b), _speed_at(tp, s, a, "before"),
                                _speed_at(tp, s, b, "after")))
    slides = []
    edges = [w[1] for w in est.windows]
    starts = [w[0] for w in est.windows[1:]] + [np.inf]
    for i, (a, b) in enumerate(zip(edges, starts)):
        m = (tp > a) & (tp < b)
        if m.sum() >= 3:
            slides.append(Slide(tp[m], s[m], f"{label} after contact {i + 1}"))
    return RepetitionData(label, contacts, slides, est.t, est.magnitude, tp, s)


def _lowpass(x: np.ndarray, dt: float) -> np.ndarray:
    sos = butter(2, min(LOWPASS_HZ, 0.4 / dt), fs=1.0 / dt, output="sos")
    return sosfiltfilt(sos, x, axis=0)


@dataclass
class JointSamples:
    t: np.ndarray
    tau_model: np.ndarray        # RNEA(q, q̇, q̈) [N m]
    tau: np.ndarray              # reported, equally smoothed [N m]
    v: np.ndarray                # filtered q̇ [rad/s]
    groups: np.ndarray
    sign: np.ndarray             # sign(q̇) through the same low-pass


def joint_samples(files: list[Recorded], model, d_state: float, period: float,
                  windows: dict | None = None) -> JointSamples | None:
    """Free-space samples of the trajectory spans of ``files`` (contact windows of ``windows``
    [path → list of (a, b)] left out), each reported torque paired with the state at
    t − d_state + period / 2 (the middle of the period the torque was held over)."""
    rows = []
    for g, f in enumerate(files):
        ok = np.all(np.isfinite(f.q), axis=1) & np.all(np.isfinite(f.tau), axis=1)
        t, q, tau = f.t_js[ok], f.q[ok], f.tau[ok]
        if len(t) < 50:
            continue
        dt = float(np.median(np.diff(t)))
        if len(t) <= 30:
            continue
        qf, tauf = _lowpass(q, dt), _lowpass(tau, dt)
        vf = np.gradient(qf, t, axis=0)
        af = np.gradient(vf, t, axis=0)
        # Coulomb friction switches with the sign of q̇: the torque saw it unfiltered, so its
        # regressor is that switch passed through the same low-pass
        sgn = _lowpass(np.sign(vf), dt)
        ts = t - d_state + 0.5 * period
        edge = EDGE_PERIODS / LOWPASS_HZ        # the filter's and the differences' start-up
        keep = (t >= 0.0) & (t <= f.t_end + AFTER_END_S) & (ts >= t[0] + edge) & \
            (ts <= t[-1] - edge)
        for a, b in (windows or {}).get(f.path, []):
            keep &= (t < a - CONTACT_GUARD_S) | (t > b + CONTACT_GUARD_S)
        if keep.sum() < 10:
            continue
        interp = [np.column_stack([np.interp(ts[keep], t, x[:, j]) for j in range(x.shape[1])])
                  for x in (qf, vf, af, sgn)]
        qs, vs, as_, ss = interp
        tm = np.array([model.rnea(qs[i], vs[i], as_[i]) for i in range(len(qs))])
        rows.append((t[keep], tm, tauf[keep], vs, np.full(int(keep.sum()), g), ss))
    if not rows:
        return None
    return JointSamples(*(np.concatenate(c) for c in zip(*rows)))


def commands(files: list[Recorded], tau_max) -> list[Commands]:
    """References and replies over each file's trajectory span."""
    out = []
    for g, f in enumerate(files):
        if len(f.t_ref) < 20 or len(f.t_js) < 20:
            continue
        mr = (f.t_ref >= -0.1) & (f.t_ref <= f.t_end + AFTER_END_S)
        mr &= np.all(np.isfinite(f.p_ref) & np.isfinite(f.v_ref) & np.isfinite(f.ff)
                     & np.isfinite(f.kp) & np.isfinite(f.kd), axis=1)
        ms = (f.t_js >= -0.1) & (f.t_js <= f.t_end + AFTER_END_S)
        ms &= np.all(np.isfinite(f.q) & np.isfinite(f.v) & np.isfinite(f.tau), axis=1)
        if mr.sum() < 20 or ms.sum() < 20:
            continue
        out.append(Commands(f.t_ref[mr], f.p_ref[mr], f.v_ref[mr], f.kp[mr], f.kd[mr],
                            f.ff[mr], f.t_js[ms], f.q[ms], f.v[ms], f.tau[ms],
                            None if tau_max is None else np.asarray(tau_max, float), g))
    return out
