"""`lab run` end to end on the simulated rig, and the ways a run must stop (issue: lab run)."""
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from drivers.faults import EmergencyStop
from lab.logs.recorder import read_recording
from lab.procedure.runner import Runner
from lab.procedure.summary import RunAborted
from lab.protocol import protocol as P

pytestmark = pytest.mark.slow


def _short_protocol(tmp_path, repo, **edits):
    data = yaml.safe_load((repo / "protocols" / "exp3.yaml").read_text())
    data["steps"] = ["friction", "plan",
                     {"time_scaling": {"ladder": [2.0, 1.0],
                                       "max_tracking_error_rad": edits.pop("limit", [0.5])}},
                     {"execute": {"repetitions": edits.pop("repetitions", 2)}}]
    data.update(edits)
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data))
    return P.load(path)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory, repo):
    """One short run on the sim rig (two rungs, two repetitions), shared by the tests below;
    with summary.json as written (a test moves it away)."""
    tmp_path = tmp_path_factory.mktemp("short")
    proto = _short_protocol(tmp_path, repo)
    summary = Runner(proto, runs_dir=tmp_path / "runs", quiet=True).run()
    run_dir = tmp_path / "runs" / summary.run_dir.split("/")[-1]
    return summary, run_dir, json.loads((run_dir / "summary.json").read_text())


def test_short_protocol_end_to_end_and_report_from_mcap(short_run, repo):
    summary, run_dir, _ = short_run
    assert summary.status == "completed"
    for name in ("protocol.yaml", "calibration.yaml", "plan.plan.json", "summary.json",
                 "time_scaling_k2.00.mcap", "time_scaling_k1.00.mcap",
                 "execute_rep01.mcap", "execute_rep02.mcap"):
        assert (run_dir / name).is_file(), name
    doc = json.loads((run_dir / "summary.json").read_text())
    assert len(doc["repetitions"]) == 2
    for rep in doc["repetitions"]:
        # the block lands inside the ±10 cm window around the target
        assert rep["within_target"], rep
        assert rep["error_m"] < 0.10
        # the measured push is of the size the plan predicts
        assert rep["impulse_measured_Ns"] == pytest.approx(rep["impulse_plan_Ns"], rel=0.35)
    assert doc["calibration"]["mu_s"] == 0.13
    # every byte path: CAN frames both ways, joint states, F/T samples, the outcome
    rec = read_recording(run_dir / "execute_rep01.mcap")
    topics = {t for t, _, _ in rec.messages}
    assert {"/can/tx", "/can/rx", "/joint_states", "/controller/reference", "/ft/wrench",
            "/outcome", "/events"} <= topics
    assert {"/tf", "/scene", "/robot_description"} <= topics      # 3D replay: test_replay3d.py
    assert rec.complete and "plan.json" in rec.attachments and rec.metadata["run"]["step"] == "execute"
    # the report is made from the MCAP files alone
    (run_dir / "plan.plan.json").unlink()
    (run_dir / "summary.json").rename(run_dir / "summary.moved")
    r = subprocess.run([sys.executable, "-m", "lab.cli", "report", str(run_dir)],
                       capture_output=True, text=True, cwd=repo, timeout=300)
    assert r.returncode == 0, r.stderr
    html = list(run_dir.glob("report/*.html"))
    assert html and "data:image/png;base64" in html[0].read_text()


def test_run_json_is_one_object_on_stdout_equal_to_summary_json(tmp_path, repo):
    """`lab run --json`: stdout holds one JSON object, summary.json's document (issue 25), with
    the run's outcome (inside, error_m) computed from its repetitions; progress on stderr."""
    proto = _short_protocol(tmp_path, repo, repetitions=2)
    path = tmp_path / "json.yaml"
    path.write_text(yaml.safe_dump(proto.to_dict()))
    r = subprocess.run([sys.executable, "-m", "lab.cli", "run", str(path), "--json", "--quiet",
                        "--runs-dir", str(tmp_path / "runs")], capture_output=True, text=True,
                       cwd=repo, timeout=900, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)                 # the whole of stdout: exactly one object
    assert "inside the window" in r.stderr and "run complete" in r.stderr
    on_disk = json.loads((tmp_path / "runs" / doc["run_dir"].split("/")[-1] / "summary.json")
                         .read_text())
    assert doc == on_disk
    errs = np.array([rep["error_m"] for rep in doc["repetitions"]])
    assert len(errs) == 2 and doc["status"] == "completed"
    assert doc["inside"] == sum(rep["within_target"] for rep in doc["repetitions"])
    assert doc["error_m"]["mean"] == pytest.approx(errs.mean())
    assert doc["error_m"]["std"] == pytest.approx(errs.std(ddof=1))


def test_failing_time_scaling_step_stops_the_protocol(tmp_path, repo):
    proto = _short_protocol(tmp_path, repo, limit=[1e-5])
    runner = Runner(proto, runs_dir=tmp_path / "runs", quiet=True)
    with pytest.raises(RunAborted, match="time scaling stopped at k = 2"):
        runner.run()
    doc = json.loads((runner.run_dir / "summary.json").read_text())
    assert doc["status"] == "aborted" and doc["repetitions"] == []
    assert not list(runner.run_dir.glob("execute_*.mcap"))


