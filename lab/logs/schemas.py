"""The JSON schemas of the run recordings' topics (:data:`SCHEMAS`, Foxglove's where one fits)
and the topic each belongs to (:data:`TOPICS`); :mod:`lab.logs.recorder` registers them."""
from __future__ import annotations

from typing import Any

_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.JointStates": {
        "title": "foxglove.JointStates", "description": "The state of a set of joints",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "joints": {"type": "array", "items": {
                "title": "foxglove.JointState", "type": "object",
                "properties": {"name": {"type": "string"},
                               "position": {"type": "number"},
                               "velocity": {"type": "number"},
                               "effort": {"type": "number"}}}}}},
    "lab.JointReference": {
        "title": "lab.JointReference",
        "description": "Per-joint MIT references after clamping: tau = kp (position - q) + "
                       "kd (velocity - v) + effort (thesis eq. 4.13)",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "joints": {"type": "array", "items": {
                "type": "object",
                "properties": {"name": {"type": "string"}, "position": {"type": "number"},
                               "velocity": {"type": "number"}, "kp": {"type": "number"},
                               "kd": {"type": "number"}, "effort": {"type": "number"}}}}}},
    "lab.CanFrame": {
        "title": "lab.CanFrame", "type": "object",
        "properties": {"timestamp": _TIME, "direction": {"type": "string", "enum": ["tx", "rx"]},
                       "id": {"type": "integer"}, "dlc": {"type": "integer"},
                       "data": {"type": "string", "description": "hex"}}},
    "lab.Wrench": {
        "title": "lab.Wrench", "type": "object",
        "description": "Force [N] and torque [N m] in the sensor frame",
        "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"},
            "force": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "torque": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "rdt_sequence": {"type": "integer"}, "ft_sequence": {"type": "integer"},
            "status": {"type": "integer"}}},
    "lab.DriveStatus": {
        "title": "lab.DriveStatus", "type": "object",
        "description": "Temperature [°C] and error code of each drive (8-byte MIT replies), "
                       "logged when they change",
        "properties": {"timestamp": _TIME, "drives": {"type": "array", "items": {
            "type": "object", "properties": {"name": {"type": "string"},
                                             "temperature_c": {"type": ["number", "null"]},
                                             "error_code": {"type": ["integer", "null"]}}}}}},
    "lab.BusStats": {
        "title": "lab.BusStats", "type": "object",
        "description": "One CAN channel's statistics, cumulative since the rig started "
                       "(drivers.bus_stats.CycleStats.summary): control cycles, each drive's "
                       "missed replies, reply latency (first command sent to last reply "
                       "collected) [ns], frame counters; written at the end of each motion",
        "properties": {
            "timestamp": _TIME, "channel": {"type": "string"},
            "cycles": {"type": "integer", "minimum": 0},
            "latency_median_ns": {"type": ["number", "null"]},
            "latency_p99_ns": {"type": ["number", "null"]},
            "latency_max_ns": {"type": ["number", "null"]},
            "missed_replies": {"type": "array", "items": {
                "type": "object", "properties": {"name": {"type": "string"},
                                                 "count": {"type": "integer", "minimum": 0}}}},
            "frames": {"type": "object", "description": "frame counters by kind "
                                                        "(drivers.bus_stats.FrameCounters)",
                       "additionalProperties": {"type": "integer", "minimum": 0}}}},
    "lab.BlockPose": {
        "title": "lab.BlockPose", "type": "object",
        "description": "Block footprint centre x, y [m] and yaw [rad] in {I} (simulation ground truth)",
        "properties": {"timestamp": _TIME, "x": {"type": "number"}, "y": {"type": "number"},
                       "yaw": {"type": "number"}}},
    "lab.Outcome": {
        "title": "lab.Outcome", "type": "object",
        "description": "Result of one repetition: final block centre against the plan [m], "
                       "contact force and tracking (lab.report.metrics); of a time-scaling rung: "
                       "its tracking error",
        "properties": {"final_position": {"type": "array", "items": {"type": "number"}},
                       "planned_final_position": {"type": "array", "items": {"type": "number"}},
                       "target": {"type": "array", "items": {"type": "number"}},
                       "window": {"type": "number"}, "error_m": {"type": "number"},
                       "within_target": {"type": "boolean"},
                       "peak_force_N": {"type": "number"},
                       "impulse_measured_Ns": {"type": "number"},
                       "max_tracking_error_rad": {"type": "number"},
                       "max_tracking_error_per_joint_rad": {"type": "array",
                                                            "items": {"type": "number"}},
                       "ok": {"type": "boolean"}}},
    "foxglove.Log": {
        "title": "foxglove.Log", "type": "object",
        "description": "A log message (plus lab fields kind, drive)",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "description": "1 DEBUG 2 INFO 3 WARNING 4 ERROR 5 FATAL"},
            "message": {"type": "string"}, "name": {"type": "string"},
            "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0},
            "kind": {"type": "string"}, "drive": {"type": ["string", "null"]}}},
}

TOPICS: dict[str, str] = {
    "/can/tx": "lab.CanFrame",
    "/can/rx": "lab.CanFrame",
    "/joint_states": "foxglove.JointStates",
    "/controller/reference": "lab.JointReference",
    "/ft/wrench": "lab.Wrench",
    "/events": "foxglove.Log",
    "/drives/status": "lab.DriveStatus",
    "/block/pose": "lab.BlockPose",
    "/bus/stats": "lab.BusStats",
    "/outcome": "lab.Outcome",
}
