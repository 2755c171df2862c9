"""Every input is bounded (issue 24): outputs are regular files, inputs are regular files of
bounded size, every number has a range.  Each case ends in exit 2 before anything is made,
compiled, planned or moved, with a short message (≤ 1 kB) naming the file and field or the
flag, and no traceback; a device named as an output stays a device."""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from lab import cli
from planners import plan as plan_file

REPO = Path(__file__).resolve().parent.parent
EXP2 = yaml.safe_load((REPO / "protocols" / "exp2.yaml").read_text())
Q_START = [0.0, -1.2, 2.5, -1.05, 0.0]
N_STAGES = 40


# ------------------------------------------------------------------------------ the harness
@pytest.fixture
def nothing_runs(monkeypatch):
    """Building an NLP, compiling, planning, starting a cluster, a world, a rig or a run fails
    the test: a refusal must come before all of them (so it is fast, whatever the input)."""
    def refuse(what):
        def fail(*a, **k):
            raise AssertionError(f"{what} for bad input")
        return fail
    import lab.planning.plan_check
    import lab.procedure.runner
    import lab.rig.rig
    import lab.sim.world
    import lab.sweep.sweep
    import planners.compiled
    import planners.planning
    monkeypatch.setattr(planners.planning.PlanningProblem, "__init__", refuse("an NLP built"))
    monkeypatch.setattr(planners.compiled, "compiled", refuse("C compiled"))
    monkeypatch.setattr(lab.planning.plan_check, "plan", refuse("a plan solved"))
    monkeypatch.setattr(lab.sweep.sweep, "connect", refuse("a Dask cluster started"))
    monkeypatch.setattr(lab.sim.world.World, "__init__", refuse("a world built"))
    monkeypatch.setattr(lab.rig.rig.Rig, "__init__", refuse("a rig started"))
    monkeypatch.setattr(lab.procedure.runner.Runner, "run", refuse("a run started"))
    monkeypatch.chdir(REPO)


@pytest.fixture
def no_new_runs():
    """data/runs and data/plans before the test; nothing new in them afterwards."""
    dirs = [REPO / "data" / "runs", REPO / "data" / "plans"]
    before = [set(d.iterdir()) if d.is_dir() else set() for d in dirs]
    yield
    after = [set(d.iterdir()) if d.is_dir() else set() for d in dirs]
    assert after == before, "a run folder or plan file was created"


def _refused(err: str, *words: str) -> None:
    """stderr of a refusal: no traceback, each message line ≤ 1 kB, ``words`` in it."""
    assert "Traceback" not in err, err
    for line in err.splitlines():
        assert len(line.encode()) <= 1024 + len("error: "), f"{len(line)}-byte line"
    for w in words:
        assert w in err, err


def _exit_2(capsys, argv: list[str], *words: str) -> str:
    """``lab argv`` in-process: exit 2 (returned or argparse's SystemExit), ``words`` in the
    message."""
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    _refused(err, *words)
    return err


def _lab(*argv, timeout=60) -> subprocess.CompletedProcess:
    """``lab argv`` in a subprocess (for inputs that, unchecked, would never end)."""
    return subprocess.run([sys.executable, "-m", "lab.cli", *map(str, argv)], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def _protocol(tmp_path: Path, edit, name: str = "proto.yaml") -> Path:
    doc = json.loads(json.dumps(EXP2))
    edit(doc)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _set(*keys_value):
    *keys, value = keys_value

    def edit(doc):
        for k in keys[:-1]:
            doc = doc.setdefault(k, {})
        if value is KeyError:
            doc.pop(keys[-1], None)
        else:
            doc[keys[-1]] = value
    return edit


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _socket(path: Path):
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(path))
    return s


def _kind(path: Path) -> int:
    return os.lstat(path).st_mode


