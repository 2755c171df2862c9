"""Drives as they are, not as planned: a :class:`~drivers.plant.JointPlant` wrapper.

:class:`RealDrives` sits between the drive emulators (the MIT law on the CAN side) and the
mechanism (the pybullet world, or any JointPlant), so the lock-step simulated rig and a
wall-clock emulated rig share it.  Per joint, the torque reaching the joint is

    τ_joint(k) = (1 + e)·τ_cmd(k − d) − b·q̇(k) − τ_c·sign(q̇)

* ``torque_error`` e: a torque constant off by e (the drive's current loop is right, its
  k_t is not);
* ``latency_steps`` d: the command reaches the joint d plant steps late (a delay line; zero
  torque before the first command arrives);
* ``viscous`` b: applied from the joint velocity at the start of the step (explicit);
* ``coulomb`` τ_c: if the plant offers ``set_joint_friction`` (the pybullet world: a
  velocity-zero motor bounded by τ_c, solved implicitly so a joint sticks exactly), there;
  otherwise as −τ_c·sign(q̇) applied explicitly;
* ``encoder_resolution``: the positions reported are quantised to multiples of it (what the
  drive's PD law and its replies see); velocities are reported as the plant gives them.

What :meth:`joint_state` reports as torque is the commanded torque as it flows (τ_cmd(k − d)):
what a drive estimates from its current with its nominal torque constant.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from .plant import JointPlant


def _per_joint(values, n: int, name: str) -> np.ndarray:
    a = np.atleast_1d(np.asarray(values, dtype=float))
    if a.size == 0:
        return np.zeros(n)
    if a.size == 1:
        return np.full(n, float(a[0]))
    if a.size != n:
        raise ValueError(f"{name}: need one value per joint ({n}) or one for all, got {a.size}")
    return a.copy()


class RealDrives:
    """A JointPlant whose drives have friction, a torque-constant error, latency and a
    coarse encoder (module doc); all zero: the wrapped plant exactly."""

    def __init__(self, plant: JointPlant, *, coulomb=(), viscous=(), torque_error=(),
                 latency_steps: int = 0, encoder_resolution: float = 0.0):
        self.plant = plant
        self.n_joints = int(plant.n_joints)
        n = self.n_joints
        self.coulomb = _per_joint(coulomb, n, "coulomb")
        self.viscous = _per_joint(viscous, n, "viscous")
        self.gain = 1.0 + _per_joint(torque_error, n, "torque_error")
        if np.any(self.coulomb < 0) or np.any(self.viscous < 0) or np.any(self.gain <= 0):
            raise ValueError("friction must be ≥ 0 and the torque gain 1 + e > 0")
        self.latency_steps = int(latency_steps)
        if self.latency_steps < 0:
            raise ValueError("latency_steps must be ≥ 0")
        self.resolution = float(encoder_resolution)
        if self.resolution < 0:
            raise ValueError("encoder_resolution must be ≥ 0")
        # the commands on their way: the oldest is applied in the next step
        self._line: deque[np.ndarray] = deque(np.zeros(n) for _ in range(self.latency_steps))
        self._cmd = np.zeros(n)
        self._flowing = np.zeros(n)          # τ_cmd(k − d) applied in the last step
        self._implicit = hasattr(plant, "set_joint_friction")
        if self._implicit and np.any(self.coulomb > 0):
            plant.set_joint_friction(self.coulomb)

    def __getattr__(self, name):
        # everything else (the world's measurements, block handling, clock) is the plant's
        if name == "plant":
            raise AttributeError(name)
        return getattr(self.plant, name)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, v, _ = self.plant.joint_state()
        if self.resolution > 0:
            q = np.round(q / self.resolution) * self.resolution
        return q, v, self._flowing.copy()

    def set_torques(self, tau) -> None:
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.n_joints,):
            raise ValueError(f"need {self.n_joints} torques, got shape {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise ValueError(f"non-finite torque {tau}")
        self._cmd = tau.copy()

    def step(self) -> None:
        self._line.append(self._cmd)
        flowing = self._line.popleft()
        _, v, _ = self.plant.joint_state()
        tau = self.gain * flowing - self.viscous * v
        if not self._implicit:
            tau = tau - self.coulomb * np.sign(v)
        self.plant.set_torques(tau)
        self.plant.step()
        self._flowing = flowing
