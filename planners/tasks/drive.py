"""The drive model between the plan's commanded torque τ and the joint torque in M q̈ + h = τ + Jᵀλ
(thesis (5.15) with τ replaced by what the drives deliver):

    τ_applied = s ⊙ τ − τ_c ⊙ tanh(q̇ / v_ε) − b ⊙ q̇

s (torque scale), τ_c (Coulomb) and b (viscous) are run-time parameters ``drive_scale_<i>``,
``drive_coulomb_<i>``, ``drive_viscous_<i>`` of the NLP: a new calibration never recompiles.
The defaults s = 1, τ_c = b = 0 give τ_applied = τ bit for bit (1·τ, 0·x and τ − 0 are exact in
IEEE arithmetic), so the ideal drive plans exactly as before.  The plan's τ is then the
COMMANDED torque, the one tracking feeds forward.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

#: the velocity over which Coulomb friction's sign is smoothed [rad/s]: tanh(q̇/v_ε) is within
#: 0.1 % of sign(q̇) above 4 v_ε = 0.8 rad/s (planned joint speeds reach 12 rad/s).  0.05 made
#: the MPCC stiff: exp2 re-planned with thesis_hardware's identified drives (τ_c ≈ 0.3 N·m) hit
#: max_iterations in 8 of 8 starts; with 0.2 it solved (64 s) and its check passed (3.8 cm).
#: Below v_ε the plan assumes less friction than there is; the pybullet check (true Coulomb
#: friction: the physics check inside planning) judges whether that matters.
V_EPS = 0.2

KINDS = ("scale", "coulomb", "viscous")


def param_names(nr: int) -> tuple[str, ...]:
    return tuple(f"drive_{kind}_{i}" for kind in KINDS for i in range(nr))


def values(drive, nr: int) -> dict[str, float]:
    """The parameters' values from a DriveConfig (an empty list: the ideal drive)."""
    given = {"scale": drive.torque_scale, "coulomb": drive.joint_coulomb,
             "viscous": drive.joint_viscous}
    ideal = {"scale": 1.0, "coulomb": 0.0, "viscous": 0.0}
    out = {}
    for kind in KINDS:
        v = np.asarray(given[kind], float) if len(given[kind]) else np.full(nr, ideal[kind])
        if v.shape != (nr,):
            raise ValueError(f"drive {kind}: {v.size} values for {nr} actuated joints")
        out.update({f"drive_{kind}_{i}": float(v[i]) for i in range(nr)})
    return out


def ideal(nr: int) -> dict[str, float]:
    """The ideal drive's parameters: what a plan written before the drive model was solved with."""
    return {f"drive_{kind}_{i}": (1.0 if kind == "scale" else 0.0)
            for kind in KINDS for i in range(nr)}


def applied_torque(params, nr: int, tau, v, p):
    """τ_applied of the commanded ``tau`` at joint velocities ``v`` (symbolic), parameters ``p``."""
    def vec(kind):
        return ca.vertcat(*[p[params.index(f"drive_{kind}_{i}")] for i in range(nr)])
    return vec("scale") * tau - vec("coulomb") * ca.tanh(v / V_EPS) - vec("viscous") * v
