"""A `lab sim` result as a folder a person can open, and its report — for every task.

``lab sim PROTOCOL --out DIR`` writes

* ``plan.plan.json`` — the plan that was simulated (planners.plan);
* ``sim_summary.json`` — what `lab sim --json` prints (named apart from a run folder's
  ``summary.json``: this is how `lab report` tells the two apart);
* ``series.parquet`` — the simulation's time series by name: ``t``, ``q_<j>``, ``q_ref_<j>``,
  ``tau_<j>``, ``normal_force``, ``object_<i>`` (the measured values of the plan's final
  signals), whatever the task's simulation records;
* ``*.png`` and ``report.html`` — the figures of lab.report.task_figures (and a strip of frames
  for tasks that draw one, lab.sim.objects).

``lab report DIR`` rebuilds the figures and the page from those files alone.
"""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from planners import plan as plan_file
from planners.atomic import write_atomic

SUMMARY, SERIES, PLAN, PAGE = "sim_summary.json", "series.parquet", "plan.plan.json", "report.html"


def is_sim_dir(path: str | Path) -> bool:
    p = Path(path)
    return (p / SUMMARY).is_file() and (p / PLAN).is_file()


def series(outcome) -> dict[str, np.ndarray]:
    """An outcome's time series by name: a pybullet SimOutcome's, or what a forward
    simulation's ``series()`` returns."""
    if hasattr(outcome, "series"):
        return {k: np.asarray(v, float) for k, v in outcome.series().items()}
    out = {"t": outcome.t, "normal_force": outcome.normal_force,
           "normal_force_measured": outcome.normal_force_measured}
    for j in range(outcome.q.shape[1]):
        out[f"q_{j}"], out[f"q_ref_{j}"], out[f"tau_{j}"] = (
            outcome.q[:, j], outcome.q_ref[:, j], outcome.tau[:, j])
    pose = np.asarray(outcome.object_pose, float).reshape(len(outcome.t), -1)
    for i in range(pose.shape[1]):
        out[f"object_{i}"] = pose[:, i]
    return {k: np.asarray(v, float) for k, v in out.items()}


def write(folder: str | Path, plan, outcome, summary: dict) -> Path:
    """The folder of one `lab sim` (see module doc) with its report; returns the page."""
    import pandas as pd
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    plan_file.save(plan, folder / PLAN)
    write_atomic(folder / SUMMARY, json.dumps(plan_file.plain(summary), allow_nan=False,
                                              indent=1) + "\n")
    cols = series(outcome)
    n = max(len(v) for v in cols.values())
    frame = pd.DataFrame({k: v for k, v in cols.items() if len(v) == n})
    frame.to_parquet(folder / SERIES, index=False)
    return build(folder)


def build(folder: str | Path) -> Path:
    """Figures and report.html of a `lab sim` folder, from its files."""
    import pandas as pd

    from lab.report import task_figures as TF
    from lab.report.html import CSS, figure
    from lab.sim.objects import LAB_TASKS, resolve
    folder = Path(folder)
    plan = plan_file.load(folder / PLAN)
    summary = json.loads((folder / SUMMARY).read_text())
    cols = ({c: s.to_numpy() for c, s in pd.read_parquet(folder / SERIES).items()}
            if (folder / SERIES).is_file() else {"t": np.zeros(0)})
    name = str(summary.get("protocol", folder.name))
    figs = {"contact": TF.figure_contact(plan, cols, folder / "contact.png", name),
            "path": TF.figure_path(plan, cols, folder / "object_path.png", name)}
    if any(k.startswith("q_") for k in cols) or len(plan.joint_names):
        figs["joints"] = TF.figure_joints(plan, cols, folder / "joints.png", name)
    entry = LAB_TASKS.get(str(summary.get("task", plan.task.get("type"))))
    if entry is not None and entry.frames:
        fig = resolve(entry.frames)(plan)
        fig.savefig(folder / "frames.png", format="png", dpi=100)
        figs["frames"] = folder / "frames.png"
    captions = {"contact": "Planned contact force (held over each interval) against the "
                           "simulated normal force; the gaps φ and ψ of the plan.",
                "path": "The object's outcome signals, plan against simulation, with the "
                        "target window.",
                "joints": "Joint positions: simulated, reference and the plan's stages.",
                "frames": "The plan as a strip of frames."}
    verdict = summary.get("success", summary.get("ok", summary.get("within_target")))
    rows = "".join(f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(_fmt(v))}</td></tr>"
                   for k, v in summary.items())
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'>"
            f"<title>lab sim: {html.escape(name)}</title><style>{CSS}</style></head><body>"
            f"<h1>{html.escape(name)}: {html.escape(str(plan.task.get('type', '')))}</h1>"
            f"<div class='headline'><p>{'Achieved' if verdict else 'NOT achieved'}: final "
            f"{html.escape(_fmt(summary.get('final_object_pose', summary.get('final_object_position'))))}"
            f", target {html.escape(_fmt(summary.get('target')))} ± "
            f"{html.escape(_fmt(summary.get('window', plan.window)))}.</p></div>"
            + "".join(figure(p, k, captions.get(k, "")) for k, p in figs.items())
            + f"<h2>Summary</h2><table class='stats'>{rows}</table></body></html>")
    return write_atomic(folder / PAGE, page)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list) and all(isinstance(x, (int, float)) for x in v):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return str(v)