# ------------------------------------------------------------------------------ 1. outputs
def _specials(tmp_path: Path) -> dict:
    """Paths that are no regular file: a character device, a FIFO, a socket, a directory, a
    link to a device, a link to nothing."""
    (tmp_path / "dir.plan.json").mkdir()
    (tmp_path / "null-link").symlink_to("/dev/null")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    return {"device": Path("/dev/null"), "fifo": _fifo(tmp_path / "fifo"),
            "dir": tmp_path / "dir.plan.json", "device-link": tmp_path / "null-link",
            "dangling-link": tmp_path / "dangling"}


OUTPUTS = [  # (argv with OUT for the path, the flag named)
    (["plan", "protocols/exp2.yaml", "--out", "OUT"], "--out"),
    (["plan", "protocols/exp2.yaml", "--out", "{tmp}/p.plan.json", "--mcap", "OUT"], "--mcap"),
    (["friction-id", "--mass", "1.4", "--reading", "0.2", "--reading", "0.21", "--reading",
      "0.2", "--out", "OUT"], "--out"),
    (["mpc", "protocols/ball.yaml", "--mcap", "OUT"], "--mcap"),
]


@pytest.mark.parametrize("kind", ["device", "fifo", "dir", "device-link", "dangling-link",
                                  "socket"])
@pytest.mark.parametrize("argv, flag", OUTPUTS, ids=["plan-out", "plan-mcap", "friction-out",
                                                     "mpc-mcap"])
def test_outputs_are_regular_files(tmp_path, capsys, nothing_runs, no_new_runs, argv, flag,
                                   kind):
    sock = None
    if kind == "socket":                  # an AF_UNIX path is short: not under tmp_path
        out = Path(tempfile.mkdtemp(prefix="lab-", dir="/tmp")) / "sock"
        sock = _socket(out)
    else:
        out = _specials(tmp_path)[kind]
    mode = _kind(out)
    try:
        argv = [str(out) if a == "OUT" else a.format(tmp=tmp_path) for a in argv]
        _exit_2(capsys, argv, f"field '{flag}'", str(out))
        assert _kind(out) == mode                 # still what it was: nothing replaced it
    finally:
        if sock is not None:
            sock.close()
            shutil.rmtree(out.parent)
    if kind == "device":
        assert stat.S_ISCHR(os.stat(out).st_mode)
    assert not (tmp_path / "p.plan.json").exists()


def test_dev_null_as_plan_out_stays_a_character_device(capsys, nothing_runs, no_new_runs):
    _exit_2(capsys, ["plan", "protocols/exp2.yaml", "--out", "/dev/null"], "--out",
            "character device")
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)


@pytest.mark.parametrize("where", ["the folder", "a file in it"])
def test_output_folders_hold_only_regular_files(tmp_path, capsys, nothing_runs, no_new_runs,
                                                where):
    d = tmp_path / "out"
    if where == "the folder":
        d = tmp_path / "null-link"
        d.symlink_to("/dev/null")
    else:
        d.mkdir()
        _fifo(d / "report.html")
    _exit_2(capsys, ["sim", "protocols/exp2.yaml", "--out", d], "lab sim", "--out")
    _exit_2(capsys, ["sweep", "protocols/exp2.yaml", "--mode", "predict", "--sweeps-dir", d],
            "lab sweep", "--sweeps-dir")
    assert stat.S_ISCHR(os.stat(d).st_mode) if where == "the folder" else d.is_dir()
    assert stat.S_ISFIFO(os.stat(d / "report.html").st_mode) if where != "the folder" else True


@pytest.mark.parametrize("how", ["--resume", "--sweeps-dir"])
def test_the_sweep_folder_that_goes_on_holds_only_regular_files(tmp_path, capsys, nothing_runs,
                                                               no_new_runs, how):
    """A sweep resumed (named, or found by its definition in --sweeps-dir) appends to its
    folder: a FIFO among its result parts is refused before any cluster starts."""
    from lab.planning import preflight
    from lab.sweep import sweep as W
    from lab.sweep import sweep_spec as SP
    proto = preflight.protocol(REPO / "protocols" / "exp2.yaml")
    sweep = W.prepare(proto, SP.SweepSpec("predict", SP.DEFAULT_SAMPLES["predict"], (),
                                          proto.seed))
    folder = tmp_path / "sweeps" / "20250101T000000Z-exp2-predict"
    (folder / "parts").mkdir(parents=True)
    (folder / "sweep.json").write_text(json.dumps(sweep.definition))
    _fifo(folder / "parts" / "part-1-00000.parquet")
    extra = ["--resume", folder] if how == "--resume" else []
    _exit_2(capsys, ["sweep", "protocols/exp2.yaml", "--mode", "predict", "--sweeps-dir",
                     tmp_path / "sweeps", *extra], how, "part-1-00000.parquet", "FIFO")
    assert sorted(p.name for p in folder.rglob("*")) == ["part-1-00000.parquet", "parts",
                                                        "sweep.json"]


