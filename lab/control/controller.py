"""Trajectory-tracking controller of thesis §4.3 (Fig 4.7): feed-forward plus joint PD(+I).

    τ_i(t) = τ_opt,i(t) + k_p,i (q_opt,i(t) − q_i(t)) + k_d,i (q̇_opt,i(t) − q̇_i(t))
             [+ k_i,i ∫ (q_opt,i − q_i) dt]                                        (4.13)

τ_opt(t) is the zero-order hold of the planned τ_k (4.14), q_opt(t) and q̇_opt(t) the linear
interpolation of the planned stages (4.15), both from :func:`planners.plan.reference`; after the
horizon the last stage is held.

Timing (``timing: integrator``, the default).  The plan's stages come from semi-implicit Euler
with n sub-steps of h_s = h/n per interval (§6.1, 5.16): v ← v + h_s a(q, v, τ_k, λ_k),
q ← q + h_s v.  That scheme is the leapfrog (Störmer–Verlet) method with the velocity stored
half a sub-step late: q_k is the position at t_k, but v_k is the velocity at t_k − h_s/2, and
τ_k, λ_k act over [t_k − h_s/2, t_{k+1} − h_s/2), not over [t_k, t_{k+1}).  Read literally, the
plan's velocities and feed-forward lag its positions by h_s/2 (9.6 ms with N = 40, T = 1.5 s,
n = 2): around contact, where the arm's accelerations are largest, a fine integration of the
literal schedule leaves the planned positions by up to 0.07 rad per interval (0.016 rad with
the staggered reading), and the tracked arm hits the block late and too hard.  So with
``integrator`` timing q_opt(t) is unchanged and q̇_opt(t), τ_opt(t) are sampled at t + h_s/2
(h_s from the plan's recorded ``task.substeps``); ``stage`` is the literal (4.14)–(4.15), also
used for plans that do not record their sub-steps.  The defaults are the gains of the thesis's Gazebo simulations
(§5.2: K_p = [20 50 50 50 50], K_d = [10 15 15 1 1]).  The same object drives

* a torque-controlled plant (:meth:`TrackingController.torque`: the whole law, saturated at the
  robot's limits), and
* drives that close the PD loop themselves (MIT mode, :meth:`TrackingController.drive_command`:
  references, gains and the feed-forward including the integral term, computed on the host).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.protocol.config import GAZEBO_KD, GAZEBO_KP, ControllerConfig  # noqa: F401  (re-exported)
from planners.plan import Plan, Reference, reference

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
        self.lead = self.reference_lead(plan, config.timing)
        self.reset()

    @staticmethod
    def reference_lead(plan: Plan, timing: str = "integrator") -> float:
        """How far ahead of t [s] q̇_opt and τ_opt are sampled: h_s/2 for ``integrator`` timing
        on a plan that records its sub-steps, else 0."""
        substeps = (plan.task or {}).get("substeps")
        if timing != "integrator" or not substeps or plan.N < 2:
            return 0.0
        return 0.5 * plan.h / int(substeps)

    def reference(self, t: float) -> Reference:
        """References at plan time t: q at t, q̇ and τ at t + lead (see the module doc)."""
        ref = reference(self.plan, t)
        if self.lead == 0.0:
            return ref
        ahead = reference(self.plan, t + self.lead)
        return Reference(ahead.tau, ref.q, ahead.v)

    def reset(self) -> None:
        self.integral = np.zeros(len(self.kp))     # ∫e dt [rad·s]
        self.saturated_steps = 0                   # periods in which some joint hit its limit
        self.steps = 0
        self.last_reference = self.reference(0.0)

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
        ref = self.last_reference = self.reference(t)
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
        ref = self.last_reference = self.reference(t)
        e = ref.q - np.asarray(q, float)
        ff = np.clip(ref.tau + self._integral_term(e), -self.tau_max, self.tau_max)
        self.steps += 1
        return DriveCommand(ref.q, ref.v, self.kp.copy(), self.kd.copy(), ff)
