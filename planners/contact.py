"""Contact geometry between the tool and an object: the generalised signed distance of §5.2.

The object carries a virtual plane through ``point`` with unit normal ``normal`` pointing from
the robot side into the object; the robot's tool is a sphere of radius ``radius`` centred at the
tool frame {E}.  Everything here is plain CasADi arithmetic, so it works on SX, MX and floats.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca


def plane_axes(yaw):
    """Normal and in-plane tangent of an object frame {O} rotated by ``yaw`` about z (Fig 5.5).

    The rows of R_I^O in (5.19): x_O = (sin θ, -cos θ, 0) is the normal, y_O = (cos θ, sin θ, 0)
    the tangent along the face.
    """
    n = ca.vertcat(ca.sin(yaw), -ca.cos(yaw), 0)
    t = ca.vertcat(ca.cos(yaw), ca.sin(yaw), 0)
    return n, t


@dataclass(frozen=True)
class PointPlaneContact:
    """Sphere-tipped tool against an object's plane."""

    radius: float = 0.0

    def gap(self, p_tool, point, normal):
        """φ = n·(r_O − r_E) − r_tool: (5.19)–(5.20), less the radius of the tool's spherical head."""
        return ca.dot(normal, point - p_tool) - self.radius

    @staticmethod
    def lateral(p_tool, point, tangent):
        """ψ = t·(r_O − r_E), the offset along the face from the plane's reference point (5.25)."""
        return ca.dot(tangent, point - p_tool)
