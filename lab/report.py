"""`lab report`: figures, statistics and one self-contained HTML page from recorded runs.

Input: one or more run folders ``data/runs/<UTC>-<protocol>/`` as the lab runner writes them.
Only the MCAP files of a folder are read (``*.mcap``, one per step and repetition): the
executed plan, the protocol and the calibration come from each file's attachments
(``plan.json``, ``protocol.yaml``, ``calibration.yaml``), the step, repetition and time-scaling
factor from its ``run`` metadata record (or, failing that, from the file name).  Nothing is
re-simulated and no plan or summary file on disk is consulted.  Truncated files (a killed run)
are reported with what they hold; a repetition without ``/outcome`` gets no final error.

Time axis: seconds from the ``trajectory_start`` event on ``/events`` (the plan's t = 0); a
file without that event falls back to its first ``/controller/reference`` message (noted).

Outputs (in ``--out``, default ``RUN_DIR/report/`` or ``report-<UTC>/`` next to the first of
several folders):

* ``<run>_joints.png`` joint positions of the execute repetitions against the reference
  (and the plan's stages), thesis Fig 6.6;
* ``<run>_tool.png`` tool position by forward kinematics of the measured joints against the
  plan's ``tool_x/y/z``, Fig 6.7;
* ``<run>_force.png`` measured normal force (raw and Kalman/RTS-smoothed) against the planned
  λ held over each interval, with the impulses ∫F dt and ∫λ dt, Fig 6.8;
* ``<run>_time_scaling.png`` the dynamic time-scaling ladder: largest tracking error per joint
  against k (when ``time_scaling_k*.mcap`` files exist);
* ``final_error.png`` final-position error per repetition (and with several folders
  ``final_error_by_experiment.png``: all experiments in one plot), Fig 6.18;
* ``repetitions.csv``: one row per execute repetition, the columns of
  :data:`REPETITION_COLUMNS` then error_vs_plan_m, impulse_raw_Ns, max_tool_error_m, per-joint
  max errors, the F/T noise and smoother band used, data_end_s, complete, outcome, rig, file
  (a truncated file that ends before the planned contact is over gets no impulse or peak);
  ``summary.csv`` per protocol (mean, std, min, max of error_m, success count, ...);
  ``time_scaling.csv``; ``report.html`` with every figure embedded (base64 PNG) and the tables.
  :func:`build_report` returns a :class:`Report` whose ``str()`` is the HTML path.

Force estimation (:func:`smooth_force`).  The F/T samples (bias-removed, 1 kHz) are smoothed
per force component with a Kalman filter and RTS smoother (filterpy) on a constant-velocity
model of the force (white-noise "force acceleration" of spectral density q), and the normal
force is the magnitude of the smoothed vector.  Smoothing the components, not |F|, is
deliberate: the magnitude of a zero-mean noisy vector is biased upwards (≈ 1.6 σ at zero force,
0.8 N for σ = 0.5 N), a floor no filter of |F| removes and that would swamp the impulse.

* measurement noise σ: the per-axis standard deviation of the pre-contact part of the signal
  (more than :data:`PRE_CONTACT_MARGIN_S` before the plan's first contact stage, at least
  :data:`MIN_NOISE_SAMPLES` samples); else a robust estimate from the sample-to-sample
  differences (1.4826 · MAD(ΔF) / √2); else :data:`DEFAULT_FT_NOISE_STD`;
* process noise: q = (2π f_c)⁴ σ² Δt for a nominal bandwidth f_c chosen by maximum likelihood
  (the filter's innovation log-likelihood of the force along its dominant direction) on the
  grid :data:`BANDWIDTHS_HZ`: a sharp impact selects a wide band, a slow push a narrow one;
* contact windows: where the smoothed magnitude exceeds its pre-contact floor by
  max(6 std, :data:`MIN_CONTACT_EXCESS_N`), padded by :data:`CONTACT_PAD_S`;
* measured impulse: Σ over the windows of ‖∫F dt‖ (the integral of the smoothed force vector,
  free of the magnitude's noise floor; equal to ∫|F| dt when the force keeps its direction
  during a contact); planned impulse ∫λ dt with λ_k held over each interval (ZOH);
* peak force: the largest smoothed magnitude.

Public API: :func:`build_report`, :func:`load_run`, :func:`read_run_file`, :func:`smooth_force`,
:func:`kalman_rts`, :func:`plan_from_bytes`, :func:`default_out_dir`, :class:`ReportError`.
"""
from __future__ import annotations

import base64
import html
import math
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
import yaml
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lab.recorder import read_recording
from planners import plan as plan_file
from planners.plan import Plan, PlanError

#: F/T noise per axis used when the signal is too short to estimate it [N]
DEFAULT_FT_NOISE_STD = 0.5
#: nominal smoother bandwidths searched by maximum likelihood [Hz]
BANDWIDTHS_HZ = (5.0, 10.0, 20.0, 40.0, 80.0, 160.0, 320.0)
#: the noise estimate uses samples ending this long before the plan's first contact [s]
PRE_CONTACT_MARGIN_S = 0.1
MIN_NOISE_SAMPLES = 50
#: force samples farther than this outside the trajectory are not filtered [s]
FILTER_PAD_S = 0.5
#: a contact needs the smoothed force this far above the pre-contact floor (at least) [N]
MIN_CONTACT_EXCESS_N = 0.5
#: padding of each detected contact window [s]
CONTACT_PAD_S = 0.02
#: figures show the trajectory from this long before its start to this long after its end [s]
VIEW_PRE_S, VIEW_POST_S = 0.2, 0.3

USED_STEPS = ("execute", "time_scaling")
REPETITION_COLUMNS = ("run", "protocol", "repetition", "final_x", "final_y", "error_m",
                      "within_target", "peak_force_N", "impulse_measured_Ns", "impulse_plan_Ns",
                      "max_tracking_error_rad")


class ReportError(ValueError):
    """Input that cannot be reported (no such folder, no readable MCAP, ...)."""


