"""Adversarial URDFs (issue 24, "nothing trusted"): a URDF's numbers are checked before anything
is built from them — pinocchio takes a negative mass, a NaN inertia or a zero velocity limit
without a word, and several of those then started a 20–50 s compilation first.

Each variant is data/robots/anypulator.urdf with one value edited (ElementTree), loaded with
exp2's robot section the way planners.problem.build_robot does.
"""
from __future__ import annotations

import dataclasses
import time
import xml.etree.ElementTree as ET

import pinocchio as pin
import pytest

from lab.protocol import protocol as P
from planners import rbd
from planners.problem import build_robot
from planners.robot import RobotModel, RobotModelError
from planners.schema import ConfigError


@pytest.fixture(scope="module")
def robot_cfg(repo):
    return P.load(repo / "protocols" / "exp2.yaml").robot


def _model(cfg, urdf) -> RobotModel:
    """RobotModel as planners.problem.build_robot builds it, from another URDF."""
    return RobotModel(urdf, cfg.actuated_joints, cfg.locked_joints, cfg.tool_frame,
                      cfg.velocity_limit, cfg.torque_limit, cfg.q_min, cfg.q_max)


def _variant(repo, tmp_path, edit, name="edited.urdf"):
    tree = ET.parse(repo / "data" / "robots" / "anypulator.urdf")
    edit(tree.getroot())
    path = tmp_path / name
    tree.write(path, encoding="unicode")
    return path


def _link(root, name):
    return next(e for e in root.findall("link") if e.get("name") == name)


def _joint(root, name):
    return next(e for e in root.findall("joint") if e.get("name") == name)


def limit(joint, **attrs):
    return lambda root: [_joint(root, joint).find("limit").set(k, v) for k, v in attrs.items()]


def mass(link, value):
    return lambda root: _link(root, link).find("inertial/mass").set("value", value)


def inertia(link, **attrs):
    return lambda root: [_link(root, link).find("inertial/inertia").set(k, v)
                         for k, v in attrs.items()]


def prismatic(joint, **attrs):
    def edit(root):
        _joint(root, joint).set("type", "prismatic")
        limit(joint, lower="-0.1", upper="0.1", **attrs)(root)
    return edit


CASES = {
    # name: (edit, link or joint named, attribute named, a word of what is allowed)
    "velocity_zero": (limit("J3", velocity="0"), "joint 'J3'", "velocity", "> 0"),
    "velocity_negative": (limit("J3", velocity="-12"), "joint 'J3'", "velocity", "> 0"),
    "velocity_nan": (limit("J4", velocity="nan"), "joint 'J4'", "velocity", "finite"),
    "velocity_absurd": (limit("J1", velocity="1e4"), "joint 'J1'", "velocity", "1000 rad/s"),
    "effort_absurd": (limit("J2", effort="1e308"), "joint 'J2'", "effort", "1e+06 N·m"),
    "effort_above_any_arm": (limit("J2", effort="5e6"), "joint 'J2'", "effort", "1e+06 N·m"),
    "effort_zero": (limit("J5", effort="0"), "joint 'J5'", "effort", "> 0"),
    "effort_prismatic_absurd": (prismatic("J1", effort="2e7"), "joint 'J1' (prismatic)",
                                "effort", "1e+06 N"),
    "velocity_prismatic_absurd": (prismatic("J1", velocity="500"), "joint 'J1' (prismatic)",
                                  "velocity", "100 m/s"),
    "lower_above_upper": (limit("J3", lower="3", upper="2.6"), "joint 'J3'", "lower upper",
                          "lower < upper"),
    "lower_equals_upper": (limit("J3", lower="1", upper="1"), "joint 'J3'", "lower upper",
                           "lower < upper"),
    "upper_infinite": (limit("J2", upper="inf"), "joint 'J2'", "lower upper", "finite"),
    "mass_negative": (mass("upper_arm", "-1.2"), "link 'upper_arm'", "<mass value>", "> 0 kg"),
    "mass_nan": (mass("forearm", "nan"), "link 'forearm'", "<mass value>", "finite"),
    "mass_infinite": (mass("wrist1", "inf"), "link 'wrist1'", "<mass value>", "finite"),
    "mass_zero_with_inertia": (mass("tool", "0"), "link 'tool'", "<mass value>", "massless"),
    "inertia_nan": (inertia("forearm", ixx="nan"), "link 'forearm'", "<inertia>", "finite"),
    "inertia_zero": (inertia("wrist2", ixx="0", iyy="0", izz="0"), "link 'wrist2'",
                     "<inertia>", "positive definite"),
    "inertia_not_positive_definite": (inertia("forearm", ixy="1e-2"), "link 'forearm'",
                                      "<inertia>", "positive definite"),
    "inertia_negative": (inertia("shoulder", izz="-2.137e-3"), "link 'shoulder'", "<inertia>",
                         "positive definite"),
    "inertia_triangle": (inertia("forearm", ixx="1e-2"), "link 'forearm'", "<inertia>",
                         "triangle inequality"),
    # the base link carries no joint but its inertial is the URDF's word all the same
    "base_mass_negative": (mass("base_link", "-2"), "link 'base_link'", "<mass value>", "> 0"),
}