def test_estop_during_a_repetition_keeps_earlier_ones(tmp_path, repo):
    proto = _short_protocol(tmp_path, repo, repetitions=3)
    proto = P.from_mapping({**yaml.safe_load(open(proto.path)),
                            "steps": ["friction", "plan", {"execute": {"repetitions": 3}}]},
                           str(proto.path), proto.path)
    def on_cycle(runner, step, i):
        if step == "execute" and i == 300 and len(runner.summary.repetitions) == 1:
            runner.rig.estop("test e-stop")

    runner = Runner(proto, runs_dir=tmp_path / "runs", quiet=True, on_cycle=on_cycle)
    with pytest.raises(EmergencyStop):
        runner.run()
    doc = json.loads((runner.run_dir / "summary.json").read_text())
    assert doc["status"] == "estop" and len(doc["repetitions"]) == 1
    first = read_recording(runner.run_dir / "execute_rep01.mcap")
    assert first.complete and any(t == "/outcome" for t, _, _ in first.messages)
    partial = read_recording(runner.run_dir / "execute_rep02.mcap")
    kinds = [m.get("kind") for t, _, m in partial.messages if t == "/events"]
    assert "estop" in kinds
    # after the e-stop only the safe sequence left the host — damping (Kp = 0, τ_ff = 0), then
    # exit motor mode on every drive — and the trajectory's commands stopped within one cycle
    from drivers.mit_protocol import special_frame_kind, unpack_command
    from lab.rig.buses import bus_config
    model = bus_config(runner.robot_model, proto.rig, proto.controller.rate_hz,
                       "virtual")[0].drives[0].model
    tx = [(lt, m["id"], bytes.fromhex(m["data"])) for t, lt, m in partial.messages
          if t == "/can/tx"]

    def is_safe(data):
        if special_frame_kind(data) == "exit_motor_mode":
            return True
        cmd = unpack_command(data, model) if special_frame_kind(data) is None else None
        return cmd is not None and cmd.kp <= model.kp_step and abs(cmd.torque) <= model.t_step
    last_cmd = max(i for i, (_, _, d) in enumerate(tx) if not is_safe(d))
    tail = tx[last_cmd + 1:]
    assert tail and all(is_safe(d) for _, _, d in tail)
    assert {i for _, i, d in tail if special_frame_kind(d) == "exit_motor_mode"} == set(
        proto.rig.drive_ids)
    assert tail[0][0] - tx[last_cmd][0] <= 1_000_000          # within one 1 ms cycle
    t_stop = min(lt for t, lt, m in partial.messages if t == "/events" and m.get("kind") == "estop")
    assert tx[-1][0] <= t_stop
    assert not (runner.run_dir / "execute_rep03.mcap").exists()


def _same(a, b, what):
    if isinstance(a, bool) or isinstance(b, (bool, np.bool_)):
        assert bool(a) == bool(b), what
    elif isinstance(a, (int, float)):
        assert float(b) == pytest.approx(float(a), rel=1e-9, abs=1e-12), what
    else:
        assert str(a) == str(b), what


def test_summary_json_and_csvs_agree_on_every_shared_name(short_run, tmp_path):
    """One name, one number: every field summary.json shares with the report's CSVs (and the
    pairs spelled differently) holds the same value, as the report computes it from the MCAP
    files alone."""
    import pandas as pd

    from lab.report import build_report
    _, run_dir, doc = short_run
    rep = build_report([run_dir], tmp_path / "report")
    reps = pd.read_csv(rep.csv["repetitions"]).set_index("repetition", drop=False)
    joints = [c[len("max_err_"):-len("_rad")] for c in reps.columns if c.startswith("max_err_")]
    shared = set()
    for r in doc["repetitions"]:
        row = reps.loc[r["repetition"]]
        names = set(r) & set(reps.columns)
        shared |= names
        for name in names:
            _same(r[name], row[name], f"repetition {r['repetition']}: {name}")
        _same(r["final_position"][0], row["final_x"], "final_x")
        _same(r["final_position"][1], row["final_y"], "final_y")
        _same(r["mcap"], row["file"], "file")
        for j, e in zip(joints, r["max_tracking_error_per_joint_rad"], strict=True):
            _same(e, row[f"max_err_{j}_rad"], f"max_err_{j}_rad")
    assert {"error_m", "within_target", "peak_force_N", "impulse_measured_Ns",
            "impulse_plan_Ns", "max_tracking_error_rad"} <= shared
    lad = pd.read_csv(rep.csv["time_scaling"]).set_index("k", drop=False)
    assert sorted(lad.index) == sorted(t["k"] for t in doc["time_scaling"])
    for t in doc["time_scaling"]:
        names = set(t) & set(lad.columns)
        assert {"k", "max_tracking_error_rad"} <= names
        for name in names:
            _same(t[name], lad.loc[t["k"], name], f"k = {t['k']}: {name}")
        for j, e in zip(joints, t["max_tracking_error_per_joint_rad"], strict=True):
            _same(e, lad.loc[t["k"], f"max_err_{j}_rad"], f"k = {t['k']}: max_err_{j}_rad")
    s = pd.read_csv(rep.csv["summary"]).iloc[0]
    errs = [r["error_m"] for r in doc["repetitions"]]
    _same(doc["protocol"], s["protocol"], "protocol")
    _same(len(doc["repetitions"]), s["repetitions"], "repetitions")
    _same(sum(r["within_target"] for r in doc["repetitions"]), s["success_count"], "success")
    _same(np.mean(errs), s["error_mean_m"], "error_mean_m")
    _same(doc["inside"], s["success_count"], "inside")
    _same(doc["error_m"]["mean"], s["error_mean_m"], "error_m.mean")
    _same(np.mean([r["impulse_measured_Ns"] for r in doc["repetitions"]]),
          s["impulse_measured_mean_Ns"], "impulse_measured_mean_Ns")
