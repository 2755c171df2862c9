"""The pushed ball of thesis §5.3.2: a solid sphere rolling without slip on the table.

Generalised coordinates q_o = (x_o, y_o) are those of the ball's point on the separating plane
(the vertical plane tangent to the ball on the robot's side, normal n = (sin θ, −cos θ, 0) along
the travel direction θ_desired), not of its centre: the centre is R further along n (§5.3.2).

Rolling without slip (5.26) with the inertia of a solid sphere I = 2/5 m R² (5.29) and a push
through the centre (5.31–5.32) leaves the planar Newton–Euler equations (5.33) as (5.34):
v̇_b = 5/(7m) F_ext — an effective mass of 7m/5.  Every function here is plain CasADi
arithmetic (SX, MX and floats); the ``*_np`` twins are numeric (numpy) for tests and the lab.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from planners.constants import GRAVITY

#: v̇_b = ROLLING_FACTOR / m · F_ext (5.34): 1 / (1 + I/(m R²)) with I = 2/5 m R² (5.29)
ROLLING_FACTOR = 5.0 / 7.0


def inertia(mass, radius):
    """I = 2/5 m R² of a solid sphere about any axis through its centre (5.29)."""
    return 0.4 * mass * radius ** 2


def effective_mass(mass):
    """7m/5: the mass the push sees when the ball rolls without slip (5.34)."""
    return mass / ROLLING_FACTOR


def no_slip_force(mass, mu, gravity=GRAVITY):
    """Largest push λ through the centre that the ball takes rolling: (5.33) with (5.26) needs
    the table's friction f = m v̇_b − λ = −2/7 λ (I = 2/5 m R², (5.29)), and Coulomb allows
    |f| ≤ μ m g, so λ ≤ 7/2 μ m g.  A harder push skids the ball: it then takes the push as a
    mass m, not 7m/5, and rolls off with less than the planned impulse."""
    return mass * mu * gravity / (1.0 - ROLLING_FACTOR)


def travel_normal(theta):
    """n = (sin θ, −cos θ): the planar travel direction θ_desired (5.35), symbolic or float."""
    if isinstance(theta, (ca.SX, ca.MX)):
        return ca.vertcat(ca.sin(theta), -ca.cos(theta))
    return np.array([math.sin(theta), -math.cos(theta)])


def travel_tangent(theta):
    """t = (cos θ, sin θ): in the separating plane, horizontal (ψ is measured along it)."""
    if isinstance(theta, (ca.SX, ca.MX)):
        return ca.vertcat(ca.cos(theta), ca.sin(theta))
    return np.array([math.cos(theta), math.sin(theta)])


def centre(q_o, theta, radius):
    """Ball centre (x, y) from its plane point q_o: R along n (§5.3.2)."""
    return q_o[:2] + radius * travel_normal(theta)


def plane_point(centre_xy, theta, radius):
    """Inverse of :func:`centre`: the ball's point on the separating plane."""
    return np.asarray(centre_xy, float)[:2] - radius * travel_normal(theta)


def acceleration(contact_force, mass):
    """(5.34): ẍ_o = 5/(7m) F_x, ÿ_o = 5/(7m) F_y, with F the push's planar generalised force
    (J_N,oᵀ λ = n λ for the plane contact, which gives (5.35))."""
    return ROLLING_FACTOR / mass * contact_force[:2]


def spin_rate(v_centre, radius):
    """Ω_b of rolling without slip (5.26): v_b = Ω_b × r_pb with r_pb = (0, 0, R), so
    Ω_b = (−v_y, v_x, 0) / R (numeric)."""
    v = np.asarray(v_centre, float)
    return np.array([-v[1], v[0], 0.0]) / radius


def rolling_energy(mass, radius, speed):
    """Kinetic energy of the ball rolling without slip: ½ m v² + ½ I Ω² with Ω = v/R (5.26),
    which is ½ (7m/5) v²."""
    return 0.5 * mass * speed ** 2 + 0.5 * inertia(mass, radius) * (speed / radius) ** 2
