"""What Foxglove's 3D panel needs to replay a push, written into a run's (or a plan's) MCAP.

Topics (foxglove-sdk schemas, protobuf-encoded, except the URDF text):

==========================  ===============================================================
``/robot_description``      the protocol's URDF, once [std_msgs/String as JSON: the text in
                            ``data``, what the 3D panel's URDF layer reads from a topic]
``/tf``                     every URDF joint's parent → child link transform, from forward
                            kinematics of the joint positions, and base → ``block``
                            [foxglove.FrameTransforms], at 100 Hz (``lab.rig.SAMPLE_EVERY``)
``/scene``                  the block's box (frame ``block``), the tool's sphere (frame of the
                            tool), the target window and the planned tool path (base frame)
                            [foxglove.SceneUpdate], once
==========================  ===============================================================

The URDF is also attached (``robot.urdf``).  Transforms carry the timestamp of the joint
states they were computed from (the same ``log_time`` as the ``/joint_states`` message).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
from foxglove import messages as fox

from planners.objects.block import body_yaw
from planners.plan import Plan, reference

BLOCK_FRAME = "block"

ROBOT_DESCRIPTION = "std_msgs/String"     # the schema the URDF layer's topic source looks for
ROBOT_DESCRIPTION_SCHEMA = {
    "title": ROBOT_DESCRIPTION, "type": "object",
    "description": "URDF of the arm, the text in `data`",
    "properties": {"data": {"type": "string"}}}


def _stamp(t_ns: int) -> fox.Timestamp:
    return fox.Timestamp(sec=int(t_ns) // 1_000_000_000, nsec=int(t_ns) % 1_000_000_000)


def _quaternion(R: np.ndarray) -> fox.Quaternion:
    x, y, z, w = pin.Quaternion(np.asarray(R, float)).coeffs()
    return fox.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _vec(p) -> fox.Vector3:
    return fox.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


class Scene:
    """One recording's 3D scene: call :meth:`log_state` with measured joint positions."""

    def __init__(self, recorder, robot_cfg, robot_model, block_size, plan: Plan | None = None,
                 t_ns: int = 0):
        self.recorder, self.robot_model = recorder, robot_model
        urdf = Path(robot_cfg.urdf_path()).read_text()
        root = ET.fromstring(urdf)
        self.base = robot_model.pin_model.frames[1].name          # the URDF's root link
        self.links = [(j.find("parent").get("link"), j.find("child").get("link"))
                      for j in root.findall("joint")]
        self._frame_ids = {name: robot_model.pin_model.getFrameId(name)
                           for pair in self.links for name in pair}
        recorder.register_schema(ROBOT_DESCRIPTION, ROBOT_DESCRIPTION_SCHEMA)
        recorder.log("/robot_description", {"data": urdf}, t_ns, schema_name=ROBOT_DESCRIPTION)
        recorder.add_attachment("robot.urdf", "application/xml", urdf.encode(), t_ns)
        recorder.log_foxglove("/scene", self._scene(robot_cfg, block_size, plan, t_ns), t_ns)

    # -- per cycle -------------------------------------------------------------------------
    def log_state(self, t_ns: int, q, block_pose=None) -> None:
        """Link transforms at joint positions ``q`` and the block at (x, y, θ) (None: off)."""
        self.recorder.log_foxglove("/tf", self.transforms(t_ns, q, block_pose), t_ns)

    def transforms(self, t_ns: int, q, block_pose=None) -> fox.FrameTransforms:
        model, data = self.robot_model.pin_model, self.robot_model.pin_data
        pin.framesForwardKinematics(model, data, np.asarray(q, float))
        stamp = _stamp(t_ns)
        out = []
        for parent, child in self.links:
            rel = data.oMf[self._frame_ids[parent]].actInv(data.oMf[self._frame_ids[child]])
            out.append(fox.FrameTransform(timestamp=stamp, parent_frame_id=parent,
                                          child_frame_id=child, translation=_vec(rel.translation),
                                          rotation=_quaternion(rel.rotation)))
        if block_pose is not None:
            x, y, theta = (float(v) for v in block_pose)
            out.append(fox.FrameTransform(                 # {O} on the table, x_O = push
                timestamp=stamp, parent_frame_id=self.base, child_frame_id=BLOCK_FRAME,
                translation=fox.Vector3(x=x, y=y, z=0.0),
                rotation=_quaternion(pin.rpy.rpyToMatrix(0.0, 0.0, body_yaw(theta)))))
        return fox.FrameTransforms(transforms=out)

    # -- once ------------------------------------------------------------------------------
    def _scene(self, robot_cfg, block_size, plan: Plan | None, t_ns: int) -> fox.SceneUpdate:
        stamp = _stamp(t_ns)
        L, W, H = (float(s) for s in block_size)
        identity = fox.Pose(position=fox.Vector3(x=0, y=0, z=0),
                            orientation=fox.Quaternion(x=0, y=0, z=0, w=1))
        entities = [
            fox.SceneEntity(timestamp=stamp, frame_id=BLOCK_FRAME, id="block", frame_locked=True,
                            cubes=[fox.CubePrimitive(
                                pose=fox.Pose(position=fox.Vector3(x=0, y=0, z=H / 2),
                                              orientation=fox.Quaternion(x=0, y=0, z=0, w=1)),
                                size=fox.Vector3(x=L, y=W, z=H),
                                color=fox.Color(r=0.8, g=0.6, b=0.3, a=0.9))]),
            fox.SceneEntity(timestamp=stamp, frame_id=robot_cfg.tool_frame, id="tool",
                            frame_locked=True, spheres=[fox.SpherePrimitive(
                                pose=identity, size=_vec([2 * robot_cfg.tool_radius] * 3),
                                color=fox.Color(r=0.2, g=0.4, b=0.9, a=0.8))])]
        if plan is not None:
            entities += self._plan_entities(plan, stamp, identity)
        return fox.SceneUpdate(entities=entities)

    def _plan_entities(self, plan: Plan, stamp, identity) -> list:
        tx, ty = (float(v) for v in plan.target)
        w = float(plan.window)
        corners = [(tx - w, ty - w), (tx + w, ty - w), (tx + w, ty + w), (tx - w, ty + w),
                   (tx - w, ty - w)]
        window = fox.LinePrimitive(type=fox.LinePrimitiveLineType.LineStrip, pose=identity,
                                   thickness=0.01, points=[fox.Point3(x=x, y=y, z=0.001)
                                                           for x, y in corners],
                                   color=fox.Color(r=0.1, g=0.7, b=0.2, a=1.0))
        s = plan.signals
        path = fox.LinePrimitive(type=fox.LinePrimitiveLineType.LineStrip, pose=identity,
                                 thickness=0.005, points=[
                                     fox.Point3(x=float(x), y=float(y), z=float(z))
                                     for x, y, z in zip(s["tool_x"], s["tool_y"], s["tool_z"])],
                                 color=fox.Color(r=0.9, g=0.2, b=0.2, a=1.0))
        return [fox.SceneEntity(timestamp=stamp, frame_id=self.base, id="target_window",
                                lines=[window]),
                fox.SceneEntity(timestamp=stamp, frame_id=self.base, id="planned_tool_path",
                                lines=[path])]


def export_plan(plan: Plan, robot_cfg, robot_model, path, block_size, yaw: float,
                rate_hz: float = 100.0) -> Path:
    """A plan as an MCAP the 3D panel replays: the arm along q_opt(t), the block along the
    planned centre (yaw fixed), before anything moves."""
    from lab.recorder import Recorder

    path = Path(path)
    with Recorder(path, time_ns=lambda: 0) as rec:
        scene = Scene(rec, robot_cfg, robot_model, block_size, plan)
        t_stage = np.asarray(plan.t, float)
        for i in range(int(math.floor(plan.horizon * rate_hz + 1e-9)) + 1):
            t = i / rate_hz
            x = np.interp(t, t_stage, plan.signals["block_x"])
            y = np.interp(t, t_stage, plan.signals["block_y"])
            scene.log_state(int(round(t * 1e9)), reference(plan, t).q, (x, y, yaw))
    return path