# ============================================================================ reading
@dataclass
class RunFile:
    """One MCAP of a run folder, decoded; times in seconds from ``trajectory_start``."""

    path: Path
    run: str
    step: str
    repetition: int | None
    k: float | None
    protocol: str
    rig: str
    complete: bool
    n_messages: int
    plan: Plan | None
    plan_source: str                     # "attachment", "sibling <file>" or "missing"
    protocol_doc: dict | None
    t0_ns: int | None
    joint_names: tuple[str, ...]
    t_js: np.ndarray                     # (n,)
    q_js: np.ndarray                     # (n, nj), joints in joint_names order
    t_ref: np.ndarray
    q_ref: np.ndarray
    t_ft: np.ndarray
    force: np.ndarray                    # (n, 3) [N]
    t_block: np.ndarray
    block: np.ndarray                    # (n, 3) x, y, yaw
    outcome: dict | None
    events: list[tuple[float, str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def t_end(self) -> float:
        """End of the tracked trajectory [s]: the ``trajectory_end`` event, else the plan's
        horizon, else the last joint state."""
        ends = [t for t, kind, _ in self.events if kind == "trajectory_end"]
        if ends:
            return float(ends[0])
        if self.plan is not None:
            return self.plan.horizon
        return float(self.t_js[-1]) if len(self.t_js) else 0.0

    @property
    def view(self) -> tuple[float, float]:
        """Time span the figures show: the trajectory, not the arming and placing moves."""
        end = max(self.t_end, self.plan.horizon if self.plan is not None else 0.0)
        return -VIEW_PRE_S, end + VIEW_POST_S

    @property
    def label(self) -> str:
        if self.step == "time_scaling":
            return f"k={self.k:g}" if self.k is not None else self.path.stem
        return f"rep {self.repetition}" if self.repetition is not None else self.path.stem


@dataclass
class Run:
    path: Path
    name: str
    files: list[RunFile]
    skipped: list[tuple[str, str]]       # (file name, reason)

    @property
    def executes(self) -> list[RunFile]:
        return sorted((f for f in self.files if f.step == "execute"),
                      key=lambda f: (f.repetition is None, f.repetition or 0, f.path.name))

    @property
    def ladder(self) -> list[RunFile]:
        return sorted((f for f in self.files if f.step == "time_scaling"),
                      key=lambda f: -(f.k or 0.0))

    @property
    def protocol(self) -> str:
        for f in self.files:
            if f.protocol:
                return f.protocol
        return self.name


def plan_from_bytes(data: bytes, source: str = "plan.json attachment") -> Plan:
    """Parse plan-file content (``*.plan.json`` bytes) with :func:`planners.plan.loads`."""
    return plan_file.loads(data, source)


_REP = re.compile(r"rep(\d+)")
_K = re.compile(r"_k(\d+(?:\.\d*)?)")


def _step_from_name(stem: str) -> str:
    for step in ("execute", "time_scaling", "place_block"):
        if stem.startswith(step):
            return step
    return stem.split("_")[0]


def _to_int(s) -> int | None:
    try:
        return int(float(s))
    except (TypeError, ValueError):
        return None


def _to_float(s) -> float | None:
    try:
        x = float(s)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _joint_matrix(msgs, names: tuple[str, ...], key: str, t0: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.empty(len(msgs))
    out = np.full((len(msgs), len(names)), np.nan)
    col = {n: i for i, n in enumerate(names)}
    for r, (log_t, m) in enumerate(msgs):
        t[r] = (log_t - t0) * 1e-9
        for j in m.get("joints", ()):
            i = col.get(j.get("name"))
            v = j.get(key)
            if i is not None and v is not None:
                out[r, i] = v
    return t, out


def read_run_file(path: str | Path, run: str = "") -> RunFile:
    """Decode one run MCAP (complete or truncated).  Raises :class:`ReportError` if the file
    is not an MCAP at all."""
    path = Path(path)
    try:
        rc = read_recording(path)
    except (OSError, ValueError) as exc:
        raise ReportError(f"{path}: cannot read: {exc}") from None
    notes: list[str] = []
    meta = rc.metadata.get("run", {})
    step = meta.get("step") or _step_from_name(path.stem)
    rep = _to_int(meta.get("repetition"))
    if rep is None and (m := _REP.search(path.stem)):
        rep = int(m.group(1))
    k = _to_float(meta.get("k"))
    if k is None and (m := _K.search(path.stem)):
        k = float(m.group(1))

    plan = None
    plan_source = "missing"
    if "plan.json" in rc.attachments:
        try:
            plan = plan_from_bytes(rc.attachments["plan.json"][1], f"{path.name}: plan.json")
            plan_source = "attachment"
        except PlanError as exc:
            notes.append(f"plan attachment unusable: {exc}")
    protocol_doc = None
    if "protocol.yaml" in rc.attachments:
        try:
            doc = yaml.safe_load(rc.attachments["protocol.yaml"][1].decode())
            protocol_doc = doc if isinstance(doc, dict) else None
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            notes.append(f"protocol attachment unreadable: {exc}")
    protocol = meta.get("protocol") or (protocol_doc or {}).get("name") or \
        (plan.source.get("protocol_name", "") if plan else "")

    by_topic: dict[str, list[tuple[int, dict]]] = {}
    for topic, log_t, msg in rc.messages:
        by_topic.setdefault(topic, []).append((log_t, msg))
    events_raw = by_topic.get("/events", [])
    t0 = next((lt for lt, m in events_raw if m.get("kind") == "trajectory_start"), None)
    if t0 is None:
        has_ref = bool(by_topic.get("/controller/reference"))
        refs = by_topic.get("/controller/reference") or by_topic.get("/joint_states")
        if refs:
            t0 = refs[0][0]
            notes.append("no trajectory_start event: time 0 is the first "
                         + ("reference" if has_ref else "joint state"))
    base = t0 if t0 is not None else (rc.messages[0][1] if rc.messages else 0)

    if plan is not None:
        names = tuple(plan.joint_names)
    else:
        first = (by_topic.get("/joint_states") or by_topic.get("/controller/reference")
                 or [(0, {})])[0][1]
        names = tuple(j.get("name", f"j{i}") for i, j in enumerate(first.get("joints", [])))
    t_js, q_js = _joint_matrix(by_topic.get("/joint_states", []), names, "position", base)
    t_ref, q_ref = _joint_matrix(by_topic.get("/controller/reference", []), names, "position", base)

    wr = by_topic.get("/ft/wrench", [])
    t_ft = np.array([(lt - base) * 1e-9 for lt, _ in wr])
    force = np.array([[np.nan if m["force"].get(a) is None else m["force"][a] for a in "xyz"]
                      for _, m in wr], float).reshape(-1, 3)
    bp = by_topic.get("/block/pose", [])
    t_block = np.array([(lt - base) * 1e-9 for lt, _ in bp])
    block = np.array([[m.get("x", np.nan), m.get("y", np.nan), m.get("yaw", np.nan)]
                      for _, m in bp], float).reshape(-1, 3)
    outcomes = by_topic.get("/outcome", [])
    outcome = outcomes[-1][1] if outcomes else None
    events = [((lt - base) * 1e-9, str(m.get("kind", "")), str(m.get("message", "")))
              for lt, m in events_raw]
    if not rc.complete:
        notes.append("truncated file (no footer): data up to the last complete chunk")
    if step == "execute" and outcome is None:
        notes.append("no /outcome message: final position unknown")
    return RunFile(path=path, run=run, step=step, repetition=rep, k=k, protocol=protocol,
                   rig=meta.get("rig", ""), complete=rc.complete, n_messages=len(rc.messages),
                   plan=plan, plan_source=plan_source, protocol_doc=protocol_doc, t0_ns=t0,
                   joint_names=names, t_js=t_js, q_js=q_js, t_ref=t_ref, q_ref=q_ref, t_ft=t_ft,
                   force=force, t_block=t_block, block=block, outcome=outcome, events=events,
                   notes=notes)


def load_run(run_dir: str | Path) -> Run:
    """Read every ``*.mcap`` of a run folder.  Raises :class:`ReportError` for a missing
    folder or one without a readable MCAP."""
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise ReportError(f"{run_dir}: no such run folder")
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir}: not a folder (give the run folder that holds the "
                          "MCAP files)")
    paths = sorted(run_dir.glob("*.mcap"))
    if not paths:
        raise ReportError(f"{run_dir}: no MCAP files (*.mcap) in this folder; is it a run folder "
                          "written by `lab run`?")
    files, skipped = [], []
    for p in paths:
        try:
            f = read_run_file(p, run_dir.name)
        except ReportError as exc:
            skipped.append((p.name, str(exc).split(": ", 1)[-1]))
            continue
        if f.step not in USED_STEPS:
            skipped.append((p.name, f"step {f.step!r} not reported"))
            continue
        files.append(f)
    if not files:
        reasons = "; ".join(f"{n}: {r}" for n, r in skipped)
        raise ReportError(f"{run_dir}: no readable execute or time-scaling MCAP ({reasons})")
    # a truncated repetition may have lost its attachments: borrow the plan of a sibling
    for f in files:
        if f.plan is None:
            sib = next((g for g in files if g.plan is not None and g.step == f.step
                        and (f.step != "time_scaling" or g.k == f.k)), None)
            if sib is not None:
                f.plan, f.plan_source = sib.plan, f"sibling {sib.path.name}"
                f.notes.append(f"plan taken from {sib.path.name} (same step)")
            else:
                f.notes.append("no plan attachment: plan curves and impulse unavailable")
        if f.protocol_doc is None:
            sib = next((g for g in files if g.protocol_doc is not None), None)
            if sib is not None:
                f.protocol_doc = sib.protocol_doc
        if not f.protocol:
            f.protocol = (f.protocol_doc or {}).get("name", "") or run_dir.name
    return Run(path=run_dir, name=run_dir.name, files=files, skipped=skipped)


# ============================================================================ force
def q_from_bandwidth(bandwidth_hz: float, sigma: float, dt: float) -> float:
    """Process-noise density of the constant-velocity force model for a nominal bandwidth."""
    return (2.0 * math.pi * bandwidth_hz) ** 4 * sigma ** 2 * dt


def kalman_rts(t: np.ndarray, z: np.ndarray, sigma: float, q: float,
               smooth: bool = True) -> tuple[np.ndarray, float]:
    """Constant-velocity Kalman filter (+ RTS smoother) of each column of ``z`` (n, d), with
    measurement noise ``sigma`` and white-acceleration density ``q``; the sampling may be
    irregular.  Returns the smoothed (or, with ``smooth=False``, filtered) values (n, d) and the
    innovation log-likelihood (first 10 samples excluded)."""
    from filterpy.kalman import KalmanFilter

    t = np.asarray(t, float)
    Z = np.asarray(z, float)
    one_d = Z.ndim == 1
    Z = Z.reshape(len(t), -1)
    n, d = Z.shape
    dts = np.diff(t)
    dt0 = float(np.median(dts)) if n > 1 else 1e-3
    dts = np.concatenate([[dt0], np.where(dts > 0, dts, dt0)])
    I, O = np.eye(d), np.zeros((d, d))
    kf = KalmanFilter(dim_x=2 * d, dim_z=d)
    kf.x = np.concatenate([Z[0], np.zeros(d)])
    kf.P = np.diag([10.0 * sigma ** 2] * d + [1e6] * d)
    kf.H = np.hstack([I, O])
    kf.R = sigma ** 2 * I
    Fs = np.broadcast_to(np.block([[I, O], [O, I]]), (n, 2 * d, 2 * d)).copy()
    Qs = np.zeros((n, 2 * d, 2 * d))
    ii = np.arange(d)
    Fs[:, ii, d + ii] = dts[:, None]
    Qs[:, ii, ii] = q * dts[:, None] ** 3 / 3
    Qs[:, ii, d + ii] = Qs[:, d + ii, ii] = q * dts[:, None] ** 2 / 2
    Qs[:, d + ii, d + ii] = q * dts[:, None]
    mu, cov, mu_p, cov_p = kf.batch_filter(list(Z), Fs=Fs, Qs=Qs)
    mu, mu_p = mu.reshape(n, 2 * d), mu_p.reshape(n, 2 * d)
    innov = Z - mu_p[:, :d]
    S = cov_p[:, :d, :d] + kf.R
    _, logdet = np.linalg.slogdet(S)
    maha = np.einsum("ni,nij,nj->n", innov, np.linalg.inv(S), innov)
    ll = float(np.sum((-0.5 * (d * np.log(2 * np.pi) + logdet + maha))[10:]))
    if smooth:
        xs, _, _, _ = kf.rts_smoother(mu, cov, Fs=Fs, Qs=Qs)
        out = np.asarray(xs).reshape(n, 2 * d)[:, :d]
    else:
        out = mu[:, :d]
    return (out[:, 0] if one_d else out), ll


@dataclass
class ForceEstimate:
    t: np.ndarray
    raw: np.ndarray              # (n, 3)
    smooth: np.ndarray           # (n, 3)
    sigma: float                 # per-axis measurement noise used [N]
    sigma_source: str
    bandwidth_hz: float
    windows: list[tuple[float, float]]
    impulse: float               # Σ ‖∫F_smooth dt‖ over the windows [N s]
    impulse_raw: float           # the same with the raw samples
    peak: float                  # max |F_smooth| [N]
    peak_t: float
    floor: float                 # pre-contact mean of |F_smooth| [N]

    @property
    def raw_magnitude(self) -> np.ndarray:
        return np.linalg.norm(self.raw, axis=1)

    @property
    def magnitude(self) -> np.ndarray:
        return np.linalg.norm(self.smooth, axis=1)


def _robust_sigma(F: np.ndarray) -> float:
    d = np.diff(F, axis=0)
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return float(np.mean(1.4826 * mad / math.sqrt(2.0)))


def _climb(score, n: int) -> int:
    """Index of the best of ``n`` grid points by hill climbing from the middle (the
    log-likelihood is unimodal in log-bandwidth in practice; saves filter passes)."""
    cache: dict[int, float] = {}

    def s(i: int) -> float:
        if i not in cache:
            cache[i] = score(i)
        return cache[i]

    i = n // 2
    while True:
        nbrs = [j for j in (i - 1, i + 1) if 0 <= j < n]
        best = max(nbrs, key=s, default=i)
        if not nbrs or s(best) <= s(i):
            return i
        i = best


def _windows(t: np.ndarray, mask: np.ndarray, pad: float) -> list[tuple[float, float]]:
    if not mask.any():
        return []
    idx = np.flatnonzero(mask)
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    out: list[tuple[float, float]] = []
    for a, b in zip(t[starts] - pad, t[ends] + pad):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((float(a), float(b)))
    return out


def _vector_impulse(t, F, windows) -> float:
    total = 0.0
    for a, b in windows:
        m = (t >= a) & (t <= b)
        if m.sum() >= 2:
            total += float(np.linalg.norm(np.trapezoid(F[m], t[m], axis=0)))
    return total


def smooth_force(t: np.ndarray, force: np.ndarray, pre_contact: np.ndarray | None = None,
                 sigma: float | None = None, bandwidth_hz: float | None = None) -> ForceEstimate:
    """Kalman/RTS estimate of the F/T force (n, 3), its contact windows, impulse and peak
    (see the module docstring).  ``pre_contact`` is a boolean mask of contact-free samples."""
    t = np.asarray(t, float)
    F = np.asarray(force, float).reshape(len(t), 3)
    good = np.all(np.isfinite(F), axis=1)
    t, F = t[good], F[good]
    if pre_contact is not None:
        pre_contact = np.asarray(pre_contact, bool)[good]
    if len(t) < 3:
        raise ValueError("fewer than 3 force samples")
    if sigma is not None:
        source = "given"
    elif pre_contact is not None and pre_contact.sum() >= MIN_NOISE_SAMPLES:
        sigma = float(np.mean(np.std(F[pre_contact], axis=0)))
        source = f"pre-contact std ({int(pre_contact.sum())} samples)"
    elif len(t) >= MIN_NOISE_SAMPLES:
        sigma = _robust_sigma(F)
        source = "MAD of differences"
    else:
        sigma, source = DEFAULT_FT_NOISE_STD, "default"
    if not sigma > 0:
        sigma, source = DEFAULT_FT_NOISE_STD, "default (estimate was 0)"
    dt = float(np.median(np.diff(t)))
    if bandwidth_hz is None:
        # maximum likelihood on the force along its dominant direction
        u = np.linalg.svd(F, full_matrices=False)[2][0]
        z = F @ u
        grid = [b for b in BANDWIDTHS_HZ if b < 0.4 / dt] or [BANDWIDTHS_HZ[0]]
        bandwidth_hz = grid[_climb(
            lambda i: kalman_rts(t, z, sigma, q_from_bandwidth(grid[i], sigma, dt),
                                 smooth=False)[1], len(grid))]
    Fs, _ = kalman_rts(t, F, sigma, q_from_bandwidth(bandwidth_hz, sigma, dt))
    mag = np.linalg.norm(Fs, axis=1)
    if pre_contact is not None and pre_contact.sum() >= 10:
        floor, spread = float(np.mean(mag[pre_contact])), float(np.std(mag[pre_contact]))
    else:
        floor = float(np.median(mag))
        spread = float(1.4826 * np.median(np.abs(mag - floor)))
    thr = floor + max(6.0 * spread, MIN_CONTACT_EXCESS_N)
    windows = _windows(t, mag > thr, CONTACT_PAD_S)
    i = int(np.argmax(mag))
    return ForceEstimate(t=t, raw=F, smooth=Fs, sigma=sigma, sigma_source=source,
                         bandwidth_hz=float(bandwidth_hz), windows=windows,
                         impulse=_vector_impulse(t, Fs, windows),
                         impulse_raw=_vector_impulse(t, F, windows),
                         peak=float(mag[i]), peak_t=float(t[i]), floor=floor)


def force_estimate(f: RunFile) -> ForceEstimate | None:
    """:func:`smooth_force` on the trajectory part of a run file (None without F/T data)."""
    if len(f.t_ft) < 3:
        return None
    end = max(f.t_end, f.plan.horizon if f.plan is not None else 0.0)
    m = (f.t_ft >= -FILTER_PAD_S) & (f.t_ft <= end + FILTER_PAD_S)
    if m.sum() < 3:
        m = np.ones(len(f.t_ft), bool)
    t = f.t_ft[m]
    if f.plan is not None and f.plan.contact_stages:
        t_contact = float(f.plan.t[f.plan.contact_stages[0]])
    else:
        t_contact = 0.0
    try:
        return smooth_force(t, f.force[m], pre_contact=t < t_contact - PRE_CONTACT_MARGIN_S)
    except ValueError:
        return None


# ============================================================================ analysis
def tracking_errors(f: RunFile) -> np.ndarray:
    """Largest |q_ref − q| per joint from ``trajectory_start`` to ``trajectory_end`` [rad] (the
    recorded reference, interpolated to the joint-state times; the plan's linear interpolation
    without one).  Arming and placing moves are outside that span."""
    nj = len(f.joint_names)
    if len(f.t_js) == 0 or nj == 0:
        return np.full(nj, np.nan)
    m = (f.t_js >= 0.0) & (f.t_js <= f.t_end)
    if len(f.t_ref):
        m &= (f.t_js >= f.t_ref[0]) & (f.t_js <= f.t_ref[-1])
    if not m.any():
        return np.full(nj, np.nan)
    t = f.t_js[m]
    out = np.full(nj, np.nan)
    for j in range(nj):
        if len(f.t_ref):
            ok = np.isfinite(f.q_ref[:, j])
            if ok.sum() < 1:
                continue
            ref = np.interp(t, f.t_ref[ok], f.q_ref[ok, j])
        elif f.plan is not None:
            ref = np.interp(t, f.plan.t, f.plan.q[:, j])
        else:
            continue
        err = np.abs(f.q_js[m, j] - ref)
        if np.isfinite(err).any():
            out[j] = float(np.nanmax(err))
    return out


class _Kinematics:
    """Forward kinematics of the protocol's robot, built once per protocol text."""

    _cache: dict[str, object] = {}

    @classmethod
    def robot(cls, doc: dict | None):
        if not doc:
            return None, "no protocol attachment"
        key = yaml.safe_dump(doc.get("robot"), sort_keys=True)
        if key not in cls._cache:
            cls._cache[key] = cls._build(doc)
        r = cls._cache[key]
        return (r, "") if not isinstance(r, str) else (None, r)

    @staticmethod
    def _build(doc: dict):
        from planners.problem import RobotConfig, build_robot
        from planners.schema import ConfigError
        try:
            from lab.protocol import from_mapping
            cfg = from_mapping(doc, "protocol.yaml attachment").robot
        except Exception:  # noqa: BLE001 - any section this version does not know or accept
            # sections a newer runner added: the robot section is all the report needs
            from planners.schema import parse
            try:
                cfg = parse(RobotConfig, doc.get("robot"), "protocol.yaml attachment", "robot")
            except ConfigError as exc:
                return f"robot section unusable: {exc}"
        try:
            return build_robot(cfg, "protocol.yaml attachment")
        except (ConfigError, ValueError) as exc:
            return f"robot model unavailable: {exc}"


def tool_positions(robot, q: np.ndarray, names: Sequence[str] | None = None) -> np.ndarray:
    """Forward kinematics of each row of ``q`` (columns named ``names``, default the robot's
    joints in order); rows with a missing joint give NaN."""
    q = np.asarray(q, float)
    if names is not None and tuple(names) != tuple(robot.joint_names):
        q = q[:, [list(names).index(n) for n in robot.joint_names]]
    out = np.full((len(q), 3), np.nan)
    for i, qi in enumerate(q):
        if np.all(np.isfinite(qi)):
            out[i] = robot.fk_tool(qi)
    return out


def plan_tool(robot, plan: Plan) -> np.ndarray:
    s = plan.signals
    if all(f"tool_{a}" in s for a in "xyz"):
        return np.column_stack([s["tool_x"], s["tool_y"], s["tool_z"]])
    return tool_positions(robot, plan.q, plan.joint_names)


def _in_view(f: RunFile, t: np.ndarray) -> np.ndarray:
    a, b = f.view
    return (t >= a) & (t <= b)


def _fk_samples(f: RunFile, max_samples: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    m = _in_view(f, f.t_js)
    t, q = f.t_js[m], f.q_js[m]
    step = max(1, len(t) // max_samples)
    return t[::step], q[::step]


def contact_recorded(f: RunFile) -> bool:
    """Whether the F/T data reach past the plan's last contact interval (a truncated file may
    end before it: its impulse and peak would then be partial)."""
    if f.complete:
        return True
    if f.plan is None or not len(f.t_ft):
        return False
    stages = f.plan.contact_stages
    if not stages:
        return bool(f.t_ft[-1] >= f.plan.horizon)
    k = min(stages[-1] + 1, f.plan.N - 1)
    return bool(f.t_ft[-1] >= f.plan.t[k] + CONTACT_PAD_S)


def _repetition_row(run: Run, f: RunFile, est: ForceEstimate | None, robot) -> dict:
    if est is not None and not contact_recorded(f):
        f.notes.append(f"F/T data end at {f.t_ft[-1]:.3f} s, before the planned contact "
                       "ended: no impulse or peak force")
        est = None
    o = f.outcome or {}
    fp = o.get("final_position") or [np.nan, np.nan]
    pfp = o.get("planned_final_position")
    err = o.get("error_m")
    track = tracking_errors(f)
    row = {
        "run": run.name, "protocol": f.protocol, "repetition": f.repetition,
        "final_x": float(fp[0]) if fp[0] is not None else np.nan,
        "final_y": float(fp[1]) if fp[1] is not None else np.nan,
        "error_m": float(err) if err is not None else np.nan,
        "within_target": (bool(o["within_target"]) if o.get("within_target") is not None
                          else pd.NA),
        "peak_force_N": est.peak if est else np.nan,
        "impulse_measured_Ns": est.impulse if est else np.nan,
        "impulse_plan_Ns": f.plan.impulse() if f.plan is not None else np.nan,
        "max_tracking_error_rad": float(np.nanmax(track)) if np.isfinite(track).any() else np.nan,
    }
    row["error_vs_plan_m"] = (float(np.hypot(row["final_x"] - pfp[0], row["final_y"] - pfp[1]))
                              if pfp is not None and o else np.nan)
    row["impulse_raw_Ns"] = est.impulse_raw if est else np.nan
    row["max_tool_error_m"] = np.nan
    if robot is not None and f.plan is not None and len(f.t_js):
        t, q = _fk_samples(f)
        m = (t >= 0) & (t <= f.plan.horizon)
        if m.any():
            tool = tool_positions(robot, q[m], f.joint_names)
            pt = plan_tool(robot, f.plan)
            ref = np.column_stack([np.interp(t[m], f.plan.t, pt[:, a]) for a in range(3)])
            e = np.linalg.norm(tool - ref, axis=1)
            if np.isfinite(e).any():
                row["max_tool_error_m"] = float(np.nanmax(e))
    for j, name in enumerate(f.joint_names):
        row[f"max_err_{name}_rad"] = float(track[j])
    row["noise_std_N"] = est.sigma if est else np.nan
    row["bandwidth_Hz"] = est.bandwidth_hz if est else np.nan
    row["data_end_s"] = float(f.t_js[-1]) if len(f.t_js) else np.nan
    row["complete"] = f.complete
    row["outcome"] = f.outcome is not None
    row["rig"] = f.rig
    row["file"] = f.path.name
    return row


# ============================================================================ figures
_COLORS = ["C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9", "C7"]


def _new_figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, format="png", dpi=100)
    return path


def _figure_joints(run: Run, path: Path) -> Path | None:
    reps = [f for f in run.executes if len(f.t_js)]
    if not reps:
        return None
    names = reps[0].joint_names
    fig = _new_figure(9, 1.9 * len(names) + 0.8)
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    ref_rep = next((f for f in reps if len(f.t_ref)), None)
    plan = next((f.plan for f in reps if f.plan is not None), None)
    for j, ax in enumerate(axes):
        for c, f in enumerate(reps):
            m = _in_view(f, f.t_js)
            ax.plot(f.t_js[m], f.q_js[m, j], color=_COLORS[c % 10], lw=1.2,
                    label=f"measured, {f.label}" + ("" if f.complete else " (truncated)"))
        if ref_rep is not None:
            m = _in_view(ref_rep, ref_rep.t_ref)
            ax.plot(ref_rep.t_ref[m], ref_rep.q_ref[m, j], "k--", lw=1.0, label="reference")
        if plan is not None:
            ax.plot(plan.t, plan.q[:, j], "k.", ms=4, label="plan stages")
        ax.set_ylabel(f"{names[j]} [rad]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3, loc="best")
    axes[-1].set_xlabel("time from trajectory start [s]")
    fig.suptitle(f"{run.name}: joint positions against references (cf. thesis Fig 6.6)")
    return _save(fig, path)


def _figure_tool(run: Run, path: Path, robot) -> Path | None:
    reps = [f for f in run.executes if len(f.t_js)]
    if robot is None or not reps:
        return None
    fig = _new_figure(9, 7)
    axes = fig.subplots(3, 1, sharex=True)
    plan = next((f.plan for f in reps if f.plan is not None), None)
    for c, f in enumerate(reps):
        t, q = _fk_samples(f)
        tool = tool_positions(robot, q, f.joint_names)
        for a, ax in enumerate(axes):
            ax.plot(t, tool[:, a], color=_COLORS[c % 10], lw=1.2,
                    label=f"FK of measured q, {f.label}")
    if plan is not None:
        pt = plan_tool(robot, plan)
        for a, ax in enumerate(axes):
            ax.plot(plan.t, pt[:, a], "k--.", lw=1.0, ms=4, label="plan")
    for a, ax in enumerate(axes):
        ax.set_ylabel(f"tool {'xyz'[a]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3, loc="best")
    axes[-1].set_xlabel("time from trajectory start [s]")
    fig.suptitle(f"{run.name}: tool position by forward kinematics vs plan (cf. Fig 6.7)")
    return _save(fig, path)


def _zoh(plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """λ_k held over [t_k, t_k+1): step-plot arrays."""
    t = np.append(plan.t, plan.t[-1])
    lam = np.append(plan.lam[:-1], [0.0, 0.0])
    return t, lam


def _figure_force(run: Run, path: Path, estimates: dict[Path, ForceEstimate]) -> Path | None:
    reps = [f for f in run.executes if f.path in estimates]
    if not reps:
        return None
    n = len(reps)
    fig = _new_figure(9, min(2.3 * n + 2.6, 30))
    axes = fig.subplots(n + 1, 1, squeeze=False)[:, 0]
    for ax, f in zip(axes, reps):
        est = estimates[f.path]
        ax.plot(est.t, est.raw_magnitude, color="0.7", lw=0.6, label="|F| raw")
        ax.plot(est.t, est.magnitude, color="C0", lw=1.5,
                label=f"|F| Kalman/RTS ({est.bandwidth_hz:g} Hz, σ={est.sigma:.2f} N)")
        for a, b in est.windows:
            ax.axvspan(a, b, color="C0", alpha=0.08)
        whole = contact_recorded(f)
        text = f"∫F dt = {est.impulse:.3f} N·s" if whole else "contact not fully recorded"
        if f.plan is not None:
            tz, lz = _zoh(f.plan)
            ax.step(tz, lz, where="post", color="k", lw=1.2, label="plan λ (ZOH)")
            text += f"\n∫λ dt = {f.plan.impulse():.3f} N·s"
        ax.set_xlim(*f.view)
        ax.text(0.99, 0.95, text + (f"\npeak {est.peak:.1f} N" if whole else ""),
                transform=ax.transAxes,
                ha="right", va="top", fontsize=8,
                bbox=dict(boxstyle="round", fc="white", alpha=0.8))
        ax.set_ylabel("normal force [N]")
        ax.set_title(f"{f.label}" + ("" if f.complete else " (truncated file)"), fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    axes[n - 1].set_xlabel("time from trajectory start [s]")
    ax = axes[n]
    x = np.arange(n)
    meas = [estimates[f.path].impulse if contact_recorded(f) else np.nan for f in reps]
    planned = [f.plan.impulse() if f.plan is not None else np.nan for f in reps]
    ax.bar(x - 0.2, meas, 0.4, label="measured ∫F dt")
    ax.bar(x + 0.2, planned, 0.4, color="k", label="plan ∫λ dt")
    ax.set_xticks(x, [f.label for f in reps])
    ax.set_ylabel("impulse [N·s]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{run.name}: normal contact force, measured vs planned (cf. Fig 6.8)")
    return _save(fig, path)


def _figure_ladder(run: Run, table: pd.DataFrame, path: Path) -> Path | None:
    if table.empty:
        return None
    fig = _new_figure(7, 4.2)
    ax = fig.subplots()
    cols = [c for c in table.columns if c.startswith("max_err_")]
    for c, col in enumerate(cols):
        ax.plot(table["k"], table[col], "o-", color=_COLORS[c % 10],
                label=col[len("max_err_"):-len("_rad")])
    ax.set_xlabel("time-scaling factor k (k = 1: the plan as solved)")
    ax.set_ylabel("max |q_ref − q| [rad]")
    ax.set_xticks(sorted(table["k"].dropna().unique()))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, title="joint")
    fig.suptitle(f"{run.name}: time-scaling ladder, largest tracking error per joint")
    return _save(fig, path)


def _figure_final_error(reps: pd.DataFrame, path: Path, window: float | None) -> Path | None:
    if reps.empty:
        return None
    runs = list(dict.fromkeys(reps["run"]))
    fig = _new_figure(max(6.0, 1.2 + 0.45 * len(reps) + 0.4 * len(runs)), 4.2)
    ax = fig.subplots()
    width = 0.8 / max(len(runs), 1)
    reps_all = sorted({int(r) for r in reps["repetition"].dropna()}) or [1]
    labelled = False
    for c, run in enumerate(runs):
        sub = reps[reps["run"] == run]
        x = sub["repetition"].fillna(0).astype(float).to_numpy() + (c - (len(runs) - 1) / 2) * width
        err = sub["error_m"].to_numpy(float)
        proto = sub["protocol"].iloc[0]
        ax.bar(x, np.nan_to_num(err), width * 0.95, color=_COLORS[c % 10],
               label=f"{proto} ({run})" if len(runs) > 1 else proto)
        missing = ~np.isfinite(err)
        if missing.any():
            ax.plot(x[missing], np.zeros(missing.sum()), "x", color="r", ms=9, mew=2,
                    clip_on=False, label=None if labelled else "no outcome (truncated)")
            labelled = True
    if window:
        ax.axhline(window, color="k", ls=":", lw=1, label=f"target window ± {window:g} m")
    ax.set_xticks(reps_all)
    ax.set_xlabel("repetition")
    ax.set_ylabel("final-position error [m]")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    fig.suptitle("final-position error per repetition (cf. thesis Fig 6.18)")
    return _save(fig, path)


def _figure_by_experiment(reps: pd.DataFrame, path: Path) -> Path | None:
    runs = list(dict.fromkeys(reps["run"]))
    if len(runs) < 2:
        return None
    fig = _new_figure(max(6.0, 1.6 * len(runs) + 1.5), 4.5)
    ax = fig.subplots()
    labels = []
    labelled = False
    for c, run in enumerate(runs):
        sub = reps[reps["run"] == run]
        err = sub["error_m"].to_numpy(float)
        ok = np.isfinite(err)
        n = len(err)
        offs = (np.arange(n) - (n - 1) / 2) * (0.7 / max(n, 1))
        ax.bar(c + offs[ok], err[ok], 0.7 / max(n, 1) * 0.9, color=_COLORS[c % 10], alpha=0.85)
        if (~ok).any():
            ax.plot(c + offs[~ok], np.zeros((~ok).sum()), "x", color="r", ms=9, mew=2,
                    clip_on=False, label=None if labelled else "no outcome (truncated)")
            labelled = True
        if ok.any():
            ax.errorbar(c, np.mean(err[ok]), yerr=np.std(err[ok], ddof=1) if ok.sum() > 1 else 0,
                        fmt="D", color="k", capsize=6, ms=6)
        labels.append(f"{sub['protocol'].iloc[0]}\n{run}\n{int(ok.sum())}/{n} with outcome")
    ax.set_xticks(range(len(runs)), labels, fontsize=7)
    ax.set_ylabel("final-position error [m]")
    ax.grid(alpha=0.3, axis="y")
    ax.plot([], [], "D", color="k", label="mean ± std")
    ax.legend(fontsize=8)
    fig.suptitle("final-position error per experiment, one bar per repetition (cf. Fig 6.18)")
    return _save(fig, path)


# ============================================================================ report
@dataclass
class Report:
    out_dir: Path
    html: Path
    figures: dict[str, Path]
    csv: dict[str, Path]
    repetitions: pd.DataFrame
    summary: pd.DataFrame
    time_scaling: pd.DataFrame
    runs: list[Run]

    def __str__(self) -> str:          # str(report) / os.fspath(report): the HTML page
        return str(self.html)

    def __fspath__(self) -> str:
        return str(self.html)


def default_out_dir(run_dirs: Sequence[str | Path], now: datetime | None = None) -> Path:
    first = Path(run_dirs[0])
    if len(run_dirs) == 1:
        return first / "report"
    now = now or datetime.now(timezone.utc)
    return first.resolve().parent / f"report-{now.strftime('%Y%m%dT%H%M%SZ')}"


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "run"


def _summary(reps: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for proto, sub in reps.groupby("protocol", sort=False):
        e = sub["error_m"].astype(float)
        wt = sub["within_target"]
        rows.append({
            "protocol": proto, "runs": sub["run"].nunique(), "repetitions": len(sub),
            "with_outcome": int(e.notna().sum()),
            "error_mean_m": e.mean(), "error_std_m": e.std(), "error_min_m": e.min(),
            "error_max_m": e.max(),
            "success_count": int((wt == True).sum()),  # noqa: E712 - nullable booleans
            "impulse_measured_mean_Ns": sub["impulse_measured_Ns"].mean(),
            "impulse_plan_mean_Ns": sub["impulse_plan_Ns"].mean(),
            "peak_force_mean_N": sub["peak_force_N"].mean(),
            "max_tracking_error_rad": sub["max_tracking_error_rad"].max(),
        })
    return pd.DataFrame(rows)


def _ladder_table(run: Run) -> pd.DataFrame:
    rows = []
    for f in run.ladder:
        e = tracking_errors(f)
        row = {"run": run.name, "protocol": f.protocol, "k": f.k,
               "max_tracking_error_rad": float(np.nanmax(e)) if np.isfinite(e).any() else np.nan}
        row.update({f"max_err_{n}_rad": float(v) for n, v in zip(f.joint_names, e)})
        row["complete"] = f.complete
        row["file"] = f.path.name
        rows.append(row)
    return pd.DataFrame(rows)


def _png_data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _table_html(df: pd.DataFrame) -> str:
    if df.empty:
        return "<p><em>none</em></p>"
    df = df.copy()
    for c in df.columns:
        if df[c].dtype == "boolean" or df[c].dtype == bool:
            df[c] = df[c].map(lambda v: "—" if pd.isna(v) else ("yes" if v else "no"))
    return df.to_html(index=False, na_rep="—", classes="stats", border=0,
                      float_format=lambda x: f"{x:.4g}" if abs(x) < 1e4 else f"{x:.0f}")


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:2em auto;max-width:1100px;
color:#222;padding:0 1em}
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table.stats{border-collapse:collapse;font-size:.8em;margin:.5em 0;display:block;overflow-x:auto}
table.stats th,table.stats td{padding:.25em .6em;border-bottom:1px solid #e3e3e3;text-align:right}
table.stats th{background:#f3f3f3}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}.warn{color:#a40}.small{font-size:.85em;color:#555}
code{background:#f5f5f5;padding:0 .2em}
"""


def _files_table(run: Run, estimates: dict[Path, ForceEstimate]) -> pd.DataFrame:
    rows = []
    for f in sorted(run.files, key=lambda f: f.path.name):
        est = estimates.get(f.path)
        kinds = [k for _, k, _ in f.events]
        rows.append({"file": f.path.name, "step": f.step, "repetition": f.repetition, "k": f.k,
                     "rig": f.rig, "complete": "yes" if f.complete else "NO (truncated)",
                     "messages": f.n_messages, "plan": f.plan_source,
                     "outcome": "yes" if f.outcome is not None else "—",
                     "faults/e-stops": sum(k in ("fault", "estop") for k in kinds),
                     "F/T σ [N]": est.sigma if est else np.nan,
                     "smoother band [Hz]": est.bandwidth_hz if est else np.nan,
                     "notes": "; ".join(f.notes)})
    for name, why in run.skipped:
        rows.append({"file": name, "step": "—", "complete": "—", "notes": f"skipped: {why}"})
    return pd.DataFrame(rows)


def _write_html(path: Path, runs: list[Run], figures: dict[str, Path], captions: dict[str, str],
                reps: pd.DataFrame, summary: pd.DataFrame, ladders: pd.DataFrame,
                estimates: dict[Path, ForceEstimate], robot_notes: dict[str, str]) -> None:
    def fig(key: str) -> str:
        if key not in figures:
            return ""
        return (f'<figure><img alt="{html.escape(key)}" src="{_png_data_uri(figures[key])}">'
                f"<figcaption>{html.escape(captions.get(key, ''))}</figcaption></figure>")

    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>lab report</title>"
             f"<style>{_CSS}</style></head><body>",
             "<h1>Lab report: dynamic pushes</h1>",
             f"<p class='small'>generated {now} by <code>lab report</code> from the MCAP files of "
             + ", ".join(f"<code>{html.escape(str(r.path))}</code>" for r in runs) + "</p>"]
    truncated = [f.path.name for r in runs for f in r.files if not f.complete]
    if truncated:
        parts.append("<p class='warn'>Truncated recordings (reported with what they hold): "
                     + ", ".join(html.escape(n) for n in truncated) + "</p>")
    parts += ["<h2>Summary per protocol</h2>", _table_html(summary),
              "<h2>Repetitions</h2>", _table_html(reps[[c for c in REPETITION_COLUMNS
                                                          if c in reps.columns]
                                                         + ["error_vs_plan_m", "max_tool_error_m",
                                                            "complete", "outcome"]]
                                                    if not reps.empty else reps),
              "<p class='small'>error_m: as recorded in <code>/outcome</code>; error_vs_plan_m: "
              "distance to the plan's final block position; peak force from the smoothed "
              "signal; impulse_measured: Σ‖∫F dt‖ over the detected contact windows; "
              "impulse_plan: ∫λ dt, λ held over each interval.</p>",
              fig("final_error"), fig("final_error_by_experiment")]
    for run in runs:
        s = _slug(run.name)
        parts.append(f"<h2>Run {html.escape(run.name)} — protocol "
                     f"{html.escape(run.protocol)}</h2>")
        parts.append(_table_html(_files_table(run, estimates)))
        if run.name in robot_notes:
            parts.append(f"<p class='warn'>tool figure: {html.escape(robot_notes[run.name])}</p>")
        for key in (f"{s}_joints", f"{s}_tool", f"{s}_force", f"{s}_time_scaling"):
            parts.append(fig(key))
        lad = ladders[ladders["run"] == run.name] if not ladders.empty else ladders
        if not lad.empty:
            parts += ["<h3>Time-scaling ladder</h3>", _table_html(lad)]
    parts.append("<h2>Method</h2><p class='small'>Force: per-component constant-velocity Kalman "
                 "filter and RTS smoother (filterpy); measurement noise from the pre-contact "
                 "samples, process noise from a bandwidth chosen by maximum likelihood; the "
                 "normal force is the magnitude of the smoothed vector. Tracking error: "
                 "largest |q_ref − q| between trajectory start and end. Tool position: forward "
                 "kinematics of the protocol's robot model on the measured joint positions."
                 "</p></body></html>")
    path.write_text("\n".join(p for p in parts if p), encoding="utf-8")


def build_report(run_dirs: Sequence[str | Path], out: str | Path | None = None) -> Report:
    """Read the run folders (MCAP only), write figures, CSVs and ``report.html`` to ``out``."""
    if not run_dirs:
        raise ReportError("no run folder given")
    runs = [load_run(d) for d in run_dirs]
    names = [r.name for r in runs]
    if len(set(names)) != len(names):   # same folder name under different parents
        for i, r in enumerate(runs):
            r.name = f"{r.name}#{i + 1}"
            for f in r.files:
                f.run = r.name
    out_dir = Path(out) if out else default_out_dir(run_dirs)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"{out_dir}: cannot create the output folder: {exc}") from None

    figures: dict[str, Path] = {}
    captions: dict[str, str] = {}
    estimates: dict[Path, ForceEstimate] = {}
    rows, ladders, robot_notes = [], [], {}
    window = None
    for run in runs:
        s = _slug(run.name)
        doc = next((f.protocol_doc for f in run.files if f.protocol_doc), None)
        robot, why = _Kinematics.robot(doc)
        joints = next((f.joint_names for f in run.executes), ())
        if robot is not None and joints and set(joints) != set(robot.joint_names):
            robot, why = None, (f"recorded joints {list(joints)} are not the robot model's "
                                f"{list(robot.joint_names)}")
        if robot is None:
            robot_notes[run.name] = why
        for f in run.executes:
            est = force_estimate(f)
            if est is not None:
                estimates[f.path] = est
            rows.append(_repetition_row(run, f, est, robot))
            if window is None and f.outcome and f.outcome.get("window") is not None:
                window = float(f.outcome["window"])
            elif window is None and f.plan is not None and f.plan.window:
                window = f.plan.window
        lad = _ladder_table(run)
        ladders.append(lad)
        for key, make, cap in (
                ("joints", lambda p: _figure_joints(run, p),
                 "Joint positions of the execute repetitions (coloured) against the reference "
                 "sent to the drives (dashed) and the plan's stages (dots)."),
                ("tool", lambda p: _figure_tool(run, p, robot),
                 "Tool position from forward kinematics of the measured joint positions against "
                 "the plan's tool_x/y/z."),
                ("force", lambda p: _figure_force(run, p, estimates),
                 "Measured normal force |F| (grey raw, blue Kalman/RTS smoothed; shaded: "
                 "detected contact windows) against the planned λ held over each interval; "
                 "bottom: impulses per repetition."),
                ("time_scaling", lambda p: _figure_ladder(run, lad, p),
                 "Dynamic time-scaling ladder: largest tracking error per joint against k.")):
            p = make(out_dir / f"{s}_{key}.png")
            if p is not None:
                figures[f"{s}_{key}"], captions[f"{s}_{key}"] = p, cap

    reps = pd.DataFrame(rows)
    if reps.empty:
        reps = pd.DataFrame(columns=list(REPETITION_COLUMNS))
    else:
        reps["within_target"] = reps["within_target"].astype("boolean")
        reps["repetition"] = reps["repetition"].astype("Int64")
    summary = _summary(reps) if len(reps) else pd.DataFrame()
    ladder = pd.concat([x for x in ladders if not x.empty], ignore_index=True) \
        if any(not x.empty for x in ladders) else pd.DataFrame()

    p = _figure_final_error(reps, out_dir / "final_error.png", window)
    if p is not None:
        figures["final_error"] = p
        captions["final_error"] = ("Final-position error of each repetition (from /outcome); "
                                   "a red cross marks a repetition without an outcome.")
    p = _figure_by_experiment(reps, out_dir / "final_error_by_experiment.png") \
        if len(reps) else None
    if p is not None:
        figures["final_error_by_experiment"] = p
        captions["final_error_by_experiment"] = ("All experiments in one plot: one bar per "
                                                 "repetition, mean ± std (diamond).")

    csv = {"repetitions": out_dir / "repetitions.csv", "summary": out_dir / "summary.csv"}
    reps.to_csv(csv["repetitions"], index=False)
    summary.to_csv(csv["summary"], index=False)
    if not ladder.empty:
        csv["time_scaling"] = out_dir / "time_scaling.csv"
        ladder.to_csv(csv["time_scaling"], index=False)
    html_path = out_dir / "report.html"
    _write_html(html_path, runs, figures, captions, reps, summary, ladder, estimates, robot_notes)
    return Report(out_dir=out_dir, html=html_path, figures=figures, csv=csv, repetitions=reps,
                  summary=summary, time_scaling=ladder, runs=runs)


__all__ = ["ForceEstimate", "Report", "ReportError", "Run", "RunFile", "build_report",
           "contact_recorded", "default_out_dir", "force_estimate", "kalman_rts", "load_run",
           "plan_from_bytes", "q_from_bandwidth", "read_run_file", "smooth_force",
           "tool_positions", "tracking_errors"]
