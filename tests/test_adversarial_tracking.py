"""Issue 24 item 4: a plan is verified, not believed, before any command tracks, sweeps or
warm-starts from it — one gate (lab.planning.plan_check.accept) for `lab sim --plan`,
`lab mpc --plan`, `lab sweep --plan`, `lab plan --warm`, the plan cache and `lab run`'s plan
step: the file read (a key given twice refused, stage times from 0), the robot fit
(lab.sim.sim.check_plan), the plan checked against the protocol's problem (planners.verify:
task, parameters, time grid, residuals recomputed from its arrays) and, to be tracked, its
physics check passed.

Every corruption below was tracked on main by `lab sim`, `lab mpc` and `lab sweep` (most with
exit 0); here each command refuses it with exit 2 naming the field, before a world, a closed
loop, a sweep folder, a cluster or a solve exists.  The plans are exp2's and exp3's, planned
once per session with their checks (tests/conftest.py, ~35 s: the module is slow); each test
corrupts a copy in tmp_path.
"""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from lab import cli
from lab.planning import plan_cache, plan_check, preflight
from lab.sweep import sweep as W
from lab.sweep import sweep_spec as SP
from lab.sweep import sweep_tasks as T
from planners import plan as plan_file
from planners.plan import PlanError

pytestmark = pytest.mark.slow          # the module's plans: exp2 and exp3 with their checks

EXP2 = "protocols/exp2.yaml"


@pytest.fixture(scope="module")
def plans(protocol_plans, tmp_path_factory):
    """{name: (protocol, PlanningProblem, path of its solved, reproduced plan file)}."""
    folder = tmp_path_factory.mktemp("plans")
    out = {}
    for name in ("exp2", "exp3"):
        proto, problem, plan = protocol_plans.plan(name)
        assert plan.usable and plan.reproduced, (name, plan.status, plan.check)
        out[name] = (proto, problem, plan_file.save(plan, folder / f"{name}.plan.json"))
    return out


# ------------------------------------------------------------------------------ the corruptions
def _edit(change):
    def edit(text: str) -> str:
        doc = json.loads(text)
        change(doc)
        return json.dumps(doc)
    return edit


def _arr(doc, name):
    return np.array(doc["arrays"][name], float)


def _target(doc):
    doc["target"][1] += 0.1                        # 10 cm further, the parameters untouched


def _starts_early(doc):
    doc["arrays"]["t"] = [t - 0.5 for t in doc["arrays"]["t"]]


def _stage_late(doc):
    t = _arr(doc, "t")
    t[3] += 0.010                                  # one stage 10 ms late
    doc["arrays"]["t"] = t.tolist()


def _negative_force(doc):
    lam = _arr(doc, "lam")
    lam[int(np.argmax(lam))] = -50.0               # the tool pulls the block with 50 N
    doc["arrays"]["lam"] = lam.tolist()


def _gap_signal(doc):
    doc["signals"]["phi"] = (np.array(doc["signals"]["phi"]) - 0.05).tolist()


def _block_into_tool(doc):
    q = _arr(doc, "q_obj")
    q[:, 1] += 0.05                # the block's face 5 cm nearer the arm (it pushes along −y)
    doc["arrays"]["q_obj"] = q.tolist()


def _stored_dynamics(doc):
    doc["residuals"]["dynamics"] = 1e3


def _flip_torques(doc):
    doc["arrays"]["tau"] = (-_arr(doc, "tau")).tolist()


def _status_twice(text: str) -> str:
    assert '"status": "solved"' in text
    return text.replace('"status": "solved"', '"status": "failed", "status": "solved"', 1)


#: name: (corruption of the exp2 plan file's text, field, words of the message); a field
#: ending in "." is a prefix (the residual group the message names first is the worst one,
#: which depends on the plan; the group of the corruption is among those it lists)
CASES = {
    "target_edited": (_edit(_target), "target", "the plan's parameters"),
    "first_time_minus_half_a_second": (_edit(_starts_early), "arrays.t", "starts at -0.5"),
    "one_stage_10ms_late": (_edit(_stage_late), "arrays.t", "the protocol's grid"),
    "status_twice_failed_then_solved": (_status_twice, "status", "duplicate key"),
    "contact_force_minus_50N": (_edit(_negative_force), "residuals.", "bounds"),
    "gap_signal_5cm_into_the_block": (_edit(_gap_signal), "signals.phi",
                                      "the plan's arrays give"),
    "block_5cm_into_the_tool": (_edit(_block_into_tool), "residuals.", "min_gap"),
    "stored_dynamics_1e3_status_solved": (_edit(_stored_dynamics), "residuals.dynamics",
                                          "the file says 1000"),
    "torques_sign_flipped": (_edit(_flip_torques), "residuals.", "dynamics"),
}

COMMANDS = ("sim", "mpc", "sweep", "plan --warm")


