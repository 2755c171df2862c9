"""The planner core is task-generic (issue 10): the generic modules name no task, cio-plan/1
files of the block push still load, cio-plan/2 round-trips, and the residual groups declared by
push_block give exactly what solve.py computed from its hard-wired names before."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from planners import plan as plan_file
from planners.problem import residuals_ok

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
GENERIC = ("ocp.py", "problem.py", "planning.py", "verify.py", "modes.py", "plan.py", "mpc.py",
           "mpc_window.py", "backends/base.py", "backends/nlp.py", "backends/nlpsol.py",
           "backends/sqp.py", "backends/sqp_eval.py", "strategy/branch.py",
           "strategy/homotopy.py")
#: lab modules that reach their task only through the registry (lab.sim.objects)
LAB_GENERIC = ("sim/replay3d.py", "sim/objects/base.py")
#: words only a task module may use (task names, objects, task-specific constraints/parameters)
TASK_WORDS = ("push_block", "block", "ball", "door", "finger", "ellipse", "leg", "restitution",
              "friction", "breakaway", "gap_force", "target_x", "block_x")


def task_words(text: str) -> set[str]:
    """Task words in ``text`` as whole identifiers or words, also as parts of snake_case
    identifiers (``per_block`` contains "block"), case-insensitive; comments and docstrings
    included."""
    found = set()
    for token in re.findall(r"[A-Za-z0-9_]+", text.lower()):
        for word in {token, *token.split("_")}:
            if word in TASK_WORDS:
                found.add(word)
    return found


def test_word_finder_finds_task_words():
    assert task_words("x = plan.signals['block_x']  # the Block") == {"block_x", "block"}
    assert task_words("per_block, Restitution-law, legacy, blocks, balls") == {
        "block", "restitution"}


@pytest.mark.parametrize("name", GENERIC)
def test_generic_module_names_no_task(name):
    text = (ROOT / "planners" / name).read_text(encoding="utf-8")
    assert task_words(text) == set(), f"planners/{name} names {sorted(task_words(text))}"


@pytest.mark.parametrize("name", LAB_GENERIC)
def test_generic_lab_module_names_no_task(name):
    text = (ROOT / "lab" / name).read_text(encoding="utf-8")
    assert task_words(text) == set(), f"lab/{name} names {sorted(task_words(text))}"


# ------------------------------------------------------------------ cio-plan/1 files still load
V1_PLAN = DATA / "exp2_v1.plan.json"     # exp2 as planned and saved by the cio-plan/1 code


def test_cio_plan_1_file_loads_with_the_same_numbers():
    doc = json.loads(V1_PLAN.read_text())
    assert doc["format"] == "cio-plan/1"
    plan = plan_file.load(V1_PLAN, require_usable=True)
    np.testing.assert_array_equal(plan.lam, doc["arrays"]["lam"])
    np.testing.assert_array_equal(plan.arrays["lam"], doc["arrays"]["lam"])
    np.testing.assert_array_equal(plan.friction, doc["arrays"]["friction"])
    np.testing.assert_array_equal(plan.phi, doc["arrays"]["phi"])
    np.testing.assert_array_equal(plan.psi, doc["arrays"]["psi"])
    np.testing.assert_array_equal(plan.q, doc["arrays"]["q"])
    np.testing.assert_array_equal(plan.q_obj, doc["arrays"]["q_obj"])
    assert plan.final_signals == ("block_x", "block_y") and plan.force_name == "lam"
    assert plan.gap_signals == ("phi",)
    # what the cio-plan/1 code reported for this plan
    s = doc["summary"]
    np.testing.assert_array_equal(plan.final_object_position, s["final_object_position"])
    assert plan.within_target is s["within_target"] is True
    assert plan.contact_stages == s["contact_stages"] == [10, 12, 16]
    assert plan.impulse() == pytest.approx(s["impulse_Ns"], rel=1e-15)
    # written again, it is a cio-plan/2 file with the same content
    again = plan_file.loads(plan_file.dumps(plan))
    assert json.loads(plan_file.dumps(plan))["format"] == "cio-plan/2"
    for name in ("lam", "friction", "phi", "psi", "q", "tau", "final_object_position"):
        np.testing.assert_array_equal(getattr(again, name), getattr(plan, name))


def test_cio_plan_1_missing_array_names_the_field():
    doc = json.loads(V1_PLAN.read_text())
    del doc["arrays"]["psi"]
    with pytest.raises(plan_file.PlanError, match=r"arrays\.psi.*missing"):
        plan_file.loads(json.dumps(doc))
    doc = json.loads(V1_PLAN.read_text())
    del doc["signals"]["block_y"]
    with pytest.raises(plan_file.PlanError, match=r"signals\.block_y.*missing"):
        plan_file.loads(json.dumps(doc))


# ------------------------------------------------------------------ cio-plan/2 round trip
def _two_contact_plan(N=6):
    """A plan of a made-up task: two contact forces, one extra, a 1-D outcome (an angle)."""
    t = np.linspace(0.0, 1.0, N)
    rng = np.random.default_rng(1)
    return plan_file.Plan(
        t=t, tau=rng.normal(size=(N, 2)), q=rng.normal(size=(N, 2)), v=rng.normal(size=(N, 2)),
        q_obj=rng.normal(size=(N, 1)), v_obj=rng.normal(size=(N, 1)),
        joint_names=("hip", "knee"), object_coordinates=("theta",), status="solved",
        arrays={"lam_0": np.r_[0.0, 2.0, 0.0, 0.0, 0.0, 0.0][:N],
                "lam_1": np.r_[0.0, 0.0, 5.0, 5.0, 0.0, 0.0][:N], "slack": np.ones(N)},
        signals={"theta": np.linspace(0.0, 1.2, N), "gap_0": np.abs(rng.normal(size=N)),
                 "gap_1": np.zeros(N)},
        final_signals=("theta",), force_name="lam_1", gap_signals=("gap_0", "gap_1"),
        residuals={"dynamics": 1e-9, "contact": 2e-8, "min_gap": 0.0}, target=(1.25,),
        window=0.1)


def test_cio_plan_2_round_trip(tmp_path):
    p = _two_contact_plan()
    path = plan_file.save(p, tmp_path / "x.plan.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == "cio-plan/2"
    assert set(doc["arrays"]) == {"t", "tau", "q", "v", "q_obj", "v_obj", "lam_0", "lam_1",
                                  "slack"}
    assert doc["summary"]["residuals"] == {"dynamics": 1e-9, "contact": 2e-8, "min_gap": 0.0}
    q = plan_file.load(path, require_usable=True)
    for name in ("t", "tau", "q", "v", "q_obj", "v_obj"):
        np.testing.assert_array_equal(getattr(q, name), getattr(p, name))
    assert set(q.arrays) == set(p.arrays) and set(q.signals) == set(p.signals)
    for k in p.arrays:
        np.testing.assert_array_equal(q.arrays[k], p.arrays[k])
    assert (q.final_signals, q.force_name, q.gap_signals) == (
        ("theta",), "lam_1", ("gap_0", "gap_1"))
    np.testing.assert_array_equal(q.lam, p.arrays["lam_1"])       # λ is the named force
    assert q.contact_stages == [2, 3]
    assert q.impulse() == pytest.approx(10.0 * 0.2)                 # 2 stages × 5 N × h
    np.testing.assert_array_equal(q.final_object_position, [1.2])
    assert q.within_target                                          # |1.2 − 1.25| ≤ 0.1
    np.testing.assert_array_equal(q.friction, np.zeros(6))          # none stored: zeros
    np.testing.assert_array_equal(q.phi, np.zeros(6))
    s = plan_file.time_scaled(q, 2.0, lambda qq: np.zeros(2))       # every force by 1/k² (6.6)
    np.testing.assert_allclose(s.arrays["lam_1"], p.arrays["lam_1"] / 4)


@pytest.mark.parametrize("edit, field", [
    (lambda d: d["arrays"].pop("lam_1"), "arrays.lam_1"),           # the force_name's array
    (lambda d: d["signals"].pop("theta"), "signals.theta"),         # a final signal
    (lambda d: d["signals"].pop("gap_1"), "signals.gap_1"),         # a gap signal
    (lambda d: d["arrays"]["slack"].pop(), "arrays.slack"),         # a task array's shape
    (lambda d: d.update(target=[1.0, 2.0]), "target"),              # one value per signal
    (lambda d: d.pop("force_name"), "force_name"),
    (lambda d: d.update(final_signals=[]), "final_signals"),
    (lambda d: d.update(format="cio-plan/3"), "format"),
])
def test_cio_plan_2_validation_names_the_field(edit, field):
    doc = json.loads(plan_file.dumps(_two_contact_plan()))
    edit(doc)
    with pytest.raises(plan_file.PlanError) as err:
        plan_file.loads(json.dumps(doc))
    assert err.value.field == field


# ------------------------------------------------------------------ layout and goal
def test_layout_names_forces_and_extras():
    from planners.ocp import Goal, Layout
    assert Layout(nu=2, nq=3, nv=3, nc=1).force_names == ("lam",)
    two = Layout(nu=2, nq=3, nv=3, nc=2, ne=1, extra_names=("slack",))
    assert two.force_names == ("lam_0", "lam_1")
    assert two.array_names == ("lam_0", "lam_1", "slack")
    with pytest.raises(ValueError, match="force_names"):
        Layout(nu=2, nq=3, nv=3, nc=2, force_names=("a",))
    with pytest.raises(ValueError, match="distinct"):
        Layout(nu=2, nq=3, nv=3, nc=1, ne=1, force_names=("q",), extra_names=("s",))
    with pytest.raises(ValueError):
        Goal(("theta",), ("a", "b"), "window")


# ------------------------------------------------------------------ residual groups
#: planners.problem.residuals of the cio-plan/1 code (names hard-wired in solve.py) for exp2's
#: plan (V1_PLAN) and for that plan plus 0.01·N(0, 1) noise (seed 0), restitution on and off
OLD_RESIDUALS = {
    "plan": {"dynamics": 4.999982164410888e-10, "complementarity": 1.0097392096326763e-07,
             "restitution": 9.986544953051317e-08, "friction": 8.730370607048784e-08,
             "min_gap": -9.962193084356308e-10, "other": 9.863367596449097e-08, "bounds": 0.0},
    "perturbed": {"dynamics": 0.42545810696482533, "complementarity": 0.1948383633145762,
                  "restitution": 1.5002583470881798, "friction": 0.03647391753629869,
                  "min_gap": -0.021726815923064635, "other": 0.7069028517772943,
                  "bounds": 0.023982210912770863},
}


@pytest.fixture(scope="module")
def exp2_nlp():
    """exp2's task and transcription (no solver: residuals need the stage functions only)."""
    from types import SimpleNamespace

    from lab.protocol.protocol import load
    from planners.ocp import MultipleShooting
    from planners.problem import build_robot
    from planners.planning import PlanningProblem
    from planners.tasks import TASKS
    proto = load(ROOT / "protocols" / "exp2.yaml")
    robot = build_robot(proto.robot)
    task = TASKS["push_block"][1](robot, proto.task, proto.robot.q_start, proto.robot.tool_radius)
    ocp = MultipleShooting(task, proto.task.stages, proto.task.horizon, proto.task.substeps)
    plan = plan_file.load(V1_PLAN)
    # the generic warm-start conversion, on a problem without solvers
    Z = PlanningProblem.stages_from_plan(SimpleNamespace(task=task, ocp=ocp), plan)
    return task, ocp, plan, Z, proto


