"""The arm's effort cost (5.14), one definition for every task the arm does (block, ball, door).

    L_k = τ_kᵀ R τ_k + q̇_kᵀ Q q̇_k,   R = diag(w_τ) / τ_max²,  Q = diag(w_v) / q̇_max²

The weights come from the task section (``torque_weights``, ``velocity_weights``), the limits
from the robot model (the protocol's, capped by the URDF's); R and Q are run-time parameters
``torque_cost_<i>``, ``velocity_cost_<i>`` of the NLP, so changing a weight never recompiles.
"""
from __future__ import annotations

import casadi as ca
import numpy as np


def check_weights(config, robot) -> None:
    """ValueError unless there is one torque weight per actuated joint."""
    if len(config.torque_weights) != robot.nq:
        raise ValueError(f"torque_weights has {len(config.torque_weights)} entries, "
                         f"the robot has {robot.nq} actuated joints")


def param_names(nr: int) -> tuple[str, ...]:
    return (tuple(f"torque_cost_{i}" for i in range(nr))
            + tuple(f"velocity_cost_{i}" for i in range(nr)))


def values(config, robot) -> dict[str, float]:
    """The parameters' values: weights over the squared limits, per joint."""
    nr = robot.nq
    R = np.broadcast_to(np.asarray(config.torque_weights, float) / np.asarray(robot.tau_max) ** 2,
                        (nr,))
    Q = np.broadcast_to(np.asarray(config.velocity_weights, float) / np.asarray(robot.v_max) ** 2,
                        (nr,))
    out = {f"torque_cost_{i}": float(R[i]) for i in range(nr)}
    out.update({f"velocity_cost_{i}": float(Q[i]) for i in range(nr)})
    return out


def effort(params, nr: int, s, p):
    """(5.14) of one stage ``s`` (symbolic), R and Q read from the parameter vector ``p``."""
    R = ca.vertcat(*[p[params.index(f"torque_cost_{i}")] for i in range(nr)])
    Q = ca.vertcat(*[p[params.index(f"velocity_cost_{i}")] for i in range(nr)])
    v_r = s.v[:nr]
    return ca.dot(R * s.tau, s.tau) + ca.dot(Q * v_r, v_r)
