"""The identify → re-plan loop and the run-to-run baseline (issue 25, lab.procedure.iterate):
the loop's bookkeeping on stub runs (cheap), and end to end on the simulated rig under a reality
with known parameters: identification recovers them within their intervals, the reality never
reaches the planner, the next plan uses what was identified."""
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from lab.procedure import iterate as it
from lab.protocol import protocol as P


def _exp3(repo):
    return P.load(repo / "protocols" / "exp3.yaml")


def _summary(run_dir, finals):
    return {"run_dir": str(run_dir), "status": "completed",
            "repetitions": [{"final_position": list(f), "within_target": None} for f in finals]}


def test_judged_measures_against_the_requested_target(repo):
    proto = _exp3(repo)
    target, window, normal = it.requested(proto)
    assert np.allclose(normal, [0.0, -1.0]) and window == proto.task.window
    short = target - 0.05 * normal                      # 5 cm short along the push
    wide = target + np.array([0.12, 0.0])               # 12 cm sideways: outside ±10 cm
    j = it.judged(_summary("r", [short, wide]), target, window, normal)
    assert j["errors_m"] == pytest.approx([0.05, 0.12])
    assert j["along_m"] == pytest.approx([-0.05, 0.0])
    assert j["inside"] == 1 and j["repetitions"] == 2
    assert j["error_m"]["mean"] == pytest.approx(0.085)
    assert j["error_m"]["std"] == pytest.approx(np.std([0.05, 0.12], ddof=1))


def test_loop_identifies_replans_and_shifts_the_baseline(repo, tmp_path):
    """Stub runs: the block always ends 80 % of the way asked for (a rig that is short by a
    fixed fraction); the model loop's calibration changes each iteration, the baseline asks for
    the mean shortfall more each time and ends closer."""
    proto = _exp3(repo)
    target, window, normal = it.requested(proto)
    start = np.asarray(proto.task.block.start, float)
    asked, calibrations, identified = [], [], []

    def run(p):
        asked.append(p.task.displacement)
        calibrations.append(str(p.calibration_path()))
        final = start + 0.8 * p.task.displacement * normal
        return _summary(tmp_path / f"run{len(asked)}", [final, final])

    def identify(run_dirs, cal):
        identified.append([str(d) for d in run_dirs])
        path = tmp_path / f"cal{len(identified)}.yaml"
        return path, {"parameters": {"mu_k": {"value": 0.1 + len(identified), "ci95": [0, 1],
                                              "unit": "1"}}}

    doc = it.iterate(proto, 2, run=run, identify=identify, log=lambda m: None)
    its = doc["iterations"]
    assert [e["iteration"] for e in its] == [0, 1, 2]
    d0 = proto.task.displacement
    # order: iteration 0, then per iteration the model run and the baseline run
    assert asked[0] == d0 and asked[1] == d0 and asked[3] == d0       # model runs: as asked
    assert asked[2] == pytest.approx(d0 + 0.2 * d0)                  # baseline 1: + shortfall
    assert asked[4] == pytest.approx(d0 + 0.2 * d0 + (d0 - 0.8 * asked[2]))
    assert calibrations[1].endswith("cal1.yaml") and calibrations[3].endswith("cal2.yaml")
    assert identified[0] == [str(tmp_path / "run1")] and identified[1] == [str(tmp_path / "run2")]
    assert its[0]["error_m"]["mean"] == pytest.approx(0.2 * d0)
    assert its[0]["baseline"]["run_dir"] == its[0]["run_dir"]         # iteration 0 is shared
    b1, b2 = its[1]["baseline"]["error_m"]["mean"], its[2]["baseline"]["error_m"]["mean"]
    assert b1 == pytest.approx(abs(d0 - 0.8 * asked[2])) and b2 < b1 < its[0]["error_m"]["mean"]
    assert its[1]["identified"]["mu_k"]["value"] == 1.1
    assert its[1]["calibration_written"].endswith("cal1.yaml")
    assert doc["target"] == pytest.approx(target.tolist()) and doc["k"] == 2


def test_no_baseline_runs_only_the_model_loop(repo, tmp_path):
    proto = _exp3(repo)
    runs = []
    doc = it.iterate(proto, 1, run=lambda p: runs.append(p) or _summary(tmp_path, []),
                     identify=lambda d, c: (None, {"parameters": {}}), baseline=False,
                     log=lambda m: None)
    assert len(runs) == 2 and doc["iterations"][1]["baseline"] is None
    assert doc["iterations"][1]["calibration"] == str(proto.calibration_path())  # none written


