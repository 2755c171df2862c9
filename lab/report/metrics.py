"""The one definition of each outcome metric of a push, used by the runner (``summary.json``
and the ``/outcome`` message), `lab sim`, `lab mpc` and the report's CSVs alike.  Imports no plotting or
table library.

* final error ``error_m`` [m]: distance of the object's final position from where the plan
  leaves it, over the plan's final signals times the object's ``error_scale`` (1 for
  positions; an angle counts as the arc its farthest point travels: the door's free edge);
* ``within_target``: :func:`planners.plan.within_target` (target ± window on both axes);
* ``peak_force_N`` and ``impulse_measured_Ns``: from the measured force samples over the
  repetition, Kalman/RTS-smoothed (:func:`lab.report.force.smooth_force`): the largest
  smoothed magnitude, and Σ‖∫F dt‖ over the detected contact windows.  The runner and
  `lab sim` smooth the normal force of each control period and the runner records the two
  numbers in ``/outcome``; a recording without them is measured from its F/T force vectors;
* ``impulse_plan_Ns``: :meth:`planners.plan.Plan.impulse` (∫λ dt, λ held over each interval);
* ``max_tracking_error_rad``: the largest |q_ref − q| over joints and time, with the per-joint
  maxima beside it (``max_tracking_error_per_joint_rad``, or ``max_err_<joint>_rad`` columns).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from lab.report.force import contact_recorded, first_contact_s, pre_contact, smooth_force
from lab.report.runs import RunFile
from planners.plan import within_target

#: what the runner writes into each repetition's ``/outcome`` besides the positions; the report
#: takes these numbers from there
OUTCOME_FIELDS = ("error_m", "within_target", "peak_force_N", "impulse_measured_Ns",
                  "max_tracking_error_rad", "max_tracking_error_per_joint_rad")

__all__ = ["OUTCOME_FIELDS", "contact", "final_error", "first_contact_s", "recorded_contact",
           "recorded_tracking", "tracking", "tracking_errors", "within_target"]


def final_error(final, planned, scale: float = 1.0) -> float:
    """``scale`` ‖final − planned‖ [m] over the plan's final signals (block, ball: the centre in
    the table plane, scale 1; door: its angle, scale its width); ``final`` may carry more (the
    block's yaw)."""
    planned = np.asarray(planned, float)
    return float(scale * np.linalg.norm(np.asarray(final, float)[:planned.size] - planned))


def contact(t: np.ndarray, force: np.ndarray, t_contact: float) -> dict[str, float]:
    """Peak force and measured impulse from force samples (n, 1 or 3) at times ``t`` from the
    trajectory start, the first contact planned at ``t_contact`` (NaN with fewer than 3
    samples)."""
    try:
        est = smooth_force(t, force, pre_contact=pre_contact(t, t_contact))
    except ValueError:
        return {"peak_force_N": math.nan, "impulse_measured_Ns": math.nan}
    return {"peak_force_N": est.peak, "impulse_measured_Ns": est.impulse}


def recorded_contact(f: RunFile, est) -> dict[str, float]:
    """The same two numbers for a recorded repetition: the runner's, carried in ``/outcome``,
    else from the file's F/T samples (``est``, :func:`lab.report.force.force_estimate`); NaN
    when the recording ends before the planned contact does."""
    o = f.outcome or {}
    if o.get("impulse_measured_Ns") is not None and o.get("peak_force_N") is not None:
        return {k: float(o[k]) for k in ("peak_force_N", "impulse_measured_Ns")}
    if est is None or not contact_recorded(f):
        return {"peak_force_N": math.nan, "impulse_measured_Ns": math.nan}
    return {"peak_force_N": est.peak, "impulse_measured_Ns": est.impulse}


def tracking(per_joint: Sequence[float]) -> dict:
    """The tracking-error fields of ``summary.json`` from the per-joint maxima [rad]."""
    e = np.asarray(per_joint, float)
    return {"max_tracking_error_rad": float(np.nanmax(e)) if np.isfinite(e).any() else math.nan,
            "max_tracking_error_per_joint_rad": e.tolist()}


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


def recorded_tracking(f: RunFile) -> np.ndarray:
    """Per-joint tracking error of a recording: the runner's (``/outcome``), else measured
    from the recorded joint states against the recorded reference."""
    per_joint = (f.outcome or {}).get("max_tracking_error_per_joint_rad")
    if per_joint is not None and len(per_joint) == len(f.joint_names):
        return np.asarray(per_joint, float)
    return tracking_errors(f)
