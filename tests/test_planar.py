"""The thesis's planar examples (§4.2 finger rolls ellipse, §4.4 leg kicks ball): plans solved
with MultipleShooting/Planner/homotopy directly (until the generic PlanningProblem takes
OWN_ROBOT tasks), physics asserted on the solved plan."""
import numpy as np
import pytest

from planners.ocp import MultipleShooting
from planners.solve import Planner, SolverSettings, homotopy
from planners.tasks.finger_ellipse import FingerEllipse, FingerEllipseConfig
from planners.tasks.leg_kick import LegKick, LegKickConfig

SCHEDULE = (1e-3, 1e-5, 1e-7)


def _solve(task, cfg, seeds, overrides=None):
    ocp = MultipleShooting(task, cfg.stages, cfg.horizon, cfg.substeps)
    planner = Planner(ocp, SolverSettings(compile=False, max_iter=3000))
    p = task.params.vector(task.parameter_values(**(overrides or {})))
    lb, ub = task.variable_bounds(cfg.stages)
    for seed in seeds:
        Z0 = task.initial_guess(cfg.stages, cfg.horizon, np.random.default_rng(seed), 1.0)
        r = homotopy(planner, Z0.ravel(), p, lb.ravel(), ub.ravel(), SCHEDULE)
        if r.success:
            return ocp, r, p, lb.ravel(), ub.ravel()
    pytest.fail(f"no seed of {list(seeds)} solved")


def _usable(ocp, x, p, lb, ub):
    worst = ocp.evaluate(x, p)
    assert max(worst.values()) <= 1e-6, worst
    assert np.max(np.maximum(0, np.maximum(lb - x, x - ub))) <= 1e-6


def test_finger_rolls_ellipse_thesis_grid():
    cfg = FingerEllipseConfig()                      # N = 11, h = 0.2 s (§4.2)
    task = FingerEllipse(None, cfg)
    ocp, r, p, lb, ub = _solve(task, cfg, range(8))
    _usable(ocp, r.x, p, lb, ub)
    sig, Z = ocp.signals(r.x, p), ocp.stages(r.x)
    lam = Z[:, task.layout.slice("lam")].ravel()
    # (4.2) and (4.11): no penetration, opposing unit normals, no force at a distance
    assert sig["phi"].min() >= -1e-6
    assert sig["normals_sum"].max() <= 1e-9
    assert np.max(np.abs(lam * sig["phi"])) <= 1e-6
    assert lam.max() > 1e-2                          # the ellipse was pushed
    # the task: from 0 to −π/2, at rest at T
    assert sig["theta"][0] == 0.0
    assert abs(sig["theta"][-1] - cfg.target_angle) <= 1e-9
    assert abs(Z[-1, task.layout.slice("v")][2]) <= 1e-9


def test_leg_kicks_ball_without_restitution():
    cfg = LegKickConfig()
    task = LegKick(None, cfg)
    ocp, r, p, lb, ub = _solve(task, cfg, range(4), {"restitution": 0.0})
    _usable(ocp, r.x, p, lb, ub)
    sig, Z = ocp.signals(r.x, p), ocp.stages(r.x)
    lam_g, lam_b = Z[:, task.layout.slice("lam")].T
    assert min(sig["phi"].min(), sig["phi_ground"].min()) >= -1e-6
    # foot no-slip on the frictionless ground (§4.4): no tangential foot speed in contact
    on_ground = lam_g > 1e-3
    assert on_ground.any()
    assert np.max(np.abs(sig["foot_vx"][on_ground])) <= 1e-5
    # kicked: a ball contact, and the ball rolls to its target
    assert lam_b.max() > 1e-2
    assert abs(sig["ball_x"][-1] - cfg.target_x) <= cfg.window + 1e-9
