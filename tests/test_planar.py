"""The thesis's planar examples (§4.2 finger rolls ellipse, §4.4 leg kicks ball): plans solved
through planners.problem.PlanningProblem with the protocols' settings (seed 0), physics asserted
on the solved plan; the independent forward simulation (lab/sim/planar_sim.py, its contact solver
lab/sim/planar_contact.py) of the protocols' own plans against them."""
import dataclasses
import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from lab.protocol.protocol import load
from lab.sim import planar_contact as pc
from lab.sim import planar_sim as ps
from planners.planning import PlanningProblem
from planners.tasks.finger_ellipse import FingerEllipse, FingerEllipseConfig, finger_chain
from planners.tasks.leg_kick import LegKick, LegKickConfig

PROTOCOLS = Path(__file__).resolve().parent.parent / "protocols"


def _plan(name, check=True, **task_changes):
    """(plan, task config) of protocols/<name>.yaml, planned as `lab plan` does (seed 0, with
    the forward-simulation check inside planning unless ``check`` is False)."""
    from lab.planning import plan_check
    proto = load(PROTOCOLS / f"{name}.yaml")
    task_cfg = dataclasses.replace(proto.task, **task_changes)
    problem = PlanningProblem(None, task_cfg, proto.solver, source=str(proto.path))
    plan = plan_check.plan(problem, proto, seed=0, task_cfg=task_cfg, check=check)
    return plan, task_cfg


def _usable(plan, restitution=True):
    """Solved, every residual ≤ 1e-6 (the restitution group only where (4.19) is on)."""
    assert plan.status == "solved", (plan.status, plan.residuals)
    worst = {k: v for k, v in plan.residuals.items()
             if k != "min_gap" and (restitution or k != "restitution")}
    assert max(worst.values()) <= 1e-6, plan.residuals
    assert plan.residuals["min_gap"] >= -1e-6


@pytest.fixture(scope="module")
def finger_thesis_plan():
    """§4.2's grid: N = 11, h = 0.2 s, one step per interval, the original CIO (4.5).  Its one
    Euler step per 0.2 s is no model of the finger's physics (protocols/finger_ellipse.yaml):
    planned without the forward-simulation check, for the NLP's own physics."""
    return _plan("finger_ellipse", check=False, stages=11, substeps=1, restitution=False)


@pytest.fixture(scope="module")
def finger_plan(protocol_plans):
    """The protocol's plan as `lab plan` makes it (shared with tests/test_plan_check.py)."""
    proto, _, plan = protocol_plans.plan("finger_ellipse")
    return plan, proto.task


@pytest.fixture(scope="module")
def leg_plan(protocol_plans):
    proto, _, plan = protocol_plans.plan("leg_kick")
    return plan, proto.task


def test_finger_rolls_ellipse_thesis_grid(finger_thesis_plan):
    plan, cfg = finger_thesis_plan
    _usable(plan, restitution=False)
    sig, lam = plan.signals, plan.lam
    # (4.2) and (4.11): no penetration, opposing unit normals, no force at a distance
    assert sig["phi"].min() >= -1e-6
    assert sig["normals_sum"].max() <= 1e-9
    assert np.max(np.abs(lam * sig["phi"])) <= 1e-6
    assert lam.max() > 1e-2                          # the ellipse was pushed
    # the task: from 0 to −π/2, at rest at T
    assert sig["theta"][0] == 0.0
    assert abs(sig["theta"][-1] - cfg.target_angle) <= 1e-9
    assert abs(plan.v_obj[-1, 0]) <= 1e-9


def test_planner_gap_is_the_simulators_separation(finger_thesis_plan):
    """At every stage of a solved plan, the planner's inner-distance gap φ (4.8)–(4.11) and its
    gradient ∂φ/∂q (CasADi) equal the forward simulation's own support-function separation and
    its contact Jacobian nᵀ ∂(p_o − p_l)/∂q, and the contact points and normals coincide."""
    plan, cfg = finger_thesis_plan
    task = FingerEllipse(None, cfg)
    q, e, P = ca.SX.sym("q", 3), ca.SX.sym("e", 1), task.params.symbols()
    g = task.contact_geometry(q, e, P)
    phi = task._gap(g)
    f = ca.Function("f", [q, e, P], [phi, ca.jacobian(phi, q), g["n2"], g["P3"], g["P2"]])
    pv = task.params.vector(plan.task["parameters"])
    chain = pc.Chain(finger_chain(cfg))
    for k in range(len(plan.t)):
        qk = np.r_[plan.q[k], plan.q_obj[k]]
        ph, dph, n2, P3, P2 = (np.asarray(x, float).ravel()
                               for x in f(qk, plan.arrays["varphi2"][k], pv))
        fr = chain.frames(qk[:2])
        bodies = ps._finger_bodies(cfg, fr, qk[2])
        s, n, p_l, p_o, _ = pc.ellipse_separation(*bodies[1], *bodies[2])
        J = np.zeros(3)
        J[:2] = -n @ chain.point_jacobian(qk[:2], fr, 1, p_l)[:, :2]
        J[2] = n @ np.array([-(p_o - bodies[2][0])[1], (p_o - bodies[2][0])[0]])
        assert ph[0] == pytest.approx(s, abs=1e-6)
        assert dph == pytest.approx(J, abs=1e-6)
        assert n2 == pytest.approx(n, abs=1e-6)
        assert P3 == pytest.approx(p_o, abs=1e-6) and P2 == pytest.approx(p_l, abs=1e-6)


