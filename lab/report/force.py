"""Force estimation from F/T samples: Kalman filter and RTS smoother, contact windows, impulse
and peak force.

The F/T samples (bias-removed, 1 kHz) are smoothed per force component with a Kalman filter
and RTS smoother (filterpy) on a constant-velocity model of the force (white-noise "force
acceleration" of spectral density q), and the normal force is the magnitude of the smoothed
vector.  Smoothing the components, not |F|, is deliberate: the magnitude of a zero-mean noisy
vector is biased upwards (≈ 1.6 σ at zero force, 0.8 N for σ = 0.5 N), a floor no filter of |F|
removes and that would swamp the impulse.

* measurement noise σ: the per-axis standard deviation of the pre-contact part of the signal
  (more than :data:`PRE_CONTACT_MARGIN_S` before the plan's first contact stage, at least
  :data:`MIN_NOISE_SAMPLES` samples); else a robust estimate from the sample-to-sample
  differences (1.4826 · MAD(ΔF) / √2); else :data:`DEFAULT_FT_NOISE_STD`;
* process noise: q = (2π f_c)⁴ σ² Δt for a nominal bandwidth f_c chosen by maximum likelihood
  (the filter's innovation log-likelihood of the force along its dominant direction) on the
  grid :data:`BANDWIDTHS_HZ`: a sharp impact selects a wide band, a slow push a narrow one;
* contact windows: where the smoothed magnitude exceeds its pre-contact floor by
  max(6 std, :data:`MIN_CONTACT_EXCESS_N`), padded by :data:`CONTACT_PAD_S`;
* impulse: Σ over the windows of ‖∫F dt‖ (the integral of the smoothed force vector, free of
  the magnitude's noise floor; equal to ∫|F| dt when the force keeps its direction during a
  contact);
* peak force: the largest smoothed magnitude.

A signal may have 1 or 3 components (a normal force alone, or the force vector).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lab.report.runs import RunFile
from planners.plan import Plan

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
    raw: np.ndarray              # (n, d), d = 1 or 3
    smooth: np.ndarray           # (n, d)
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
    """Kalman/RTS estimate of the F/T force (n, d), its contact windows, impulse and peak
    (see the module docstring).  ``pre_contact`` is a boolean mask of contact-free samples."""
    t = np.asarray(t, float)
    F = np.asarray(force, float).reshape(len(t), -1)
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


def first_contact_s(plan: Plan | None) -> float:
    """Time of the plan's first contact stage [s] (0 without a plan or a contact)."""
    return float(plan.t[plan.contact_stages[0]]) if plan is not None and \
        plan.contact_stages else 0.0


def pre_contact(t: np.ndarray, t_contact: float) -> np.ndarray:
    """Samples (times from the trajectory start) safely before the first planned contact."""
    return np.asarray(t) < t_contact - PRE_CONTACT_MARGIN_S


def force_estimate(f: RunFile) -> ForceEstimate | None:
    """:func:`smooth_force` on the trajectory part of a run file (None without F/T data)."""
    if len(f.t_ft) < 3:
        return None
    end = max(f.t_end, f.plan.horizon if f.plan is not None else 0.0)
    m = (f.t_ft >= -FILTER_PAD_S) & (f.t_ft <= end + FILTER_PAD_S)
    if m.sum() < 3:
        m = np.ones(len(f.t_ft), bool)
    t = f.t_ft[m]
    try:
        return smooth_force(t, f.force[m], pre_contact=pre_contact(t, first_contact_s(f.plan)))
    except ValueError:
        return None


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
