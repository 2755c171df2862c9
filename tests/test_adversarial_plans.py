"""Adversarial plan files (issue 24, "nothing lost, nothing trusted"): a plan is verified
against the problem it is used with (planners.verify), not believed.

One real plan per task and module — the finger of protocols/finger_ellipse.yaml on the thesis
grid (N = 11, one sub-step, no restitution: ~2 s) for every case, and exp2's block push
(~30 s, marked slow) for the cases that apply to any task — then each corruption of its file
must be refused with a PlanError naming the field.
"""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from lab.protocol import protocol as P
from planners import plan as plan_file
from planners.plan import PlanError
from planners.verify import verify

from planners.planning import PlanningProblem

SRC = "adversarial.plan.json"
TOL = 1e-6


@dataclasses.dataclass(frozen=True)
class Solved:
    name: str
    problem: object
    text: str                                 # the untouched plan file (each test loads a copy)
    param: str                                # a physical parameter of the task

    def plan(self, text: str | None = None):
        return plan_file.loads(self.text if text is None else text, SRC)


@pytest.fixture(scope="module")
def finger(repo) -> Solved:
    proto = P.load(repo / "protocols" / "finger_ellipse.yaml")
    task = dataclasses.replace(proto.task, stages=11, substeps=1, restitution=False)
    problem = PlanningProblem(None, task, proto.solver)
    plan = problem.plan(seed=0)
    assert plan.status == "solved"
    return Solved("finger", problem, plan_file.dumps(plan), "object_damping")


@pytest.fixture(scope="module")
def exp2(protocol_plans) -> Solved:
    _, problem, plan = protocol_plans.plan("exp2")      # the session's: one exp2 solve in all
    assert plan.status == "solved"
    return Solved("exp2", problem, plan_file.dumps(plan), "mu_s")


BOTH = [pytest.param("finger"), pytest.param("exp2", marks=pytest.mark.slow)]


@pytest.fixture
def solved(request) -> Solved:
    return request.getfixturevalue(request.param)


def edited(text: str, edit) -> str:
    doc = json.loads(text)
    edit(doc)
    return json.dumps(doc)


def refused(case: Solved, text: str, **kwargs) -> PlanError:
    with pytest.raises(PlanError) as info:
        verify(case.problem, case.plan(text), SRC, **kwargs)
    assert len(str(info.value).encode()) <= 1024
    return info.value


# ---------------------------------------------------------------------------- untouched
@pytest.mark.parametrize("solved", BOTH, indirect=True)
def test_the_untouched_plan_verifies(solved):
    plan = solved.plan()
    res = verify(solved.problem, plan, SRC)
    assert set(res) == set(plan.residuals)
    for name, value in res.items():
        assert abs(value - plan.residuals[name]) <= TOL, name
    pvec = solved.problem.task.params.vector(plan.task["parameters"])
    assert solved.problem._usable(res, pvec)


@pytest.mark.parametrize("solved", BOTH, indirect=True)
def test_verify_is_cheap_it_builds_no_solver_and_compiles_nothing(solved, monkeypatch):
    import casadi

    from planners import compiled

    def boom(*args, **kwargs):
        raise AssertionError("verify built a solver or compiled code")

    for module, name in ((casadi, "nlpsol"), (casadi, "qpsol"), (casadi, "Importer"),
                         (compiled, "compiled"), (compiled, "stage_functions")):
        monkeypatch.setattr(module, name, boom)
    plan = solved.plan()
    t0 = time.perf_counter()
    verify(solved.problem, plan, SRC)
    assert time.perf_counter() - t0 < 2.0          # a few ms; generous on a shared machine


def test_verify_stays_on_the_problems_side(repo):
    """planners.verify imports nothing of the strategy or the back ends."""
    code = ("import sys, planners.verify; bad = sorted(m for m in sys.modules if "
            "m.startswith(('planners.planning', 'planners.strategy', 'planners.backends'))); "
            "print(bad); sys.exit(1 if bad else 0)")
    done = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True,
                          check=False)
    assert done.returncode == 0, done.stdout + done.stderr


# ---------------------------------------------------------------------------- read: loads
def _twice(key_text: str, first: str):
    """Give the first occurrence of ``key_text`` (a '"key": value' pair) twice, ``first``
    before it."""
    return lambda text: text.replace(key_text, f"{first}, {key_text}", 1)


LOAD_CASES = {
    # "status" failed, then solved: json.loads keeps the last, the plan read as solved
    "status_twice": (_twice('"status": "solved"', '"status": "failed"'), "status", "twice"),
    "nested_key_twice": (_twice('"horizon": ', '"horizon": 1.0'), "task.horizon", "twice"),
    "key_in_a_list_twice": (_twice('"miss_m": ', '"miss_m": 0.0'),
                            "solver.attempts[0].miss_m", "twice"),
    "starts_before_zero": (lambda text: edited(text, lambda d: d["arrays"].update(
        t=[t - 0.5 for t in d["arrays"]["t"]])), "arrays.t", "starts at -0.5"),
}


