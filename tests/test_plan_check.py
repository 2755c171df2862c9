"""Issue 22: a plan is solved only when it reproduces.  The planner runs the task's physics
check on every converged attempt and goes on to its next start when it fails; commands that
track a plan refuse one whose check did not pass (exit 1 naming the check) unless --no-check.

The planner cases use the thesis's cheap finger grid (N = 11) with checks written here, so they
assert the planner's policy, not one machine's optimum; the command cases use the protocol's
own check on whatever plan the planner returns."""
from __future__ import annotations

import dataclasses
import json

import pytest

from lab import cli
from lab.planning import plan_check
from lab.protocol.protocol import load
from planners import plan as plan_file
from planners.planning import PlanningProblem


@pytest.fixture(scope="module")
def finger_problem(repo):
    proto = load(repo / "protocols" / "finger_ellipse.yaml")
    task = dataclasses.replace(proto.task, stages=11, substeps=1, restitution=False)
    return proto, PlanningProblem(None, task, proto.solver, source=str(proto.path))


def _converged(plan):
    return [a for a in plan.solver["attempts"] if a["success"]]


def test_a_failed_check_sends_the_planner_to_its_next_start(finger_problem):
    _, problem = finger_problem
    calls = []

    def check(plan):              # the first converged attempt does not reproduce
        calls.append(plan.solver)
        return {"passed": len(calls) > 1, "kind": "test", "error_m": 0.5 if len(calls) == 1
                else 0.001}
    plan = problem.plan(seed=0, check=check)
    assert len(calls) >= 2, plan.solver["attempts"]
    assert plan.status == "solved" and plan.reproduced and plan.usable
    checked = [a for a in plan.solver["attempts"] if a["check"] is not None]
    assert [a["check"]["passed"] for a in checked] == [False] + [True] * (len(checked) - 1)
    # the plan is the attempt that passed, and says which start that was
    assert plan.check["start"]["attempt"] == checked[-1]["attempt"] > checked[0]["attempt"]
    assert plan.check["start"]["kind"] == "guess" and plan.check["error_m"] == 0.001


def test_no_start_reproduces_the_plan_is_not_reproduced(finger_problem):
    _, problem = finger_problem
    plan = problem.plan(seed=0, check=lambda p: {"passed": False, "kind": "test",
                                                 "error_m": 1.0})
    assert plan.status == plan_file.NOT_REPRODUCED and not plan.usable and not plan.reproduced
    assert plan.converged
    # every converged attempt inside the window was checked: the budget of starts was spent
    assert len(plan.solver["attempts"]) == problem.solver_cfg.restarts
    assert all(a["check"] is not None for a in _converged(plan))
    assert plan.check["passed"] is False and plan.check["error_m"] == 1.0
    # the file keeps the verdict, and reads back as not tracked
    again = plan_file.loads(plan_file.dumps(plan))
    assert again.status == "not_reproduced" and again.check["passed"] is False


def test_without_a_check_the_plan_says_so(finger_problem):
    _, problem = finger_problem
    plan = problem.plan(seed=0)
    assert plan.check["passed"] is None and plan.check["skipped"]
    assert "no-check" in plan.check["why"] and not plan.reproduced


def test_the_check_field_is_validated(finger_problem, tmp_path):
    doc = json.loads(plan_file.dumps(finger_problem[1].plan(seed=0)))
    for bad in (1, "yes", [True]):
        doc["check"] = {"passed": bad}
        with pytest.raises(plan_file.PlanError, match="check.passed"):
            plan_file.loads(json.dumps(doc))


# ---------------------------------------------------------------- the commands, on the protocol
@pytest.fixture(scope="module")
def finger_plan_file(repo, tmp_path_factory):
    """`lab plan protocols/finger_ellipse.yaml --json` as a user runs it."""
    out = tmp_path_factory.mktemp("plans") / "finger.plan.json"
    return out