# ------------------------------------------------------------------------------ 1. inputs
def _good_plan_doc() -> dict:
    """A plan that fits exp2 (the arm held at q_start), naming its task; the cases break it."""
    from test_validation import _good_plan_doc as good
    doc = good()
    doc["task"]["type"] = "push_block"
    return doc


def _not_a_file(tmp_path: Path, kind: str, name: str) -> Path:
    path = tmp_path / name
    if kind == "device-link":
        path.symlink_to("/dev/zero")
    elif kind == "urandom-link":
        path.symlink_to("/dev/urandom")
    elif kind == "fifo":
        _fifo(path)
    else:
        path.mkdir()
    return path


INPUT_KINDS = ["device-link", "urandom-link", "fifo", "dir"]
WORDS = {"device-link": "character device", "urandom-link": "character device",
         "fifo": "FIFO", "dir": "directory"}


@pytest.mark.parametrize("kind", INPUT_KINDS)
@pytest.mark.parametrize("role", ["protocol", "--plan", "--warm", "calibration", "urdf"])
def test_inputs_are_regular_files(tmp_path, capsys, nothing_runs, no_new_runs, role, kind):
    bad = _not_a_file(tmp_path, kind, "x.yaml" if role != "urdf" else "x.urdf")
    if role == "protocol":
        argv = ["plan", bad]
    elif role == "--plan":
        argv = ["sim", "protocols/exp2.yaml", "--plan", bad]
    elif role == "--warm":
        argv = ["plan", "protocols/exp2.yaml", "--warm", bad, "--out", tmp_path / "p.json"]
    elif role == "calibration":
        argv = ["run", _protocol(tmp_path, _set("calibration", str(bad)))]
    else:
        argv = ["plan", _protocol(tmp_path, _set("robot", "urdf", str(bad))),
                "--out", tmp_path / "p.json"]
    err = _exit_2(capsys, argv, str(bad), WORDS[kind])
    assert "field '<file>'" in err or "field 'robot'" in err
    assert not (tmp_path / "p.json").exists()


def _recording_of_a_run(tmp_path: Path) -> Path:
    """A short, complete execute recording (as `lab run` writes one)."""
    from lab.logs.recorder import Recorder
    path = tmp_path / "rec.mcap"
    with Recorder(path) as rec:
        rec.add_metadata("run", {"step": "execute", "repetition": "2", "protocol": "exp2"})
        rec.log_event("trajectory_start", "", 1_000)
        rec.log("/outcome", {"error_m": 0.01}, 2_000)
    return path


@pytest.mark.parametrize("case", ["zero-link", "urandom-link", "dir", "fifo"])
@pytest.mark.parametrize("command", ["report", "recover"])
def test_mcap_that_is_no_file_is_refused_not_streamed(tmp_path, command, case):
    """A link to /dev/zero or /dev/urandom would be read without end, a FIFO would block the
    open, a directory is no file: each is refused from its type, before it is opened (in a
    subprocess: unchecked, the first two grow without bound)."""
    run = tmp_path / "20250101T000000Z-exp2"
    run.mkdir()
    kinds = {"zero-link": "device-link", "urandom-link": "urandom-link", "dir": "dir",
             "fifo": "fifo"}
    bad = _not_a_file(run, kinds[case], "execute_rep01.mcap")
    mode = _kind(bad)
    r = _lab(command, run, "--out", tmp_path / "rep") if command == "report" else \
        _lab(command, run)
    assert r.returncode == 2, r.stderr
    _refused(r.stderr, "execute_rep01.mcap", WORDS[kinds[case]])
    assert _kind(bad) == mode and not (run / "execute_rep01.mcap.orig").exists()
    assert not (tmp_path / "rep").exists()


