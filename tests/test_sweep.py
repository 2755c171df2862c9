"""`lab sweep` (issue 13): rows on Dask, resumable Parquet table, worker kill, --scheduler,
bad --vary, grid warm starts, multi-start, figures and the predicted band of a run."""
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from lab.protocol import protocol as P
from lab.sweep import sweep as W
from lab.sweep import sweep_spec as SP
from lab.sweep import sweep_table as ST
from planners.schema import ConfigError

VENV_BIN = Path(sys.executable).parent


# ------------------------------------------------------------------------------ fast: --vary
@pytest.mark.parametrize("text, mode, field, words", [
    ("friction=0.1:0.2", "predict", "friction", "allowed: mu_s"),
    ("mu_s=0.2:0.1", "predict", "mu_s", "LO 0.2 > HI 0.1"),
    ("mass=a:2", "predict", "mass", "must be numbers"),
    ("displacement=0.4:0.7:0", "grid", "displacement", "STEPS 0 < 1"),
    ("displacement=0.4:0.7:x", "grid", "displacement", "not a whole number"),
    ("displacement=0.4:0.7", "grid", "displacement", "needs LO:HI:STEPS"),
    ("mu_s=-1:0.2", "predict", "mu_s", "outside the allowed range"),
    ("offset_x=0:0.1", "grid", "offset_x", "not a field of mode grid"),
    ("mu_s=0.1:0.2:3", "multistart", "mu_s", "not a field of mode multistart"),
    ("mu_s", "predict", "mu_s", "FIELD=LO:HI"),
])
def test_bad_vary_names_the_field(text, mode, field, words):
    with pytest.raises(ConfigError) as exc:
        SP.parse_vary([text], mode)
    assert exc.value.field == field and words in str(exc.value)
    assert str(exc.value).startswith(f"--vary: field '{field}'")


