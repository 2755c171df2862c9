"""A run folder's MCAP files read into the arrays identification needs (:class:`Recorded`):
joint states with velocity and effort, the MIT references with gains and feed-forward, F/T
force, block pose, outcome, and from the attachments the plan and the protocol.

Only the MCAP files are read (lab.logs.recording, via lab.report.runs for what the report
reads too), and ``summary.json`` for the operator's measured final positions when a
repetition's file has no ``/outcome``.  Times are seconds from the file's
``trajectory_start`` event.  Anything that is no run folder is a
:class:`planners.schema.ConfigError` naming the path and what was expected, raised before
anything is written.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.logs.recorder import read_recording
from lab.logs.recovery import best_file
from lab.report.runs import ReportError, RunFile, plan_from_bytes
from planners.plan import Plan, PlanError
from planners.schema import ConfigError

SOURCE = "lab identify"
STEPS = ("execute", "time_scaling")
TOPICS = ("/joint_states", "/controller/reference", "/ft/wrench", "/block/pose", "/outcome",
          "/events")


@dataclass
class Recorded:
    path: Path
    step: str
    repetition: int | None
    k: float | None
    rig: str
    plan: Plan | None
    protocol_doc: dict | None
    joint_names: tuple[str, ...]
    t_js: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    t_ref: np.ndarray
    p_ref: np.ndarray
    v_ref: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    ff: np.ndarray
    t_ft: np.ndarray
    force: np.ndarray            # (n, 3) [N], sensor axes as recorded
    t_block: np.ndarray
    block: np.ndarray            # (n, 3) x, y, yaw
    outcome: dict | None
    t_end: float                 # trajectory_end [s] (or the last joint state)
    notes: list[str] = field(default_factory=list)

    def run_file(self) -> RunFile:
        """The report's view of this file (for lab.report.force)."""
        return RunFile(path=self.path, run=self.path.parent.name, step=self.step,
                       repetition=self.repetition, k=self.k, protocol="", rig=self.rig,
                       complete=True, n_messages=0, plan=self.plan, plan_source="attachment",
                       protocol_doc=self.protocol_doc, t0_ns=None, joint_names=self.joint_names,
                       t_js=self.t_js, q_js=self.q, t_ref=self.t_ref, q_ref=self.p_ref,
                       t_ft=self.t_ft, force=self.force, t_block=self.t_block, block=self.block,
                       outcome=self.outcome, events=[(self.t_end, "trajectory_end", "")])


@dataclass
class RecordedRun:
    path: Path
    files: list[Recorded]
    summary: dict | None

    @property
    def executes(self) -> list[Recorded]:
        return [f for f in self.files if f.step == "execute"]

    @property
    def ladder(self) -> list[Recorded]:
        return [f for f in self.files if f.step == "time_scaling"]

    @property
    def rig(self) -> str:
        return next((f.rig for f in self.files if f.rig), "sim")


def _joints(msgs, names, keys, t0):
    t = np.array([(lt - t0) * 1e-9 for lt, _ in msgs])
    col = {n: i for i, n in enumerate(names)}
    out = {k: np.full((len(msgs), len(names)), np.nan) for k in keys}
    for r, (_, m) in enumerate(msgs):
        for j in m.get("joints", ()):
            i = col.get(j.get("name"))
            if i is None:
                continue
            for k in keys:
                x = j.get(k)
                if x is not None:
                    out[k][r, i] = x
    return t, out