def test_mcap_readers_check_type_and_size_first(tmp_path):
    from lab.logs import recording
    from lab.report import runs
    for kind in INPUT_KINDS:
        bad = _not_a_file(tmp_path, kind, f"{kind}.mcap")
        with pytest.raises(recording.RecordingError, match=WORDS[kind]):
            recording.read_recording(bad)
        with pytest.raises(runs.ReportError, match=WORDS[kind]):
            runs.read_run_file(bad)
    big = tmp_path / "big.mcap"
    with open(big, "wb") as f:                          # sparse: no disk used
        f.write(recording.MCAP_MAGIC)
        f.truncate(recording.MAX_MCAP_BYTES + 1)
    with pytest.raises(recording.RecordingError, match="larger than"):
        recording.read_recording(big)


@pytest.mark.parametrize("beside", ["nothing", "random bytes", "a recording"])
def test_an_empty_mcap_is_not_a_repetition(tmp_path, capsys, beside):
    run = tmp_path / "20250101T000000Z-exp2"
    run.mkdir()
    (run / "execute_rep01.mcap").write_bytes(b"")
    if beside == "random bytes":
        (run / "execute_rep02.mcap").write_bytes(np.random.default_rng(0).bytes(5000))
    if beside == "a recording":
        _recording_of_a_run(tmp_path).rename(run / "execute_rep02.mcap")
        try:
            code = cli.main(["report", str(run), "--out", str(tmp_path / "rep")])
        except SystemExit as exc:
            code = exc.code
        err = capsys.readouterr().err
        assert code == 0 and "Traceback" not in err, err
        assert "1 execute repetition(s)" in err                   # the empty one: not counted
        html = (tmp_path / "rep" / "report.html").read_text()
        assert "skipped: empty (nothing was recorded)" in html   # ... and listed as such
        return
    _exit_2(capsys, ["report", run, "--out", tmp_path / "rep"], "execute_rep01.mcap", "empty")
    assert not (tmp_path / "rep").exists()


# ------------------------------------------------------------------------------ 2. numbers
FLAGS = [  # (argv, the flag, words of the message)
    (["sweep", "protocols/exp2.yaml", "--mode", "predict", "--samples", "1000000000"],
     "--samples", "16 TB"),
    (["sweep", "protocols/exp2.yaml", "--mode", "multistart", "--samples", "100000"],
     "--samples", "at most 1000 rows in multistart mode"),
    (["sweep", "protocols/exp2.yaml", "--mode", "grid", "--vary",
      "displacement=0.4:0.7:1000000000"], "displacement", "at most 1000 points"),
    (["sweep", "protocols/exp2.yaml", "--mode", "grid", "--vary", "displacement=0.4:0.7:100",
      "--vary", "mass=1:2:100"], "STEPS", "10000 points"),
    (["sweep", "protocols/exp2.yaml", "--mode", "predict", "--vary", "mu_s=0.1:0.2:1000",
      "--samples", "1000"], "--samples", "1000 points × 1000"),
    (["sweep", "protocols/exp2.yaml", "--mode", "predict", "--workers", "100000"], "--workers",
     "4 per core"),
    (["sweep", "protocols/exp2.yaml", "--mode", "predict", "--workers", "0"], "--workers", ""),
    (["sweep", "protocols/exp2.yaml", "--mode", "predict", "--samples", "0"], "--samples", ""),
    (["run", "protocols/exp2.yaml", "--predict", "1000000000"], "--predict", "100000"),
    (["run", "protocols/exp2.yaml", "--predict", "-1"], "--predict", ""),
    (["mpc", "protocols/ball.yaml", "--latency-ms", "1e12"], "--latency-ms", "10000"),
    (["mpc", "protocols/ball.yaml", "--latency-ms", "5000"], "--latency-ms", "horizon"),
    (["plan", "protocols/exp2.yaml", "--seed", str(2**32)], "--seed", "32-bit"),
    (["plan", "protocols/exp2.yaml", "--seed", "9" * 100_000], "--seed", ""),  # echo clipped
    (["friction-id", "--mass", "1.4", "--reading", "1e300"], "--reading", "μ_s"),
]


