"""Issue 25 item 3: the block slides at μ_k after breaking away at μ_s, the arm's drives have
a torque scale and joint friction — run-time parameters from the calibration, whose defaults
give today's parameter vector prefix and constraint values."""
import dataclasses as D
import json
import warnings

import numpy as np
import pytest
import yaml

from calibration import friction as F
from planners.constants import GRAVITY
from planners.schema import ConfigError

#: exp2's parameter layout before μ_k and the drive model (a plan file of that code:
#: tests/data/exp2_v1.plan.json)
LEGACY_NAMES = (("mu_s", "mass", "eps_n", "restitution", "target_x", "target_y", "window",
                 "terminal_weight", "h", "length", "width", "height", "tool_radius",
                 "min_tool_height") + tuple(f"torque_cost_{i}" for i in range(5))
                + tuple(f"velocity_cost_{i}" for i in range(5)))


@pytest.fixture(scope="module")
def exp2(repo):
    """(protocol, Problem) of exp2: robot, task, transcription, no solver (no compile)."""
    from lab.protocol import protocol as P
    from planners.problem import Problem
    proto = P.load(repo / "protocols" / "exp2.yaml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # the URDF's links without collision shapes
        return proto, Problem(proto.robot, proto.task, proto.solver)


def problem_of(proto, task):
    from planners.problem import Problem
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Problem(proto.robot, task, proto.solver)


def with_mu_k(task, mu_k):
    return D.replace(task, block=D.replace(task.block, mu_k=mu_k))


# ------------------------------------------------------------------ defaults: today's problem
def test_default_parameter_vector_extends_todays_layout(repo, exp2):
    """The new parameters come after today's: a v1 plan's vector is the prefix, and the
    defaults are μ_k = μ_s and the ideal drive."""
    _, problem = exp2
    names = problem.task.params.names
    assert names[:len(LEGACY_NAMES)] == LEGACY_NAMES
    values, p = problem.parameters()
    v1 = json.loads((repo / "tests" / "data" / "exp2_v1.plan.json").read_text())
    np.testing.assert_array_equal(p[:len(LEGACY_NAMES)],
                                  [v1["task"]["parameters"][n] for n in LEGACY_NAMES])
    assert values["mu_k"] == values["mu_s"] == 0.13
    for i in range(5):
        assert (values[f"drive_scale_{i}"], values[f"drive_coulomb_{i}"],
                values[f"drive_viscous_{i}"]) == (1.0, 0.0, 0.0)


def test_a_plan_of_the_old_code_has_the_same_residuals_bit_for_bit(repo, exp2):
    """exp2_v1.plan.json (solved before μ_k and the drive model) verifies against today's
    problem with its stored residuals reproduced exactly: with defaults every constraint value
    at that z is the old code's (a max over all rows would show any difference)."""
    from planners import plan as plan_file
    from planners.verify import verify
    _, problem = exp2
    plan = plan_file.load(repo / "tests" / "data" / "exp2_v1.plan.json")
    assert "mu_k" not in plan.task["parameters"]
    res = verify(problem, plan, "v1")
    assert res == plan.residuals


def test_ideal_drive_and_one_coefficient_are_exact(exp2):
    """s·τ − 0·tanh(q̇/v_ε) − 0·q̇ is τ and μ_s − 0·tanh(v/v_ε) is μ_s, bit for bit."""
    import casadi as ca
    from planners.objects.block import Block
    from planners.tasks import drive
    _, problem = exp2
    task, rng = problem.task, np.random.default_rng(3)
    values, p = problem.parameters()
    tau, v = ca.SX.sym("tau", 5), ca.SX.sym("v", 5)
    pp = ca.SX.sym("p", p.size)
    f = ca.Function("f", [tau, v, pp], [drive.applied_torque(task.params, 5, tau, v, pp)])
    for _ in range(20):
        t, w = rng.normal(0, 10, 5), rng.normal(0, 5, 5)
        np.testing.assert_array_equal(np.asarray(f(t, w, p)).ravel(), t)
    speeds = np.r_[0.0, 1e-9, rng.uniform(0, 2, 20)]
    mu = [float(Block.friction_coefficient(0.13, 0.13, s)) for s in speeds]
    assert mu == [0.13] * len(speeds)


# ------------------------------------------------------------------ the slide at μ_k
def slide(problem, impulse: float, stop_after: int = 40):
    """A forward roll-out of the transcription (its own transition function): the tool gives
    the resting block ``impulse`` [N·s] in the first interval, then none; each interval's
    F_f is the time-stepping law the rows encode — μ m g (μ of the interval's start speed)
    if the block ends it moving, else what stops it.  Returns (v_dir per stage, stages Z,
    parameter vector)."""
    task, ocp = problem.task, problem.ocp
    L, nr = task.layout, task.nr
    _, p = problem.parameters()
    h, mass = ocp.h, p[task.params.index("mass")]
    z = np.zeros(L.nz)
    z[L.slice("q")] = task.initial_state()[:L.nq]
    z[L.slice("tau")] = task.robot.gravity(task.q_start)
    n = np.array([np.sin(z[L.slice("q")][nr + 2]), -np.cos(z[L.slice("q")][nr + 2])])
    q0 = L.slice("q").start
    Z, speeds = [], []
    for k in range(stop_after):
        z[L.slice("lam")] = impulse / h if k == 0 else 0.0

        def after(f_f):
            z[L.slice("extra")] = f_f
            nxt = np.asarray(ocp.next_fn(z, p)).ravel()
            return nxt, float(n @ nxt[L.nq + nr:L.nq + nr + 2])
        v_now = float(n @ z[L.slice("v")][nr:nr + 2])
        mu = float(task.block.friction_coefficient(p[task.params.index("mu_s")],
                                                   p[task.params.index("mu_k")], v_now))
        f_full = mu * mass * GRAVITY
        nxt, v_next = after(f_full)
        if v_next < 0:           # stops within the interval: F_f = what stops it (linear in F_f)
            _, v_free = after(0.0)
            f_stop = f_full * v_free / (v_free - v_next)
            nxt, v_next = after(f_stop)
        Z.append(z.copy())
        speeds.append(v_now)
        z[L.slice("q").start:L.slice("v").stop] = nxt
        z[L.slice("q")][:nr] = Z[0][q0:q0 + nr]         # the arm out of the way, as it was
        z[L.slice("v")][:nr] = 0.0
    return np.array(speeds), np.array(Z), p


def friction_rows(problem, Z, p):
    """The breakaway (≥ 0) and friction (product ≤ 0 unrelaxed) row values per interval."""
    ocp = problem.ocp
    names = list(ocp.stage_rows.names)
    rows = np.array([np.asarray(ocp.stage_fn(Z[k], Z[k + 1], p)[0]).ravel()
                     for k in range(len(Z) - 1)])
    return rows[:, names.index("breakaway")], rows[:, names.index("friction")]


def test_after_breakaway_the_block_decelerates_at_mu_k_g_and_slides_further(exp2):
    proto, default = exp2
    kinetic = problem_of(proto, with_mu_k(proto.task, 0.8 * 0.13))
    h = default.ocp.h
    v_s, Z_s, p_s = slide(default, impulse=1.4)
    v_k, Z_k, p_k = slide(kinetic, impulse=1.4)
    for problem, Z, p in ((default, Z_s, p_s), (kinetic, Z_k, p_k)):
        breakaway, product = friction_rows(problem, Z, p)
        assert breakaway.min() >= -1e-12                   # F_f ≤ μ m g
        assert np.abs(product).max() <= 1e-12              # sliding ⇒ F_f = μ m g
    # the first interval breaks away at μ_s: the same start in both
    assert v_k[1] == pytest.approx(v_s[1], rel=1e-12)
    for v, mu in ((v_s, 0.13), (v_k, 0.8 * 0.13)):
        # sliding at both ends of k → k+1, fast enough that μ(v) is μ_k to 1e-17
        moving = np.array([k for k in range(1, len(v) - 1) if v[k] > 0.2 and v[k + 1] > 0.2])
        assert len(moving) >= 3
        np.testing.assert_allclose((v[moving] - v[moving + 1]) / h, mu * GRAVITY, rtol=1e-9)
    xy = slice(default.task.layout.slice("q").start + 5, default.task.layout.slice("q").start + 7)
    travel = [float(np.linalg.norm(Z[-1][xy] - Z[0][xy])) for Z in (Z_s, Z_k)]
    assert v_s[-1] == 0.0 and v_k[-1] == 0.0                # both come to rest
    assert travel[1] > 1.15 * travel[0]                     # ≈ 1/0.8 of the sliding part


def test_sliding_at_mu_s_violates_the_kinetic_rows(exp2):
    """With μ_k < μ_s a sliding block may not keep F_f = μ_s m g: the breakaway row bounds it
    by μ_k m g once moving (the rows do not let the plan choose the larger friction)."""
    proto, _ = exp2
    kinetic = problem_of(proto, with_mu_k(proto.task, 0.8 * 0.13))
    _, Z, p = slide(kinetic, impulse=1.4)
    k = 3                                               # sliding
    Z[k, kinetic.task.layout.slice("extra")] = 0.13 * 1.4 * GRAVITY
    breakaway, _ = friction_rows(kinetic, Z, p)
    assert breakaway[k] == pytest.approx(-0.2 * 0.13 * 1.4 * GRAVITY, rel=1e-6)


# ------------------------------------------------------------------ drives
def test_drive_model_enters_the_arm_dynamics(exp2):
    """τ_applied = s τ − τ_c tanh(q̇/v_ε) − b q̇: the transition with (s, τ_c, b) equals the
    ideal drive's with that torque commanded."""
    from planners.tasks import drive
    proto, default = exp2
    s, tc, b = (0.9, 0.8, 1.1, 1.0, 0.95), (0.5, 0.4, 0.3, 0.2, 0.1), (0.05,) * 5
    task = D.replace(proto.task, drive=D.replace(proto.task.drive, torque_scale=s,
                                                 joint_coulomb=tc, joint_viscous=b))
    L, rng = default.task.layout, np.random.default_rng(5)
    z = np.zeros(L.nz)
    z[L.slice("q")] = default.task.initial_state()[:L.nq]
    z[L.slice("v")][:5] = rng.normal(0, 2, 5)
    z[L.slice("tau")] = rng.normal(0, 5, 5)
    # one sub-step: q̇ is the stage's, so the applied torque is known in closed form
    one = [D.replace(task, substeps=1), D.replace(proto.task, substeps=1)]
    a, b0 = (problem_of(proto, t) for t in one)
    p_d, p_0 = a.parameters()[1], b0.parameters()[1]
    v = z[L.slice("v")][:5]
    applied = (np.array(s) * z[L.slice("tau")] - np.array(tc) * np.tanh(v / drive.V_EPS)
               - np.array(b) * v)
    z0 = z.copy()
    z0[L.slice("tau")] = applied
    np.testing.assert_allclose(np.asarray(a.ocp.next_fn(z, p_d)).ravel(),
                               np.asarray(b0.ocp.next_fn(z0, p_0)).ravel(), rtol=1e-12,
                               atol=1e-12)
    assert a.parameters()[0]["drive_scale_0"] == 0.9


@pytest.mark.slow
def test_new_mu_k_and_drive_reuse_the_compiled_library(exp2):
    """μ_k and the drive are parameters: another value is the same .so, no compiler run."""
    from planners import compiled as C
    from planners.planning import PlanningProblem
    proto, _ = exp2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = PlanningProblem(proto.robot, proto.task, proto.solver)
        before = list(C.COMPILED)
        task = D.replace(with_mu_k(proto.task, 0.1),
                         drive=D.replace(proto.task.drive, joint_coulomb=(0.3,) * 5,
                                         joint_viscous=(0.02,) * 5, torque_scale=(0.9,) * 5))
        other = PlanningProblem(proto.robot, task, proto.solver)
    assert other.planner.library == first.planner.library is not None
    assert other.planner.cached_structure and C.COMPILED == before
    assert other.parameters()[0]["mu_k"] == 0.1


# ------------------------------------------------------------------ calibration
CAL = {"block_mass": 1.4, "mu_s": 0.13, "source": "sim"}


def write(tmp_path, **fields):
    path = tmp_path / "friction.yaml"
    path.write_text(yaml.safe_dump({**CAL, **fields}))
    return path


def test_calibration_fields_reach_the_task_and_the_plan_key(tmp_path, exp2):
    from lab.planning import plan_cache
    proto, _ = exp2
    path = write(tmp_path, mu_k=0.1, eps_n=0.2, joint_coulomb=[0.1] * 5,
                 joint_viscous=[0.01] * 5, torque_scale=[0.95] * 5, latency_s=0.004)
    cal = F.load(path)
    task = F.calibrated_task(proto.task, cal, str(path), 5)
    assert (task.block.mu_k, task.epsilon_n, task.drive.torque_scale) == (0.1, 0.2, (0.95,) * 5)
    values = problem_of(proto, task).parameters()[0]
    assert (values["mu_k"], values["eps_n"], values["drive_coulomb_4"]) == (0.1, 0.2, 0.1)
    plain = F.calibrated_task(proto.task, F.load(write(tmp_path)), "c", 5)
    assert plain == proto.task                          # absent fields: the protocol's model
    keys = {plan_cache.key(proto.robot, t, proto.solver, 0) for t in (task, plain)}
    assert len(keys) == 2
    assert yaml.safe_load(cal.to_yaml())["latency_s"] == 0.004
    assert "mu_k" not in yaml.safe_load(F.load(write(tmp_path)).to_yaml())


@pytest.mark.parametrize("fields, field", [
    ({"mu_k": 0.2}, "mu_k"),                                  # above μ_s
    ({"mu_k": -0.1}, "mu_k"),
    ({"eps_n": 1.5}, "eps_n"),
    ({"joint_coulomb": [0.1, -0.2, 0, 0, 0]}, "joint_coulomb[1]"),
    ({"torque_scale": [1, 1, 1], "joint_viscous": [0.1] * 5}, "torque_scale"),
    ({"latency_s": "fast"}, "latency_s"),
    ({"mu_q": 0.1}, "mu_q"),
])
def test_bad_calibration_fields_name_file_and_field(tmp_path, fields, field):
    path = write(tmp_path, **fields)
    with pytest.raises(ConfigError) as exc:
        F.load(path)
    assert exc.value.source == str(path) and exc.value.field == field


def test_per_joint_lists_must_match_the_robot(tmp_path, exp2):
    proto, _ = exp2
    path = write(tmp_path, joint_coulomb=[0.1] * 6)
    with pytest.raises(ConfigError) as exc:
        F.calibrated_task(proto.task, F.load(path), str(path), 5)
    assert exc.value.field == "joint_coulomb" and "5" in exc.value.message


def test_lab_run_with_a_bad_calibration_exits_2(tmp_path, repo):
    """`lab run` validates the calibration before anything (exit 2 naming file and field)."""
    import subprocess
    import sys
    proto = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    cal = write(tmp_path, mu_k=0.5)
    proto["calibration"] = str(cal)
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(proto))
    r = subprocess.run([sys.executable, "-m", "lab.cli", "run", str(tmp_path / "p.yaml")],
                       capture_output=True, text=True, cwd=repo, timeout=120)
    assert r.returncode == 2, r.stderr
    assert str(cal) in r.stderr and "mu_k" in r.stderr
