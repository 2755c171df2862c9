"""Every stop is a safe stop (issue 12, What 2): SIGINT, SIGTERM and SIGHUP during `lab run` are
an e-stop — the safe sequence on the drives, the event in the open MCAP, summary.json with the
outcome — and so is an unexpected exception anywhere in a step (outcome `crashed`)."""
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest
import yaml

from drivers.faults import EmergencyStop
from lab.logs.recorder import Recorder, read_recording
from lab.procedure.runner import Runner
from lab.protocol import protocol as P
from lab.system import stop_signals


def _protocol(tmp_path, repo, steps, **edits):
    data = yaml.safe_load((repo / "protocols" / "exp3.yaml").read_text())
    data["steps"] = steps
    data.update(edits)
    path = tmp_path / "stop.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_signal_before_the_rig_exists_stops_with_summary(tmp_path, repo, monkeypatch, sig):
    """A signal while no drive is commanded (here: the friction step) still ends the run as an
    e-stop with summary.json, and the process's own handlers come back afterwards."""
    proto = P.load(_protocol(tmp_path, repo, ["friction"]))
    signum = getattr(signal, sig)
    before = signal.getsignal(signum)

    def friction_then_signal(self, cfg):
        os.kill(os.getpid(), signum)          # delivered in the main thread, inside the step

    monkeypatch.setattr(Runner, "step_friction", friction_then_signal)
    runner = Runner(proto, runs_dir=tmp_path / "runs", quiet=True)
    with pytest.raises(EmergencyStop, match=sig):
        runner.run()
    doc = json.loads((runner.run_dir / "summary.json").read_text())
    assert doc["status"] == "estop" and sig in doc["message"]
    assert runner.stop_signal == sig
    assert signal.getsignal(signum) is before


@pytest.mark.parametrize("exc", [ZeroDivisionError("division by zero"), KeyError("block_x"),
                                 TypeError("'NoneType' object is not subscriptable")])
def test_unexpected_exception_leaves_crashed_summary(tmp_path, repo, monkeypatch, exc):
    proto = P.load(_protocol(tmp_path, repo, ["friction"]))

    def broken(self, cfg):
        raise exc

    monkeypatch.setattr(Runner, "step_friction", broken)
    runner = Runner(proto, runs_dir=tmp_path / "runs", quiet=True)
    with pytest.raises(type(exc)):
        runner.run()
    doc = json.loads((runner.run_dir / "summary.json").read_text())
    assert doc["status"] == "crashed"
    assert doc["message"] == f"{type(exc).__name__}: {exc}"
    assert "Traceback" in doc["traceback"] and "broken" in doc["traceback"]


def test_crash_exit_code(tmp_path, repo, monkeypatch, capsys):
    from lab import cli
    from lab.procedure import runner as runner_module

    path = _protocol(tmp_path, repo, ["friction"])
    monkeypatch.setattr(runner_module, "REPO", tmp_path)          # runs land in tmp_path/data
    monkeypatch.setattr(Runner, "step_friction", lambda self, cfg: 1 / 0)
    assert cli.main(["run", str(path), "--quiet"]) == cli.EXIT_CRASHED == 3
    assert "CRASHED: ZeroDivisionError" in capsys.readouterr().err
    (summary,) = (tmp_path / "data" / "runs").glob("*/summary.json")
    assert json.loads(summary.read_text())["status"] == "crashed"


def _safe_tail(rec, drive_ids):
    """The frames sent last: exit motor mode to every drive, after the e-stop event."""
    from drivers.mit_protocol import special_frame_kind
    tx = [(lt, m["id"], bytes.fromhex(m["data"])) for t, lt, m in rec.messages if t == "/can/tx"]
    exits = {i for _, i, d in tx[-len(drive_ids):] if special_frame_kind(d) == "exit_motor_mode"}
    return exits == set(drive_ids)