@pytest.mark.slow
def test_leg_kicks_ball(leg_plan):
    plan, cfg = leg_plan
    _usable(plan)
    sig = plan.signals
    lam_g, lam_b = plan.arrays["lam_ground"], plan.arrays["lam_ball"]
    assert min(sig["phi"].min(), sig["phi_ground"].min()) >= -1e-6
    # foot no-slip on the frictionless ground (§4.4): no tangential foot speed in contact
    on_ground = lam_g > 1e-3
    assert on_ground.any()
    assert np.max(np.abs(sig["foot_vx"][on_ground])) <= 1e-5
    # (4.19), ε_N = 0, on the ball: no separating speed after a pushing interval
    assert np.max(np.abs(lam_b[:-1] * sig["gamma"][1:])) <= 1e-6
    # kicked: a ball contact, and the ball rolls to its target
    assert lam_b.max() > 1e-2
    assert abs(sig["ball_x"][-1] - cfg.target_x) <= cfg.window + 1e-9


# -- the independent forward simulation (lab/sim/planar_sim.py, lab/sim/planar_contact.py) ---


def test_support_function_separation_is_the_distance():
    I = np.eye(2)
    s, n, pl, po, _ = pc.ellipse_separation(np.zeros(2), 0.1 * I, np.array([0.5, 0.0]), 0.2 * I)
    assert s == pytest.approx(0.2, abs=1e-9) and n == pytest.approx([1, 0], abs=1e-6)
    assert pl == pytest.approx([0.1, 0], abs=1e-6) and po == pytest.approx([0.3, 0], abs=1e-6)
    # overlapping: minus the penetration depth along the best axis
    s, *_ = pc.ellipse_separation(np.zeros(2), 0.1 * I, np.array([0.0, 0.25]), 0.2 * I)
    assert s == pytest.approx(-0.05, abs=1e-9)
    # ellipses side by side along their major axes: dx − a1 − a2
    A1, A2 = np.diag([0.1, 0.02]), np.diag([0.15, 0.05])
    s, *_ = pc.ellipse_separation(np.zeros(2), A1, np.array([0.4, 0.0]), A2)
    assert s == pytest.approx(0.15, abs=1e-9)


def test_inelastic_impulse_conserves_momentum_and_stops_the_approach():
    # two point masses on a line, 1 kg at 2 m/s onto 3 kg at rest, just touching
    Minv = np.diag([1.0, 1 / 3.0])
    c = pc.Contact(0.0, np.array([-1.0, 1.0]), tool=True)     # gap rate = v2 − v1
    v = np.array([2.0, 0.0])
    p, pt = pc.solve_impulses(Minv, [c], v, pc.DT)
    v_after = v + Minv @ (c.J * p[0])
    assert v_after[1] - v_after[0] == pytest.approx(0.0, abs=1e-9)          # inelastic
    assert v_after @ [1.0, 3.0] == pytest.approx(2.0, abs=1e-9)             # momentum
    assert p[0] == pytest.approx(1.5, abs=1e-9) and pt[0] == 0.0            # frictionless
    # separating: no impulse
    assert pc.solve_impulses(Minv, [c], -v, pc.DT)[0][0] == 0.0


@pytest.mark.parametrize("vx, mu, slides", [(0.05, 1.0, False), (1.0, 1.0, True),
                                             (1.0, 0.5, True)])
