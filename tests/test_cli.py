"""`lab plan` end to end as a user runs it: JSON on stdout, exit codes, errors without tracebacks."""
import json
import subprocess
import sys

import pytest
import yaml


def _lab(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lab.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_plan_json(tmp_path, repo):
    out = tmp_path / "exp3.plan.json"
    r = _lab("plan", "protocols/exp3.yaml", "--json", "--out", str(out), cwd=repo)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    for key in ("status", "iterations", "build_time_s", "solve_time_s", "objective", "residuals",
                "final_object_position", "target", "within_target", "contact_stages", "plan_path"):
        assert key in doc
    assert set(doc["residuals"]) >= {"dynamics", "complementarity", "restitution", "friction", "min_gap"}
    assert doc["status"] == "solved" and doc["within_target"] is True
    assert doc["plan_path"] == str(out) and out.is_file()
    from planners import plan as plan_file
    assert plan_file.load(out, require_usable=True).contact_stages == doc["contact_stages"]


def test_bad_protocol_exits_2_with_file_and_field(tmp_path, repo):
    data = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    data["task"]["block"]["mass"] = -1.0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    r = _lab("plan", str(bad), "--json", cwd=repo)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert str(bad) in r.stderr and "task.block.mass" in r.stderr and "between" in r.stderr
    assert r.stdout == ""


def test_plan_mcap_of_a_planar_task_is_bad_input_before_the_solve(tmp_path, repo):
    """The 3D replay draws the arm tasks (every one: block, ball, door); a planar task is
    refused with the flag named, before planning and before any file is written."""
    out = tmp_path / "finger.mcap"
    r = _lab("plan", "protocols/finger_ellipse.yaml", "--mcap", str(out), cwd=repo)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--mcap" in r.stderr and "planar" in r.stderr and "building" not in r.stderr
    assert not out.exists()


@pytest.mark.slow
def test_unreachable_target_exits_nonzero_and_plan_not_usable(tmp_path, repo):
    data = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    data["task"]["displacement"] = 4.3      # the target 4.965 m out: on the table (±5 m), too far
    data["solver"]["restarts"] = 1
    far = tmp_path / "far.yaml"
    far.write_text(yaml.safe_dump(data))
    out = tmp_path / "far.plan.json"
    r = _lab("plan", str(far), "--json", "--out", str(out), cwd=repo)
    assert r.returncode == 1
    doc = json.loads(r.stdout)
    assert doc["status"] != "solved" and doc["within_target"] is False
    assert doc["residuals"]["dynamics"] is not None
    from planners import plan as plan_file
    from planners.plan import PlanError
    with pytest.raises(PlanError):
        plan_file.load(out, require_usable=True)


def test_run_with_bad_protocol_fails_before_any_motion(tmp_path, repo):
    data = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    data["steps"][3] = {"time_scaling": {"ladder": [4.0, 2.0]}}      # must end at k = 1
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    runs = repo / "data" / "runs"
    before = set(runs.iterdir()) if runs.is_dir() else set()
    r = _lab("run", str(bad), "--quiet", cwd=repo)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(bad) in r.stderr and "steps[3].time_scaling.ladder" in r.stderr
    assert "k = 1" in r.stderr
    after = set(runs.iterdir()) if runs.is_dir() else set()
    assert after == before                       # no run folder, no rig, nothing moved