def read_file(path: Path) -> Recorded | None:
    """One MCAP of a run folder, or None for a step identification does not use.  Raises
    ConfigError if it cannot be read as an MCAP at all."""
    if not path.name.startswith(STEPS):          # (place_block_rep01.mcap: not read at all)
        return None
    try:
        rc = read_recording(best_file(path), TOPICS)
    except (OSError, ValueError) as exc:
        raise ConfigError(str(path), "<file>", f"cannot be read as an MCAP recording ({exc})"
                          ) from None
    meta = rc.metadata.get("run", {})
    step = meta.get("step") or path.stem.split("_rep")[0].split("_k")[0]
    if step not in STEPS:
        return None
    plan, notes = None, []
    if "plan.json" in rc.attachments:
        try:
            plan = plan_from_bytes(rc.attachments["plan.json"][1], f"{path.name}: plan.json")
        except (PlanError, ReportError) as exc:
            notes.append(f"plan attachment unusable: {exc}")
    proto = None
    if "protocol.yaml" in rc.attachments:
        import yaml
        try:
            doc = yaml.safe_load(rc.attachments["protocol.yaml"][1].decode())
            proto = doc if isinstance(doc, dict) else None
        except (yaml.YAMLError, UnicodeDecodeError):
            notes.append("protocol attachment unreadable")
    by: dict[str, list] = {}
    for topic, lt, msg in rc.messages:
        by.setdefault(topic, []).append((lt, msg))
    events = by.get("/events", [])
    t0 = next((lt for lt, m in events if m.get("kind") == "trajectory_start"), None)
    js, refs = by.get("/joint_states", []), by.get("/controller/reference", [])
    if t0 is None:
        t0 = (refs or js or [(0, {})])[0][0]
        notes.append("no trajectory_start event: time 0 is the first message")
    names = tuple(plan.joint_names) if plan is not None else tuple(
        j.get("name", f"j{i}") for i, j in enumerate((js or [(0, {"joints": []})])[0][1]["joints"]))
    t_js, s = _joints(js, names, ("position", "velocity", "effort"), t0)
    t_ref, r = _joints(refs, names, ("position", "velocity", "kp", "kd", "effort"), t0)
    wr = by.get("/ft/wrench", [])
    t_ft = np.array([(lt - t0) * 1e-9 for lt, _ in wr])
    force = np.array([[np.nan if m["force"].get(a) is None else m["force"][a] for a in "xyz"]
                      for _, m in wr], float).reshape(-1, 3)
    bp = by.get("/block/pose", [])
    t_block = np.array([(lt - t0) * 1e-9 for lt, _ in bp])
    block = np.array([[m.get("x", np.nan), m.get("y", np.nan), m.get("yaw", np.nan)]
                      for _, m in bp], float).reshape(-1, 3)
    ends = [(lt - t0) * 1e-9 for lt, m in events if m.get("kind") == "trajectory_end"]
    outcome = by["/outcome"][-1][1] if by.get("/outcome") else None
    rep = meta.get("repetition", "")
    k = meta.get("k", "")
    return Recorded(path=path, step=step, repetition=int(rep) if str(rep).isdigit() else None,
                    k=float(k) if k not in ("", None) else None, rig=meta.get("rig", ""),
                    plan=plan, protocol_doc=proto, joint_names=names, t_js=t_js,
                    q=s["position"], v=s["velocity"], tau=s["effort"], t_ref=t_ref,
                    p_ref=r["position"], v_ref=r["velocity"], kp=r["kp"], kd=r["kd"],
                    ff=r["effort"], t_ft=t_ft, force=force, t_block=t_block, block=block,
                    outcome=outcome, t_end=ends[0] if ends else
                    (float(t_js[-1]) if len(t_js) else 0.0), notes=notes)


def read_run(run_dir: str | Path) -> RecordedRun:
    """Every execute and time-scaling MCAP of a run folder (ConfigError naming the path if it
    is no run folder, holds no MCAP, or none of them is readable)."""
    d = Path(run_dir)
    if not d.exists():
        raise ConfigError(str(d), "RUN_DIR", "no such folder: expected a run folder written by "
                          "`lab run` (with its *.mcap files)")
    if not d.is_dir():
        raise ConfigError(str(d), "RUN_DIR", "not a folder: expected a run folder written by "
                          "`lab run` (with its *.mcap files)")
    paths = sorted(p for p in d.glob("*.mcap") if p.is_file())
    if not paths:
        raise ConfigError(str(d), "*.mcap", "no MCAP files here: expected a run folder written "
                          "by `lab run`")
    files = [f for f in (read_file(p) for p in paths) if f is not None]
    if not files:
        raise ConfigError(str(d), "*.mcap", "no execute or time-scaling recording "
                          "(execute_repNN.mcap, time_scaling_kK.mcap) in this folder")
    for f in files:                      # a truncated file may have lost its attachments
        if f.plan is None and f.step == "execute":
            f.plan = next((g.plan for g in files if g.plan is not None and g.step == "execute"),
                          None)
        if f.protocol_doc is None:
            f.protocol_doc = next((g.protocol_doc for g in files if g.protocol_doc), None)
    summary = None
    sp = d / "summary.json"
    if sp.is_file() and sp.stat().st_size < (1 << 24):
        try:
            summary = json.loads(sp.read_text())
        except (ValueError, UnicodeDecodeError):
            summary = None
    return RecordedRun(path=d, files=files, summary=summary)
