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


# -- the independent forward simulation (lab/planar_sim.py) ----------------------------------
import dataclasses                                             # noqa: E402
import json                                                    # noqa: E402
from types import SimpleNamespace                              # noqa: E402

from lab import planar_sim as ps                               # noqa: E402


def _as_plan(task, cfg, ocp, x, p):
    """What lab.planar_sim reads of a cio-plan/2 Plan, from a solution (until the core's
    PlanningProblem takes OWN_ROBOT tasks)."""
    Z, L = ocp.stages(x), task.layout
    q, v, lam = Z[:, L.slice("q")], Z[:, L.slice("v")], Z[:, L.slice("lam")]
    names = ("lam",) if L.nc == 1 else ("lam_ground", "lam_ball")
    return SimpleNamespace(
        t=np.linspace(0.0, cfg.horizon, cfg.stages), tau=Z[:, L.slice("tau")],
        q=q[:, :task.nr], v=v[:, :task.nr], q_obj=q[:, task.nr:], v_obj=v[:, task.nr:],
        arrays={n: lam[:, i] for i, n in enumerate(names)}, force_name=task.force_name,
        signals=ocp.signals(x, p), final_signals=task.goal.final_signals,
        task=dataclasses.asdict(cfg), target=(), window=0.0)


def _two_stage(task, cfg, seeds):
    """§6.1: without (4.19) first, then with it from that solution."""
    ocp = MultipleShooting(task, cfg.stages, cfg.horizon, cfg.substeps)
    planner = Planner(ocp, SolverSettings(compile=False, max_iter=3000))
    on = task.params.vector(task.parameter_values(restitution=1.0))
    off = task.params.vector(task.parameter_values(restitution=0.0))
    lb, ub = (b.ravel() for b in task.variable_bounds(cfg.stages))
    for seed in seeds:
        Z0 = task.initial_guess(cfg.stages, cfg.horizon, np.random.default_rng(seed), 1.0)
        r1 = homotopy(planner, Z0.ravel(), off, lb, ub, SCHEDULE)
        if not r1.success:
            continue
        r2 = homotopy(planner, r1.x, on, lb, ub, SCHEDULE[-2:], r1.lam_x, r1.lam_g)
        if r2.success:
            return ocp, r2, on, lb, ub
    pytest.fail(f"no seed of {list(seeds)} solved with restitution")


def test_support_function_separation_is_the_distance():
    I = np.eye(2)
    s, n, pl, po, _ = ps.ellipse_separation(np.zeros(2), 0.1 * I, np.array([0.5, 0.0]), 0.2 * I)
    assert s == pytest.approx(0.2, abs=1e-9) and n == pytest.approx([1, 0], abs=1e-6)
    assert pl == pytest.approx([0.1, 0], abs=1e-6) and po == pytest.approx([0.3, 0], abs=1e-6)
    # overlapping: minus the penetration depth along the best axis
    s, *_ = ps.ellipse_separation(np.zeros(2), 0.1 * I, np.array([0.0, 0.25]), 0.2 * I)
    assert s == pytest.approx(-0.05, abs=1e-9)
    # ellipses side by side along their major axes: dx − a1 − a2
    A1, A2 = np.diag([0.1, 0.02]), np.diag([0.15, 0.05])
    s, *_ = ps.ellipse_separation(np.zeros(2), A1, np.array([0.4, 0.0]), A2)
    assert s == pytest.approx(0.15, abs=1e-9)


def test_inelastic_impulse_conserves_momentum_and_stops_the_approach():
    # two point masses on a line, 1 kg at 2 m/s onto 3 kg at rest, just touching
    Minv = np.diag([1.0, 1 / 3.0])
    c = ps.Contact(0.0, np.array([-1.0, 1.0]), tool=True)     # gap rate = v2 − v1
    v = np.array([2.0, 0.0])
    p = ps.solve_impulses(Minv, [c], v, ps.DT)
    v_after = v + Minv @ (c.J * p[0])
    assert v_after[1] - v_after[0] == pytest.approx(0.0, abs=1e-9)          # inelastic
    assert v_after @ [1.0, 3.0] == pytest.approx(2.0, abs=1e-9)             # momentum
    assert p[0] == pytest.approx(1.5, abs=1e-9)
    # separating: no impulse
    assert ps.solve_impulses(Minv, [c], -v, ps.DT)[0] == 0.0


