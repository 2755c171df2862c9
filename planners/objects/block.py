"""The pushed block of chapter 6: planar 3-DOF, Coulomb friction with the table (6.1)–(6.3)."""
from __future__ import annotations

from dataclasses import dataclass

import math

import casadi as ca
import numpy as np

from planners.contact import plane_axes

from planners.constants import GRAVITY

#: the block speed over which the friction coefficient passes from μ_s (at rest) to μ_k
#: (sliding) [m/s]: μ_k to within 4e-9 (μ_s − μ_k) above 10 v_ε = 0.1 m/s (a pushed block
#: slides at ~1 m/s); the first interval of a slide from rest is at μ_s: the breakaway
SLIDE_V_EPS = 0.01


def push_normal(yaw: float) -> np.ndarray:
    """x_O of a block at ``yaw`` in {I}: the direction it is pushed in (Fig 5.5), numerically."""
    return np.array([math.sin(yaw), -math.cos(yaw), 0.0])


def body_yaw(yaw: float) -> float:
    """The block convention in one place: {O} at yaw θ is {I} turned by θ − π/2 about z, so that
    x_O = push_normal(θ) (yaw 0 pushes along −y); a box body built along x_O has this yaw."""
    return float(yaw) - math.pi / 2


def block_axes(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """x_O (the push normal) and y_O of {O} at ``yaw``, planar components in {I}."""
    return push_normal(yaw)[:2], np.array([math.cos(yaw), math.sin(yaw)])


def yaw_of_body(angle: float) -> float:
    """θ of {O} from the body's rotation about z (inverse of :func:`body_yaw`), in (−π, π]."""
    yaw = float(angle) + math.pi / 2
    return math.atan2(math.sin(yaw), math.cos(yaw))


@dataclass(frozen=True)
class Block:
    """A box sliding on the table, pushed on one vertical face.

    Generalised coordinates q_o = (x, y, θ) are those of the centre of the pushed face (the
    virtual contact plane of §5.2), not of the centre of mass; ``length`` is the extent along
    the push normal x_O, ``width`` along the face (y_O), ``height`` vertical.
    """

    length: float = 0.23
    width: float = 0.23
    height: float = 0.29

    q_names = ("x", "y", "yaw")
    nq = 3

    def axes(self, q_o):
        return plane_axes(q_o[2])

    def face_point(self, q_o):
        return ca.vertcat(q_o[0], q_o[1], 0)

    def centre(self, q_o):
        """Centre of the footprint: half a length behind the face along the normal."""
        n, _ = self.axes(q_o)
        return self.face_point(q_o)[:2] + 0.5 * self.length * n[:2]

    @staticmethod
    def breakaway_force(mu_s, mass):
        """F_s = μ_s m g (§6.1)."""
        return mu_s * mass * GRAVITY

    @staticmethod
    def friction_coefficient(mu_s, mu_k, v_dir):
        """The bound on F_f / (m g) over an interval that starts at speed ``v_dir`` (≥ 0) along
        the push: μ_s from rest (breakaway), μ_k once sliding, blended by tanh(v/v_ε)
        (:data:`SLIDE_V_EPS`).  μ_k = μ_s gives μ_s − 0·tanh(…) = μ_s exactly."""
        return mu_s - (mu_s - mu_k) * ca.tanh(v_dir / SLIDE_V_EPS)

    def acceleration(self, q_o, v_o, contact_force, friction, mass):
        """Translational rows of (6.1): m q̈_o = n (J_N,oᵀλ along n) − n F_f.

        ``contact_force`` is the generalised force J_N,oᵀ λ on (x, y, θ).  The rotation row is not
        integrated: the task keeps q̇_o3 ≡ 0 and instead requires the moment of the contact force
        to vanish (see PushBlock.interval_constraints), which is what (6.1) with q̇_o3 = 0 implies.
        """
        n, _ = self.axes(q_o)
        a_xy = (contact_force[:2] - n[:2] * friction) / mass
        return ca.vertcat(a_xy, 0)