def test_a_run_that_does_not_complete_ends_the_loop_keeping_what_was_done(repo, tmp_path):
    """A fault in iteration 1's re-planned run (e.g. a drive's velocity out of range): the loop
    stops there, iteration 0 and the faulted one are in the document, nothing runs after."""
    proto = _exp3(repo)
    start = np.asarray(proto.task.block.start, float)
    normal = it.requested(proto)[2]
    runs = []

    def run(p):
        runs.append(p)
        s = _summary(tmp_path / f"run{len(runs)}", [start + 0.9 * p.task.displacement * normal])
        if len(runs) == 2:
            s.update(status="fault", message="[out_of_range] drive 'J4': reply velocity")
            s["repetitions"].append({"final_position": None})     # the repetition it stopped
        return s

    doc = it.iterate(proto, 2, run=run, identify=lambda d, c: (None, {"parameters": {}}),
                     log=lambda m: None)
    assert len(runs) == 2                                         # no baseline, no iteration 2
    assert [e["iteration"] for e in doc["iterations"]] == [0, 1]
    assert doc["iterations"][1]["status"] == "fault"
    assert doc["iterations"][1]["repetitions"] == 1               # the one that ended
    assert doc["stopped"]["iteration"] == 1 and doc["stopped"]["loop"] == "identify + re-plan"
    assert "out_of_range" in doc["stopped"]["message"]
    full = it.iterate(proto, 1, run=lambda p: _summary(tmp_path / "ok", []),
                      identify=lambda d, c: (None, {"parameters": {}}), log=lambda m: None)
    assert full["stopped"] is None


# ------------------------------------------------------------------ end to end (slow)
#: the reality of the end-to-end test: what identify must find (with planners.tasks.drive's
#: v_ε = 0.05 rad/s the re-plan under the identified 0.5 N·m ended at max_iterations)
MU_K_RATIO, COULOMB, TORQUE_ERROR, LATENCY_STEPS = 0.8, 0.5, -0.05, 2


@pytest.fixture(scope="module")
def loop(tmp_path_factory, repo):
    tmp = tmp_path_factory.mktemp("iterate")
    data = yaml.safe_load((repo / "protocols" / "exp3.yaml").read_text())
    data["steps"] = ["friction", "plan",
                     {"time_scaling": {"ladder": [2.0, 1.0], "max_tracking_error_rad": [0.5]}},
                     {"execute": {"repetitions": 3}}]            # no randomization of μ, m
    (tmp / "short.yaml").write_text(yaml.safe_dump(data))
    (tmp / "reality.yaml").write_text(yaml.safe_dump({
        "description": "test: known kinetic friction and drives",
        "floor": {"mu_k_ratio": MU_K_RATIO},
        "drives": {"coulomb": [COULOMB], "torque_error": [TORQUE_ERROR],
                   "latency_steps": LATENCY_STEPS}}))
    r = subprocess.run([sys.executable, "-m", "lab.cli", "run", str(tmp / "short.yaml"),
                        "--reality", str(tmp / "reality.yaml"), "--iterate", "1",
                        "--no-baseline", "--json", "--quiet", "--runs-dir", str(tmp / "runs")],
                       capture_output=True, text=True, cwd=repo, timeout=3000,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout), data




@pytest.mark.slow
def test_identification_recovers_the_realitys_parameters(loop):
    doc, data = loop
    found = doc["iterations"][1]["identified"]
    mu_k = MU_K_RATIO * 0.13                        # the calibration's μ_s, the world's
    lo, hi = found["mu_k"]["ci95"]
    # the interval is statistical; the lock-step world is nearly noise-free (it came out
    # ±4e-6 wide around 0.103964 for 0.104): pybullet's contact solver itself is allowed 1 %
    assert lo - 0.01 * mu_k <= mu_k <= hi + 0.01 * mu_k, found["mu_k"]
    assert abs(found["mu_k"]["value"] - mu_k) <= 0.1 * mu_k             # the target
    for j in data["robot"]["actuated_joints"]:
        s = found[f"torque_scale.{j}"]
        assert s["ci95"][0] - 0.01 <= 1 + TORQUE_ERROR <= s["ci95"][1] + 0.01, (j, s)
        c = found[f"joint_coulomb.{j}"]
        assert abs(c["value"] - COULOMB) <= 0.1 * COULOMB, (j, c)
    lat = found["latency_s"]
    assert abs(lat["value"] - LATENCY_STEPS * 1e-3) <= 1e-3, lat          # the issue's ±1 ms
    assert lat["ci95"][0] - 2e-4 <= LATENCY_STEPS * 1e-3 <= lat["ci95"][1] + 2e-4, lat


@pytest.mark.slow
def test_the_reality_never_reaches_the_planner_and_the_next_plan_uses_what_was_found(loop):
    from pathlib import Path

    from planners import plan as plan_file
    doc, _ = loop
    its = doc["iterations"]
    first = plan_file.load(Path(its[0]["run_dir"]) / "plan.plan.json")
    params = first.task["parameters"]
    assert params["mu_s"] == 0.13 and params["mu_k"] == 0.13     # the calibration's, not 0.104
    assert all(params[k] == 1.0 for k in params if k.startswith("drive_scale"))
    second = plan_file.load(Path(its[1]["run_dir"]) / "plan.plan.json")
    cal = yaml.safe_load(Path(its[1]["calibration_written"]).read_text())
    assert second.task["parameters"]["mu_k"] == pytest.approx(cal["mu_k"])
    assert [second.task["parameters"][f"drive_scale_{i}"] for i in range(5)] == \
        pytest.approx(cal["torque_scale"])
    assert cal["mu_k"] == pytest.approx(its[1]["identified"]["mu_k"]["value"], abs=1e-6)
    assert len(its) == 2 and all(set(e) >= {"error_m", "inside", "repetitions", "parameters",
                                            "baseline"} for e in its)
