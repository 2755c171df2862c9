"""The report's tables: one row per execute repetition, a summary per protocol, the
time-scaling ladder and the files of a run (pandas), and the forward kinematics they need."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
import yaml

from lab.report import metrics
from lab.report.force import ForceEstimate
from lab.report.runs import Run, RunFile
from planners.plan import Plan

#: the first columns of repetitions.csv; the names summary.json shares mean the same numbers
REPETITION_COLUMNS = ("run", "protocol", "repetition", "final_x", "final_y", "error_m",
                      "within_target", "peak_force_N", "impulse_measured_Ns", "impulse_plan_Ns",
                      "max_tracking_error_rad")


class Kinematics:
    """Forward kinematics of the protocol's robot, built once per protocol text."""

    _cache: dict[str, object] = {}

    @classmethod
    def robot(cls, doc: dict | None):
        if not doc:
            return None, "no protocol attachment"
        key = yaml.safe_dump(doc.get("robot"), sort_keys=True)
        if key not in cls._cache:
            cls._cache[key] = cls._build(doc)
        r = cls._cache[key]
        return (r, "") if not isinstance(r, str) else (None, r)

    @staticmethod
    def _build(doc: dict):
        from planners.problem import RobotConfig, build_robot
        from planners.schema import ConfigError
        try:
            from lab.protocol.protocol import from_mapping
            cfg = from_mapping(doc, "protocol.yaml attachment").robot
        except Exception:  # noqa: BLE001 - any section this version does not know or accept
            # sections a newer runner added: the robot section is all the report needs
            from planners.schema import parse
            try:
                cfg = parse(RobotConfig, doc.get("robot"), "protocol.yaml attachment", "robot")
            except ConfigError as exc:
                return f"robot section unusable: {exc}"
        try:
            return build_robot(cfg, "protocol.yaml attachment")
        except (ConfigError, ValueError) as exc:
            return f"robot model unavailable: {exc}"


def tool_positions(robot, q: np.ndarray, names: Sequence[str] | None = None) -> np.ndarray:
    """Forward kinematics of each row of ``q`` (columns named ``names``, default the robot's
    joints in order); rows with a missing joint give NaN."""
    q = np.asarray(q, float)
    if names is not None and tuple(names) != tuple(robot.joint_names):
        q = q[:, [list(names).index(n) for n in robot.joint_names]]
    out = np.full((len(q), 3), np.nan)
    for i, qi in enumerate(q):
        if np.all(np.isfinite(qi)):
            out[i] = robot.fk_tool(qi)
    return out


def plan_tool(robot, plan: Plan) -> np.ndarray:
    s = plan.signals
    if all(f"tool_{a}" in s for a in "xyz"):
        return np.column_stack([s["tool_x"], s["tool_y"], s["tool_z"]])
    return tool_positions(robot, plan.q, plan.joint_names)


