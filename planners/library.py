"""Guesses from solved plans: the nearest plan of the same structure in parameter space.

A cold start from the interpolated guess costs a whole homotopy (hundreds of IPOPT iterations);
a solved plan of the same structure for a nearby block, target or weight is a far better start
— the contact-mode re-solve of planners.strategy takes it from there.  "Nearby" is measured on
the NLP's run-time parameters, each difference relative to the requested value's magnitude.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from planners.plan import Plan

#: differences of parameters near zero (ε_N, a target coordinate at 0) count relative to this
FLOOR = 0.05


def distance(stored: dict[str, float], values: dict[str, float]) -> float:
    """Relative parameter distance; infinite when the two NLPs do not share parameters."""
    if set(stored) != set(values):
        return np.inf
    return float(np.sqrt(sum(((stored[k] - v) / max(abs(v), FLOOR)) ** 2
                             for k, v in values.items())))


def nearest(plans: Iterable[Plan], values: dict[str, float], n_stages: int,
            joint_names: tuple[str, ...]) -> Plan | None:
    """The usable plan of this structure (stages, joints) closest to ``values``, if any."""
    best, best_d = None, np.inf
    for plan in plans:
        if not plan.usable or plan.N != n_stages or tuple(plan.joint_names) != tuple(joint_names):
            continue
        if plan.warm_start.get("lam_x") is None:
            continue
        d = distance(plan.task.get("parameters", {}), values)
        if d < best_d:
            best, best_d = plan, d
    return best
