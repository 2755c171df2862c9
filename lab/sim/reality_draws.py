"""Realities drawn from the ranges issue 25 names for testing the identify → re-plan loop:
μ_k/μ_s ∈ [0.6, 1.0], tool restitution ∈ [0, 0.3], tool friction ∈ [0, 0.3], mass ±15 %, joint
Coulomb friction ≤ 1 N·m, torque scale ±10 %, latency 0–3 ms (whole control periods at the
protocol's rate).  A draw is a reality file's mapping (lab.sim.reality), so it is written,
read and validated like a shipped one."""
from __future__ import annotations

import numpy as np

RANGES = {"mu_k_ratio": (0.6, 1.0), "tool_restitution": (0.0, 0.3), "tool_friction": (0.0, 0.3),
          "mass_scale": (0.85, 1.15), "joint_coulomb": (0.0, 1.0), "torque_error": (-0.1, 0.1),
          "latency_s": (0.0, 3e-3)}


def draw(rng: np.random.Generator, description: str, n_joints: int = 5,
         rate_hz: float = 1000.0) -> dict:
    """One reality from :data:`RANGES` (uniform; per joint for the drives)."""
    u = {k: lambda k=k, size=None: rng.uniform(*RANGES[k], size=size) for k in RANGES}
    latency = int(round(float(u["latency_s"]()) * rate_hz))
    return {
        "description": description,
        "floor": {"mu_k_ratio": round(float(u["mu_k_ratio"]()), 4), "stribeck_speed": 0.01},
        "tool": {"friction": round(float(u["tool_friction"]()), 4),
                 "restitution": round(float(u["tool_restitution"]()), 4)},
        "object": {"mass_scale": round(float(u["mass_scale"]()), 4)},
        "drives": {"coulomb": [round(float(x), 4) for x in u["joint_coulomb"](size=n_joints)],
                   "torque_error": [round(float(x), 4)
                                    for x in u["torque_error"](size=n_joints)],
                   "latency_steps": latency},
    }