@pytest.mark.parametrize("argv, flag, words", FLAGS)
def test_numeric_flags_have_ranges(tmp_path, capsys, nothing_runs, no_new_runs, argv, flag,
                                   words):
    sweeps = tmp_path / "sweeps"
    if argv[0] == "sweep":
        argv = [*argv, "--sweeps-dir", sweeps]
    if argv[0] == "friction-id":
        argv = [*argv, "--out", tmp_path / "f.yaml"]
    _exit_2(capsys, argv, flag, words)
    assert not sweeps.exists() and not (tmp_path / "f.yaml").exists()


def _urdf(tmp_path: Path, effort: str) -> str:
    text = (REPO / "data" / "robots" / "anypulator.urdf").read_text()
    path = tmp_path / "arm.urdf"
    path.write_text(re.sub(r'effort="30"', f'effort="{effort}"', text, count=1))
    return str(path)


FIELDS = [  # (edit of exp2, the field named, words)
    (_set("rig", "p_range", 1.0), "rig.p_range", "3.142"),
    (_set("rig", "p_range", 3.0), "rig.p_range", "J1"),
    (_set("task", "block", "start", [0.0, -50.0]), "task.block.start[1]", "-5.0 and 5.0"),
    (_set("task", "block", "start", [1e300, 0.0]), "task.block.start[0]", "1e+300"),
    (_set("task", "block", "start", [0.0, -3.0]), "task.block.start", "reach"),
    (_set("task", "displacement", 20.0), "task.displacement", "±5 m"),
    (_set("robot", "locked_joints", {"J6": 100.0}), "robot.locked_joints", "URDF limits"),
    (_set("task", "torque_weights", [1e300] * 5), "task.torque_weights[0]", "1000000.0"),
    (_set("seed", 2**40), "seed", "4294967295"),
    (_set("steps", ["friction", {"plan": {"seed": 2**40}}]), "steps[1].plan.seed",
     "4294967295"),
    (_set("mpc", {"latency": "fixed", "fixed_latency_ms": 2000.0}), "mpc.fixed_latency_ms",
     "horizon"),
    (_set("rig", "ft_counts_per_force", 1e300), "rig.ft_counts_per_force", "2147483648"),
]


@pytest.mark.parametrize("command", ["plan", "run"])
@pytest.mark.parametrize("edit, field, words", FIELDS)
def test_protocol_fields_have_ranges(tmp_path, capsys, nothing_runs, no_new_runs, command,
                                     edit, field, words):
    path = _protocol(tmp_path, edit)
    argv = [command, path] + (["--out", tmp_path / "p.json"] if command == "plan" else [])
    _exit_2(capsys, argv, f"{path}: field '{field}'", words)
    assert not (tmp_path / "p.json").exists()


@pytest.mark.parametrize("effort, field, words", [
    ("1e5", "robot.torque_limit", "rig.t_range"),      # what the drives cannot encode
    ("1e308", "robot", "effort"),                      # a placeholder for "unbounded"
])
@pytest.mark.parametrize("command", ["plan", "run", "sim", "mpc", "sweep"])
def test_plan_checks_the_robot_as_run_does(tmp_path, capsys, nothing_runs, no_new_runs,
                                           command, effort, field, words):
    """One check of the robot model (lab.planning.preflight.for_plan) for every command."""
    def edit(doc):
        doc["robot"]["urdf"] = _urdf(tmp_path, effort)
        doc["robot"].pop("torque_limit")
    path = _protocol(tmp_path, edit)
    argv = {"plan": ["plan", path, "--out", tmp_path / "p.json"], "run": ["run", path],
            "sim": ["sim", path], "mpc": ["mpc", path, "--mcap", tmp_path / "m.mcap"],
            "sweep": ["sweep", path, "--mode", "predict", "--sweeps-dir", tmp_path / "s"]}
    _exit_2(capsys, argv[command], f"field '{field}", words)
    assert not any(p.exists() for p in (tmp_path / "p.json", tmp_path / "m.mcap",
                                        tmp_path / "s"))


