"""What the pybullet world and the simulation need from a task's object (lab.sim.objects).

A spec is plain data (frozen dataclass) built from the task's configuration; :meth:`build`
creates its bodies in a :class:`lab.sim.world.World`, and the measuring methods read them.  The
world then knows the object only through this interface: which body and link the tool
touches, where the object is (in the units of the plan's ``final_signals``) and how fast any
point of it moves.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.protocol.config import Perturbation, SimConfig


@dataclass(frozen=True)
class Shape:
    """How the object looks in a 3-D replay (lab.sim.replay3d), in its own frame {O}: a ``box`` with
    edges ``size`` along {O}'s x, y, z, or a ``sphere`` of diameter ``size[0]``, centred at
    ``offset`` [m]; ``color`` RGBA in [0, 1]."""

    kind: str
    size: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: tuple[float, float, float, float] = (0.8, 0.6, 0.3, 0.9)


class ObjectSpec:
    """Base of the task objects; subclasses override the marked hooks."""

    #: unit vector in {I} along which the tool pushes at contact (the F/T force is projected
    #: on it); subclasses set it
    push_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    #: the protocol field that places the object (named when a plan starts elsewhere)
    start_field: str = "task"
    #: the object's frame in a 3-D replay, and the plan signals its pose is drawn from over time
    #: (:meth:`replay_frame` reads their values, in this order)
    replay_name: str = "object"
    replay_signals: tuple[str, ...] = ()
    #: metres per unit of the plan's final signals in ``error_m`` (lab.report.metrics.final_error)
    error_scale: float = 1.0
    #: False: the object keeps moving after the horizon (a rolling object with no force to
    #: stop it, §5.3.2), so the simulation ends at the horizon and measures the object there
    settles: bool = True

    # -- construction (override) ----------------------------------------------------------
    @classmethod
    def from_task(cls, task, sim: SimConfig = SimConfig(), pert: Perturbation | None = None):
        raise NotImplementedError

    @classmethod
    def nominal(cls, task) -> tuple[float, float]:
        """(μ_s, mass) the randomisation spreads around."""
        raise NotImplementedError

    def build(self, world) -> tuple[int, int]:
        """Create the bodies with ``world.call``; return (body, link) the tool touches."""
        raise NotImplementedError

    # -- measurements (override) ----------------------------------------------------------
    def pose(self, world) -> np.ndarray:
        """The measured values of the plan's final signals, same order and units."""
        raise NotImplementedError

    def speed(self, world) -> float:
        """An upper bound of the speed of any point of the object [m/s]."""
        raise NotImplementedError

    def start_pose(self) -> np.ndarray:
        """Where a plan for this object must start (its final signals at stage 0)."""
        raise NotImplementedError

    # -- 3-D replay (override) -------------------------------------------------------------
    def shape(self) -> Shape:
        """Its look in {O}."""
        raise NotImplementedError

    def replay_frame(self, values) -> tuple[tuple[float, float, float], float]:
        """{O} in {I}: origin [m] and yaw about z [rad], from the values of ``replay_signals``
        (a plan's at one instant, or the same quantities measured)."""
        raise NotImplementedError

    # -- optional hooks ---------------------------------------------------------------------
    def tilt(self, world) -> float:
        """How far the object is from its upright attitude [rad] (0: cannot tip)."""
        return 0.0

    def check_plan(self, plan, robot_model) -> str | None:
        """A reason this plan must not run against this object (None: fine)."""
        return None

    @classmethod
    def draw(cls, task, sim: SimConfig, rng: np.random.Generator) -> Perturbation:
        """One repetition's perturbation (always the same number of draws per seed)."""
        mu, mass = cls.nominal(task)
        return sim.randomization.sample(rng, mu, mass)
