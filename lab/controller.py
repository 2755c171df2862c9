"""Trajectory-tracking controller of thesis §4.3 (Fig 4.7): feed-forward plus joint PD(+I).

    τ_i(t) = τ_opt,i(t) + k_p,i (q_opt,i(t) − q_i(t)) + k_d,i (q̇_opt,i(t) − q̇_i(t))
             [+ k_i,i ∫ (q_opt,i − q_i) dt]                                        (4.13)

τ_opt(t) is the zero-order hold of the planned τ_k (4.14), q_opt(t) and q̇_opt(t) the linear
interpolation of the planned stages (4.15), both from :func:`planners.plan.reference`; after the
horizon the last stage is held.  The defaults are the gains of the thesis's Gazebo simulations
(§5.2: K_p = [20 50 50 50 50], K_d = [10 15 15 1 1]).  The same object drives

* a torque-controlled plant (:meth:`TrackingController.torque`: the whole law, saturated at the
  robot's limits), and
* drives that close the PD loop themselves (MIT mode, :meth:`TrackingController.drive_command`:
  references, gains and the feed-forward including the integral term, computed on the host).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planners.plan import Plan, reference
from planners.schema import option

GAZEBO_KP = (20.0, 50.0, 50.0, 50.0, 50.0)
GAZEBO_KD = (10.0, 15.0, 15.0, 1.0, 1.0)


@dataclass(frozen=True)
class ControllerConfig:
    """Protocol section ``controller``: per-joint gains and the loop rate."""

    kp: tuple[float, ...] = option(GAZEBO_KP, lo=0.0, hi=1e5, doc="position gains [N·m/rad]")
    kd: tuple[float, ...] = option(GAZEBO_KD, lo=0.0, hi=1e4, doc="velocity gains [N·m·s/rad]")
    ki: tuple[float, ...] = option((), lo=0.0, hi=1e5,
                                   doc="integral gains [N·m/(rad·s)], small if any; "
                                       "empty = no integral term")
    integral_limit: float = option(5.0, lo=0.0, hi=1e4,
                                   doc="anti-windup bound on |k_i ∫e dt| per joint [N·m]")
    rate_hz: float = option(1000.0, lo=1.0, hi=1e5, doc="control rate [Hz]")

    def validate(self):
        if len(self.kd) != len(self.kp):
            return "kd", f"needs one gain per joint, as kp ({len(self.kp)}), got {len(self.kd)}"
        if self.ki and len(self.ki) != len(self.kp):
            return "ki", f"needs one gain per joint, as kp ({len(self.kp)}), got {len(self.ki)}"
        return None

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class DriveCommand:
    """What an MIT-mode drive needs per joint: it applies kp (p_ref − q) + kd (v_ref − v) + tau_ff
    itself.  ``tau_ff`` holds the plan's τ and the host-side integral term."""

    p_ref: np.ndarray
    v_ref: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff: np.ndarray


class TrackingController:
    """(4.13)–(4.15) on a plan; call once per control period with the measured state.

    ``tau_max`` is the per-joint torque limit (scalar or array): commands never exceed it.
    """

    def __init__(self, plan: Plan, config: ControllerConfig = ControllerConfig(),
                 tau_max: float | np.ndarray = 30.0):
        n = plan.q.shape[1]
        if len(config.kp) != n:
            raise ValueError(f"controller gains are for {len(config.kp)} joints, the plan has "
                             f"{n} ({', '.join(plan.joint_names)})")
        self.plan, self.config = plan, config
        self.kp, self.kd = np.asarray(config.kp, float), np.asarray(config.kd, float)
        self.ki = np.asarray(config.ki, float) if config.ki else np.zeros(n)
        self.tau_max = np.broadcast_to(np.asarray(tau_max, float), (n,)).copy()
        if np.any(self.tau_max <= 0):
            raise ValueError(f"torque limits must be positive, got {self.tau_max}")
        self.dt = config.dt
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(len(self.kp))     # ∫e dt [rad·s]
        self.saturated_steps = 0                   # periods in which some joint hit its limit
        self.steps = 0
        self.last_reference = reference(self.plan, 0.0)

    # -- shared pieces ---------------------------------------------------------------------
    def _integral_term(self, e: np.ndarray) -> np.ndarray:
        """k_i ∫e, advanced by one period, with the sum clamped (anti-windup)."""
        if not np.any(self.ki):
            return np.zeros_like(e)
        self.integral += e * self.dt
        lim = self.config.integral_limit
        term = np.clip(self.ki * self.integral, -lim, lim)
        nz = self.ki > 0
        self.integral[nz] = term[nz] / self.ki[nz]    # keep the state inside the bound
        return term

    # -- torque-controlled plant -----------------------------------------------------------
    def torque(self, t: float, q, v) -> np.ndarray:
        """Joint torques (4.13) at plan time t for measured q, q̇, saturated at ±tau_max."""
        ref = self.last_reference = reference(self.plan, t)
        q, v = np.asarray(q, float), np.asarray(v, float)
        e = ref.q - q
        tau = ref.tau + self.kp * e + self.kd * (ref.v - v) + self._integral_term(e)
        out = np.clip(tau, -self.tau_max, self.tau_max)
        self.steps += 1
        self.saturated_steps += bool(np.any(out != tau))
        return out

    # -- drives with an internal PD loop ---------------------------------------------------
    def drive_command(self, t: float, q) -> DriveCommand:
        """References and gains for MIT-mode drives; the integral term (from measured q) and
        the plan's τ go in tau_ff, itself clipped to ±tau_max (the drive saturates the sum)."""
        ref = self.last_reference = reference(self.plan, t)
        e = ref.q - np.asarray(q, float)
        ff = np.clip(ref.tau + self._integral_term(e), -self.tau_max, self.tau_max)
        self.steps += 1
        return DriveCommand(ref.q, ref.v, self.kp.copy(), self.kd.copy(), ff)
