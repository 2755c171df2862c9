"""Protocol section ``task`` for ``type: leg_kick`` (thesis §4.4): configuration only.

A planar leg, hip and knee actuated, its body free to move vertically, kicks a ball so that it
rolls to a target by T = 1.1 s; the ground is frictionless and the foot must not slide while
it touches the ground (§4.4).  The task is its own robot (``OWN_ROBOT``).

§4.4 takes the leg's parameters from Capler-Leg [19] without listing them; the defaults are
chosen at that robot's scale (two 0.2 m segments, about 2 kg in all) and stated here: body
1.5 kg on the vertical rail, thigh 0.3 kg, shank 0.1 kg (centres of mass at mid-segment,
slender-rod inertias), a 2 cm foot sphere, a 0.2 kg, 6 cm ball.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from planners.schema import option


@dataclass(frozen=True)
class LegKickConfig:
    OWN_ROBOT: ClassVar[bool] = True

    type: str = option("leg_kick", choices=("leg_kick",))
    horizon: float = option(1.1, lo=0.1, hi=20.0, doc="time horizon T [s] (§4.4: 1.1 s)")
    stages: int = option(40, lo=3, hi=400, doc="number of stages N (§4.4: 40)")
    substeps: int = option(1, lo=1, hi=20,
                           doc="Euler steps per interval; §4.4 used one explicit-Euler step, "
                               "the transcription's step is semi-implicit (5.16)")
    # -- leg ---------------------------------------------------------------------------------
    segment_lengths: tuple[float, ...] = option((0.2, 0.2), length=2, lo=0.01, hi=2.0,
                                                doc="thigh, shank length [m]")
    segment_masses: tuple[float, ...] = option((0.3, 0.1), length=2, lo=1e-3, hi=50.0,
                                               doc="thigh, shank mass [kg]")
    body_mass: float = option(1.5, lo=0.01, hi=100.0, doc="body on the vertical rail [kg]")
    foot_radius: float = option(0.02, lo=0.0, hi=0.2, doc="foot sphere radius [m]")
    q_start: tuple[float, ...] = option((0.5, -1.0), length=2, lo=-math.pi, hi=math.pi,
                                        doc="hip, knee angle at the start [rad] (0: straight "
                                            "down); the body starts at rest, foot on the ground")
    q_min: tuple[float, ...] = option((-1.2, -2.6), length=2, lo=-math.tau, hi=math.tau,
                                      doc="hip, knee lower limit [rad]")
    q_max: tuple[float, ...] = option((1.6, 0.0), length=2, lo=-math.tau, hi=math.tau,
                                      doc="hip, knee upper limit [rad]")
    body_height_range: tuple[float, ...] = option((0.15, 0.6), length=2, lo=0.0, hi=5.0,
                                                  doc="bounds on the body (hip) height [m]")
    torque_limit: float = option(10.0, lo=0.01, hi=1000.0, doc="|τ| limit per joint [N·m]")
    velocity_limit: float = option(20.0, lo=0.1, hi=200.0, doc="|q̇| limit per joint [rad/s]")
    gravity: float = option(9.81, lo=0.0, hi=20.0, doc="gravity along −y [m/s²]")
    # -- ball --------------------------------------------------------------------------------
    ball_radius: float = option(0.06, lo=0.005, hi=1.0, doc="ball radius [m]")
    ball_mass: float = option(0.2, lo=1e-3, hi=50.0, doc="ball mass [kg]")
    ball_start: float = option(0.20, lo=-5.0, hi=5.0, doc="ball centre x at the start [m]")
    target_x: float = option(0.60, lo=-20.0, hi=20.0, doc="ball centre x at T [m]")
    window: float = option(0.01, lo=1e-4, hi=1.0,
                           doc="half-width of the target box on the final ball x [m]")
    terminal_weight: float = option(1000.0, lo=0.0, hi=1e7,
                                    doc="weight [1/m²] of (x_N − target)² in the cost")
    restitution: bool = option(True, doc="Newton's restitution law (4.19), ε_N = 0, on the "
                                         "foot–ball contact (the modified CIO of §4.3 used in "
                                         "§4.4): the kick is an inelastic impact")
    ground_restitution: bool = option(
        False, doc="(4.19) on the foot–ground contact as well (with restitution on); off by "
                   "default: with it on, IPOPT found no feasible plan from 6 seeds (N = 40)")
    impact_speed: float = option(
        0.3, lo=0.0, hi=100.0,
        doc="highest speed [m/s] at which a gap (foot–ball, foot–ground) may close within one "
            "step: the kick pushes the ball instead of striking it")
    max_contact_force: float = option(400.0, lo=1.0, hi=1e5, doc="upper bound on each λ [N]")
    max_ball_force: float = option(
        400.0, lo=0.01, hi=1e5,
        doc="upper bound on the foot–ball λ [N] (a bound, not in the compiled NLP): a low one "
            "makes the kick a sustained push over several intervals instead of one impact")

    def validate(self):
        if any(lo >= hi for lo, hi in zip(self.q_min, self.q_max)):
            return "q_max", "every entry must be above the same joint's q_min"
        if self.body_height_range[0] >= self.body_height_range[1]:
            return "body_height_range", "needs low < high"
        if self.ball_start - self.ball_radius < 0.05:
            return "ball_start", "the ball must start clear of the foot (x > radius + 5 cm)"
        return None

    @property
    def h(self) -> float:
        return self.horizon / (self.stages - 1)
