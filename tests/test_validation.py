"""Validation before anything (issue 12, What 1): every bad protocol, calibration, plan or flag
ends in exit 2 with `file: field 'x': what is allowed`, no traceback, no run folder, no motion."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from lab import cli
from lab.cli import args as cli_args
from planners import plan as plan_file
from planners.plan import Plan

N_STAGES, Q_START = 40, [0.0, -1.2, 2.5, -1.05, 0.0]


@pytest.fixture
def runs(repo):
    """data/runs before the test; asserts afterwards that nothing new appeared in it."""
    d = repo / "data" / "runs"
    before = set(d.iterdir()) if d.is_dir() else set()
    yield d
    assert (set(d.iterdir()) if d.is_dir() else set()) == before, "a run folder was created"


@pytest.fixture
def no_motion(monkeypatch):
    """Building a pybullet world or a rig fails the test: nothing may move."""
    def refuse(*a, **k):
        raise AssertionError("a world or rig was built for bad input")
    import lab.rig.rig
    import lab.sim.world
    monkeypatch.setattr(lab.sim.world.World, "__init__", refuse)
    monkeypatch.setattr(lab.rig.rig.Rig, "__init__", refuse)


def _exp2(repo):
    return yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())


def _write_yaml(path, data):
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _expect_exit_2(capsys, argv, file, field, words=""):
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    assert f"{file}: field '{field}'" in err, err
    assert words in err, err
    return err


# ------------------------------------------------------------------------------ the protocol
def _alias_bomb() -> str:
    lines = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 9):
        prev, cur = chr(96 + i), chr(97 + i)
        lines.append(f"{cur}: &{cur} [" + ", ".join([f"*{prev}"] * 9) + "]")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("content, field, words", [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe", "<file>", "not UTF-8"),
    (b"name: exp2\n\xc3\x28 robot: {}\n", "<file>", "not UTF-8"),
    (b"x" * (2 << 20), "<file>", "larger than"),
    (_alias_bomb().encode(), "f", "expands to more than"),   # 9⁶ values at f
    (b"[" * 100_000, "<file>", "nested deeper than"),
    (b"a:\n" + b"".join(b" " * i + b"- \n" for i in range(1, 1200)), "<file>",
     "nested too deeply"),                                          # block nesting, 1199 deep
    (b"name: exp2\nname: exp3\n", "name", "duplicate key"),
    (b"a: &x [*x]\n", "a[0]", "recursive"),
    (b"task: [unclosed", "<file>", "not valid YAML"),
    (b"name: exp2\nrobot: {}\x00\x01\x02\n", "<file>", "not valid YAML"),  # UTF-8 with NULs
    (b"", "<top>", "a protocol is a mapping"),
])
def test_unreadable_protocol_files(tmp_path, capsys, runs, content, field, words):
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    for command in ("run", "plan", "sim"):
        _expect_exit_2(capsys, [command, str(path)], path, field, words)


def _dup_key_in_section(repo, tmp_path):
    text = (repo / "protocols" / "exp2.yaml").read_text()
    text = text.replace("  tool_radius: 0.025", "  tool_radius: 0.025\n  tool_radius: 0.03", 1)
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("edit, field, words", [
    (lambda d: d.pop("robot"), "robot", "required section"),
    (lambda d: d.pop("task"), "task", "required section"),
    (lambda d: d.pop("solver"), "solver", "required section"),
    (lambda d: d.update(robot=None), "robot", "required section"),
    (lambda d: d.pop("name"), "name", "missing"),
    (lambda d: d["rig"].update(drive_idz=[1]), "rig.drive_idz", "unknown field"),
    (lambda d: d["solver"].update(restart=3), "solver.restart", "unknown field"),
    (lambda d: d.update(calibraton="x.yaml"), "calibraton", "unknown section"),
])
def test_sections_required_and_keys_known(tmp_path, repo, capsys, runs, edit, field, words):
    data = _exp2(repo)
    edit(data)
    path = _write_yaml(tmp_path / "bad.yaml", data)
    for command in ("run", "plan", "sim"):
        _expect_exit_2(capsys, [command, str(path)], path, field, words)


def test_duplicate_key_inside_a_section(tmp_path, repo, capsys, runs):
    path = _dup_key_in_section(repo, tmp_path)
    _expect_exit_2(capsys, ["run", str(path)], path, "robot.tool_radius", "duplicate key")


@pytest.mark.parametrize("name", ["x/../../../escaped_run", "../up", "a" * 300, "tab\there",
                                  "bell\x07", ".hidden", "with space", "", "nul\x00x"])
def test_names_must_be_safe_file_names(tmp_path, repo, capsys, runs, name):
    data = _exp2(repo)
    data["name"] = name
    path = _write_yaml(tmp_path / "bad.yaml", data)
    err = _expect_exit_2(capsys, ["run", str(path)], path, "name")
    assert len(err) < 400                                   # a 300-char name is not echoed whole
    assert not (tmp_path.parent / "escaped_run").exists()


def _max_err(value):
    def edit(d):
        d["steps"][3] = {"time_scaling": {"ladder": [2.0, 1.0], "max_tracking_error_rad": value}}
    return edit


@pytest.mark.parametrize("edit, field, words", [
    (lambda d: d["rig"].update(drive_ids=[256, 2, 3, 4, 5]), "rig.drive_ids[0]", "between 1 and 127"),
    (lambda d: d["rig"].update(drive_ids=[0, 2, 3, 4, 5]), "rig.drive_ids[0]", "between 1 and 127"),
    (lambda d: d["rig"].update(drive_ids=[1, 2, 3, 4, 128]), "rig.drive_ids[4]", "127"),
    (lambda d: d["rig"].update(drive_ids=[1, 2, 3, 4, 4]), "rig.drive_ids", "distinct"),
    (lambda d: d["rig"].update(drive_ids=[1, 2, 3]), "rig.drive_ids", "one CAN id per actuated"),
    (lambda d: d["rig"].update(t_range=-40.0), "rig.t_range", "between"),
    (lambda d: d["rig"].update(v_range=0.0), "rig.v_range", "between"),
    (lambda d: d["rig"].update(p_range=float("nan")), "rig.p_range", "finite"),
    (lambda d: d["rig"].update(t_range=20.0), "robot.torque_limit", "rig.t_range"),
    (lambda d: d["rig"].update(v_range=5.0), "robot.velocity_limit", "rig.v_range"),
    (lambda d: d["rig"].update(damping_kd=30.0, kd_max=20.0), "rig.damping_kd", "kd_max"),
    (lambda d: d["solver"].update(schedule=[]), "solver.schedule", "at least one"),
    (lambda d: d["solver"].update(schedule=[1e-5, 1e-3]), "solver.schedule", "decrease"),
    (_max_err([0.2, 0.2, 0.2]), "steps[3].time_scaling.max_tracking_error_rad", "per actuated"),
    (_max_err([]), "steps[3].time_scaling.max_tracking_error_rad", "got 0"),
    (lambda d: d.update(controller={"kp": [1, 2, 3, 4], "kd": [1, 2, 3, 4]}), "controller.kp",
     "one gain per actuated joint"),
    (lambda d: d["task"].update(torque_weights=[1, 1], velocity_weights=[0, 1]),
     "task.torque_weights", "one weight"),
    (lambda d: d["robot"].update(actuated_joints=[]), "robot.actuated_joints", "at least one"),
    (lambda d: d["sim"].update(physics_rate_hz=1500.0), "sim.physics_rate_hz", "whole multiple"),
])
def test_cross_field_rules_before_any_folder(tmp_path, repo, capsys, runs, edit, field, words):
    data = _exp2(repo)
    edit(data)
    path = _write_yaml(tmp_path / "bad.yaml", data)
    _expect_exit_2(capsys, ["run", str(path), "--quiet"], path, field, words)


def test_rig_override_is_validated_too(tmp_path, repo, capsys, runs):
    data = _exp2(repo)
    data["rig"]["drive_ids"] = [1, 2, 3, 4, 300]
    path = _write_yaml(tmp_path / "bad.yaml", data)
    _expect_exit_2(capsys, ["run", str(path), "--rig", "hardware"], path, "rig.drive_ids[4]")


# ------------------------------------------------------------------------------ the calibration
@pytest.mark.parametrize("content, field, words", [
    ("block_mass: 1.4\nmu_s: 3.0\n", "mu_s", "task.block.mu_s"),
    ("block_mass: 500.0\nmu_s: 0.13\n", "block_mass", "task.block.mass"),
    ("block_mass: 1.4\nmu_s: 0.13\nmu_s: 0.2\n", "mu_s", "duplicate key"),
    ("block_mass: 1.4\nmu_z: 0.13\n", "mu_z", "unknown field"),
    ("block_mass: 1.4\n", "mu_s", "missing"),
    (b"\xff\xfe\x00b\x00l\x00o", "<file>", "not UTF-8"),
])
def test_bad_calibration_named_before_any_folder(tmp_path, repo, capsys, runs, content, field,
                                                 words):
    cal = tmp_path / "friction.yaml"
    cal.write_bytes(content if isinstance(content, bytes) else content.encode())
    data = _exp2(repo)
    data["calibration"] = str(cal)
    path = _write_yaml(tmp_path / "proto.yaml", data)
    _expect_exit_2(capsys, ["run", str(path), "--quiet"], cal, field, words)


def test_missing_calibration_points_to_the_wizard(tmp_path, repo, capsys, runs):
    data = _exp2(repo)
    data["calibration"] = str(tmp_path / "none.yaml")
    path = _write_yaml(tmp_path / "proto.yaml", data)
    _expect_exit_2(capsys, ["run", str(path)], tmp_path / "none.yaml", "<file>", "lab friction-id")


# ------------------------------------------------------------------------------ plan files
def _good_plan_doc() -> dict:
    """A plan that fits exp2 (arm held at q_start): passes every check; the cases break it."""
    N = N_STAGES
    plan = Plan(t=np.linspace(0.0, 1.5, N), tau=np.zeros((N, 5)), q=np.tile(Q_START, (N, 1)),
                v=np.zeros((N, 5)), q_obj=np.zeros((N, 3)), v_obj=np.zeros((N, 3)),
                lam=np.zeros(N), friction=np.zeros(N), phi=np.ones(N), psi=np.zeros(N),
                joint_names=("J1", "J2", "J3", "J4", "J5"), object_coordinates=("x", "y", "yaw"),
                status="solved", signals={"block_x": np.zeros(N), "block_y": np.full(N, -0.665)},
                task={"substeps": 2}, target=(0.0, -1.265), window=0.1)
    return json.loads(plan_file.dumps(plan))


def _plan_edit(path, value):
    def edit(doc):
        *head, last = path
        for k in head:
            doc = doc[k]
        if value is KeyError:
            del doc[last]
        else:
            doc[last] = value(doc[last]) if callable(value) else value
    return edit


PLAN_CASES = [
    (_plan_edit(["arrays", "tau"], lambda a: a[:-1] + [[1.0, 2.0]]), "arrays.tau", "rectangular"),
    (_plan_edit(["arrays", "q"], lambda a: [["a"] * 5] + a[1:]), "arrays.q", "numbers only"),
    (_plan_edit(["arrays", "lam"], lambda a: a[:-1] + [None]), "arrays.lam", "numbers only"),
    (_plan_edit(["arrays", "t"], "fast"), "arrays.t", "numbers only"),
    (_plan_edit(["arrays", "friction"], lambda a: [a]), "arrays.friction", "shape"),
    (_plan_edit(["signals", "phi"], KeyError), "signals.phi", "missing"),   # a gap signal
    (_plan_edit(["signals"], KeyError), "signals", "missing"),
    (_plan_edit(["signals", "block_x"], KeyError), "signals.block_x", "missing"),
    (_plan_edit(["signals", "block_y"], lambda a: a[:-1] + [math.nan]), "signals.block_y", "NaN"),
    (_plan_edit(["joint_names"], 5), "joint_names", "expected a JSON list"),
    (_plan_edit(["window"], "wide"), "window", "finite number"),
    (_plan_edit(["task"], [1, 2]), "task", "JSON object"),
    (_plan_edit(["task", "substeps"], "two"), "task.substeps", "whole number"),
    (_plan_edit(["format"], "cio-plan/0"), "format", "cio-plan/1"),
    (_plan_edit(["status"], "infeasible"), "status", "must not be run"),
    # loads, but does not fit the protocol
    (_plan_edit(["arrays", "tau"], lambda a: (100 * 30.0 * np.ones((N_STAGES, 5))).tolist()),
     "arrays.tau", "robot.torque_limit"),
    (_plan_edit(["arrays", "v"], lambda a: np.full((N_STAGES, 5), 50.0).tolist()), "arrays.v",
     "robot.velocity_limit"),
    (_plan_edit(["arrays", "q"], lambda a: [Q_START] + [[9.0, -1.2, 2.5, -1.05, 0.0]] * 39),
     "arrays.q", "URDF joint limits"),
    (_plan_edit(["arrays", "t"], lambda a: np.linspace(0, 3.0, N_STAGES).tolist()), "arrays.t",
     "task.horizon"),
    (_plan_edit(["joint_names"], ["a", "b", "c", "d", "e"]), "joint_names", "protocol's robot"),
    (_plan_edit(["task", "type"], "push_ball"), "task.type", "protocol's is 'push_block'"),
]


def _sim_plan(tmp_path, capsys, doc, field, words, text=None):
    path = tmp_path / "bad.plan.json"
    path.write_text(text if text is not None else json.dumps(doc))
    return _expect_exit_2(capsys, ["sim", "protocols/exp2.yaml", "--plan", str(path), "--json"],
                          path, field, words)


def test_good_plan_passes_the_checks(repo):
    from lab.planning import preflight
    proto = preflight.protocol(repo / "protocols" / "exp2.yaml")
    plan = plan_file.loads(json.dumps(_good_plan_doc()), "good")
    from lab.sim.sim import check_plan
    check_plan(plan, proto.robot, proto.task, "good", preflight.robot_model(proto))


@pytest.mark.parametrize("edit, field, words", PLAN_CASES)
def test_bad_plan_files_refused_before_motion(tmp_path, repo, capsys, no_motion, monkeypatch,
                                              edit, field, words):
    monkeypatch.chdir(repo)
    doc = _good_plan_doc()
    edit(doc)
    _sim_plan(tmp_path, capsys, doc, field, words)


@pytest.mark.parametrize("text, words", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"format": "cio-plan/1", "arrays": {"t": [NaN, 1]}', "not a readable JSON plan"),
    ("\x00\x01binary", "not a readable JSON plan"),
])
def test_unparseable_plan_files(tmp_path, repo, capsys, no_motion, monkeypatch, text, words):
    monkeypatch.chdir(repo)
    _sim_plan(tmp_path, capsys, None, "<file>", words, text=text)


def test_binary_plan_file_and_bad_warm_start(tmp_path, repo, capsys, monkeypatch):
    monkeypatch.chdir(repo)
    path = tmp_path / "bin.plan.json"
    path.write_bytes(b"\x80\x81\xfe\xff")
    _expect_exit_2(capsys, ["sim", "protocols/exp2.yaml", "--plan", str(path)], path, "<file>",
                   "not UTF-8")
    doc = _good_plan_doc()
    doc["arrays"] = {k: v[:10] for k, v in doc["arrays"].items()}
    doc["signals"] = {k: v[:10] for k, v in doc["signals"].items()}
    warm = tmp_path / "short.plan.json"
    warm.write_text(json.dumps(doc))
    _expect_exit_2(capsys, ["plan", "protocols/exp2.yaml", "--warm", str(warm)], warm,
                   "arrays.t", "task.stages is 40")


# ------------------------------------------------------------------------------ flags and output
@pytest.mark.parametrize("flags, field", [
    (["--mass", "-1", "--reading", "0.2"], "--mass"),
    (["--mass", "nan", "--reading", "0.2"], "--mass"),
    (["--mass", "1.4", "--reading", "0.2", "--reading", "-0.1"], "--reading"),
    (["--mass", "1.4", "--reading", "inf"], "--reading"),
    (["--rig", "sim", "--sim-mu", "-0.1"], "--sim-mu"),
    (["--rig", "sim", "--pulls", "0"], "--pulls"),
])
def test_friction_id_flags(tmp_path, capsys, flags, field):
    out = tmp_path / "friction.yaml"
    _expect_exit_2(capsys, ["friction-id", *flags, "--out", str(out)], "lab friction-id", field)
    assert not out.exists()


def test_output_paths_that_cannot_be_written(tmp_path, repo, capsys, monkeypatch):
    _expect_exit_2(capsys, ["friction-id", "--mass", "1.4", "--reading", "0.2", "--out",
                            str(tmp_path)], "lab friction-id", "--out", "cannot be written")
    (tmp_path / "a_file").write_text("")
    monkeypatch.chdir(repo)
    _expect_exit_2(capsys, ["plan", "protocols/exp2.yaml", "--out",
                            str(tmp_path / "a_file" / "p.plan.json")], "lab plan", "--out")


def test_json_output_has_no_bare_nan():
    from lab.sim.sim import Perturbation, SimOutcome
    z = np.zeros((2, 5))
    out = SimOutcome(
        t=np.array([0.0, 0.001]), q=z, v=z, tau=z, q_ref=z, normal_force=np.zeros(2),
        normal_force_measured=np.zeros(2), object_pose=np.zeros((2, 3)), object_tilt=np.zeros(2),
        tool_position=np.zeros((2, 3)), final_object_pose=np.array([0.0, np.nan, np.inf]),
        planned_final_object_position=np.zeros(2), target=np.zeros(2), window=0.1,
        impulse_plan_Ns=0.0, impulse_sim_Ns=0.0, max_tracking_error_rad=np.zeros(5),
        max_abs_torque=np.zeros(5), torque_limit=np.full(5, 30.0), saturated_steps=0, at_rest=True,
        upright=True, sim_wall_time_s=0.0, simulated_time_s=0.0, horizon_s=1.5, seed=0,
        perturbation=Perturbation(0.13, 1.4, (0.0, 0.0), 0.0, 0.0))
    assert math.isnan(out.impulse_ratio)               # 0/0: the case that printed bare NaN
    text = cli_args._json({"protocol": "exp2", **out.summary()})

    def refuse(name):
        raise AssertionError(f"bare {name} in JSON output")
    doc = json.loads(text, parse_constant=refuse)
    assert doc["impulse_ratio"] is None and doc["final_object_pose"] == [0.0, None, None]


def test_protocol_import_is_light(repo):
    code = ("import sys, lab.protocol.protocol; "
            "heavy = {'can', 'casadi', 'pinocchio', 'pybullet'}; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy))")
    r = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
    # and a protocol still loads, with its config classes where they always were importable
    from lab.control.controller import ControllerConfig
    from lab.protocol.protocol import load
    from planners.problem import RobotConfig, SolverConfig
    proto = load(repo / "protocols" / "exp2.yaml")
    assert isinstance(proto.robot, RobotConfig) and isinstance(proto.solver, SolverConfig)
    assert isinstance(proto.controller, ControllerConfig)


def test_wizard_asks_again_for_nan_inf_or_negative_mass():
    import io

    from calibration import wizard
    out = io.StringIO()
    cal = wizard.run(io.StringIO("nan\ninf\n-1\n1.4\n"), out, readings=[0.19, 0.18, 0.185],
                     note="test")
    assert cal.block_mass == 1.4
    assert out.getvalue().count("is not a positive number") == 3


@pytest.mark.parametrize("argv, flag", [
    (["mpc", "protocols/ball.yaml", "--latency-ms", "nan"], "--latency-ms"),
    (["mpc", "protocols/ball.yaml", "--latency-ms", "-3"], "--latency-ms"),
    (["mpc", "protocols/ball.yaml", "--seed", "-1"], "--seed"),
    (["sim", "protocols/ball.yaml", "--seed", "-1"], "--seed"),
    (["plan", "protocols/exp2.yaml", "--seed", "x"], "--seed"),
])
def test_bad_seed_or_latency_is_exit_2_naming_the_flag(argv, flag, repo):
    """numpy refuses negative seeds and a NaN latency cannot be rounded to control periods:
    both are refused by the argument parser, before any protocol is read."""
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "lab.cli", *argv], cwd=repo, capture_output=True,
                       text=True)
    assert r.returncode == 2 and flag in r.stderr and "Traceback" not in r.stderr