def fk_samples(f: RunFile, max_samples: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    m = in_view(f, f.t_js)
    t, q = f.t_js[m], f.q_js[m]
    step = max(1, len(t) // max_samples)
    return t[::step], q[::step]


def in_view(f: RunFile, t: np.ndarray) -> np.ndarray:
    a, b = f.view
    return (t >= a) & (t <= b)


def repetition_row(run: Run, f: RunFile, est: ForceEstimate | None, robot) -> dict:
    """One row of repetitions.csv (see :data:`REPETITION_COLUMNS`)."""
    force = metrics.recorded_contact(f, est)
    if est is not None and np.isnan(force["impulse_measured_Ns"]):
        f.notes.append(f"F/T data end at {f.t_ft[-1]:.3f} s, before the planned contact "
                       "ended: no impulse or peak force")
    o = f.outcome or {}
    fp = o.get("final_position") or [np.nan, np.nan]
    err = o.get("error_m")
    track = metrics.recorded_tracking(f)
    row = {
        "run": run.name, "protocol": f.protocol, "repetition": f.repetition,
        "final_x": float(fp[0]) if fp[0] is not None else np.nan,
        "final_y": float(fp[1]) if fp[1] is not None else np.nan,
        "error_m": float(err) if err is not None else np.nan,
        "within_target": (bool(o["within_target"]) if o.get("within_target") is not None
                          else pd.NA),
        **force,
        "impulse_plan_Ns": f.plan.impulse() if f.plan is not None else np.nan,
        "max_tracking_error_rad": metrics.tracking(track)["max_tracking_error_rad"],
    }
    row["impulse_raw_Ns"] = est.impulse_raw if est else np.nan
    row["max_tool_error_m"] = np.nan
    if robot is not None and f.plan is not None and len(f.t_js):
        t, q = fk_samples(f)
        m = (t >= 0) & (t <= f.plan.horizon)
        if m.any():
            tool = tool_positions(robot, q[m], f.joint_names)
            pt = plan_tool(robot, f.plan)
            ref = np.column_stack([np.interp(t[m], f.plan.t, pt[:, a]) for a in range(3)])
            e = np.linalg.norm(tool - ref, axis=1)
            if np.isfinite(e).any():
                row["max_tool_error_m"] = float(np.nanmax(e))
    for j, name in enumerate(f.joint_names):
        row[f"max_err_{name}_rad"] = float(track[j])
    row["noise_std_N"] = est.sigma if est else np.nan
    row["bandwidth_Hz"] = est.bandwidth_hz if est else np.nan
    row["data_end_s"] = float(f.t_js[-1]) if len(f.t_js) else np.nan
    row["complete"] = f.complete
    row["outcome"] = f.outcome is not None
    row["rig"] = f.rig
    row["file"] = f.path.name
    return row


def repetitions_table(rows: list[dict]) -> pd.DataFrame:
    reps = pd.DataFrame(rows)
    if reps.empty:
        return pd.DataFrame(columns=list(REPETITION_COLUMNS))
    reps["within_target"] = reps["within_target"].astype("boolean")
    reps["repetition"] = reps["repetition"].astype("Int64")
    return reps


def summary_table(reps: pd.DataFrame) -> pd.DataFrame:
    """summary.csv: one row per protocol."""
    rows = []
    for proto, sub in reps.groupby("protocol", sort=False):
        e = sub["error_m"].astype(float)
        wt = sub["within_target"]
        rows.append({
            "protocol": proto, "runs": sub["run"].nunique(), "repetitions": len(sub),
            "with_outcome": int(e.notna().sum()),
            "error_mean_m": e.mean(), "error_std_m": e.std(), "error_min_m": e.min(),
            "error_max_m": e.max(),
            "success_count": int((wt == True).sum()),  # noqa: E712 - nullable booleans
            "impulse_measured_mean_Ns": sub["impulse_measured_Ns"].mean(),
            "impulse_plan_mean_Ns": sub["impulse_plan_Ns"].mean(),
            "peak_force_mean_N": sub["peak_force_N"].mean(),
            "max_tracking_error_rad": sub["max_tracking_error_rad"].max(),
        })
    return pd.DataFrame(rows)


def ladder_table(run: Run) -> pd.DataFrame:
    """time_scaling.csv rows of one run: tracking error per rung k."""
    rows = []
    for f in run.ladder:
        e = metrics.recorded_tracking(f)
        row = {"run": run.name, "protocol": f.protocol, "k": f.k,
               "max_tracking_error_rad": metrics.tracking(e)["max_tracking_error_rad"]}
        row.update({f"max_err_{n}_rad": float(v) for n, v in zip(f.joint_names, e)})
        row["complete"] = f.complete
        row["file"] = f.path.name
        rows.append(row)
    return pd.DataFrame(rows)


def files_table(run: Run, estimates: dict[Path, ForceEstimate]) -> pd.DataFrame:
    """The recordings of a run, what each holds and how its force was estimated."""
    rows = []
    for f in sorted(run.files, key=lambda f: f.path.name):
        est = estimates.get(f.path)
        kinds = [k for _, k, _ in f.events]
        rows.append({"file": f.path.name, "step": f.step, "repetition": f.repetition, "k": f.k,
                     "rig": f.rig, "complete": "yes" if f.complete else "NO (truncated)",
                     "messages": f.n_messages, "plan": f.plan_source,
                     "outcome": "yes" if f.outcome is not None else "—",
                     "faults/e-stops": sum(k in ("fault", "estop") for k in kinds),
                     "F/T σ [N]": est.sigma if est else np.nan,
                     "smoother band [Hz]": est.bandwidth_hz if est else np.nan,
                     "notes": "; ".join(f.notes)})
    for name, why in run.skipped:
        rows.append({"file": name, "step": "—", "complete": "—", "notes": f"skipped: {why}"})
    return pd.DataFrame(rows)
