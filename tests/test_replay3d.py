"""Foxglove 3D replay: a recorded rig session's MCAP carries the URDF, a transform per link and
for the block, and the scene, and the transforms are the forward kinematics of the recorded
joint states (checked against the planner's CasADi kinematics, not the pinocchio calls that
wrote them)."""
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from mcap.reader import make_reader

from lab.control.tracking import track
from lab.logs.protobuf_decode import Decoder
from lab.logs.recorder import Recorder
from lab.rig.rig import SimRig
from lab.sim.objects.block import BlockSpec
from lab.sim.replay3d import Scene, export_plan
from planners.objects.block import push_normal

pytestmark = pytest.mark.slow

BLOCK_FRAME = BlockSpec.replay_name


def _read(path):
    """{topic: [(log_time, message dict)]} with the mcap library's reader; protobuf channels
    decoded from the schema in the file."""
    out, decoders = {}, {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, msg in reader.iter_messages():
            if channel.message_encoding == "protobuf":
                dec = decoders.setdefault(schema.id, Decoder(schema.data))
                doc = dec.decode(schema.name, msg.data)
            else:
                import json
                doc = json.loads(msg.data)
            out.setdefault(channel.topic, []).append((msg.log_time, schema.name, doc))
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    return out, attachments


def _matrix(tf) -> np.ndarray:
    r, p = tf["rotation"], tf.get("translation", {})
    x, y, z, w = (r.get(k, 0.0) for k in "xyzw")
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = [p.get(k, 0.0) for k in "xyz"]
    return T


def _chain(transforms, base, leaf) -> np.ndarray:
    parent = {t["child_frame_id"]: t for t in transforms}
    T, frame = np.eye(4), leaf
    while frame != base:
        t = parent[frame]
        T = _matrix(t) @ T
        frame = t["parent_frame_id"]
    return T


def test_recorded_push_replays_as_forward_kinematics(solved_plans, tmp_path):
    proto, problem, plan = solved_plans["exp2"]
    robot_model = problem.robot
    path = tmp_path / "execute_rep01.mcap"
    rig = SimRig(proto.robot, robot_model, BlockSpec.from_task(proto.task), proto.rig,
                 proto.sim, proto.controller.rate_hz)
    try:
        rig.start()
        rig.arm()
        with Recorder(path, time_ns=rig.clock.now_ns) as rec:
            rig.attach(rec, Scene(rec, proto.robot, robot_model, BlockSpec.from_task(proto.task),
                                  plan, rig.clock.now_ns()))
            track(rig, plan, proto.controller, robot_model.tau_max,
                  push_normal(proto.task.block.yaw), extra_s=0.3)
            rig.attach(None)
    finally:
        rig.close()
    topics, attachments = _read(path)

    urdf = proto.robot.urdf_path().read_text()
    assert topics["/robot_description"][0][2]["data"] == urdf
    assert attachments["robot.urdf"].decode() == urdf
    (_, schema, scene), = topics["/scene"]
    assert schema == "foxglove.SceneUpdate"
    ids = {e["id"]: e for e in scene["entities"]}
    assert set(ids) == {"block", "tool", "target", "target_window", "planned_tool_path"}
    assert ids["block"]["frame_id"] == BLOCK_FRAME
    size = ids["block"]["cubes"][0]["size"]
    assert [size["x"], size["y"], size["z"]] == pytest.approx(list(proto.task.block.size))
    assert len(ids["planned_tool_path"]["lines"][0]["points"]) == len(plan.signals["tool_x"])

    joints = {t: m for t, _, m in topics["/joint_states"]}
    poses = {t: m for t, _, m in topics["/block/pose"]}
    links = {j.find("child").get("link") for j in ET.fromstring(urdf).findall("joint")}
    tfs = topics["/tf"]
    assert len(tfs) >= int(plan.horizon * 100) and all(s == "foxglove.FrameTransforms"
                                                       for _, s, _ in tfs)
    fk = robot_model.cs_fk_tool
    moved = []
    for t, _, msg in tfs:
        transforms = msg["transforms"]
        assert {x["child_frame_id"] for x in transforms} == links | {BLOCK_FRAME}
        q = np.array([j["position"] for j in joints[t]["joints"]])      # same log time
        tool = _chain(transforms, "base_link", proto.robot.tool_frame)
        np.testing.assert_allclose(tool[:3, 3], np.asarray(fk(q)).ravel(), atol=1e-9)
        np.testing.assert_allclose(tool[:3, :3], robot_model.tool_rotation(q), atol=1e-9)
        block = _chain(transforms, "base_link", BLOCK_FRAME)
        p = poses.get(t)
        if p is not None:                                   # x_O = push normal at yaw θ
            np.testing.assert_allclose(block[:2, 3], [p["x"], p["y"]], atol=1e-9)
            np.testing.assert_allclose(block[:3, 0], push_normal(p["yaw"]), atol=1e-9)
        moved.append(block[1, 3])
    # the block was pushed along −y by about the plan's displacement
    assert moved[0] - moved[-1] == pytest.approx(proto.task.displacement, abs=0.1)


def test_a_plan_exports_for_a_look_before_it_runs(solved_plans, tmp_path):
    proto, problem, plan = solved_plans["exp2"]
    path = export_plan(plan, proto.robot, problem.robot, tmp_path / "plan.mcap",
                       BlockSpec.from_task(proto.task))
    topics, _ = _read(path)
    tfs = topics["/tf"]
    assert len(tfs) == int(plan.horizon * 100) + 1
    fk = problem.robot.cs_fk_tool
    last = tfs[-1][2]["transforms"]
    tool = _chain(last, "base_link", proto.robot.tool_frame)
    np.testing.assert_allclose(tool[:3, 3], np.asarray(fk(plan.q[-1])).ravel(), atol=1e-9)
    block = _chain(last, "base_link", BLOCK_FRAME)
    np.testing.assert_allclose(block[:2, 3], plan.final_object_position, atol=1e-9)


@pytest.mark.parametrize("name, kind", [("ball", "spheres"), ("door", "cubes")])
def test_the_ball_and_the_door_replay_from_their_plans(protocol_plans, tmp_path, name, kind):
    """Any arm task's plan replays: the object's frame (from the registry's ObjectSpec) follows
    the plan's signals — the ball's centre at z = R, the door turned about its hinge by θ(t)."""
    from lab.sim.objects import object_spec
    proto, problem, plan = protocol_plans.plan(name)
    obj = object_spec(proto.task.type).from_task(proto.task)
    path = export_plan(plan, proto.robot, problem.robot, tmp_path / "plan.mcap", obj)
    topics, _ = _read(path)
    (_, _, scene), = topics["/scene"]
    ids = {e["id"]: e for e in scene["entities"]}
    assert {obj.replay_name, "tool", "target", "planned_tool_path"} <= set(ids)
    assert kind in ids[obj.replay_name] and ids[obj.replay_name]["frame_id"] == obj.replay_name
    tfs = topics["/tf"]
    assert len(tfs) == int(plan.horizon * 100) + 1
    t_stage = np.asarray(plan.t)
    for t_ns, _, msg in tfs[::25]:
        t = t_ns * 1e-9
        T = _chain(msg["transforms"], "base_link", obj.replay_name)
        if name == "ball":
            x, y = (np.interp(t, t_stage, plan.signals[s]) for s in ("ball_x", "ball_y"))
            np.testing.assert_allclose(T[:3, 3], [x, y, proto.task.ball.radius], atol=1e-9)
        else:
            theta = np.interp(t, t_stage, plan.signals["theta"])
            d = proto.task.door
            np.testing.assert_allclose(T[:2, 3], d.hinge, atol=1e-9)
            yaw = d.yaw + theta                              # x_O along the slab's hinge side
            np.testing.assert_allclose(T[:2, 0], [np.cos(yaw), np.sin(yaw)], atol=1e-9)
    if name == "ball":
        size = ids["ball"]["spheres"][0]["size"]
        assert size["x"] == pytest.approx(2 * proto.task.ball.radius)
