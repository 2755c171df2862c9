"""`lab plan --json` reports the solver, whether the compiled structure was reused, and timing."""
import json
import subprocess
import sys

import pytest
import yaml


def _lab(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lab.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_plan_json_reports_solver_cached_structure_and_timing(tmp_path, repo):
    first, second = tmp_path / "a.plan.json", tmp_path / "b.plan.json"
    r = _lab("plan", "protocols/exp3.yaml", "--json", "--out", str(first), cwd=repo)
    assert r.returncode == 0, r.stderr
    # a re-plan of the same structure from the first plan: no compile, a warm re-solve
    r = _lab("plan", "protocols/exp3.yaml", "--json", "--warm", str(first), "--out", str(second),
             cwd=repo)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["status"] == "solved"                        # existing keys stay
    assert doc["solver"] == "ipopt"
    assert doc["cached_structure"] is True
    t = doc["timing"]
    assert t["build_s"] == doc["build_time_s"] and t["solve_s"] == doc["solve_time_s"]
    assert t["per_iteration_ms"] == pytest.approx(1e3 * t["solve_s"] / doc["iterations"])
    assert doc["iterations"] < 200                          # warm, not a cold homotopy


def test_unknown_solver_method_exits_2(tmp_path, repo):
    data = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    data["solver"]["method"] = "forces"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    r = _lab("plan", str(bad), "--json", cwd=repo)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "solver.method" in r.stderr
    assert r.stdout == ""
