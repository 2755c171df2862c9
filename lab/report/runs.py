"""Reading run folders: each ``*.mcap`` of a folder decoded into a :class:`RunFile`.

Only the MCAP files of a folder are read: the executed plan, the protocol and the calibration
come from each file's attachments (``plan.json``, ``protocol.yaml``, ``calibration.yaml``), the
step, repetition and time-scaling factor from its ``run`` metadata record (or, failing that,
from the file name).  No plan or summary file on disk is consulted.  Truncated files (a killed
run) are read up to their last complete chunk; a repetition without ``/outcome`` gets no final
error.  A file recovered while its writer was still writing (a folder of before issue 24) is
read from the writer's complete original beside it (``<name>.orig``,
:func:`lab.logs.recovery.best_file`), not from the truncated copy.

Time axis: seconds from the ``trajectory_start`` event on ``/events`` (the plan's t = 0); a
file without that event falls back to its first ``/controller/reference`` message (noted).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from lab.logs.recorder import read_recording
from lab.logs.recovery import best_file
from lab.logs.recording import MCAP_MAGIC
from planners import plan as plan_file
from planners.plan import Plan, PlanError

#: figures show the trajectory from this long before its start to this long after its end [s]
VIEW_PRE_S, VIEW_POST_S = 0.2, 0.3
USED_STEPS = ("execute", "time_scaling")


class ReportError(ValueError):
    """Input that cannot be reported (no such folder, no readable MCAP, ...)."""


# ============================================================================ reading
@dataclass
class RunFile:
    """One MCAP of a run folder, decoded; times in seconds from ``trajectory_start``."""

    path: Path
    run: str
    step: str
    repetition: int | None
    k: float | None
    protocol: str
    rig: str
    complete: bool
    n_messages: int
    plan: Plan | None
    plan_source: str                     # "attachment", "sibling <file>" or "missing"
    protocol_doc: dict | None
    t0_ns: int | None
    joint_names: tuple[str, ...]
    t_js: np.ndarray                     # (n,)
    q_js: np.ndarray                     # (n, nj), joints in joint_names order
    t_ref: np.ndarray
    q_ref: np.ndarray
    t_ft: np.ndarray
    force: np.ndarray                    # (n, 3) [N]
    t_block: np.ndarray
    block: np.ndarray                    # (n, 3) x, y, yaw
    outcome: dict | None
    events: list[tuple[float, str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def t_end(self) -> float:
        """End of the tracked trajectory [s]: the ``trajectory_end`` event, else the plan's
        horizon, else the last joint state."""
        ends = [t for t, kind, _ in self.events if kind == "trajectory_end"]
        if ends:
            return float(ends[0])
        if self.plan is not None:
            return self.plan.horizon
        return float(self.t_js[-1]) if len(self.t_js) else 0.0

    @property
    def view(self) -> tuple[float, float]:
        """Time span the figures show: the trajectory, not the arming and placing moves."""
        end = max(self.t_end, self.plan.horizon if self.plan is not None else 0.0)
        return -VIEW_PRE_S, end + VIEW_POST_S

    @property
    def label(self) -> str:
        if self.step == "time_scaling":
            return f"k={self.k:g}" if self.k is not None else self.path.stem
        return f"rep {self.repetition}" if self.repetition is not None else self.path.stem


@dataclass
class Run:
    path: Path
    name: str
    files: list[RunFile]
    skipped: list[tuple[str, str]]       # (file name, reason)

    @property
    def executes(self) -> list[RunFile]:
        return sorted((f for f in self.files if f.step == "execute"),
                      key=lambda f: (f.repetition is None, f.repetition or 0, f.path.name))

    @property
    def ladder(self) -> list[RunFile]:
        return sorted((f for f in self.files if f.step == "time_scaling"),
                      key=lambda f: -(f.k or 0.0))

    @property
    def protocol(self) -> str:
        for f in self.files:
            if f.protocol:
                return f.protocol
        return self.name


def plan_from_bytes(data: bytes, source: str = "plan.json attachment") -> Plan:
    """Parse plan-file content (``*.plan.json`` bytes) with :func:`planners.plan.loads`."""
    return plan_file.loads(data, source)


_REP = re.compile(r"rep(\d+)")
_K = re.compile(r"_k(\d+(?:\.\d*)?)")


def _step_from_name(stem: str) -> str:
    for step in ("execute", "time_scaling", "place_block"):
        if stem.startswith(step):
            return step
    return stem.split("_")[0]


def _to_int(s) -> int | None:
    try:
        return int(float(s))
    except (TypeError, ValueError):
        return None


def _to_float(s) -> float | None:
    try:
        x = float(s)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _joint_matrix(msgs, names: tuple[str, ...], key: str, t0: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.empty(len(msgs))
    out = np.full((len(msgs), len(names)), np.nan)
    col = {n: i for i, n in enumerate(names)}
    for r, (log_t, m) in enumerate(msgs):
        t[r] = (log_t - t0) * 1e-9
        for j in m.get("joints", ()):
            i = col.get(j.get("name"))
            v = j.get(key)
            if i is not None and v is not None:
                out[r, i] = v
    return t, out


def _recorded(rc) -> bool:
    """Whether the file's recorder began it (its MCAP magic: a repetition that started, if
    perhaps killed at once); a file lab.logs.recovery rewrote says so of its original."""
    rec = rc.metadata.get("recovery")
    if rec is None:
        return rc.started
    size = rec.get("original_bytes", "")
    return not size.isdigit() or int(size) >= len(MCAP_MAGIC)


def read_run_file(path: str | Path, run: str = "", source: str | Path | None = None) -> RunFile:
    """Decode one run MCAP (complete or truncated), from ``source`` if given (the complete
    original of ``path``).  Raises :class:`ReportError` if the file is not an MCAP at all."""
    path = Path(path)
    try:
        rc = read_recording(source or path)   # lab.logs.recording: a regular file of bounded size
    except (OSError, ValueError) as exc:
        raise ReportError(f"{path}: cannot read: {str(exc).removeprefix(f'{path}: ')}") from None
    if not rc.messages and not _recorded(rc):
        raise ReportError(f"{path}: empty (nothing was recorded): not counted")
    notes: list[str] = []
    if source is not None and Path(source) != path:
        notes.append(f"read from {Path(source).name}: the complete file, recovered while it "
                     "was still being written")
    meta = rc.metadata.get("run", {})
    step = meta.get("step") or _step_from_name(path.stem)
    rep = _to_int(meta.get("repetition"))
    if rep is None and (m := _REP.search(path.stem)):
        rep = int(m.group(1))
    k = _to_float(meta.get("k"))
    if k is None and (m := _K.search(path.stem)):
        k = float(m.group(1))

    plan = None
    plan_source = "missing"
    if "plan.json" in rc.attachments:
        try:
            plan = plan_from_bytes(rc.attachments["plan.json"][1], f"{path.name}: plan.json")
            plan_source = "attachment"
        except PlanError as exc:
            notes.append(f"plan attachment unusable: {exc}")
    protocol_doc = None
    if "protocol.yaml" in rc.attachments:
        try:
            doc = yaml.safe_load(rc.attachments["protocol.yaml"][1].decode())
            protocol_doc = doc if isinstance(doc, dict) else None
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            notes.append(f"protocol attachment unreadable: {exc}")
    protocol = meta.get("protocol") or (protocol_doc or {}).get("name") or \
        (plan.source.get("protocol_name", "") if plan else "")

    by_topic: dict[str, list[tuple[int, dict]]] = {}
    for topic, log_t, msg in rc.messages:
        by_topic.setdefault(topic, []).append((log_t, msg))
    events_raw = by_topic.get("/events", [])
    t0 = next((lt for lt, m in events_raw if m.get("kind") == "trajectory_start"), None)
    if t0 is None:
        has_ref = bool(by_topic.get("/controller/reference"))
        refs = by_topic.get("/controller/reference") or by_topic.get("/joint_states")
        if refs:
            t0 = refs[0][0]
            notes.append("no trajectory_start event: time 0 is the first "
                         + ("reference" if has_ref else "joint state"))
    base = t0 if t0 is not None else (rc.messages[0][1] if rc.messages else 0)

    if plan is not None:
        names = tuple(plan.joint_names)
    else:
        first = (by_topic.get("/joint_states") or by_topic.get("/controller/reference")
                 or [(0, {})])[0][1]
        names = tuple(j.get("name", f"j{i}") for i, j in enumerate(first.get("joints", [])))
    t_js, q_js = _joint_matrix(by_topic.get("/joint_states", []), names, "position", base)
    t_ref, q_ref = _joint_matrix(by_topic.get("/controller/reference", []), names, "position", base)

    wr = by_topic.get("/ft/wrench", [])
    t_ft = np.array([(lt - base) * 1e-9 for lt, _ in wr])
    force = np.array([[np.nan if m["force"].get(a) is None else m["force"][a] for a in "xyz"]
                      for _, m in wr], float).reshape(-1, 3)
    bp = by_topic.get("/block/pose", [])
    t_block = np.array([(lt - base) * 1e-9 for lt, _ in bp])
    block = np.array([[m.get("x", np.nan), m.get("y", np.nan), m.get("yaw", np.nan)]
                      for _, m in bp], float).reshape(-1, 3)
    outcomes = by_topic.get("/outcome", [])
    outcome = outcomes[-1][1] if outcomes else None
    events = [((lt - base) * 1e-9, str(m.get("kind", "")), str(m.get("message", "")))
              for lt, m in events_raw]
    if not rc.complete:
        notes.append("truncated file (no footer): data up to the last complete chunk")
    if step == "execute" and outcome is None:
        notes.append("no /outcome message: final position unknown")
    return RunFile(path=path, run=run, step=step, repetition=rep, k=k, protocol=protocol,
                   rig=meta.get("rig", ""), complete=rc.complete, n_messages=len(rc.messages),
                   plan=plan, plan_source=plan_source, protocol_doc=protocol_doc, t0_ns=t0,
                   joint_names=names, t_js=t_js, q_js=q_js, t_ref=t_ref, q_ref=q_ref, t_ft=t_ft,
                   force=force, t_block=t_block, block=block, outcome=outcome, events=events,
                   notes=notes)


def load_run(run_dir: str | Path) -> Run:
    """Read every ``*.mcap`` of a run folder.  Raises :class:`ReportError` for a missing
    folder or one without a readable MCAP."""
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise ReportError(f"{run_dir}: no such run folder")
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir}: not a folder (give the run folder that holds the "
                          "MCAP files)")
    paths = sorted(run_dir.glob("*.mcap"))
    if not paths:
        raise ReportError(f"{run_dir}: no MCAP files (*.mcap) in this folder; is it a run folder "
                          "written by `lab run`?")
    files, skipped = [], []
    for p in paths:
        try:
            f = read_run_file(p, run_dir.name, best_file(p))
        except ReportError as exc:
            skipped.append((p.name, str(exc).split(": ", 1)[-1]))
            continue
        if f.step not in USED_STEPS:
            skipped.append((p.name, f"step {f.step!r} not reported"))
            continue
        files.append(f)
    if not files:
        reasons = "; ".join(f"{n}: {r}" for n, r in skipped[:3]) + (
            f"; and {len(skipped) - 3} more" if len(skipped) > 3 else "")
        raise ReportError(f"{run_dir}: no readable execute or time-scaling MCAP "
                          f"({reasons[:600]})")
    # a truncated repetition may have lost its attachments: borrow the plan of a sibling
    for f in files:
        if f.plan is None:
            sib = next((g for g in files if g.plan is not None and g.step == f.step
                        and (f.step != "time_scaling" or g.k == f.k)), None)
            if sib is not None:
                f.plan, f.plan_source = sib.plan, f"sibling {sib.path.name}"
                f.notes.append(f"plan taken from {sib.path.name} (same step)")
            else:
                f.notes.append("no plan attachment: plan curves and impulse unavailable")
        if f.protocol_doc is None:
            sib = next((g for g in files if g.protocol_doc is not None), None)
            if sib is not None:
                f.protocol_doc = sib.protocol_doc
        if not f.protocol:
            f.protocol = (f.protocol_doc or {}).get("name", "") or run_dir.name
    return Run(path=run_dir, name=run_dir.name, files=files, skipped=skipped)
