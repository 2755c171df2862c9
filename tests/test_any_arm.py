"""Any arm's URDF taken at its word (issue 12, item 5): per-joint limits from the URDF as a
ceiling, the tool sphere from tool_radius, other links' contacts with the block found in sim
and kept away by the planner.  The second arm is the UR5 of protocols/ur5_push.yaml."""
from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET

import casadi as ca
import numpy as np
import pybullet as pb
import pytest
import yaml

from lab.protocol import protocol as P
from lab.sim import sim as S
from lab.sim.objects.block import BlockSpec
from lab.sim.world import World
from planners.clearance import Clearance, box_distance
from planners.plan import PlanError
from planners.problem import build_robot
from planners.schema import ConfigError

UR5_TAU = [150.0, 150.0, 150.0, 28.0, 28.0]     # effort of ur5_robot.urdf, actuated joints
UR5_VEL = [3.15, 3.15, 3.15, 3.2, 3.2]


@pytest.fixture(scope="module")
def ur5(repo):
    return P.load(repo / "protocols" / "ur5_push.yaml")


def _protocol(tmp_path, repo, name, edit):
    data = yaml.safe_load((repo / "protocols" / f"{name}.yaml").read_text())
    edit(data["robot"])
    path = tmp_path / "edited.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_limits_default_to_the_urdf_per_joint(ur5):
    robot = build_robot(ur5.robot, "ur5")
    np.testing.assert_array_equal(robot.tau_max, UR5_TAU)
    np.testing.assert_array_equal(robot.v_max, UR5_VEL)


@pytest.mark.parametrize("name", ["exp1", "exp2", "exp3"])
def test_anypulator_protocols_keep_their_limits(repo, name):
    """The three protocols state 30 N·m and 12 rad/s, which are the URDF's own values."""
    proto = P.load(repo / "protocols" / f"{name}.yaml")
    robot = build_robot(proto.robot)
    np.testing.assert_array_equal(robot.tau_max, np.full(5, 30.0))
    np.testing.assert_array_equal(robot.v_max, np.full(5, 12.0))
    default = build_robot(dataclasses.replace(proto.robot, torque_limit=None, velocity_limit=None))
    np.testing.assert_array_equal(default.tau_max, robot.tau_max)
    np.testing.assert_array_equal(default.v_max, robot.v_max)


def test_per_joint_lists_and_a_broadcast_number(tmp_path, repo):
    path = _protocol(tmp_path, repo, "ur5_push",
                     lambda r: r.update(torque_limit=[100, 120, 90, 20, 10], velocity_limit=2.0))
    robot = build_robot(P.load(path).robot, str(path))
    np.testing.assert_array_equal(robot.tau_max, [100, 120, 90, 20, 10])
    np.testing.assert_array_equal(robot.v_max, np.full(5, 2.0))


@pytest.mark.parametrize("edit, field, words", [
    (lambda r: r.update(torque_limit=[150, 150, 150, 28]), "robot.torque_limit",
     "one value per actuated joint (5), got 4"),
    (lambda r: r.update(velocity_limit=[1, "fast", 1, 1, 1]), "robot.velocity_limit[1]",
     "expected a number"),
    (lambda r: r.update(q_min=[0, 0, 0, 0, 0], q_max=[1, 1, 0, 1, 1]), "robot.q_max",
     "above the same joint's q_min"),
])
def test_bad_limit_lists_named_at_load(tmp_path, repo, edit, field, words):
    path = _protocol(tmp_path, repo, "ur5_push", edit)
    with pytest.raises(ConfigError) as info:
        P.load(path)
    assert str(path) in str(info.value) and f"'{field}'" in str(info.value)
    assert words in str(info.value)


@pytest.mark.parametrize("edit, field, words", [
    (lambda r: r.update(torque_limit=30.0), "robot.torque_limit", "wrist_1_joint 30 > 28"),
    (lambda r: r.update(velocity_limit=[3, 3, 3, 3, 4]), "robot.velocity_limit",
     "wrist_2_joint 4 > 3.2"),
    (lambda r: r.update(q_max=[7, 1, 1, 1, 1]), "robot.q_max", "shoulder_pan_joint 7"),
])
def test_above_the_urdf_is_exit_2_before_anything(tmp_path, repo, capsys, edit, field, words):
    """`lab sim` refuses with the file and the field, before planning or building a world."""
    from lab.cli import main

    path = _protocol(tmp_path, repo, "ur5_push", edit)
    assert main(["sim", str(path), "--json"]) == 2
    err = capsys.readouterr()
    assert err.out == ""
    assert str(path) in err.err and f"'{field}'" in err.err and words in err.err
    assert "planning" not in err.err and "simulating" not in err.err   # refused in preflight