@pytest.mark.parametrize("name", LOAD_CASES)
def test_a_malformed_plan_file_is_refused_when_read(finger, name):
    corrupt, field, words = LOAD_CASES[name]
    text = corrupt(finger.text)
    assert text != finger.text
    with pytest.raises(PlanError) as info:
        plan_file.loads(text, SRC)
    assert info.value.field == field and words in str(info.value) and SRC in str(info.value)


def test_a_key_three_times_is_counted(finger):
    text = finger.text.replace('"status": "solved"',
                               '"status": "failed", "status": "x", "status": "solved"', 1)
    with pytest.raises(PlanError, match="given 3 times"):
        plan_file.loads(text, SRC)


# ---------------------------------------------------------------------------- verify
def _arr(doc, name):
    return np.array(doc["arrays"][name], float)


def _set(doc, name, value):
    doc["arrays"][name] = np.asarray(value).tolist()


def _first_param(case):
    return lambda d: d["task"]["parameters"].update(
        {case.param: d["task"]["parameters"][case.param] * 1.5 + 0.01})


def _move_stage_time(d):
    t = _arr(d, "t")
    t[3] += 0.010                                  # one stage 10 ms late
    _set(d, "t", t)


def _flip_torques(d):
    _set(d, "tau", -_arr(d, "tau"))                # within the limits, the sign of every one


def _negative_force(d):
    lam = _arr(d, "lam")
    lam[int(np.argmax(lam))] = -50.0               # the tool pulls on the object with 50 N
    _set(d, "lam", lam)


def _phi_signal(d):
    d["signals"]["phi"] = (np.array(d["signals"]["phi"]) - 0.05).tolist()


def _extra_array(d):
    d["arrays"]["spare"] = [0.0] * len(d["arrays"]["t"])


def _drop_extra(case):
    extra = case.problem.task.layout.extra_names[0]
    return lambda d: d["arrays"].pop(extra)


VERIFY_CASES = {
    # name: (edit of the JSON document (given the case), field, a word of the message)
    "task_type": (lambda c: lambda d: d["task"].update(type="push_ball"), "task.type",
                  "plan is for task"),
    "parameter": (lambda c: _first_param(c), lambda c: f"task.parameters.{c.param}",
                  "solved with"),
    "unknown_parameter": (lambda c: lambda d: d["task"]["parameters"].update(spare=1.0),
                          "task.parameters.spare", "not a parameter"),
    "missing_parameter": (lambda c: lambda d: d["task"]["parameters"].pop("h"),
                          "task.parameters.h", "missing"),
    "stages": (lambda c: lambda d: d["task"].update(stages=d["task"]["stages"] + 1),
               "task.stages", "plan has"),
    "horizon": (lambda c: lambda d: d["task"].update(horizon=d["task"]["horizon"] * 1.1),
                "task.horizon", "plan has"),
    "substeps": (lambda c: lambda d: d["task"].update(substeps=d["task"]["substeps"] + 1),
                 "task.substeps", "plan has"),
    "target_field": (lambda c: lambda d: d.update(target=[d["target"][0] + 0.1]
                                                   + d["target"][1:]), "target", "parameters"),
    "window_field": (lambda c: lambda d: d.update(window=d["window"] * 2), "window",
                     "parameter"),
    "joint_names": (lambda c: lambda d: d.update(joint_names=d["joint_names"][::-1]),
                    "joint_names", "problem's task"),
    "unknown_array": (lambda c: _extra_array, "arrays.spare", "not an array"),
    "missing_array": (lambda c: _drop_extra(c), lambda c:
                      f"arrays.{c.problem.task.layout.extra_names[0]}", "missing"),
    "stage_time_moved": (lambda c: _move_stage_time, "arrays.t", "grid"),
    "time_scale_below_1": (lambda c: lambda d: d.update(time_scale=0.5), "time_scale",
                           "allowed"),
    "stored_residual": (lambda c: lambda d: d["residuals"].update(dynamics=1e3),
                        "residuals.dynamics", "file says"),
    "stored_residual_missing": (lambda c: lambda d: d["residuals"].pop("bounds"),
                                "residuals.bounds", "file says nothing"),
    "stored_phi_signal": (lambda c: _phi_signal, "signals.phi", "file says"),
}


def _expected(value, case):
    return value(case) if callable(value) else value


@pytest.mark.parametrize("solved", BOTH, indirect=True)
@pytest.mark.parametrize("name", VERIFY_CASES)
def test_a_plan_that_is_not_the_problems_is_refused(solved, name):
    make, field, words = VERIFY_CASES[name]
    error = refused(solved, edited(solved.text, make(solved)))
    assert error.field == _expected(field, solved), str(error)
    assert words in str(error) and SRC in str(error)


