"""Protocol section ``task`` for ``type: finger_ellipse`` (thesis §4.2): configuration only.

A fully actuated two-link finger whose links are ellipses turns an unactuated, damped 1-DOF
ellipse E3 about its centre from q3 = 0 to q3 = −π/2, ending at rest, in T = 2 s (§4.2).  The
task is its own robot (``OWN_ROBOT``): the protocol has no ``robot:`` section.

The thesis gives the task (angles, T, h = 0.2 s, N = 11, cost (4.6)) but no dimensions or
masses; the defaults below are chosen, at the scale of Posa et al.'s finger example [39]:
links 14 cm long, object 20 × 10 cm.  The object's damping keeps h·c/I₃ = 0.26 < 1, so the
Euler step of the damped hinge is stable at the thesis's coarse h = 0.2 s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from planners.constants import WORKSPACE_M
from planners.schema import option


@dataclass(frozen=True)
class FingerEllipseConfig:
    OWN_ROBOT: ClassVar[bool] = True

    type: str = option("finger_ellipse", choices=("finger_ellipse",))
    horizon: float = option(2.0, lo=0.1, hi=20.0, doc="time horizon T [s] (§4.2: 2 s)")
    stages: int = option(11, lo=3, hi=400,
                         doc="number of stages N (§4.2: 11, h = T/(N−1) = 0.2 s); more for a "
                             "finer grid")
    substeps: int = option(1, lo=1, hi=20, doc="semi-implicit Euler steps per interval")
    # -- finger (links are ellipses: joint at one end of the major axis) ----------------------
    base: tuple[float, ...] = option((0.0, 0.30), length=2, lo=-WORKSPACE_M, hi=WORKSPACE_M,
                                     doc="finger base joint x y [m]")
    link_semi_axes: tuple[float, ...] = option(
        (0.07, 0.015), length=2, lo=0.001, hi=1.0,
        doc="semi-axes a, b of both finger link ellipses [m] (link length 2a)")
    link_mass: float = option(0.05, lo=1e-4, hi=10.0, doc="mass of each finger link [kg]")
    q_start: tuple[float, ...] = option((0.6, 0.6), length=2, lo=-math.pi, hi=math.pi,
                                        doc="finger joint angles at the start [rad]; 0 hangs "
                                            "straight down")
    torque_limit: float = option(1.0, lo=0.001, hi=100.0, doc="|τ| limit per joint [N·m]")
    velocity_limit: float = option(10.0, lo=0.1, hi=100.0, doc="|q̇| limit per joint [rad/s]")
    gravity: float = option(9.81, lo=0.0, hi=20.0, doc="gravity along −y [m/s²] (vertical plane)")
    # -- object ellipse E3, hinged at its centre -----------------------------------------------
    object_centre: tuple[float, ...] = option((0.0, 0.0), length=2, lo=-WORKSPACE_M,
                                              hi=WORKSPACE_M, doc="E3 hinge x y [m]")
    object_semi_axes: tuple[float, ...] = option((0.10, 0.05), length=2, lo=0.001, hi=1.0,
                                                 doc="semi-axes a, b of E3 [m]")
    object_mass: float = option(0.5, lo=1e-3, hi=100.0, doc="mass of E3 [kg] (uniform plate)")
    object_damping: float = option(2e-3, lo=0.0, hi=10.0,
                                   doc="viscous hinge damping c [N·m·s/rad]")
    object_velocity_limit: float = option(
        2 * math.pi, lo=0.1, hi=100.0,
        doc="|q̇3| bound [rad/s] (as the door's of §5.3.1): no swinging E3 to and fro")
    target_angle: float = option(-math.pi / 2, lo=-2 * math.pi, hi=2 * math.pi,
                                 doc="final object angle q3_N [rad] (§4.2: −π/2), at rest")
    window: float = option(0.01, lo=1e-4, hi=1.0,
                           doc="half-width of the success box on the final angle [rad]")
    restitution: bool = option(False, doc="Newton's restitution law (4.19) on the contact; "
                                          "§4.2 used the original CIO (4.5) without it")
    impact_speed: float = option(
        0.2, lo=0.0, hi=100.0,
        doc="highest speed [m/s] at which the finger–E3 gap may close within one step: the "
            "finger pushes E3 instead of striking it")
    max_contact_force: float = option(20.0, lo=0.01, hi=1e4, doc="upper bound on λ [N]")

    def validate(self):
        a, b = self.link_semi_axes
        if b > a:
            return "link_semi_axes", "the major axis a (along the link) must be ≥ b"
        return None

    @property
    def h(self) -> float:
        return self.horizon / (self.stages - 1)