def test_push_block_residual_groups_equal_the_old_hard_wired_ones(exp2_nlp):
    from planners.problem import residuals, residuals_ok
    task, ocp, plan, Z, _ = exp2_nlp
    L = task.layout
    np.testing.assert_array_equal(Z[:, L.slice("lam")][:, 0], plan.lam)
    np.testing.assert_array_equal(Z[:, L.slice("extra")][:, 0], plan.friction)
    x = Z.ravel()
    values = task.parameter_values(**plan.task["parameters"])
    lb, ub = (a.ravel() for a in task.variable_bounds(plan.N))
    xs = {"plan": x, "perturbed": x + 0.01 * np.random.default_rng(0).standard_normal(x.size)}
    for name, xx in xs.items():
        for on in (1.0, 0.0):                    # measured with the switch on either way
            p = task.params.vector({**values, "restitution": on})
            res = residuals(ocp, xx, p, lb, ub)
            assert list(res) == list(OLD_RESIDUALS[name])        # same keys, same order
            for k, ref in OLD_RESIDUALS[name].items():
                assert res[k] == pytest.approx(ref, rel=1e-12, abs=1e-300), (name, k)
            assert residuals_ok(res, on > 0.5, task.staged_switch) is (name == "plan")


def test_to_plan_keeps_the_cio_plan_1_content(exp2_nlp):
    """The generic to_plan of the exp2 solution gives the arrays and outcome the old one did."""
    from types import SimpleNamespace

    from planners.planning import PlanningProblem
    task, ocp, plan, Z, proto = exp2_nlp
    values = task.parameter_values(**plan.task["parameters"])
    fake = SimpleNamespace(task=task, ocp=ocp, task_cfg=proto.task, robot_cfg=proto.robot,
                           source="exp2.yaml")
    new = PlanningProblem.to_plan(fake, Z.ravel(), task.params.vector(values), values)
    assert set(new.arrays) == {"lam", "friction"}
    for name in ("lam", "friction", "phi", "psi", "q", "v", "tau", "q_obj"):
        np.testing.assert_allclose(getattr(new, name), getattr(plan, name), rtol=0, atol=1e-12)
    np.testing.assert_allclose(new.final_object_position, plan.final_object_position, atol=1e-12)
    assert new.target == plan.target and new.window == plan.window
    assert new.joint_names == plan.joint_names and new.object_coordinates == ("x", "y", "yaw")