@pytest.mark.slow
def test_crash_inside_execute_is_a_safe_stop(tmp_path, repo):
    proto = P.load(_protocol(tmp_path, repo, ["friction", "plan", {"execute": {"repetitions": 1}}]))

    def on_cycle(runner, step, i):
        if step == "execute" and i == 200:
            raise RuntimeError("a bug in a step")

    runner = Runner(proto, runs_dir=tmp_path / "runs", quiet=True, on_cycle=on_cycle)
    with pytest.raises(RuntimeError, match="a bug"):
        runner.run()
    doc = json.loads((runner.run_dir / "summary.json").read_text())
    assert doc["status"] == "crashed" and "a bug in a step" in doc["message"]
    rec = read_recording(runner.run_dir / "execute_rep01.mcap")
    assert rec.complete
    events = [m for t, _, m in rec.messages if t == "/events"]
    assert any("a bug in a step" in e.get("message", "") for e in events)
    assert _safe_tail(rec, proto.rig.drive_ids)        # the rig closed through the safe sequence


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, moving", [("SIGTERM", 143, False), ("SIGHUP", 129, False),
                                               ("SIGINT", 130, False), ("SIGTERM", 143, True)])
def test_signal_during_execute_is_an_estop(tmp_path, repo, sig, code, moving):
    """The signal as soon as execute opens its MCAP, or (``moving``) once the recorder has
    flushed a 64 KiB chunk of CAN frames and joint states: the arm is moving."""
    path = _protocol(tmp_path, repo, ["friction", "plan", {"execute": {"repetitions": 1}}])
    runs = repo / "data" / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    before = set(runs.iterdir())
    proc = subprocess.Popen([sys.executable, "-m", "lab.cli", "run", str(path), "--quiet"],
                            cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run_dir = None
    try:
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            new = [d for d in set(runs.iterdir()) - before if (d / "execute_rep01.mcap").exists()]
            if new and (not moving or (new[0] / "execute_rep01.mcap").stat().st_size > 200_000):
                run_dir = new[0]                     # execute has started (and is moving)
                break
            time.sleep(0.02)
        assert run_dir is not None, proc.communicate(timeout=60)[1][-2000:]
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == code, err[-2000:]
        assert "E-STOP" in err and sig in err and "Traceback" not in err
        doc = json.loads((run_dir / "summary.json").read_text())
        assert doc["status"] == "estop" and sig in doc["message"]
        rec = read_recording(run_dir / "execute_rep01.mcap")
        assert rec.complete                              # closed properly after the stop
        estops = [m for t, _, m in rec.messages if t == "/events" and m.get("kind") == "estop"]
        assert estops and any(sig in m.get("message", "") for m in estops)
        assert _safe_tail(rec, [1, 2, 3, 4, 5])
        if moving:                                       # it was stopped in motion
            assert sum(t == "/joint_states" for t, _, _ in rec.messages) > 100
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for d in set(runs.iterdir()) - before:
            shutil.rmtree(d, ignore_errors=True)


@pytest.mark.timeout(30)
def test_a_stop_signal_inside_an_mcap_write_acts_after_the_write(tmp_path):
    """The signal arrives while the main thread is inside a recorder write (its lock held, the
    message half added) — during a run the arm's 3D scene and the block pose are written
    between bus cycles.  The e-stop handler logs, as the bus's safe sequence does, and raises.
    It must run after the write, with the lock free: called inside it, it waited on the lock
    forever (SIGTERM while moving: no exit in 120 s), and its exception would cut the write."""
    rec = Recorder(tmp_path / "stop.mcap")
    order = []

    class Stopped(Exception):
        pass

    def on_stop(signum, frame):
        order.append("handler")
        rec.log_event("estop", signal.Signals(signum).name, 2)
        raise Stopped

    previous = stop_signals.install(on_stop, ("SIGTERM",))
    try:
        sink_add = rec._sink.add

        def add_then_signal(*args):
            sink_add(*args)
            if not order:
                order.append("write")
                signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)   # the handler, here
        rec._sink.add = add_then_signal
        with pytest.raises(Stopped):
            rec.log_event("trajectory_start", "moving", 1)
    finally:
        stop_signals.restore(previous)
    rec.close()
    assert order == ["write", "handler"]
    got = read_recording(tmp_path / "stop.mcap")
    assert got.complete
    events = [(m["kind"], m["message"]) for t, _, m in got.messages if t == "/events"]
    assert events[-2:] == [("trajectory_start", "moving"), ("estop", "SIGTERM")]