@pytest.mark.parametrize("name", CASES)
def test_a_bad_urdf_value_is_refused_naming_where_and_what(repo, tmp_path, robot_cfg, name):
    edit, where, attribute, allowed = CASES[name]
    path = _variant(repo, tmp_path, edit)
    with pytest.raises(RobotModelError) as info:
        _model(robot_cfg, path)
    message = str(info.value)
    assert str(path) in message and where in message and attribute in message, message
    assert "allowed" in message and allowed in message, message
    assert len(message.encode()) <= 1024


@pytest.mark.parametrize("name", ["velocity_zero", "mass_negative", "inertia_nan",
                                  "effort_absurd"])
def test_refused_before_anything_is_built(repo, tmp_path, robot_cfg, name, monkeypatch):
    """The XML pass comes first: neither pinocchio nor the CasADi tree (whose functions the
    task compiles) is reached."""
    def boom(*args, **kwargs):
        raise AssertionError("built from a URDF that should have been refused")

    monkeypatch.setattr(pin, "buildModelFromUrdf", boom)
    monkeypatch.setattr(rbd.Tree, "from_pinocchio", boom)
    path = _variant(repo, tmp_path, CASES[name][0])
    t0 = time.perf_counter()
    with pytest.raises(RobotModelError):
        _model(robot_cfg, path)
    assert time.perf_counter() - t0 < 1.0


def test_a_protocol_with_a_bad_urdf_is_a_config_error_naming_robot(repo, tmp_path, robot_cfg):
    path = _variant(repo, tmp_path, CASES["velocity_zero"][0])
    with pytest.raises(ConfigError) as info:
        build_robot(dataclasses.replace(robot_cfg, urdf=str(path)), "exp2.yaml")
    assert info.value.field == "robot" and "joint 'J3'" in str(info.value)


def test_a_long_name_keeps_the_message_short(repo, tmp_path, robot_cfg):
    def edit(root):
        link = _link(root, "forearm")
        link.set("name", "f" * 5000)
        for joint in root.findall("joint"):
            for end in ("parent", "child"):
                if joint.find(end).get("link") == "forearm":
                    joint.find(end).set("link", "f" * 5000)
        link.find("inertial/mass").set("value", "-1")
    path = _variant(repo, tmp_path, edit, "long_" + "x" * 150 + ".urdf")
    with pytest.raises(RobotModelError) as info:
        _model(robot_cfg, path)
    assert len(str(info.value).encode()) <= 1024 and "<mass value>" in str(info.value)


# ---------------------------------------------------------------------------- still loads
def _massless_frame(root):
    """tool_frame given an explicit zero inertial (as example-robot-data's UR5 writes ee_link,
    base and tool0)."""
    frame = _link(root, "tool_frame")
    inertial = ET.SubElement(frame, "inertial")
    ET.SubElement(inertial, "mass", value="0")
    ET.SubElement(inertial, "inertia", ixx="0", iyy="0", izz="0", ixy="0", ixz="0", iyz="0")


FINE = {
    "untouched": lambda root: None,
    "massless_frame_with_a_zero_inertial": _massless_frame,
    # a thin disc meets the triangle inequality with equality; written to 4 digits it may
    # exceed it by 1e-6 kg·m² (2e-4 of its trace): rounding, not a broken body
    "disc_rounded_to_4_digits": inertia("tool", ixx="1.234e-3", iyy="1.234e-3", izz="2.469e-3",
                                        ixy="0", ixz="0", iyz="0"),
    # J6 is locked in exp2: its limits take no part in the plan
    "locked_joint_limits_not_read": limit("J6", effort="1e308", velocity="0"),
    "large_but_physical_limits": limit("J2", effort="2e5", velocity="900"),
}


@pytest.mark.parametrize("name", FINE)
def test_a_sound_urdf_still_loads(repo, tmp_path, robot_cfg, name):
    robot = _model(robot_cfg, _variant(repo, tmp_path, FINE[name]))
    assert robot.nq == len(robot_cfg.actuated_joints)
