"""`lab report` of `lab mpc` recordings: the thesis's NMPC comparison (Figs 5.16–5.18) from the
MCAP files alone.

Each `lab mpc` run is one MCAP (lab.mpc.mpc: ``/mpc/step`` per sampling instant, ``/mpc/torque``
and ``/joint_states`` per control period, ``/object/pose``, ``/mpc/outcome``, metadata ``mpc``
with protocol, mode, disturbance and seed).  :func:`read` turns one back into the fields
lab.mpc.mpc_figures draws; :func:`build` writes, for every (protocol, disturbance) group, the
comparison figure of its modes, a table of every run and ``report.html``.
"""
from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.logs.recording import read_recording


@dataclass
class MpcRecord:
    """One recorded closed-loop run, as lab.mpc.mpc_figures.comparison reads it."""

    path: Path
    protocol: str
    mode: str
    disturbance: str
    seed: str
    summary: dict
    steps: list = field(default_factory=list)
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    q_ref: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    tau_pd: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    normal_force: np.ndarray = field(default_factory=lambda: np.zeros(0))
    object_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def target(self) -> np.ndarray:
        return np.asarray(self.summary.get("target", []), float)


#: the MCAP header's profile of a `lab mpc` recording (lab.mpc.mpc._recorder)
PROFILE = b"cio-lab mpc"


def is_mpc_recording(path: str | Path) -> bool:
    """A `lab mpc` MCAP, told by its header's profile (the first bytes: no decoding)."""
    p = Path(path)
    if p.suffix != ".mcap" or not p.is_file():
        return False
    with p.open("rb") as f:
        return PROFILE in f.read(64)


def recordings(paths) -> list[Path]:
    """The `lab mpc` MCAP files among ``paths`` (files, or folders searched one level)."""
    out = []
    for p in map(Path, paths):
        files = sorted(p.glob("*.mcap")) if p.is_dir() else [p]
        out += [f for f in files if is_mpc_recording(f)]
    return out


def read(path: str | Path) -> MpcRecord:
    rec = read_recording(path)
    meta = rec.metadata.get("mpc", {})
    r = MpcRecord(Path(path), meta.get("protocol", "?"), meta.get("mode", "?"),
                  meta.get("disturbance", "none"), meta.get("seed", "?"), {})
    torque, joints, poses = [], [], []
    for topic, _, msg in rec.messages:
        if topic == "/mpc/step":
            r.steps.append(msg)
        elif topic == "/mpc/torque":
            torque.append(msg)
        elif topic == "/joint_states":
            joints.append([j.get("position", np.nan) for j in msg.get("joints", [])])
        elif topic == "/object/pose":
            poses.append(msg["pose"])
        elif topic == "/mpc/outcome":
            r.summary = msg
    n = min(len(torque), len(joints))
    if n:
        r.t = np.array([m["t"] for m in torque[:n]])
        r.q = np.asarray(joints[:n], float)
        r.q_ref = np.array([m["q_ref"] for m in torque[:n]], float)
        r.tau_pd = np.array([m["tau_pd"] for m in torque[:n]], float)
        r.normal_force = np.array([m["normal_force"] for m in torque[:n]], float)
    if poses:
        r.object_pose = np.asarray(poses, float)
    return r


def build(paths, out_dir: str | Path) -> Path:
    """Figures and report.html of `lab mpc` recordings into ``out_dir``; returns the page."""
    from lab.mpc.mpc_figures import comparison
    from lab.report.html import CSS, figure
    from planners.atomic import write_atomic
    runs = [read(p) for p in recordings(paths)]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    groups: dict[tuple[str, str], dict[str, MpcRecord]] = {}
    for r in runs:
        groups.setdefault((r.protocol, r.disturbance), {})[f"{r.mode} (seed {r.seed})"] = r
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>lab mpc report</title>"
             f"<style>{CSS}</style></head><body><h1>NMPC in closed loop (Algorithm 5.1)</h1>"]
    for (proto, dist), modes in sorted(groups.items()):
        fig = comparison(modes)
        png = out / f"mpc_{proto}_{dist}.png"
        fig.savefig(png, format="png", dpi=90)
        parts.append(f"<h2>{html.escape(proto)}, disturbance {html.escape(dist)}</h2>"
                     + figure(png, png.stem, "Solver outcome per sampling instant, a joint "
                              "against its reference, PD share of the torque, contact force, "
                              "object path (cf. thesis Figs 5.16–5.18)."))
    cols = ("success", "error_m", "steps", "deadline_misses", "fallbacks", "l2_torque")
    parts.append("<h2>Runs</h2><table class='stats'><tr><th>file</th><th>mode</th>"
                 "<th>disturbance</th><th>seed</th><th>solve ms median / p99 / max</th>"
                 + "".join(f"<th>{c}</th>" for c in cols) + "</tr>")
    for r in runs:
        ms = r.summary.get("solve_ms") or {}
        cell = " / ".join("–" if ms.get(k) is None else f"{ms[k]:.1f}"
                          for k in ("median", "p99", "max"))
        vals = "".join(f"<td>{_fmt(r.summary.get(c))}</td>" for c in cols)
        parts.append(f"<tr><td>{html.escape(r.path.name)}</td><td>{html.escape(r.mode)}</td>"
                     f"<td>{html.escape(r.disturbance)}</td><td>{html.escape(str(r.seed))}</td>"
                     f"<td>{cell}</td>{vals}</tr>")
    parts.append("</table></body></html>")
    return write_atomic(out / "report.html", "".join(parts))


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else html.escape(str(v))