# the arrays themselves corrupted: the recomputed residuals fail (the file's are never read for
# the verdict); the worst group is named, every failing one is in the message
ARRAY_CASES = {
    "torques_sign_flipped": (_flip_torques, "dynamics"),
    "negative_contact_force": (_negative_force, "bounds"),
}


@pytest.mark.parametrize("solved", BOTH, indirect=True)
@pytest.mark.parametrize("name", ARRAY_CASES)
def test_corrupted_arrays_fail_their_recomputed_residuals(solved, name):
    edit, group = ARRAY_CASES[name]
    error = refused(solved, edited(solved.text, edit))
    assert error.field.startswith("residuals.") and "recomputed" in str(error)
    assert group in str(error), str(error)


@pytest.mark.slow
def test_the_block_moved_5cm_into_the_tool_fails_its_gap(exp2):
    """φ shifted −5 cm through the arrays: the block's face (q_obj y; the arm pushes along −y
    from the +y side) 5 cm nearer the arm at every stage."""
    def shift(d):
        q = _arr(d, "q_obj")
        q[:, 1] += 0.05
        _set(d, "q_obj", q)

    error = refused(exp2, edited(exp2.text, shift))
    assert error.field.startswith("residuals.") and "min_gap" in str(error), str(error)


def test_a_parameter_may_differ_when_allowed(finger):
    """A warm start at another value: the caller allows it, the plan is measured at its own."""
    task = dataclasses.replace(finger.problem.task_cfg, object_damping=0.005)
    other = PlanningProblem(None, task, finger.problem.solver_cfg)
    with pytest.raises(PlanError) as info:
        verify(other, finger.plan(), SRC)
    assert info.value.field == "task.parameters.object_damping"
    res = verify(other, finger.plan(), SRC, allow=("object_damping",))
    assert all(abs(v - finger.plan().residuals[k]) <= TOL for k, v in res.items())


def test_an_allowed_parameter_edited_in_the_file_fails_the_dynamics(finger):
    def edit(d):
        d["task"]["parameters"]["object_damping"] *= 1000.0
    error = refused(finger, edited(finger.text, edit), allow=("object_damping",))
    assert error.field == "residuals.dynamics" and "recomputed" in str(error)


def test_a_solved_plan_must_land_in_its_own_window(finger):
    """Target and its parameter edited together (allowed to differ): the arrays still end at
    the old target, outside the new one's window."""
    def edit(d):
        d["target"] = [d["target"][0] + 0.2]
        d["task"]["parameters"]["target_angle"] = d["target"][0]
    error = refused(finger, edited(finger.text, edit), allow=("target",))
    assert error.field == "status" and "outside target" in str(error)


def test_allow_names_parameters_only(finger):
    with pytest.raises(ValueError, match="not parameters"):
        verify(finger.problem, finger.plan(), SRC, allow=("nonsense",))


# ---------------------------------------------------------------------------- time scaling
@pytest.mark.slow
def test_a_time_scaled_plan_verifies_on_the_scaled_grid(exp2):
    robot = exp2.problem.robot
    scaled = plan_file.loads(plan_file.dumps(plan_file.time_scaled(exp2.plan(), 2.0,
                                                                    robot.gravity)), SRC)
    res = verify(exp2.problem, scaled, SRC)
    assert all(abs(v - exp2.plan().residuals[k]) <= TOL for k, v in res.items())
    text = edited(plan_file.dumps(scaled), _move_stage_time)
    error = refused(exp2, text)
    assert error.field == "arrays.t" and "time scale 2" in str(error)
    # scaled arrays on an unscaled clock: the dynamics do not hold
    text = edited(plan_file.dumps(scaled), lambda d: d.update(
        time_scale=1.0, arrays={**d["arrays"], "t": (np.array(d["arrays"]["t"]) / 2).tolist()}))
    assert refused(exp2, text).field.startswith("residuals.")


def test_a_time_scaled_plan_of_a_task_without_a_robot_is_refused(finger):
    text = edited(finger.text, lambda d: d.update(
        time_scale=2.0, arrays={**d["arrays"], "t": (np.array(d["arrays"]["t"]) * 2).tolist()}))
    error = refused(finger, text)
    assert error.field == "time_scale" and "robot" in str(error)


@pytest.mark.slow
def test_the_stored_cio_plan_1_file_verifies_against_exp2(exp2, repo):
    """tests/data/exp2_v1.plan.json (the old format, read through planners.plan_legacy) is a
    solution of exp2's problem: its arrays, not its word."""
    path = repo / "tests" / "data" / "exp2_v1.plan.json"
    legacy = plan_file.load(path)
    res = verify(exp2.problem, legacy, str(path))
    assert all(abs(v - legacy.residuals[k]) <= TOL for k, v in res.items())
