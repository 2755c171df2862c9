"""The joint-level plant interface the drive emulators act on, and a small
deterministic numpy implementation for tests and benchmarks."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class JointPlant(Protocol):
    """A simulated mechanism seen joint by joint (SI units).

    The pybullet world implements this; :class:`IdealJointPlant` is the
    test double.
    """

    n_joints: int

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q [rad], v [rad/s], torque applied during the last step [N m]."""
        ...

    def set_torques(self, tau: np.ndarray) -> None:
        """Joint torques [N m], held until the next :meth:`step`."""
        ...

    def step(self) -> None:
        """Advance one control period."""
        ...


class IdealJointPlant:
    """Decoupled rigid joints: I q'' = tau - b q', integrated with
    semi-implicit (symplectic) Euler at ``dt`` (default 1 kHz).

    Deterministic; ``inertia`` [kg m^2] and ``damping`` [N m s/rad] may be
    scalars or per-joint arrays.
    """

    def __init__(self, n_joints: int, inertia: float | np.ndarray = 0.05, dt: float = 1e-3,
                 damping: float | np.ndarray = 0.0, q0: np.ndarray | None = None,
                 v0: np.ndarray | None = None):
        self.n_joints = int(n_joints)
        self.dt = float(dt)
        self.inertia = np.broadcast_to(np.asarray(inertia, dtype=float), (self.n_joints,)).copy()
        self.damping = np.broadcast_to(np.asarray(damping, dtype=float), (self.n_joints,)).copy()
        if np.any(self.inertia <= 0):
            raise ValueError("inertia must be > 0")
        self.q = np.zeros(self.n_joints) if q0 is None else np.array(q0, dtype=float)
        self.v = np.zeros(self.n_joints) if v0 is None else np.array(v0, dtype=float)
        self.tau = np.zeros(self.n_joints)
        self.t = 0.0
        self.steps = 0

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.q.copy(), self.v.copy(), self.tau.copy()

    def set_torques(self, tau: np.ndarray) -> None:
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.n_joints,):
            raise ValueError(f"need {self.n_joints} torques, got shape {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise ValueError(f"non-finite torque {tau}")
        self.tau = tau.copy()

    def step(self) -> None:
        a = (self.tau - self.damping * self.v) / self.inertia
        self.v = self.v + self.dt * a
        self.q = self.q + self.dt * self.v
        self.t += self.dt
        self.steps += 1
