"""What Foxglove's 3D panel needs to replay a push, written into a run's (or a plan's) MCAP.

Topics (foxglove-sdk schemas, protobuf-encoded, except the URDF text):

==========================  ===============================================================
``/robot_description``      the protocol's URDF, once [std_msgs/String as JSON: the text in
                            ``data``, what the 3D panel's URDF layer reads from a topic]
``/tf``                     every URDF joint's parent → child link transform, from forward
                            kinematics of the joint positions, and base → the object's frame
                            (named by its ObjectSpec.replay_name)
                            [foxglove.FrameTransforms], at 100 Hz (``lab.rig.rig.SAMPLE_EVERY``)
``/scene``                  the object's shape in its frame (ObjectSpec.shape), the tool's
                            sphere (frame of the tool), the target (the object's shape at the
                            target, faint; a planar target's window as a square) and the planned
                            tool path (base frame) [foxglove.SceneUpdate], once
==========================  ===============================================================

The object comes from the task's registry entry (lab.sim.objects): this module names no task.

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

from lab.sim.objects.base import ObjectSpec, Shape
from planners.plan import Plan, reference

ROBOT_DESCRIPTION = "std_msgs/String"     # the schema the URDF layer's topic source looks for
ROBOT_DESCRIPTION_SCHEMA = {
    "title": ROBOT_DESCRIPTION, "type": "object",
    "description": "URDF of the arm, the text in `data`",
    "properties": {"data": {"type": "string"}}}


def channels() -> list[tuple[str, str, str, str, bytes]]:
    """(topic, message encoding, schema name, schema encoding, schema bytes) of this module's
    topics, as the recorder registers them (for a live view to announce them early)."""
    from lab.logs.recorder import json_schema_bytes
    out = [("/robot_description", "json", ROBOT_DESCRIPTION, "jsonschema",
            json_schema_bytes(ROBOT_DESCRIPTION_SCHEMA))]
    for topic, message in (("/tf", fox.FrameTransforms), ("/scene", fox.SceneUpdate)):
        schema = message.get_schema()
        out.append((topic, "protobuf", schema.name, schema.encoding, bytes(schema.data)))
    return out


def _stamp(t_ns: int) -> fox.Timestamp:
    return fox.Timestamp(sec=int(t_ns) // 1_000_000_000, nsec=int(t_ns) % 1_000_000_000)


def _quaternion(R: np.ndarray) -> fox.Quaternion:
    x, y, z, w = pin.Quaternion(np.asarray(R, float)).coeffs()
    return fox.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _vec(p) -> fox.Vector3:
    return fox.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _yaw(yaw: float) -> fox.Quaternion:
    return _quaternion(pin.rpy.rpyToMatrix(0.0, 0.0, float(yaw)))


def _primitive(shape: Shape, pose: fox.Pose, alpha: float | None = None) -> dict:
    """The SceneEntity field that draws ``shape`` at ``pose`` (its own offset is the caller's
    to put in ``pose``), opaque as its colour says or as ``alpha``."""
    r, g, b, a = shape.color
    color = fox.Color(r=r, g=g, b=b, a=a if alpha is None else alpha)
    if shape.kind == "sphere":
        return {"spheres": [fox.SpherePrimitive(pose=pose, size=_vec(shape.size), color=color)]}
    return {"cubes": [fox.CubePrimitive(pose=pose, size=_vec(shape.size), color=color)]}


class Scene:
    """One recording's 3D scene: call :meth:`log_state` with measured joint positions and the
    object's ``replay_signals`` values."""

    def __init__(self, recorder, robot_cfg, robot_model, obj: ObjectSpec,
                 plan: Plan | None = None, t_ns: int = 0):
        self.recorder, self.robot_model, self.obj = recorder, robot_model, obj
        self.frame = obj.replay_name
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
        recorder.log_foxglove("/scene", self._scene(robot_cfg, plan, t_ns), t_ns)

    # -- per cycle -------------------------------------------------------------------------
    def log_state(self, t_ns: int, q, object_values=None) -> None:
        """Link transforms at joint positions ``q`` and the object where ``object_values`` (of
        its ``replay_signals``) put it (None: not drawn this time)."""
        self.recorder.log_foxglove("/tf", self.transforms(t_ns, q, object_values), t_ns)

    def transforms(self, t_ns: int, q, object_values=None) -> fox.FrameTransforms:
        model, data = self.robot_model.pin_model, self.robot_model.pin_data
        pin.framesForwardKinematics(model, data, np.asarray(q, float))
        stamp = _stamp(t_ns)
        out = []
        for parent, child in self.links:
            rel = data.oMf[self._frame_ids[parent]].actInv(data.oMf[self._frame_ids[child]])
            out.append(fox.FrameTransform(timestamp=stamp, parent_frame_id=parent,
                                          child_frame_id=child, translation=_vec(rel.translation),
                                          rotation=_quaternion(rel.rotation)))
        if object_values is not None:
            origin, yaw = self.obj.replay_frame(object_values)
            out.append(fox.FrameTransform(
                timestamp=stamp, parent_frame_id=self.base, child_frame_id=self.frame,
                translation=_vec(origin), rotation=_yaw(yaw)))
        return fox.FrameTransforms(transforms=out)

    # -- once ------------------------------------------------------------------------------
    def _scene(self, robot_cfg, plan: Plan | None, t_ns: int) -> fox.SceneUpdate:
        stamp = _stamp(t_ns)
        identity = fox.Pose(position=fox.Vector3(x=0, y=0, z=0),
                            orientation=fox.Quaternion(x=0, y=0, z=0, w=1))
        shape = self.obj.shape()
        entities = [
            fox.SceneEntity(timestamp=stamp, frame_id=self.frame, id=self.frame,
                            frame_locked=True, **_primitive(shape, fox.Pose(
                                position=_vec(shape.offset), orientation=_yaw(0.0)))),
            fox.SceneEntity(timestamp=stamp, frame_id=robot_cfg.tool_frame, id="tool",
                            frame_locked=True, spheres=[fox.SpherePrimitive(
                                pose=identity, size=_vec([2 * robot_cfg.tool_radius] * 3),
                                color=fox.Color(r=0.2, g=0.4, b=0.9, a=0.8))])]
        if plan is not None:
            entities += self._plan_entities(plan, stamp, identity)
        return fox.SceneUpdate(entities=entities)

    def _plan_entities(self, plan: Plan, stamp, identity) -> list:
        target = [float(v) for v in plan.target]
        out = []
        if len(target) == len(self.obj.replay_signals):       # the object where it should end
            origin, yaw = self.obj.replay_frame(target)
            shape = self.obj.shape()
            centre = np.asarray(origin) + pin.rpy.rpyToMatrix(0.0, 0.0, yaw) @ np.asarray(
                shape.offset)
            out.append(fox.SceneEntity(timestamp=stamp, frame_id=self.base, id="target",
                                       **_primitive(shape, fox.Pose(position=_vec(centre),
                                                                    orientation=_yaw(yaw)),
                                                    alpha=0.25)))
        if len(target) == 2:                                  # a planar target: its window
            (tx, ty), w = target, float(plan.window)
            corners = [(tx - w, ty - w), (tx + w, ty - w), (tx + w, ty + w), (tx - w, ty + w),
                       (tx - w, ty - w)]
            window = fox.LinePrimitive(type=fox.LinePrimitiveLineType.LineStrip, pose=identity,
                                       thickness=0.01, points=[fox.Point3(x=x, y=y, z=0.001)
                                                               for x, y in corners],
                                       color=fox.Color(r=0.1, g=0.7, b=0.2, a=1.0))
            out.append(fox.SceneEntity(timestamp=stamp, frame_id=self.base, id="target_window",
                                       lines=[window]))
        s = plan.signals
        path = fox.LinePrimitive(type=fox.LinePrimitiveLineType.LineStrip, pose=identity,
                                 thickness=0.005, points=[
                                     fox.Point3(x=float(x), y=float(y), z=float(z))
                                     for x, y, z in zip(s["tool_x"], s["tool_y"], s["tool_z"])],
                                 color=fox.Color(r=0.9, g=0.2, b=0.2, a=1.0))
        return out + [fox.SceneEntity(timestamp=stamp, frame_id=self.base,
                                      id="planned_tool_path", lines=[path])]


def export_plan(plan: Plan, robot_cfg, robot_model, path, obj: ObjectSpec,
                rate_hz: float = 100.0) -> Path:
    """A plan as an MCAP the 3D panel replays: the arm along q_opt(t), the object along the
    plan's ``obj.replay_signals``, before anything moves."""
    from lab.logs.recorder import Recorder

    path = Path(path)
    with Recorder(path, time_ns=lambda: 0) as rec:
        scene = Scene(rec, robot_cfg, robot_model, obj, plan)
        t_stage = np.asarray(plan.t, float)
        signals = [np.asarray(plan.signals[s], float) for s in obj.replay_signals]
        for i in range(int(math.floor(plan.horizon * rate_hz + 1e-9)) + 1):
            t = i / rate_hz
            scene.log_state(int(round(t * 1e9)), reference(plan, t).q,
                            [float(np.interp(t, t_stage, s)) for s in signals])
    return path