def test_world_attaches_the_tool_sphere_and_uses_the_urdf_limits(ur5):
    """ur5_push.urdf gives the rod's head no collision shape: tool_radius declares it at {E}."""
    robot = build_robot(ur5.robot)
    with World(ur5.robot, BlockSpec.from_task(ur5.task)) as w:
        shapes = pb.getCollisionShapeData(w.robot, w.tool_link, physicsClientId=w.client)
        assert [s[2] for s in shapes] == [pb.GEOM_SPHERE]
        assert shapes[0][3][0] == pytest.approx(ur5.robot.tool_radius)
        np.testing.assert_allclose(w.tool_position(), robot.fk_tool(ur5.robot.q_start), atol=1e-9)
        np.testing.assert_array_equal(w.tau_max, UR5_TAU)
        w.set_torques(np.full(5, 1e3))
        np.testing.assert_array_equal(w._tau, UR5_TAU)          # clipped per joint


def test_contacts_of_other_links_are_recorded_by_name(ur5):
    """The block put where the wrist is: every contact is found, none is the tool's."""
    robot = build_robot(ur5.robot)
    robot.fk_tool(ur5.robot.q_start)                         # forward kinematics of every frame
    wrist = robot.pin_data.oMf[robot.pin_model.getFrameId("wrist_3_link")].translation.copy()
    with World(ur5.robot, BlockSpec.from_task(ur5.task)) as w:
        w.place_block(wrist[:2], 0.0)
        for _ in range(20):
            w.set_torques(robot.gravity(w.joint_state()[0]))
            w.step()
        assert w.impulse == 0.0                                  # not the tool ...
        assert {"wrist_3_link", "wrist_2_link"} & set(w.other_link_impulse)   # ... the wrist
        assert all(v >= 0 for v in w.other_link_impulse.values())
        assert "push_rod" not in w.other_link_impulse


def test_box_distance_numeric_and_symbolic_agree():
    rng = np.random.default_rng(1)
    size, centre, yaw = (0.23, 0.23, 0.29), np.array([0.1, -0.8]), 0.3
    normal = np.array([math.sin(yaw), -math.cos(yaw)])
    pts = np.c_[rng.uniform(-0.3, 0.5, 200), rng.uniform(-1.1, -0.5, 200), rng.uniform(-0.1, 0.5, 200)]
    num = box_distance(pts, centre, normal, size)
    p = ca.SX.sym("p", 3)
    fn = ca.Function("d", [p], [box_distance(p, ca.DM(centre), ca.DM(normal), size)])
    sym = np.array([float(fn(x)) for x in pts])
    np.testing.assert_allclose(sym, num, atol=1e-5)
    # a point 5 cm above the top centre, one 2 cm in front of the face, one inside
    local = np.array([[0, 0, 0.34], [0.135, 0, 0.1], [0.05, 0.02, 0.1]])
    R = np.array([[normal[0], -normal[1]], [normal[1], normal[0]]])
    world = np.c_[(local[:, :2] @ R.T) + centre, local[:, 2]]
    np.testing.assert_allclose(box_distance(world, centre, normal, size), [0.05, 0.02, -0.065],
                               atol=1e-12)


def test_clearance_from_the_urdf_collision_cylinders(ur5):
    clear = Clearance(build_robot(ur5.robot))
    links = {c.link for c in clear.capsules}
    assert {"upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
            "wrist_3_link"} <= links
    assert "push_rod" not in links and "tool_frame" not in links       # the tool is the tool
    q = np.tile(ur5.robot.q_start, (3, 1))
    far = clear.check(q, np.tile(ur5.task.block.start, (3, 1)), np.zeros(3), ur5.task.block.size)
    assert far == {}
    onto_wrist = clear.check(q, np.tile([0.0, -0.30], (3, 1)), np.zeros(3), ur5.task.block.size)
    assert "wrist_3_link" in onto_wrist and onto_wrist["wrist_3_link"] < 0


def test_links_without_readable_collision_shapes_are_named(ur5, repo, tmp_path):
    """A link with mass and no primitive the clearance reads (none, or a mesh) is reported,
    and building an arm task says so (a warning, not a silent skip)."""
    from planners.clearance import unguarded_links
    from planners.tasks.push_block import PushBlock
    assert unguarded_links(build_robot(ur5.robot).urdf_path, "tool_frame") == []
    root = ET.parse(repo / "data" / "robots" / "ur5_push.urdf").getroot()
    fore = next(lk for lk in root.findall("link") if lk.get("name") == "forearm_link")
    for col in fore.findall("collision"):
        geo = col.find("geometry")
        geo.remove(geo[0])                                 # a mesh: not read by the clearance
        ET.SubElement(geo, "mesh", filename="forearm.stl")
    path = tmp_path / "mesh_forearm.urdf"
    ET.ElementTree(root).write(path)
    assert unguarded_links(path, "tool_frame") == ["forearm_link"]
    robot = build_robot(dataclasses.replace(ur5.robot, urdf=str(path)))
    with pytest.warns(UserWarning, match=r"links forearm_link have no collision primitive"):
        PushBlock(robot, ur5.task, ur5.robot.q_start, ur5.robot.tool_radius)
    anyp = P.load(repo / "protocols" / "exp2.yaml").robot
    assert unguarded_links(build_robot(anyp).urdf_path, "tool_frame") == [
        "shoulder", "upper_arm", "forearm", "wrist1", "wrist2"]


