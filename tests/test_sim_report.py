"""`lab sim --out DIR` writes a folder a person can open (plan, summary, time series, figures,
report.html), and `lab report DIR` rebuilds the page from those files alone."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lab.sim import sim_report
from planners import plan as plan_file

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "tests" / "data" / "exp2_v1.plan.json"


def lab(*args):
    return subprocess.run([sys.executable, "-m", "lab.cli", *args], cwd=ROOT,
                          capture_output=True, text=True)


@pytest.mark.slow
def test_sim_folder_and_its_report(tmp_path):
    out = tmp_path / "exp2-sim"
    # a cio-plan/1 file predates the physics check (issue 22): tracked with --no-check
    r = lab("sim", "protocols/exp2.yaml", "--plan", str(PLAN), "--no-check", "--out", str(out),
            "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    saved = json.loads((out / sim_report.SUMMARY).read_text())
    assert saved["final_object_pose"] == pytest.approx(doc["final_object_pose"])
    assert doc["within_target"] and doc["task"] == "push_block"
    # the series hold the measured object: its last sample is the final pose printed
    series = pd.read_parquet(out / sim_report.SERIES)
    assert {"t", "q_0", "q_ref_0", "tau_0", "normal_force", "object_0", "object_1"} <= set(series)
    assert series["object_1"].iloc[-1] == pytest.approx(doc["final_object_pose"][1], abs=2e-3)
    # the contact the plan predicts shows up in the simulated force
    plan = plan_file.load(out / sim_report.PLAN)
    assert series["normal_force"].max() > 0.5 * plan.lam.max()
    for png in ("contact.png", "object_path.png", "joints.png"):
        assert (out / png).stat().st_size > 10_000, png      # a drawn figure, not a blank
    page = (out / sim_report.PAGE).read_text()
    assert page.count("<img") == 3 and "Achieved" in page
    # rebuilt from the files alone
    (out / sim_report.PAGE).unlink()
    r = lab("report", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    assert Path(r.stdout.strip()) == out / sim_report.PAGE and (out / sim_report.PAGE).exists()


def test_sim_out_that_is_a_file_is_refused_before_anything(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = lab("sim", "protocols/exp2.yaml", "--plan", str(PLAN), "--out", str(blocker / "d"))
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr


def test_series_of_an_outcome_names_every_joint_and_object_coordinate():
    class Out:
        t = np.arange(3) * 0.01
        q = q_ref = tau = np.zeros((3, 2))
        normal_force = normal_force_measured = np.ones(3)
        object_pose = np.arange(9.0).reshape(3, 3)
    s = sim_report.series(Out())
    assert set(s) == {"t", "normal_force", "normal_force_measured", "q_0", "q_1", "q_ref_0",
                      "q_ref_1", "tau_0", "tau_1", "object_0", "object_1", "object_2"}
    assert s["object_2"].tolist() == [2.0, 5.0, 8.0]