def test_coulomb_friction_sticks_inside_the_cone_and_slides_on_its_edge(vx, mu, slides):
    """A 2 kg point landing at 0.1 m/s on the ground, moving along it at vx: the inelastic
    normal impulse is m·0.1; the friction impulse stops the slip if that needs at most μ times
    it (stick), else it is exactly −μ p_n and the point keeps sliding (max. dissipation)."""
    m = 2.0
    Minv = np.eye(2) / m
    c = pc.Contact(0.0, np.array([0.0, 1.0]), tool=False, Jt=np.array([1.0, 0.0]), mu=mu)
    v = np.array([vx, -0.1])
    p, pt = pc.solve_impulses(Minv, [c], v, pc.DT)
    v_after = v + Minv @ (p[0] * c.J + pt[0] * c.Jt)
    assert p[0] == pytest.approx(m * 0.1, abs=1e-9) and v_after[1] == pytest.approx(0.0, abs=1e-9)
    assert abs(pt[0]) <= mu * p[0] + 1e-12
    if slides:
        assert pt[0] == pytest.approx(-mu * p[0], abs=1e-9)
        assert v_after[0] == pytest.approx(vx - mu * 0.1, abs=1e-9)
    else:
        assert v_after[0] == pytest.approx(0.0, abs=1e-9) and pt[0] == pytest.approx(-m * vx)


def _guess_plan(task, cfg):
    """What lab.sim.planar_sim reads of a plan, from the task's initial guess (no solve)."""
    from types import SimpleNamespace
    from planners.ocp import MultipleShooting
    ocp = MultipleShooting(task, cfg.stages, cfg.horizon, cfg.substeps)
    p = task.params.vector(task.parameter_values())
    Z, L = task.initial_guess(cfg.stages, cfg.horizon), task.layout
    q, v, lam = Z[:, L.slice("q")], Z[:, L.slice("v")], Z[:, L.slice("lam")]
    return SimpleNamespace(
        t=np.linspace(0.0, cfg.horizon, cfg.stages), tau=Z[:, L.slice("tau")],
        q=q[:, :task.nr], v=v[:, :task.nr], q_obj=q[:, task.nr:], v_obj=v[:, task.nr:],
        arrays={n: lam[:, i] for i, n in enumerate(L.force_names)}, force_name=task.force_name,
        signals=ocp.signals(Z.ravel(), p), final_signals=task.goal.final_signals,
        task=dataclasses.asdict(cfg), target=(), window=0.0)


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
    assert len(lengths) == 1 and lengths.pop() == int(round(plan.t[-1] / pc.DT)) + 1
    assert {f"q_{i}" for i in range(n_robot)} | {"t", "q_ref_0", "object_0",
                                                 "normal_force"} <= set(s)
    summary = json.loads(json.dumps(out.summary()))
    assert {"within_target", "final_object_position", "planned_final_object_position", "target",
            "window", "final_error", "max_deviation", "success"} <= set(summary)
    assert s["q_0"][0] == pytest.approx(plan.q[0, 0], abs=5 * ps.START_NOISE)
    assert s["normal_force"].max() > 0.1                       # the tool touched the object


@pytest.mark.slow
def test_forward_sim_of_the_finger_plan(finger_plan):
    """The protocol's plan (N = 41, 4 sub-steps, (4.19)), whichever start of the planner it
    came from: its check passed inside planning, and the simulated E3 ends within 0.05 rad of
    the plan and stays within it all the way."""
    plan, cfg = finger_plan
    _usable(plan)
    assert plan.check["passed"] is True and plan.check["kind"] == "forward_sim"
    out = ps.simulate_finger(plan, cfg, seed=0)
    _check_outcome(out, plan, 2)
    assert abs(out.final_error[0]) <= ps.ANGLE_TOL
    assert out.max_deviation[0] <= ps.ANGLE_TOL
    assert out.ok


@pytest.mark.slow
def test_forward_sim_of_the_leg_plan(leg_plan):
    """The protocol's plan (the guess of solver.seed_offset): the simulated ball follows the
    planned roll within 1 cm all the way and ends inside the target window (issue 10), from
    three draws of the sim's start noise (the check inside planning drew the first)."""
    plan, cfg = leg_plan
    assert plan.check["passed"] is True
    for seed in range(3):
        out = ps.simulate_leg(plan, cfg, seed=seed)
        _check_outcome(out, plan, 3)
        assert out.final[0] > cfg.ball_start + 0.5 * (cfg.target_x - cfg.ball_start)  # kicked
        assert abs(out.final_error[0]) <= ps.POSITION_TOL, (seed, out.final_error)
        assert out.max_deviation[0] <= ps.POSITION_TOL, (seed, out.max_deviation)
        assert out.ok