def test_stop_signals_held_nest_and_can_be_dropped():
    """Inside nested sections the signal waits for the outermost one; a section that ends
    because the command is stopping anyway drops what it kept."""
    got = []
    previous = stop_signals.install(lambda signum, frame: got.append(signum), ("SIGHUP",))
    try:
        handler = signal.getsignal(signal.SIGHUP)
        with stop_signals.held():
            with stop_signals.held():
                handler(signal.SIGHUP, None)
                handler(signal.SIGHUP, None)              # the same signal again: kept once
            assert got == []
        assert got == [signal.SIGHUP]
        with stop_signals.held(deliver=False):
            handler(signal.SIGHUP, None)
        assert got == [signal.SIGHUP]
        handler(signal.SIGHUP, None)                      # outside any section: at once
        assert got == [signal.SIGHUP, signal.SIGHUP]
    finally:
        stop_signals.restore(previous)


def test_a_stop_signal_ends_any_command_with_its_exit_code(monkeypatch, capsys):
    """A command without an e-stop of its own (`lab plan`, `lab sim`, `lab sweep`) stopped
    by SIGTERM (a job scheduler's time limit), SIGHUP or Ctrl-C: its ``finally`` blocks run
    and it exits 128 + N, naming the signal; the previous handlers are back afterwards."""
    from lab import cli
    from lab.cli import plan as cli_plan
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)}
    for name, code in (("SIGTERM", 143), ("SIGHUP", 129), ("SIGINT", 130)):
        cleaned = []

        def interrupted_plan(args, name=name, cleaned=cleaned):
            signum = getattr(signal, name)
            try:
                signal.getsignal(signum)(signum, None)       # the signal, mid-command
            finally:
                cleaned.append(name)
            return 0
        monkeypatch.setattr(cli_plan, "cmd_plan", interrupted_plan)
        assert cli.main(["plan", "protocols/exp2.yaml"]) == code
        assert cleaned == [name]
        err = capsys.readouterr().err
        assert f"stopped by {name}" in err and "Traceback" not in err
        assert {s: signal.getsignal(s) for s in before} == before


def test_a_stop_signal_while_ipopt_runs_ends_the_planning(repo):
    """CasADi catches what a signal handler raises while IPOPT runs and reports it as a failed
    solve (NonIpopt_Exception_Thrown): the planner then went on to its next guess, and `lab run`
    SIGTERMed while planning planned on and moved the arm through all its repetitions.  The
    solve now raises SolveInterrupted (a KeyboardInterrupt) and the planning ends there."""
    from planners.planning import PlanningProblem
    from planners.backends.base import SolveInterrupted
    proto = P.load(repo / "protocols" / "exp2.yaml")
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
    got = []

    def on_stop(signum, frame):
        got.append(signum)
        raise KeyboardInterrupt("SIGTERM")
    previous = stop_signals.install(on_stop, ("SIGTERM",))
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM))   # while IPOPT runs
    try:
        t0 = time.monotonic()
        timer.start()
        with pytest.raises(KeyboardInterrupt) as stop:     # a cold exp2 plan takes ≈ 20 s
            problem.plan(seed=0)
        assert time.monotonic() - t0 < 10.0
    finally:
        timer.cancel()
        stop_signals.restore(previous)
    assert got == [signal.SIGTERM]
    assert isinstance(stop.value, SolveInterrupted) or "SIGTERM" in str(stop.value)
