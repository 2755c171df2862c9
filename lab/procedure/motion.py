"""Point-to-point arm motions for the procedure: IK placement and minimum-jerk joint paths.

Used by the `place_block` and `execute` steps (§6.2): the tool is brought to the block's start
pose by inverse kinematics, the operator places the block against it, and the arm returns to
its start configuration — all on smooth minimum-jerk paths well inside the limits.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planners.objects.block import push_normal
from planners.robot import RobotModel


class IKError(RuntimeError):
    pass


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray
    error_m: float
    iterations: int


def solve_ik(robot: RobotModel, target: np.ndarray, q0: np.ndarray, *, damping: float = 1e-3,
             tol: float = 1e-5, max_iter: int = 500, posture_gain: float = 0.1,
             margin: float = 0.02) -> IKResult:
    """Tool position ``target`` in {I} by damped least squares within the joint limits.

    dq = J⁺_λ e + (I − J⁺_λ J)·k (q0 − q): the arm's redundancy (5 joints, 3 coordinates) is used
    to stay close to ``q0``.  Raises IKError naming the target and the residual when it fails.
    """
    target = np.asarray(target, float)
    lo, hi = robot.q_lower + margin, robot.q_upper - margin
    q = np.clip(np.asarray(q0, float), lo, hi)
    q_rest = q.copy()
    for it in range(1, max_iter + 1):
        e = target - robot.fk_tool(q)
        if np.linalg.norm(e) < tol:
            return IKResult(q, float(np.linalg.norm(e)), it)
        J = robot.jac_tool(q)
        J_pinv = J.T @ np.linalg.inv(J @ J.T + damping ** 2 * np.eye(3))
        dq = J_pinv @ e + (np.eye(robot.nq) - J_pinv @ J) @ (posture_gain * (q_rest - q))
        step = np.max(np.abs(dq))
        if step > 0.2:                       # keep each step in the linear region
            dq *= 0.2 / step
        q = np.clip(q + dq, lo, hi)
    err = float(np.linalg.norm(target - robot.fk_tool(q)))
    raise IKError(f"IK did not reach the tool target {np.round(target, 4).tolist()} m within the "
                  f"joint limits: residual {err * 1e3:.1f} mm after {max_iter} iterations")


def min_jerk(q_from: np.ndarray, q_to: np.ndarray, duration: float, t: float):
    """Minimum-jerk interpolation s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: position and velocity at time t."""
    tau = min(max(t / duration, 0.0), 1.0)
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    ds = (30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4) / duration
    d = np.asarray(q_to, float) - np.asarray(q_from, float)
    return q_from + s * d, ds * d


def min_jerk_duration(q_from, q_to, v_limit: np.ndarray, fraction: float = 0.1,
                      minimum: float = 1.0) -> float:
    """Duration whose peak joint speed (1.875 Δq / T) is ``fraction`` of the speed limits."""
    d = np.abs(np.asarray(q_to, float) - np.asarray(q_from, float))
    return float(max(minimum, np.max(1.875 * d / (fraction * np.asarray(v_limit, float)))))


def placement_target(robot_cfg, task_cfg, placement) -> np.ndarray:
    """The tool position in {I} for placing the block: at the block's start face, the tool's
    radius plus ``placement.gap`` away from it, ``placement.contact_height`` above the table."""
    b = task_cfg.block
    n = push_normal(b.yaw)
    face = np.r_[b.start, 0.0] - 0.5 * b.size[0] * n
    tool = face - (robot_cfg.tool_radius + placement.gap) * n
    tool[2] = placement.contact_height
    return tool
