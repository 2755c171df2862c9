"""push_ball (thesis §5.3.2): both tasks of the thesis plan, and the plans obey its physics.

Rolling without slip (5.34–5.35: the ball's acceleration is 5/(7m) times the push), one contact
point (5.36: λψ = 0 and the strike at z_E = R), the ball's centre at the target within the
window and a final speed ≤ 1 m/s.  Plans come from planners.problem.PlanningProblem, as `lab plan` makes them.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from planners.objects import ball as B

TOL = 1e-6


# ------------------------------------------------------------------------- the ball object
def test_rolling_factor_from_the_sphere_inertia():
    """(5.29) in (5.33): 1/(1 + I/(mR²)) = 5/7, and the kinetic energy of rolling is ½(7m/5)v²."""
    m, R = 0.43, 0.11
    assert B.inertia(m, R) == pytest.approx(0.4 * m * R ** 2)
    assert 1.0 / (1.0 + B.inertia(m, R) / (m * R ** 2)) == pytest.approx(B.ROLLING_FACTOR)
    assert B.effective_mass(m) == pytest.approx(7 * m / 5)
    assert B.rolling_energy(m, R, 0.5) == pytest.approx(0.5 * 7 * m / 5 * 0.25)
    # no slip (5.26): the contact point's velocity v_b + Ω × r_bp vanishes
    v = np.array([0.3, -0.2, 0.0])
    w = B.spin_rate(v[:2], R)
    np.testing.assert_allclose(v + np.cross(w, [0.0, 0.0, -R]), 0.0, atol=1e-15)


def test_plane_point_and_centre_are_inverse():
    theta, R = -math.pi / 6, 0.11
    c = np.array([0.1, -0.7])
    q_o = B.plane_point(c, theta, R)
    np.testing.assert_allclose(B.centre(q_o, theta, R), c)
    # the plane point lies behind the centre, against the travel direction (sin θ, −cos θ)
    np.testing.assert_allclose(c - q_o, R * np.array([-0.5, -math.sqrt(3) / 2]))


# ------------------------------------------------------------------------- the protocol
def _protocol_with(repo, **task_fields):
    from lab.protocol import protocol as P
    from planners.textfile import load_yaml
    data = load_yaml(repo / "protocols" / "ball.yaml", "protocol")
    data["task"].update(task_fields)
    return P.from_mapping(data, "ball.yaml")


def test_protocols_give_the_thesis_tasks(repo):
    from lab.protocol import protocol as P
    a, b = (P.load(repo / "protocols" / f"{n}.yaml").task for n in ("ball", "ball_30"))
    assert (a.ball.radius, a.ball.mass, a.horizon, a.max_final_speed) == (0.11, 0.43, 1.5, 1.0)
    np.testing.assert_allclose(a.target(), np.asarray(a.ball.start) + [0.0, -0.40])
    assert b.direction == pytest.approx(-math.pi / 6)
    np.testing.assert_allclose(b.target() - np.asarray(b.ball.start),
                               0.40 * np.array([-0.5, -math.sqrt(3) / 2]))


@pytest.mark.parametrize("fields, path", [
    ({"ball": {"radius": -0.1}}, "task.ball.radius"),
    ({"direction": 4.0}, "task.direction"),
    ({"min_tool_height": 0.2}, "task.min_tool_height"),     # above the strike height z_E = R
    ({"max_final_speed": "fast"}, "task.max_final_speed"),
    ({"roll": True}, "task.roll"),
    ({"ball": {"table_friction": 0.0}}, "task.ball.table_friction"),
])
def test_bad_task_fields_name_the_field(repo, fields, path):
    from planners.schema import ConfigError
    with pytest.raises(ConfigError) as exc:
        _protocol_with(repo, **fields)
    assert exc.value.field == path and exc.value.source == "ball.yaml"


# ------------------------------------------------------------------------- planning
class _Solved:
    """One protocol planned by planners.problem.PlanningProblem, with its stage arrays."""

    def __init__(self, proto, problem, plan):
        self.proto, self.problem, self.plan = proto, problem, plan
        self.task, self.ocp = problem.task, problem.ocp
        self.residuals, self.signals = plan.residuals, plan.signals
        self.Z = problem.stages_from_plan(plan)


@pytest.mark.parametrize("name", ("ball", "ball_30"))
def test_push_direction_aimed_from_a_measured_start(protocol_plans, name):
    """push_ball.aim_from_start (the NMPC's start measurement, planners.mpc): from the planned
    start the planned θ; from a start moved across the push, the θ that points from it at the
    target (the model pushes along n(θ) only); the stages' plane points re-expressed for it
    describe the same ball centres, the arm untouched."""
    _, problem = protocol_plans.problem(name)
    task, L, nr = problem.task, problem.task.layout, problem.task.nr
    values = task.parameter_values()
    th, R = values["direction"], values["radius"]
    target = np.array([values["target_x"], values["target_y"]])
    start = np.asarray(task.config.ball.start, float)
    assert task.aim_from_start(values, start, [])["direction"] == pytest.approx(th, abs=1e-12)
    moved = start + 0.02 * B.travel_tangent(th)                 # 2 cm across the push
    Z = np.random.default_rng(0).normal(size=(6, L.nz))
    Z0 = Z.copy()
    th1 = task.aim_from_start(values, moved, [Z])["direction"]
    np.testing.assert_allclose(B.travel_normal(th1), (target - moved) / np.linalg.norm(
        target - moved), atol=1e-12)
    assert abs(th1 - th) == pytest.approx(math.atan2(0.02, 0.40), rel=1e-9)
    o = slice(L.slice("q").start + nr, L.slice("q").start + nr + 2)
    for z, z0 in zip(Z, Z0):
        np.testing.assert_allclose(B.centre(z[o], th1, R), B.centre(z0[o], th, R), atol=1e-15)
    keep = np.ones(L.nz, bool)
    keep[o] = False
    np.testing.assert_array_equal(Z[:, keep], Z0[:, keep])


@pytest.fixture(scope="module")
def planned(protocol_plans):
    """Both protocols of §5.3.2 planned (one compiled structure: θ is a run-time parameter)."""
    return {name: _Solved(*protocol_plans.plan(name)) for name in ("ball", "ball_30")}


NAMES = ("ball", "ball_30")


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_plan_is_solved_with_small_residuals(planned, name):
    s = planned[name]
    assert s.plan.status == "solved", s.plan.solver["attempts"]
    for group in ("dynamics", "complementarity", "restitution", "single_contact", "other",
                  "bounds"):
        assert s.residuals[group] <= TOL, (group, s.residuals)
    assert s.residuals["min_gap"] >= -TOL
    assert s.task.links_too_close(s.Z) == {}


def _arrays(s):
    L, nr = s.task.layout, s.task.nr
    q, v = s.Z[:, L.slice("q")], s.Z[:, L.slice("v")]
    return q[:, nr:], v[:, nr:], s.Z[:, L.slice("lam")][:, 0]


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_ball_rolls_with_five_sevenths_of_the_push(planned, name):
    """(5.34)–(5.35) from the plan's arrays: Δq̇_o / h = 5/(7m) λ n at every stage, and the
    ball moves only along θ_desired."""
    s = planned[name]
    c = s.proto.task
    q_o, v_o, lam = _arrays(s)
    h = c.horizon / (c.stages - 1)
    n = np.array([math.sin(c.direction), -math.cos(c.direction)])
    accel = np.diff(v_o, axis=0) / h                               # (N−1, 2)
    assert lam.max() > 0.5                                         # it is struck
    np.testing.assert_allclose(accel, (5 / (7 * c.ball.mass)) * np.outer(lam[:-1], n), atol=1e-6)
    # the same law read as a scalar: the push along n over the acceleration along n
    k = int(np.argmax(lam))
    assert (accel[k] @ n) * c.ball.mass / lam[k] == pytest.approx(5 / 7, rel=1e-6)
    # the plane point's path stays on the line through its start along n
    d = q_o - q_o[0]
    np.testing.assert_allclose(d[:, 0] * n[1] - d[:, 1] * n[0], 0.0, atol=1e-9)
    # the positions of S semi-implicit Euler sub-steps (5.16) under a constant acceleration:
    # q_{k+1} = q_k + h q̇_k + (S + 1)/(2S) h (q̇_{k+1} − q̇_k)
    S = c.substeps
    np.testing.assert_allclose(np.diff(q_o, axis=0),
                               h * v_o[:-1] + (S + 1) / (2 * S) * h * np.diff(v_o, axis=0),
                               atol=1e-9)


@pytest.mark.slow
def test_table_friction_bounds_the_push_by_rolling_without_slip(planned):
    """ball.table_friction μ: the push takes the table's 2λ/7 ≤ μ m g (planners.objects.ball.
    no_slip_force, (5.26)), so no planned λ exceeds 7/2 μ m g — a bound, not a new structure:
    the same compiled library plans the protocol without it, and that plan (seed 0, the
    thesis's one strike) needs more.  solver.seed_offset s plans seed 0 from guess s."""
    import dataclasses
    from planners.planning import PlanningProblem
    s = planned["ball"]
    mu, m = s.proto.task.ball.table_friction, s.proto.task.ball.mass
    assert mu == 0.48                                  # μ_s −20 % of the sim's 0.6
    bound = 3.5 * mu * m * 9.81
    lam = s.plan.arrays[s.plan.force_name]
    assert 6.0 < lam.max() <= bound + 1e-6
    assert np.flatnonzero(lam > 1e-3).tolist() == [12]   # the protocol's chosen guess
    task = dataclasses.replace(s.proto.task, ball=dataclasses.replace(s.proto.task.ball,
                                                                      table_friction=None))
    solver = dataclasses.replace(s.proto.solver, seed_offset=0)
    problem = PlanningProblem(s.proto.robot, task, solver)
    assert problem.planner.library == s.problem.planner.library
    unbounded = problem.plan(seed=0)
    assert unbounded.status == "solved"
    assert unbounded.arrays[unbounded.force_name].max() > 1.1 * bound
    # the offset only moves the guess: seed 11 without it is the protocol's seed-0 plan
    bounded = PlanningProblem(s.proto.robot, s.proto.task, solver).plan(
        seed=s.proto.solver.seed_offset)
    np.testing.assert_array_equal(bounded.arrays[bounded.force_name], lam)
    assert bounded.solver["seed_offset"] == 0 and s.plan.solver["seed_offset"] == 11


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_single_contact_point(planned, name):
    """(5.36): while λ > 0 the tool is straight behind the ball (ψ = 0) at its centre height
    (z_E = R), touching the plane (φ = 0); away from contact λψ and λ(z_E − R) vanish too."""
    s = planned[name]
    c, sig = s.proto.task, s.signals
    _, _, lam = _arrays(s)
    contact = np.flatnonzero(lam > 1e-3)
    assert contact.size >= 1
    assert np.all(np.abs(lam * sig["psi"]) <= TOL)
    assert np.all(np.abs(lam * (sig["tool_z"] - c.ball.radius)) <= TOL)
    assert np.all(np.abs(lam * sig["phi"]) <= TOL)
    for k in contact:
        assert abs(sig["psi"][k]) <= 1e-5
        assert abs(sig["tool_z"][k] - c.ball.radius) <= 1e-5
        assert abs(sig["phi"][k]) <= 1e-5
        # the force acts over the interval (ZOH) and (4.19) keeps the tool on the ball to its
        # end: the one contact point is still behind the centre, at its height, at t_k+1
        assert abs(sig["psi"][k + 1]) <= 1e-5
        assert abs(sig["tool_z"][k + 1] - c.ball.radius) <= 1e-5
    # the tool's centre is then R + r_tool from the ball's centre: sphere on sphere, one point
    tool = np.c_[sig["tool_x"], sig["tool_y"], sig["tool_z"]]
    centre = np.c_[sig["ball_x"], sig["ball_y"], np.full(len(lam), c.ball.radius)]
    dist = np.linalg.norm(tool - centre, axis=1)
    np.testing.assert_allclose(dist[contact], c.ball.radius + s.proto.robot.tool_radius, atol=1e-5)
    assert np.all(dist >= c.ball.radius + s.proto.robot.tool_radius - 1e-6)   # never inside
    assert np.all(sig["tool_z"] >= c.min_tool_height - 1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_ball_ends_at_target_rolling_slowly_arm_at_rest(planned, name):
    s = planned[name]
    c, sig = s.proto.task, s.signals
    L, nr = s.task.layout, s.task.nr
    final = np.array([sig["ball_x"][-1], sig["ball_y"][-1]])
    assert np.all(np.abs(final - c.target()) <= c.window + 1e-9)
    travelled = np.linalg.norm(final - np.asarray(c.ball.start))
    assert abs(travelled - c.displacement) <= c.window
    _, v_o, lam = _arrays(s)
    assert 0.0 < np.linalg.norm(v_o[-1]) <= c.max_final_speed + 1e-9      # still rolling, ≤ 1 m/s
    np.testing.assert_allclose(s.Z[-1, L.slice("v")][:nr], 0.0, atol=1e-12)
    robot = s.task.robot
    np.testing.assert_allclose(s.Z[-1, L.slice("tau")],
                               robot.gravity(s.Z[-1, L.slice("q")][:nr]), atol=1e-6)
    # Newton's restitution law with ε_N = 0 (4.19): the gap stops closing after the strike
    k = int(np.argmax(lam))
    assert abs(sig["gamma"][k + 1]) <= 1e-5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ball", "ball_30"])
def test_warm_resolve_for_a_target_two_cm_further(planned, name):
    """A new target is a parameter: PlanningProblem's warm path from the solved plan (with its
    multipliers) lands on it, solved, in fewer iterations than the cold plan — no rebuild."""
    s = planned[name]
    c = s.proto.task
    n = np.array([math.sin(c.direction), -math.cos(c.direction)])
    target = c.target() + 0.02 * n
    plan = s.problem.plan(warm=s.plan, target=tuple(target))
    assert plan.status == "solved", plan.solver["attempts"]
    assert plan.solver["attempts"][0]["strategy"] == "warm"
    assert np.linalg.norm(plan.final_object_position - target) <= 1e-3
    assert plan.solver["iterations"] < s.plan.solver["iterations"], plan.solver["attempts"]