def _argv(command: str, path, tmp_path) -> list[str]:
    return {"sim": ["sim", EXP2, "--plan", str(path), "--json"],
            "mpc": ["mpc", EXP2, "--plan", str(path), "--mcap", str(tmp_path / "m.mcap")],
            "sweep": ["sweep", EXP2, "--mode", "predict", "--samples", "2", "--plan", str(path),
                      "--sweeps-dir", str(tmp_path / "sweeps")],
            "plan --warm": ["plan", EXP2, "--warm", str(path), "--out",
                            str(tmp_path / "new.plan.json")]}[command]


@pytest.fixture
def nothing_runs(monkeypatch, repo, plans):
    """Past the gate nothing may happen: no pybullet world, no closed loop, no Dask client or
    cluster, no solve.  `lab mpc`'s PlanningProblem is exp2's, built once (the gate gets it)."""
    import distributed

    import lab.mpc.mpc
    import lab.sim.world
    import planners.planning

    monkeypatch.chdir(repo)

    def reached(what):
        def fail(*args, **kwargs):
            pytest.fail(f"{what} was reached with a plan the gate must refuse")
        return fail

    monkeypatch.setattr(lab.sim.world, "World", reached("a pybullet world"))
    monkeypatch.setattr(lab.mpc.mpc, "run", reached("the closed loop"))
    monkeypatch.setattr(distributed, "Client", reached("a Dask client"))
    monkeypatch.setattr(distributed, "LocalCluster", reached("a Dask cluster"))
    monkeypatch.setattr(plan_check, "plan", reached("a solve"))
    problem = plans["exp2"][1]
    monkeypatch.setattr(planners.planning, "PlanningProblem", lambda *a, **k: problem)


def _refused(capsys, argv, path, field, words, tmp_path) -> str:
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, (argv, err)
    assert "Traceback" not in err
    head = f"{path}: field '{field}" + ("" if field.endswith(".") else "'")
    assert head in err, (argv, err)
    assert words in err, (argv, err)
    assert not (tmp_path / "sweeps").exists() and not (tmp_path / "m.mcap").exists()
    assert not (tmp_path / "new.plan.json").exists()
    return err


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("case", CASES)
def test_a_corrupted_plan_is_refused_by_every_command(plans, nothing_runs, capsys, tmp_path,
                                                      case, command):
    corrupt, field, words = CASES[case]
    text = plans["exp2"][2].read_text()
    bad = tmp_path / f"{case}.plan.json"
    bad.write_text(corrupt(text))
    assert bad.read_text() != text
    _refused(capsys, _argv(command, bad, tmp_path), bad, field, words, tmp_path)


@pytest.mark.parametrize("command", COMMANDS)
def test_exp3s_plan_given_to_exp2_is_refused_by_every_command(plans, repo, capsys, tmp_path,
                                                              monkeypatch, command):
    """Judged against exp2's problem, not its own target (on main it was tracked and judged
    against the plan's target: success).  No stand-in problem here: `lab mpc` builds its own."""
    import distributed

    import lab.sim.world
    monkeypatch.chdir(repo)
    monkeypatch.setattr(lab.sim.world, "World", lambda *a, **k: pytest.fail("a world"))
    monkeypatch.setattr(distributed, "LocalCluster", lambda *a, **k: pytest.fail("a cluster"))
    monkeypatch.setattr(plan_check, "plan", lambda *a, **k: pytest.fail("a solve"))
    path = plans["exp3"][2]
    _refused(capsys, _argv(command, path, tmp_path), path, "task.parameters.target_y",
             "solved with -1.065, the problem has -1.265", tmp_path)


# ------------------------------------------------------------------------------ the good plan
def test_the_good_plan_passes_every_gate(plans, repo, monkeypatch):
    """exp2's own plan: each command's gate returns it, its residuals those its arrays give."""
    monkeypatch.chdir(repo)
    proto, problem, path = plans["exp2"]
    stored = plan_file.load(path)
    t0 = time.perf_counter()
    tracked = preflight.plan(path, proto)                                     # lab sim --plan
    gate_s = time.perf_counter() - t0
    assert tracked.usable and tracked.reproduced
    assert tracked.residuals == stored.residuals
    assert gate_s < 5.0                  # ~0.1 s: a Problem (~50 ms) and planners.verify (~7 ms)
    assert preflight.plan(path, proto, problem.robot, problem=problem).usable  # lab mpc --plan
    sweep = W.prepare(proto, SP.SweepSpec("predict", 2, seed=proto.seed), str(path))
    assert plan_file.loads(sweep.plan_text).residuals == stored.residuals    # lab sweep --plan
    assert preflight.warm_plan(path, proto).usable                            # lab plan --warm
    planned = W.planned_task(proto)                                           # lab run, cache
    assert plan_check.gate(proto, planned)(stored, str(path)) is stored