# ------------------------------------------------------------------------------ slow: plan, sim
@pytest.fixture(scope="module")
def ur5_plan(ur5):
    from planners.planning import PlanningProblem
    problem = PlanningProblem(ur5.robot, ur5.task, ur5.solver, source=str(ur5.path))
    return problem, problem.plan(seed=0)


@pytest.mark.slow
def test_ur5_plans_and_tracks_inside_the_window_within_its_urdf_limits(ur5, ur5_plan):
    problem, plan = ur5_plan
    assert plan.status == "solved"
    assert np.all(np.abs(plan.tau) <= np.array(UR5_TAU) + 1e-6)
    assert np.all(np.abs(plan.v) <= np.array(UR5_VEL) + 1e-6)
    # the NLP kept every other link its margin from the block, between the stages too
    Z = problem.stages_from_plan(plan)
    assert problem.task.links_too_close(Z) == {}
    out = S.simulate(plan, ur5.robot, ur5.task, ur5.controller, ur5.sim)
    assert out.within_target and out.at_rest and out.upright and out.success
    assert out.other_link_contacts == {}
    assert out.impulse_sim_Ns > 0.5 * plan.impulse()          # the tool did the push
    assert np.all(np.abs(out.tau) <= np.array(UR5_TAU))       # every commanded torque
    assert out.saturated_steps == 0
    assert out.summary()["torque_limit_Nm"] == UR5_TAU


def _block_moved(proto, plan, dy: float):
    """The plan's arm motion with the block (plan and protocol alike) moved dy along +y,
    towards the base, where the wrist passes."""
    shift = np.array([0.0, dy])
    moved = dataclasses.replace(plan, q_obj=plan.q_obj + np.r_[shift, 0.0],
                                signals={**plan.signals,
                                         "block_x": plan.signals["block_x"] + shift[0],
                                         "block_y": plan.signals["block_y"] + shift[1]})
    block = dataclasses.replace(proto.task.block, start=tuple(np.add(proto.task.block.start, shift)))
    return moved, dataclasses.replace(proto.task, block=block)


@pytest.mark.slow
def test_a_plan_that_hits_the_block_with_another_link_is_refused(ur5, ur5_plan):
    """The same arm motion with the block 0.5 m nearer the base: the wrist would strike it.
    It is refused before any world is built (and the planner's own check says the same)."""
    problem, plan = ur5_plan
    moved, task = _block_moved(ur5, plan, 0.5)
    with pytest.raises(PlanError) as info:
        S.simulate(moved, ur5.robot, task, ur5.controller, ur5.sim, source="moved")
    assert "wrist" in str(info.value) and "'arrays.q'" in str(info.value)
    Z = problem.stages_from_plan(moved)
    assert any(k.startswith("wrist") for k in problem.task.links_too_close(Z))


@pytest.mark.slow
def test_sim_reports_the_link_that_hit_the_block(ur5, ur5_plan, monkeypatch):
    """Were such a plan tracked (the refusal switched off), the sim names the links that
    touched the block and does not call it a success, whatever the tool did."""
    moved, task = _block_moved(ur5, ur5_plan[1], 0.45)
    monkeypatch.setattr(S, "check_plan", lambda *a, **k: None)
    out = S.simulate(moved, ur5.robot, task, ur5.controller, ur5.sim)
    assert any(k.startswith("wrist") for k in out.other_link_contacts)
    assert all(v >= 0.0 for v in out.other_link_contacts.values())
    assert not out.success
    listed = {c["link"] for c in out.summary()["other_link_contacts"]}
    assert listed == set(out.other_link_contacts)


@pytest.mark.slow
def test_the_planner_does_not_call_a_plan_too_close_to_the_block_solved(ur5_plan):
    """With a margin no link can keep (10 m), the warm re-solve from the solved plan is found
    too close after the solve, every restart is spent and the plan is marked, never run."""
    problem, plan = ur5_plan
    saved = problem.solver_cfg, problem.task.clearance.margin
    try:
        problem.solver_cfg = dataclasses.replace(problem.solver_cfg, restarts=1)
        problem.task.clearance.margin = 10.0
        refused = problem.plan(seed=0, warm=plan)
    finally:
        problem.solver_cfg, problem.task.clearance.margin = saved
    assert refused.status == "link_collision" and not refused.usable
    close = refused.solver["attempts"][0]["links_too_close"]
    assert {"forearm_link", "wrist_3_link"} <= set(close)
    assert all(d < 10.0 for d in close.values())


def test_ur5_push_urdf_is_what_its_script_writes(repo):
    """data/robots/ur5_push.urdf is generated, not edited: the script still writes it."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_ur5_push",
                                                  repo / "data" / "robots" / "make_ur5_push.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.text() == (repo / "data" / "robots" / "ur5_push.urdf").read_text()
    root = ET.fromstring(script.text())
    efforts = {j.get("name"): float(j.find("limit").get("effort"))
               for j in root.findall("joint") if j.get("type") == "revolute"}
    assert efforts == {"shoulder_pan_joint": 150, "shoulder_lift_joint": 150, "elbow_joint": 150,
                       "wrist_1_joint": 28, "wrist_2_joint": 28, "wrist_3_joint": 28}