def test_alias_bomb_under_the_limit_makes_a_short_message(tmp_path, capsys, nothing_runs,
                                                          no_new_runs):
    """300 aliases of a list of 300 values: 90 000 values, under the expansion limit, so the
    schema sees them — and used to quote them whole in its message (hundreds of kB)."""
    row = "[" + ", ".join(["123456"] * 300) + "]"
    horizon = f"[&a {row}" + ", *a" * 299 + "]"
    path = _protocol(tmp_path, lambda d: None)
    path.write_text(path.read_text().replace("horizon: 1.5", f"horizon: {horizon}", 1))
    assert "horizon: [&a" in path.read_text()
    _exit_2(capsys, ["plan", path], f"{path}: field 'task.horizon'", "expected a number")


def test_long_names_make_short_messages(tmp_path, capsys, nothing_runs, no_new_runs):
    long_name = tmp_path / ("d" * 200) / ("f" * 200)
    long_name.parent.mkdir()
    long_name.write_text(_protocol(tmp_path, _set("seed", -1)).read_text())
    _exit_2(capsys, ["plan", long_name], "field 'seed'")
    from planners.schema import MAX_MESSAGE_BYTES, ConfigError
    assert len(str(ConfigError("s" * 5000, "f" * 5000, "m" * 10**6)).encode()) <= \
        MAX_MESSAGE_BYTES


# ------------------------------------------------------------------------------ 3. warm plans
WARM_CASES = [
    (lambda d: d["arrays"].update(tau=[r[:4] for r in d["arrays"]["tau"]]), "arrays.tau",
     "4 torque columns"),
    (lambda d: d.update(warm_start={"lam_x": [0.0] * 10}), "warm_start.lam_x", "pairs"),
    (lambda d: d["solver"].update(variable_order=7), "solver.variable_order", "list"),
    (lambda d: d["task"].update(type="push_ball"), "task.type", "push_block"),
    (lambda d: d.update(joint_names=["a", "b", "c", "d", "e"]), "joint_names", "protocol's"),
]


@pytest.mark.parametrize("edit, field, words", WARM_CASES)
def test_malformed_warm_plans_are_exit_2(tmp_path, capsys, nothing_runs, no_new_runs, edit,
                                         field, words):
    doc = _good_plan_doc()
    edit(doc)
    warm = tmp_path / "warm.plan.json"
    warm.write_text(json.dumps(doc))
    _exit_2(capsys, ["plan", "protocols/exp2.yaml", "--warm", warm, "--out",
                     tmp_path / "p.json"], f"{warm}: field '{field}'", words)
    assert not (tmp_path / "p.json").exists()


def test_warm_plan_against_the_built_nlp(tmp_path):
    """What only the built NLP knows (its object coordinates) is checked before any solve."""
    from lab.planning import preflight
    from planners.plan import PlanError

    class Problem:                        # the NLP's own check refuses (planners.problem)
        @staticmethod
        def stages_from_plan(plan):
            raise ValueError("warm-start plan has 40 stages × 5 joints × 2 object coordinates")
    plan = plan_file.loads(json.dumps(_good_plan_doc()), "w")
    with pytest.raises(PlanError, match="field 'arrays'.*object coordinates"):
        preflight.warm_fits(Problem(), plan, "w")


def test_every_bound_holds_for_the_shipped_protocols():
    """The bounds refuse none of the protocols the lab ships (each validates as before)."""
    from lab.planning import preflight
    for path in sorted((REPO / "protocols").glob("*.yaml")):
        proto = preflight.protocol(path)
        preflight.for_plan(proto)
        assert math.isfinite(proto.task.horizon)