def test_lab_sim_tracks_the_good_plan(plans, repo, capsys, monkeypatch):
    monkeypatch.chdir(repo)
    path = plans["exp2"][2]
    assert cli.main(["sim", EXP2, "--plan", str(path), "--json"]) == 0, capsys.readouterr().err
    doc = json.loads(capsys.readouterr().out)
    assert doc["success"] and doc["plan_status"] == "solved"


def test_a_plan_that_verifies_but_did_not_reproduce_is_exit_1(plans, nothing_runs, capsys,
                                                               tmp_path):
    """The distinction kept: a plan of the problem whose physics check failed is exit 1 for
    the commands that track it — and still a warm start for `lab plan --warm` (the new plan
    gets its own check; here the solve is reached: the gate let it through)."""
    doc = json.loads(plans["exp2"][2].read_text())
    doc["status"], doc["check"] = "not_reproduced", {"passed": False, "kind": "pybullet",
                                                    "error_m": 0.3}
    path = tmp_path / "not_reproduced.plan.json"
    path.write_text(json.dumps(doc))
    for command in ("sim", "mpc", "sweep"):
        assert cli.main(_argv(command, path, tmp_path)) == 1, command
        err = capsys.readouterr().err
        assert f"{path}: field 'check'" in err and "error_m 0.3" in err, (command, err)
    proto = plans["exp2"][0]
    assert preflight.warm_plan(path, proto).status == "not_reproduced"


# ------------------------------------------------------------------------------ warm starts
def test_the_warm_start_allow_lists(plans):
    """`lab plan --warm` re-solves the protocol as written: exp3's plan is no warm start of
    exp2 (plan_check.WARM_PLAN is empty).  A sweep grid steps the target (the displacement),
    μ_s, the mass and the block's size (plan_check.GRID_WARM): there exp3's plan is a warm
    start of an exp2 point, measured at its own parameters — and a corrupted one is not (the
    point is planned cold)."""
    proto2, problem2, _ = plans["exp2"]
    exp3 = plan_file.load(plans["exp3"][2])
    with pytest.raises(PlanError) as info:
        preflight.warm_plan(plans["exp3"][2], proto2)
    assert info.value.field == "task.parameters.target_y"
    assert T._warm_start(proto2, proto2.task, problem2, exp3) is exp3
    flipped = plan_file.loads(_edit(_flip_torques)(plan_file.dumps(exp3)), "flipped")
    assert T._warm_start(proto2, proto2.task, problem2, flipped) is None
    # the grid's names that the task does not have are not asked for (the finger has no μ_s)
    assert set(plan_check.GRID_WARM) - {"target"} <= set(problem2.task.params.names)


# ------------------------------------------------------------------------------ the plan cache
@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setattr(plan_cache, "CACHE_DIR", folder)
    return folder


def test_a_corrupted_cached_plan_is_not_what_a_sweep_uses(plans, cache, monkeypatch, repo):
    monkeypatch.chdir(repo)
    proto, _, path = plans["exp2"]
    spec = SP.SweepSpec("predict", 2, seed=proto.seed)
    key = W.prepare(proto, spec).plan_key
    cached = plan_cache.path(proto.name, key)
    cached.parent.mkdir(parents=True)
    cached.write_text(_edit(_flip_torques)(path.read_text()))
    assert W.prepare(proto, spec).plan_text is None            # not used: planned on a worker
    cached.write_text(path.read_text())
    assert W.prepare(proto, spec).plan_text is not None


def test_lab_runs_plan_step_plans_again_over_a_corrupted_cached_plan(plans, cache, tmp_path,
                                                                     monkeypatch):
    """`lab run`'s plan step reuses a cached plan only through the gate (against the task as
    planned: calibrated): an edited one is planned again and replaced; the good one reused."""
    import dataclasses

    from lab.procedure import runner as R
    from lab.procedure import steps as S

    proto, problem, path = plans["exp2"]
    proto = dataclasses.replace(proto, steps=tuple(s for s in proto.steps
                                                   if s.name in ("friction", "plan")))
    good = plan_file.load(path)
    calls = []

    def solve(*args, **kwargs):
        calls.append(1)
        return plan_file.load(path)
    monkeypatch.setattr(plan_check, "plan", solve)
    monkeypatch.setattr(S, "PlanningProblem", lambda *a, **k: problem)
    task = preflight.calibrated_task(proto)[1]
    key = plan_cache.key(proto.robot, task, proto.solver, W.plan_seed(proto))
    cached = plan_cache.path(proto.name, key)
    cached.parent.mkdir(parents=True)
    cached.write_text(_edit(_stored_dynamics)(path.read_text()))
    R.Runner(proto, runs_dir=tmp_path / "runs", quiet=True).run()
    assert len(calls) == 1                                     # planned again
    assert plan_file.load(cached).residuals == good.residuals  # and replaced
    runner = R.Runner(proto, runs_dir=tmp_path / "runs2", quiet=True)
    runner.run()
    assert len(calls) == 1 and runner.plan.residuals == good.residuals   # reused