def test_residuals_ok_requires_the_staged_group_only_when_on():

    res = {"dynamics": 1e-9, "contact": 1e-9, "switch": 1e-3, "min_gap": -1e-9, "other": 0.0,
           "bounds": 0.0}
    assert residuals_ok(res, False, "switch") and not residuals_ok(res, True, "switch")
    assert not residuals_ok({**res, "switch": 0.0, "min_gap": -1e-5}, True, "switch")
    assert not residuals_ok({**res, "switch": 0.0, "contact": float("nan")}, True, "switch")


# ------------------------------------------------------------------ tasks with their own robot
def test_own_robot_task_is_built_without_a_robot(monkeypatch):
    """A config class with OWN_ROBOT = True: no build_robot, the task gets robot=None."""
    import planners.problem as P
    import planners.tasks
    from planners.config import SolverConfig
    seen = {}

    class Config:
        OWN_ROBOT = True
        type, stages, horizon, substeps = "own", 3, 1.0, 1

    class Task:
        def __init__(self, robot, config, q_start, tool_radius):
            seen.update(robot=robot, q_start=q_start, tool_radius=tool_radius)

    def no_robot(*a, **k):
        raise AssertionError("build_robot called for an OWN_ROBOT task")
    monkeypatch.setattr(P, "TASKS", {"own": (Config, Task)})
    monkeypatch.setattr(P, "build_robot", no_robot)
    monkeypatch.setattr(P, "MultipleShooting", lambda task, N, T, s: ("ocp", N, T, s))
    problem = P.Problem(None, Config(), SolverConfig())     # the problem alone: no solver
    assert seen == {"robot": None, "q_start": None, "tool_radius": None}
    assert problem.robot is None and problem.ocp == ("ocp", 3, 1.0, 1)
    assert not hasattr(problem, "planner")
    assert planners.tasks.TASK_CONFIGS          # the real registry is untouched
