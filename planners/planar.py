"""A small planar rigid-body model for the thesis's 2-D examples (§4.2 finger, §4.4 leg).

An open chain of n rigid links moving in the x–y plane (gravity along −y), optionally carried
by a base that slides along y (the Capler-Leg's free vertical body DOF of §4.4):

    q = [y_base?, q_1, …, q_n],   θ_i = θ_0 + q_1 + … + q_i   (absolute link angles)

Link i starts at its joint o_i, points along θ_i and ends at o_{i+1} = o_i + l_i (cos θ_i,
sin θ_i); its centre of mass lies ``com`` along the link.  The equations of motion are (4.1)
without contacts, M(q) q̈ + b(q, q̇) + g(q) = Q, derived from the Lagrangian as in (5.10)–(5.12):

    M = Σ m_i J_Pᵢᵀ J_Pᵢ + I_i J_Oᵢᵀ J_Oᵢ (+ m_base on y_base),
    b = Ṁ q̇ − ∂T/∂q  (Coriolis and centrifugal terms, (5.11)),   g = ∂V/∂q  (5.12).

Every function takes CasADi SX (or numbers) and returns SX; :meth:`PlanarChain.functions`
gives compiled-free numeric ca.Functions for simulators.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

GRAVITY = 9.81


@dataclass(frozen=True)
class Link:
    """One rigid link: length [m], mass [kg], centre of mass along the link from its joint
    [m] and rotational inertia about the centre of mass [kg·m²]."""

    length: float
    mass: float
    com: float
    inertia: float


def rotation(theta):
    """R(θ) ∈ SO(2) as SX."""
    c, s = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(ca.horzcat(c, -s), ca.horzcat(s, c))


@dataclass(frozen=True)
class PlanarChain:
    links: tuple[Link, ...]
    base: tuple[float, float] = (0.0, 0.0)    # first joint at q = 0 [m]
    base_angle: float = 0.0                   # θ_1 at q_1 = 0 [rad]
    vertical_base: bool = False               # a free prismatic y DOF at the front of q
    base_mass: float = 0.0                    # mass carried by that DOF besides the links [kg]

    @property
    def n(self) -> int:
        """Number of generalised coordinates."""
        return len(self.links) + int(self.vertical_base)

    # -- kinematics ----------------------------------------------------------------------------
    def _split(self, q):
        if self.vertical_base:
            return q[0], [q[i] for i in range(1, self.n)]
        return 0.0, [q[i] for i in range(self.n)]

    def poses(self, q) -> list[tuple[ca.SX, ca.SX]]:
        """(origin o_i, absolute angle θ_i) of every link frame, then the chain's tip frame."""
        y_b, joints = self._split(q)
        o = ca.vertcat(self.base[0], self.base[1] + y_b)
        theta = self.base_angle
        out = []
        for link, qi in zip(self.links, joints):
            theta = theta + qi
            out.append((o, theta))
            o = o + link.length * ca.vertcat(ca.cos(theta), ca.sin(theta))
        out.append((o, theta))
        return out

    def point(self, q, i: int, local) -> ca.SX:
        """World position of a point fixed in link i (local x along the link, y across)."""
        o, theta = self.poses(q)[i]
        return o + ca.mtimes(rotation(theta), ca.vertcat(*local) if isinstance(
            local, (tuple, list)) else local)

    def tip(self, q) -> ca.SX:
        return self.poses(q)[-1][0]

    # -- dynamics ------------------------------------------------------------------------------
    def _bodies(self, q):
        """(centre of mass, angle, mass, inertia) per link."""
        poses = self.poses(q)
        return [(self.point(q, i, (link.com, 0.0)), poses[i][1], link.mass, link.inertia)
                for i, link in enumerate(self.links)]

    def mass_matrix(self, q) -> ca.SX:
        """(5.10) for the planar chain (plus the base mass on y_base)."""
        q = ca.SX(q) if not isinstance(q, ca.SX) else q
        M = ca.SX.zeros(self.n, self.n)
        for c, theta, m, inertia in self._bodies(q):
            Jp, Jo = ca.jacobian(c, q), ca.jacobian(theta, q)
            M += m * ca.mtimes(Jp.T, Jp) + inertia * ca.mtimes(Jo.T, Jo)
        if self.vertical_base:
            M[0, 0] += self.base_mass
        return M

    def potential(self, q, gravity=GRAVITY):
        V = sum(m * gravity * c[1] for c, _, m, _ in self._bodies(q))
        if self.vertical_base:
            V += self.base_mass * gravity * q[0]
        return V

    def gravity(self, q, gravity=GRAVITY) -> ca.SX:
        """(5.12): g(q) = ∂V/∂q."""
        return ca.jacobian(self.potential(q, gravity), q).T

    def bias(self, q, v) -> ca.SX:
        """(5.11): b(q, q̇) = Ṁ q̇ − ∂T/∂q with T = ½ q̇ᵀ M q̇."""
        M = self.mass_matrix(q)
        Mv = ca.mtimes(M, v)
        return ca.mtimes(ca.jacobian(Mv, q), v) - 0.5 * ca.jacobian(ca.dot(v, Mv), q).T

    def forward_dynamics(self, q, v, Q, gravity=GRAVITY) -> ca.SX:
        """q̈ = M⁻¹ (Q − b − g) (4.1 without contacts).  Any q, v (symbols or expressions, e.g.
        an integrator's sub-step state): the terms are derived once on symbols and called."""
        return self._forward_dynamics(q, v, Q, gravity)

    @cached_property
    def _forward_dynamics(self) -> ca.Function:
        q, v, Q = (ca.SX.sym(n, self.n) for n in ("q", "v", "Q"))
        g0 = ca.SX.sym("g0")
        qdd = ca.solve(self.mass_matrix(q), Q - self.bias(q, v) - self.gravity(q, g0))
        return ca.Function("forward_dynamics", [q, v, Q, g0], [qdd])

    def functions(self) -> dict[str, ca.Function]:
        """Numeric M(q), b(q, q̇), g(q, g₀) and the frame poses, for simulators."""
        q, v, g0 = ca.SX.sym("q", self.n), ca.SX.sym("v", self.n), ca.SX.sym("g0")
        poses = self.poses(q)
        return {
            "M": ca.Function("M", [q], [self.mass_matrix(q)]),
            "b": ca.Function("b", [q, v], [self.bias(q, v)]),
            "g": ca.Function("g", [q, g0], [self.gravity(q, g0)]),
            "poses": ca.Function("poses", [q], [ca.horzcat(*[ca.vertcat(o, th)
                                                             for o, th in poses])]),
        }


def ellipse_inertia(mass: float, a: float, b: float) -> float:
    """Rotational inertia of a uniform elliptical plate about its centre: m (a² + b²) / 4."""
    return mass * (a * a + b * b) / 4.0


def ellipse_point(a, b, varphi):
    """(4.7): the contour point of an ellipse (semi-axes a, b) at polar angle φ, in its frame."""
    r = a * b / ca.sqrt((b * ca.cos(varphi)) ** 2 + (a * ca.sin(varphi)) ** 2)
    return r * ca.vertcat(ca.cos(varphi), ca.sin(varphi))


def ellipse_normal(a, b, varphi):
    """(4.10) normalised: the outward unit normal ∇g/‖∇g‖ at the contour point of φ."""
    p = ellipse_point(a, b, varphi)
    grad = ca.vertcat(2 * p[0] / a ** 2, 2 * p[1] / b ** 2)
    return grad / ca.norm_2(grad)


def cross2(u, w):
    """z component of u × w for planar vectors."""
    return u[0] * w[1] - u[1] * w[0]
