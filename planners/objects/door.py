"""The door of thesis §5.3.1: a rigid slab on a vertical hinge, opened by pushing its face.

Geometry (Fig 5.6): a box of height l (vertical), width w (hinge to free edge) and depth d
(thickness).  The hinge axis is vertical through (x_h, y_h) at mid-thickness of the hinged
edge — the axis (5.23) takes the inertia about.  The door's frame {O} is {I} turned by
θ_o = θ_0 + θ about z, θ the opening angle (the door's one generalised coordinate, 0 = closed)
and θ_0 the yaw of the closed door; its axes are those of plane_axes (Fig 5.5):

    n = x_O = (sin θ_o, −cos θ_o, 0)   the face normal, from the robot into the door,
    t = y_O = (cos θ_o,  sin θ_o, 0)   along the face, the free edge at −w t from the hinge.

The pushed face is the plane through h − (d/2) n with normal n, so the gap (5.20) is
φ = n·(h − r_E) − d/2 − r_tool and ∂φ/∂θ = t·(h − r_E) = ψ (5.25): the door row of J_Nᵀλ is the
moment λψ of the contact force about the hinge, as in (5.22).  Everything here is plain CasADi
arithmetic on its arguments, so sizes, mass and damping may be symbolic NLP parameters.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planners.contact import plane_axes


def door_inertia(mass, width, depth):
    """(5.23): I_door = m (d² + w²)/12 + m (w/2)², about the hinge axis (parallel axis theorem)."""
    return mass * (depth ** 2 + width ** 2) / 12.0 + mass * (width / 2.0) ** 2


def door_axes(yaw_closed, theta):
    """Normal n and tangent t of the door's face at opening angle θ (CasADi)."""
    return plane_axes(yaw_closed + theta)


def door_axes_np(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """n and t in {I} (3-vectors) for the door plane at yaw θ_o, numerically."""
    return (np.array([math.sin(yaw), -math.cos(yaw), 0.0]),
            np.array([math.cos(yaw), math.sin(yaw), 0.0]))


@dataclass(frozen=True)
class DoorGeometry:
    """The door's face and hinge at given (possibly symbolic) parameters."""

    hinge_x: object
    hinge_y: object
    yaw_closed: object
    width: object
    depth: object

    def hinge(self):
        return ca.vertcat(self.hinge_x, self.hinge_y, 0)

    def axes(self, theta):
        return door_axes(self.yaw_closed, theta)

    def face_point(self, theta):
        """A point of the pushed face: half a thickness in front of the hinge axis."""
        n, _ = self.axes(theta)
        return self.hinge() - 0.5 * self.depth * n

    def gap(self, tool, theta, tool_radius):
        """φ (5.20) of the tool's spherical head against the door face."""
        n, _ = self.axes(theta)
        return ca.dot(n, self.face_point(theta) - tool) - tool_radius

    def lateral(self, tool, theta):
        """ψ (5.25) = t·(r_hinge − r_E): distance along the face from the hinge to the tool."""
        _, t = self.axes(theta)
        return ca.dot(t, self.hinge() - tool)

    def within_width(self, psi):
        """ψ (w − ψ) ≥ 0, the factor of (5.24) that puts the tool between hinge and free edge."""
        return psi * (self.width - psi)


def door_acceleration(theta_dot, hinge_moment, damping, inertia):
    """(5.22): I_door θ̈ = −c θ̇ + (moment of λ about the hinge) (the J_Nᵀλ row of the door)."""
    return (hinge_moment - damping * theta_dot) / inertia


def coast_angle(theta, theta_dot, damping, inertia):
    """Where the door comes to rest if nothing touches it any more: θ̈ = −(c/I) θ̇ gives
    θ̇(t) = θ̇_0 e^{−c t / I}, so it travels a further I θ̇_0 / c."""
    return theta + inertia * theta_dot / damping
