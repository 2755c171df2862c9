"""Protocol validation: every bad value names the file, the field and what is allowed."""
import pytest
import yaml

from lab.protocol import protocol as P
from planners.schema import ConfigError


def _write(tmp_path, repo, edit):
    data = yaml.safe_load((repo / "protocols" / "exp2.yaml").read_text())
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("name", ["exp1", "exp2", "exp3"])
def test_shipped_protocols_load(repo, name):
    proto = P.load(repo / "protocols" / f"{name}.yaml")
    assert proto.name == name
    assert proto.task.displacement == {"exp1": 0.7, "exp2": 0.6, "exp3": 0.4}[name]


@pytest.mark.parametrize("edit, field, words", [
    (lambda d: d["task"].update(displacment=0.6), "task.displacment", "unknown field"),
    (lambda d: d["task"].update(window=-1), "task.window", "out of range"),
    (lambda d: d["task"]["block"].update(mass="heavy"), "task.block.mass", "expected a number"),
    (lambda d: d["task"].update(type="juggle"), "task.type", "push_block"),
    (lambda d: d["robot"].update(q_start=[0, 1]), "robot.q_start", "one value per actuated joint"),
    (lambda d: d["robot"].update(tool_radius=float("nan")), "robot.tool_radius", "finite"),
    (lambda d: d["solver"].update(hessian="newton"), "solver.hessian", "limited-memory"),
    (lambda d: d.update(robots={}), "robots", "unknown section"),
    (lambda d: d["task"]["block"].update(start=[0.0]), "task.block.start", "expected 2 values"),
])
def test_bad_field_is_named(tmp_path, repo, edit, field, words):
    path = _write(tmp_path, repo, edit)
    with pytest.raises(ConfigError) as info:
        P.load(path)
    msg = str(info.value)
    assert str(path) in msg and f"'{field}'" in msg and words in msg


def test_robot_errors_are_config_errors(tmp_path, repo):
    from planners.problem import build_robot

    def j9(d):                     # a joint the URDF does not have (its drive on can1 too)
        d["robot"].update(actuated_joints=["J1", "J2", "J3", "J4", "J9"])
        d["rig"]["buses"][1]["drives"] = ["J4", "J9"]
    path = _write(tmp_path, repo, j9)
    proto = P.load(path)
    with pytest.raises(ConfigError) as info:
        build_robot(proto.robot, str(path))
    assert "J9" in str(info.value) and "'robot'" in str(info.value)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="no such protocol file"):
        P.load(tmp_path / "nope.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("task: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        P.load(bad)