def test_points_rows_seeds_and_perturbations(repo):
    proto = P.load(repo / "protocols" / "exp2.yaml")
    vary = SP.parse_vary(["mu_s=0.10:0.16:3", "mass=1.2:1.6"], "predict")
    spec = SP.SweepSpec("predict", 4, vary, proto.seed)
    assert [p["mu_s"] for p in spec.points()] == pytest.approx([0.10, 0.13, 0.16])
    assert spec.rows == 12
    spreads = SP.execute_spreads(proto)
    assert spreads.placement == 0.005 and spreads.force_noise == 0.5      # execute + sim noise
    perts = [spec.perturbation(r, spreads, 0.13, 1.4, spec.points()[r // 4]) for r in range(12)]
    assert [p.mu_s for p in perts] == pytest.approx([0.10] * 4 + [0.13] * 4 + [0.16] * 4)
    masses = np.array([p.mass for p in perts])
    assert np.all((masses >= 1.2) & (masses <= 1.6)) and len(set(masses)) == 12
    offsets = np.array([p.offset for p in perts])
    assert np.all(np.abs(offsets) <= 0.005) and np.abs(offsets).max() > 0.0005
    # a row's world depends on its id only, not on how many rows the sweep has
    bigger = SP.SweepSpec("predict", 8, vary, proto.seed)
    assert bigger.perturbation(5, spreads, 0.13, 1.4, {"mu_s": 0.1}) == \
        spec.perturbation(5, spreads, 0.13, 1.4, {"mu_s": 0.1})
    grid = SP.SweepSpec("grid", 1, SP.parse_vary(["displacement=0.4:0.7:4", "length=0.2:0.25:2"],
                                                 "grid"))
    assert grid.rows == 8
    task = SP.point_task(proto.task, grid.points()[7])
    assert task.displacement == pytest.approx(0.7) and task.block.size[0] == pytest.approx(0.25)
    assert task.block.size[1:] == proto.task.block.size[1:]


def _lab(*args, cwd, timeout=300, env=None):
    return subprocess.run([sys.executable, "-m", "lab.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=env)


def test_cli_bad_vary_exits_2_before_any_folder_or_cluster(tmp_path, repo):
    sweeps = tmp_path / "sweeps"
    r = _lab("sweep", "protocols/exp2.yaml", "--mode", "grid", "--vary", "mass=1.0:2.0:3",
             "--vary", "mu_s=0.2:0.1:3", "--sweeps-dir", str(sweeps), "--json", cwd=repo)
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stdout == ""
    assert "--vary: field 'mu_s'" in r.stderr and "LO 0.2 > HI 0.1" in r.stderr
    assert not sweeps.exists()


# ------------------------------------------------------------------------------ on a cluster
@pytest.fixture(scope="module")
def client():
    with W.connect(workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def exp3(repo):
    return P.load(repo / "protocols" / "exp3.yaml")


def _ids(folder):
    import pyarrow.parquet as pq
    return pq.read_table(folder / ST.RESULTS, columns=["row"])["row"].to_pylist()


@pytest.fixture(scope="module")
def predict_sweep(client, exp3, tmp_path_factory):
    """exp3 predicted over 8 rows while one worker process is killed mid-task."""
    sweeps = tmp_path_factory.mktemp("sweeps")
    sweep = W.prepare(exp3, SP.SweepSpec("predict", 8, seed=exp3.seed))
    seen, killed = [], {}

    def on_row(c, row):
        seen.append(row.row)
        if not killed:
            busy = {w: keys for w, keys in c.processing().items() if keys}
            if busy:
                addr, keys = next(iter(busy.items()))
                pid = c.run(os.getpid, workers=[addr])[addr]
                os.kill(pid, signal.SIGKILL)
                killed.update(addr=addr, pid=pid, keys=list(keys))
    session = W.run(sweep, sweeps_dir=sweeps, client=client, quiet=True, on_row=on_row,
                    flush_every=1)
    return sweep, session, seen, killed


@pytest.mark.slow
def test_worker_killed_mid_task_loses_and_duplicates_no_row(predict_sweep, client):
    sweep, session, seen, killed = predict_sweep
    assert killed and killed["keys"], "a worker with a task in hand was killed"
    assert sorted(seen) == list(range(8))                  # every row arrived exactly once
    assert session.computed == 8 and session.lost == 0
    assert sorted(_ids(session.folder)) == list(range(8))
    assert killed["pid"] not in set(client.run(os.getpid).values())       # a new process
    df = ST.Table(session.folder).read()
    assert (df["status"] == "ok").all()
    assert df["worker"].nunique() >= 2


@pytest.mark.slow
def test_predict_statistics_and_resume(predict_sweep, client, exp3):
    sweep, session, _, _ = predict_sweep
    folder = session.folder
    assert (folder / "protocol.yaml").is_file() and (folder / "sweep.yaml").is_file()
    assert yaml.safe_load((folder / "sweep.yaml").read_text())["samples"] == 8
    df = ST.Table(folder).read()
    doc = ST.summarize(folder, session)
    err = df["error_m"].to_numpy()
    assert doc["samples"] == 8 and doc["done"] == 8 and doc["failed"] == 0
    assert doc["error_m"]["mean"] == pytest.approx(err.mean())
    assert doc["error_m"]["p95"] == pytest.approx(np.percentile(err, 95))
    assert doc["p_inside_window"] == pytest.approx(df["within_target"].mean())
    # the world of each row is the execute step's randomisation around μ_s, m
    assert np.all(np.abs(df["mu_s"] - 0.13) <= 0.01 + 1e-12)
    assert np.all(np.abs(df["offset_x"]) <= 0.005) and df["mu_s"].nunique() == 8
    # physics: the plan is reproduced within the window, the impulse close to ∫λ dt
    assert err.max() < 0.10 and np.all(np.abs(df["impulse_ratio"] - 1) < 0.35)
    # the same definition finds the same folder and computes nothing
    again = W.run(W.prepare(exp3, SP.SweepSpec("predict", 8, seed=exp3.seed)),
                  sweeps_dir=folder.parent, client=client, quiet=True)
    assert again.folder == folder and again.computed == 0
    # `lab run --predict` hands over its plan and cache key: the same sweep, the same folder
    from lab.planning import plan_cache, plan_check
    plan = plan_cache.load(exp3.name, sweep.plan_key,
                           check=plan_check.gate(exp3, W.planned_task(exp3)))
    handed = W.prepare(exp3, SP.SweepSpec("predict", 8, seed=exp3.seed), plan=plan,
                       plan_key=sweep.plan_key)
    assert handed.hash == sweep.hash
    # a stop that lost rows 1, 4, 6: only those are recomputed, to the same values (pure)
    import pyarrow as pa
    import pyarrow.parquet as pq
    kept = df[~df["row"].isin([1, 4, 6])]
    pq.write_table(pa.Table.from_pandas(kept, schema=ST.Table(folder).schema,
                                        preserve_index=False), folder / ST.RESULTS)
    resumed = W.run(sweep, resume=str(folder), client=client, quiet=True)
    assert resumed.computed == 3 and sorted(_ids(folder)) == list(range(8))
    after = ST.Table(folder).read()
    np.testing.assert_allclose(after["error_m"], df["error_m"], atol=1e-9)
    # --resume of a folder that holds another definition is refused
    with pytest.raises(ConfigError, match="another sweep definition"):
        W.run(W.prepare(exp3, SP.SweepSpec("predict", 9)), resume=str(folder), client=client)


@pytest.mark.slow
def test_grid_replans_warm_from_the_neighbour(client, exp3, tmp_path):
    vary = SP.parse_vary(["displacement=0.40:0.44:2"], "grid")
    sweep = W.prepare(exp3, SP.SweepSpec("grid", 1, vary, exp3.seed))
    session = W.run(sweep, sweeps_dir=tmp_path, client=client, quiet=True)
    df = ST.Table(session.folder).read().set_index("point")
    assert list(df["displacement"]) == pytest.approx([0.40, 0.44])
    assert (df["plan_status"] == "solved").all()
    assert not df.loc[0, "plan_warm"] and df.loc[1, "plan_warm"]    # the root is the protocol's
    assert df.loc[1, "target_y"] - df.loc[0, "target_y"] == pytest.approx(-0.04)
    assert df.loc[1, "planned_y"] == pytest.approx(df.loc[1, "target_y"], abs=0.02)
    assert (df["error_m"] < 0.10).all()
    doc = ST.summarize(session.folder)
    assert doc["plans"] == 2 and doc["plan_success_rate"] == 1.0
    # the root came from the plan cache (so may the second, from an earlier run): at most
    # the one worker that planned built one problem
    assert max(client.run(_problems_built).values()) <= 1


def _problems_built():
    from lab.sweep import sweep_tasks
    return len(sweep_tasks._PROBLEMS)


@pytest.mark.slow
def test_multistart_keeps_the_best_plan(client, exp3, tmp_path):
    sweep = W.prepare(exp3, SP.SweepSpec("multistart", 2, seed=exp3.seed))
    session = W.run(sweep, sweeps_dir=tmp_path, client=client, quiet=True)
    df = ST.Table(session.folder).read()
    assert list(df["seed"]) == [0, 1] and not df["plan_warm"].any()
    doc = ST.summarize(session.folder)
    solved = df[df["plan_status"] == "solved"]
    assert doc["plan_success_rate"] == pytest.approx(len(solved) / 2)
    assert len(solved) >= 1
    from planners import plan as plan_file
    best = plan_file.load(doc["best_plan"], require_usable=True)
    assert best.solver["objective"] == pytest.approx(solved["plan_objective"].min())
    assert max(client.run(_problems_built).values()) == 1     # restarts = 1: same structure


@pytest.mark.slow
def test_sweep_report_figures(predict_sweep, tmp_path, capsys):
    from lab import cli
    _, session, _, _ = predict_sweep
    assert cli.main(["report", str(session.folder), "--out", str(tmp_path / "rep")]) == 0
    html = Path(capsys.readouterr().out.strip().splitlines()[-1])
    assert html.is_file() and "data:image/png;base64" in html.read_text()
    names = {p.name for p in (tmp_path / "rep").glob("*.png")}
    assert {"predicted_error_histogram.png", "throughput_vs_workers.png"} <= names


# ------------------------------------------------------------------------------ --scheduler
@pytest.mark.slow
def test_cli_json_on_a_separately_started_scheduler(tmp_path, repo):
    env = {**os.environ, "PYTHONPATH": str(repo)}
    procs = []
    timer = None
    try:
        sched = subprocess.Popen([str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                                  "--port", "0", "--no-dashboard"], stderr=subprocess.PIPE,
                                 text=True, env=env, cwd=tmp_path)
        procs.append(sched)
        timer = threading.Timer(120, lambda: [p.kill() for p in procs])   # bound in time
        timer.start()
        address = None
        for line in sched.stderr:                         # blocks until the scheduler says
            if "Scheduler at:" in line:
                address = line.split("Scheduler at:")[1].strip()
                break
        assert address and address.startswith("tcp://127.0.0.1:")
        threading.Thread(target=sched.stderr.read, daemon=True).start()    # keep the pipe free
        procs.append(subprocess.Popen([str(VENV_BIN / "dask"), "worker", address, "--host",
                                       "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                                       "--no-dashboard"], env=env, cwd=repo,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        r = _lab("sweep", "protocols/exp3.yaml", "--mode", "predict", "--samples", "3",
                 "--scheduler", address, "--sweeps-dir", str(tmp_path / "sweeps"), "--json",
                 cwd=repo, env=env)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
        if timer is not None:
            timer.cancel()
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)                              # exactly one JSON object
    assert {"samples", "done", "failed", "error_m", "p_inside_window", "table",
            "workers"} <= set(doc)
    assert set(doc["error_m"]) == {"mean", "std", "p5", "p50", "p95"}
    assert doc["samples"] == 3 and doc["done"] == 3 and doc["failed"] == 0
    assert doc["workers"] == 1
    df = pd.read_parquet(doc["table"])
    assert sorted(df["row"]) == [0, 1, 2]
    assert doc["error_m"]["p50"] == pytest.approx(np.percentile(df["error_m"], 50))


# ------------------------------------------------------------------------------ a run's band
@pytest.mark.slow
def test_measured_repetitions_against_the_predicted_band(predict_sweep, exp3, tmp_path):
    from lab.logs.recorder import Recorder
    from lab.sweep.sweep_figures import predicted_overlay
    _, session, _, _ = predict_sweep
    df = ST.Table(session.folder).read()
    p5, p95 = np.percentile(df["error_m"], [5, 95])
    planned = np.array([df["planned_x"][0], df["planned_y"][0]])
    target = [df["target_x"][0], df["target_y"][0]]
    # five repetitions along the push (−y): three inside the band, one short of it, one far
    errors = [0.5 * (p5 + p95), p5 + 0.2 * (p95 - p5), p95 - 0.1 * (p95 - p5), 0.0, 0.08]
    run = tmp_path / "run"
    run.mkdir()
    for i, e in enumerate(errors, 1):
        rec = Recorder(run / f"execute_rep{i:02d}.mcap")
        final = planned + np.array([0.0, e])              # +y: short of the plan
        rec.log("/outcome", {"final_position": final.tolist(),
                             "planned_final_position": planned.tolist(), "target": target,
                             "window": 0.1, "error_m": e, "within_target": True}, 1000 * i)
        rec.close()
    png, verdict = predicted_overlay(run, session.folder / ST.RESULTS)
    assert png.is_file() and png.stat().st_size > 10_000
    assert verdict["band_m"] == pytest.approx([p5, p95])
    assert verdict["inside"] == [True, True, True, False, bool(p95 >= 0.08)]
    assert verdict["n"] == 5 and verdict["n_inside"] == sum(verdict["inside"])
    assert verdict["measured_along_m"] == pytest.approx([-e for e in errors])   # short: < 0
    assert "of 5 measured repetitions inside the predicted 90 % band" in verdict["text"]
    # without a table: the run's summary names the plan, a predict sweep of that plan is found
    key = W.prepare(exp3, SP.SweepSpec("predict", 8)).plan_key
    (run / "summary.json").write_text(json.dumps({"plan": {"cache_key": key}}))
    _, again = predicted_overlay(run, sweeps_dir=session.folder.parent)
    assert again["band_m"] == verdict["band_m"] and again["samples"] == 8
    assert predicted_overlay(tmp_path / "nothing") == (None, None)
    # and `lab run`'s execute step finds the same sweep for its summary
    found = W.prediction_for_run(exp3, W.planned_task(exp3), None, key, 0,
                                 sweeps_dir=session.folder.parent)
    assert found["sweep_dir"] == str(session.folder)
    assert found["band_m"] == pytest.approx([p5, p95])


def test_unreachable_scheduler_is_bad_input(tmp_path):
    with pytest.raises(ConfigError, match="no scheduler with a worker at tcp://127.0.0.1:9"):
        with W.connect("tcp://127.0.0.1:9", timeout_s=1.0):
            pass