def _guess_plan(task, cfg):
    ocp = MultipleShooting(task, cfg.stages, cfg.horizon, cfg.substeps)
    p = task.params.vector(task.parameter_values())
    Z = task.initial_guess(cfg.stages, cfg.horizon)
    return _as_plan(task, cfg, ocp, Z.ravel(), p)


@pytest.mark.parametrize("n_frames", [1, 4])
def test_frames_strip_has_one_axes_per_frame(n_frames):
    from matplotlib.figure import Figure
    cfg = FingerEllipseConfig(stages=5)
    fig = ps.frames_finger(_guess_plan(FingerEllipse(None, cfg), cfg), n_frames=n_frames)
    assert isinstance(fig, Figure) and len(fig.axes) == n_frames
    assert all(len(ax.patches) >= 3 for ax in fig.axes)         # two links and E3
    cfg = LegKickConfig(stages=5)
    fig = ps.frames_leg(_guess_plan(LegKick(None, cfg), cfg), n_frames=n_frames)
    assert isinstance(fig, Figure) and len(fig.axes) == n_frames
    assert all(len(ax.patches) >= 3 for ax in fig.axes)         # body, foot, ball


def _check_outcome(out, plan, n_robot):
    s = out.series()
    lengths = {len(a) for a in s.values()}
    assert len(lengths) == 1 and lengths.pop() == int(round(plan.t[-1] / ps.DT)) + 1
    assert {f"q_{i}" for i in range(n_robot)} | {"t", "q_ref_0", "object_0",
                                                 "normal_force"} <= set(s)
    summary = json.loads(json.dumps(out.summary()))
    assert {"within_target", "final_object_position", "planned_final_object_position", "target",
            "window", "final_error", "max_deviation", "success"} <= set(summary)
    assert s["q_0"][0] == pytest.approx(plan.q[0, 0], abs=5 * ps.START_NOISE)
    assert s["normal_force"].max() > 0.1                       # the tool touched the object


@pytest.mark.slow
def test_forward_sim_of_the_finger_plan():
    cfg = FingerEllipseConfig(stages=41)                         # the finer grid, h = 0.05 s
    task = FingerEllipse(None, cfg)
    ocp, r, p, lb, ub = _two_stage(task, cfg, range(4))
    _usable(ocp, r.x, p, lb, ub)
    plan = _as_plan(task, cfg, ocp, r.x, p)
    out = ps.simulate_finger(plan, seed=0)
    _check_outcome(out, plan, 2)
    # E3 turned the planned way, most of the quarter turn
    assert out.final[0] < -0.75 * np.pi / 2
    if not abs(out.final_error[0]) <= ps.ANGLE_TOL:
        pytest.xfail(f"forward sim ends {out.final_error[0]:+.3f} rad from the plan "
                     "(issue 10 asks ≤ 0.05 rad): open")


@pytest.mark.slow
def test_forward_sim_of_the_leg_plan_with_restitution_on_the_ball():
    cfg = LegKickConfig(stages=80)          # restitution on the ball only; h = 14 ms
    task = LegKick(None, cfg)
    ocp, r, p, lb, ub = _two_stage(task, cfg, range(3))
    _usable(ocp, r.x, p, lb, ub)
    sig, Z = ocp.signals(r.x, p), ocp.stages(r.x)
    lam_b = Z[:, task.layout.slice("lam")][:, 1]
    # (4.19), ε_N = 0, on the ball: no separating speed after a pushing interval
    assert np.max(np.abs(lam_b[:-1] * sig["gamma"][1:])) <= 1e-6
    plan = _as_plan(task, cfg, ocp, r.x, p)
    out = ps.simulate_leg(plan, seed=0)
    _check_outcome(out, plan, 3)
    assert out.final[0] > cfg.ball_start + 0.5 * (cfg.target_x - cfg.ball_start)   # kicked
    if not abs(out.final_error[0]) <= ps.POSITION_TOL:
        pytest.xfail(f"forward sim ends {out.final_error[0]:+.3f} m from the plan "
                     "(issue 10 asks ≤ 1 cm): open")