@pytest.mark.slow
def test_lab_plan_json_has_the_check_and_lab_sim_reproduces_it(repo, capsys, finger_plan_file):
    protocol = str(repo / "protocols" / "finger_ellipse.yaml")
    assert cli.main(["plan", protocol, "--json", "--out", str(finger_plan_file)]) == 0
    doc = json.loads(capsys.readouterr().out)
    check = doc["check"]
    assert check["passed"] is True and check["kind"] == "forward_sim"
    assert {"final_error", "max_deviation", "start"} <= set(check)
    assert check["start"]["kind"] == "guess" and check["start"]["attempt"] >= 0
    assert abs(check["final_error"][0]) <= check["tolerance"][0]
    # the plan `lab plan` returned reproduces in `lab sim`: the same check, not a cached verdict
    assert cli.main(["sim", protocol, "--plan", str(finger_plan_file), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert sim["success"] and sim["matches_plan"]
    assert abs(sim["final_error"][0]) <= sim["tolerance"][0]
    assert sim["plan_check"]["passed"] is True


@pytest.mark.slow
def test_tracking_commands_refuse_a_plan_whose_check_failed(repo, capsys, tmp_path,
                                                            finger_plan_file):
    if not finger_plan_file.is_file():
        pytest.skip("needs the plan of the test above")
    doc = json.loads(finger_plan_file.read_text())
    doc["status"], doc["check"] = "not_reproduced", {**doc["check"], "passed": False}
    bad = tmp_path / "failed.plan.json"
    bad.write_text(json.dumps(doc))
    protocol = str(repo / "protocols" / "finger_ellipse.yaml")
    assert cli.main(["sim", protocol, "--plan", str(bad), "--json"]) == 1
    err = capsys.readouterr().err
    assert "field 'check'" in err and "FAILED" in err and "--no-check" in err
    # the operator may still look at it in simulation
    assert cli.main(["sim", protocol, "--plan", str(bad), "--json", "--no-check"]) == 0
    skipped = {**doc, "status": "solved", "check": dict(plan_file.UNCHECKED)}
    bad.write_text(json.dumps(skipped))
    assert cli.main(["sim", protocol, "--plan", str(bad), "--json"]) == 1
    assert "check was skipped" in capsys.readouterr().err


def test_arm_commands_refuse_an_unchecked_plan(repo, capsys, tmp_path, monkeypatch):
    """lab sim, lab mpc and lab sweep on an exp2 plan that is a solution of its problem (it
    passes planners.verify: tests/data/exp2_v1.plan.json) but whose check did not pass: exit 1
    naming the check, before any world is built."""
    monkeypatch.chdir(repo)
    import lab.sim.world
    monkeypatch.setattr(lab.sim.world, "World", lambda *a, **k: pytest.fail("a world was built"))
    doc = json.loads(plan_file.dumps(plan_file.load(repo / "tests" / "data" /
                                                    "exp2_v1.plan.json")))
    doc["status"], doc["check"] = "not_reproduced", {"passed": False, "kind": "pybullet",
                                                    "error_m": 0.3}
    path = tmp_path / "exp2.plan.json"
    path.write_text(json.dumps(doc))
    for argv in (["sim", "protocols/exp2.yaml", "--plan", str(path)],
                 ["mpc", "protocols/exp2.yaml", "--plan", str(path), "--mcap",
                  str(tmp_path / "m.mcap")],
                 ["sweep", "protocols/exp2.yaml", "--mode", "predict", "--samples", "2",
                  "--plan", str(path), "--sweeps-dir", str(tmp_path / "sweeps")]):
        assert cli.main(argv) == 1, argv
        err = capsys.readouterr().err
        assert "field 'check'" in err and "error_m 0.3" in err, (argv, err)
    assert not (tmp_path / "sweeps").exists() and not (tmp_path / "m.mcap").exists()


def test_run_stops_on_a_plan_that_does_not_reproduce(repo, tmp_path, monkeypatch):
    """The runner's plan step plans with the protocol's check; a plan that fails it stops the
    run before the rig moves (RunAborted: exit 1), and says so in summary.json."""
    from lab.planning import plan_cache
    from lab.procedure import runner as R
    from lab.procedure.summary import RunAborted
    monkeypatch.setattr(plan_check, "checker", lambda *a, **k: (
        lambda plan: {"passed": False, "kind": "pybullet", "error_m": 0.42}))
    monkeypatch.setattr(plan_cache, "load", lambda *a, **k: None)
    proto = load(repo / "protocols" / "exp2.yaml")
    proto = dataclasses.replace(proto, steps=tuple(s for s in proto.steps
                                                   if s.name in ("friction", "plan")),
                                solver=dataclasses.replace(proto.solver, restarts=1))
    runner = R.Runner(proto, runs_dir=tmp_path, quiet=True)
    with pytest.raises(RunAborted, match="error_m 0.42"):
        runner.run()
    summary = json.loads((runner.run_dir / "summary.json").read_text())
    assert summary["status"] != "complete" and "check" in summary["message"]
    assert summary["plan"]["check"]["passed"] is False
    assert not list(runner.run_dir.glob("execute_*.mcap"))


SHIPPED = ("exp1", "exp2", "exp3", "ur5_push", "ball", "ball_30", "door", "finger_ellipse",
           "leg_kick")


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_protocol_plans_a_plan_that_reproduces(protocol_plans, name):
    """Whatever start the planner's plan came from on this machine, it passed its check; and
    the check run again on the returned plan — what `lab sim --plan` runs — passes too."""
    proto, problem, plan = protocol_plans.plan(name)
    assert plan.status == "solved" and plan.reproduced, (plan.status, plan.check)
    start = plan.check["start"]
    assert 0 <= start["attempt"] < proto.solver.restarts
    again = plan_check.checker(proto, robot_model=problem.robot)(plan)
    assert again["passed"] is True, again
