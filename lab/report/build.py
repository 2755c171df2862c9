"""`lab report` end to end: read the run folders, estimate, tabulate, draw, write the CSVs and
the page.  :func:`build_report` returns a :class:`Report` whose ``str()`` is the HTML path."""
from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Sequence, Union

import pandas as pd

from lab.report import figures as fg
from lab.report import html as page
from lab.report import tables
from lab.report.force import ForceEstimate, force_estimate
from lab.report.runs import ReportError, Run, load_run

#: an extra section, or a function of (repetitions table, output folder) that makes one
Extra = Union[page.Section, Callable[[pd.DataFrame, Path], "page.Section | None"]]


@dataclass
class Report:
    out_dir: Path
    html: Path
    figures: dict[str, Path]
    csv: dict[str, Path]
    repetitions: pd.DataFrame
    summary: pd.DataFrame
    time_scaling: pd.DataFrame
    runs: list[Run]

    def __str__(self) -> str:          # str(report) / os.fspath(report): the HTML page
        return str(self.html)

    def __fspath__(self) -> str:
        return str(self.html)


def default_out_dir(run_dirs: Sequence[str | Path], now: datetime | None = None) -> Path:
    first = Path(run_dirs[0])
    if len(run_dirs) == 1:
        return first / "report"
    now = now or datetime.now(timezone.utc)
    return first.resolve().parent / f"report-{now.strftime('%Y%m%dT%H%M%SZ')}"


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "run"


#: per-run figures: key, what draws it, the one line saying what to look for
_RUN_FIGURES = (
    ("joints", lambda run, p, robot, est, lad: fg.figure_joints(run, p),
     "Joint positions of each repetition (colour) against the reference sent to the drives "
     "(dashed) and the plan's stages (dots): look for curves that lie on the reference; a gap "
     "that grows during contact is the push loading the arm."),
    ("tool", lambda run, p, robot, est, lad: fg.figure_tool(run, p, robot),
     "Tool position by forward kinematics of the measured joints against the plan: look for "
     "the tool reaching the block face at the planned time and height."),
    ("force", lambda run, p, robot, est, lad: fg.figure_force(run, p, est),
     "Measured normal force (grey raw, blue smoothed; shaded: contact windows) against the "
     "planned λ: look for one contact at the planned time, and measured bars as tall as the "
     "planned ones in the impulse panel."),
    ("time_scaling", lambda run, p, robot, est, lad: fg.figure_ladder(run, lad, p),
     "Largest tracking error per joint against the time-scaling factor k: look for errors "
     "that grow smoothly as k falls to 1 and stay below the protocol's limit."))


def build_report(run_dirs: Sequence[str | Path], out: str | Path | None = None,
                 extra: Sequence[Extra] = ()) -> Report:
    """Read the run folders (MCAP only), write figures, CSVs and ``report.html`` to ``out``.
    ``extra``: optional sections appended to the page (see :data:`Extra`)."""
    if not run_dirs:
        raise ReportError("no run folder given")
    runs = [load_run(d) for d in run_dirs]
    names = [r.name for r in runs]
    if len(set(names)) != len(names):   # same folder name under different parents
        for i, r in enumerate(runs):
            r.name = f"{r.name}#{i + 1}"
            for f in r.files:
                f.run = r.name
    out_dir = Path(out) if out else default_out_dir(run_dirs)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"{out_dir}: cannot create the output folder: {exc}") from None

    figures: dict[str, Path] = {}
    captions: dict[str, str] = {}
    estimates: dict[Path, ForceEstimate] = {}
    rows, ladders, robot_notes, slugs = [], [], {}, {}
    window = None
    for run in runs:
        s = slugs[run.name] = _slug(run.name)
        doc = next((f.protocol_doc for f in run.files if f.protocol_doc), None)
        robot, why = tables.Kinematics.robot(doc)
        joints = next((f.joint_names for f in run.executes), ())
        if robot is not None and joints and set(joints) != set(robot.joint_names):
            robot, why = None, (f"recorded joints {list(joints)} are not the robot model's "
                                f"{list(robot.joint_names)}")
        if robot is None:
            robot_notes[run.name] = why
        for f in run.executes:
            est = force_estimate(f)
            if est is not None:
                estimates[f.path] = est
            rows.append(tables.repetition_row(run, f, est, robot))
            if window is None and f.outcome and f.outcome.get("window") is not None:
                window = float(f.outcome["window"])
            elif window is None and f.plan is not None and f.plan.window:
                window = f.plan.window
        lad = tables.ladder_table(run)
        ladders.append(lad)
        for key, make, cap in _RUN_FIGURES:
            p = make(run, out_dir / f"{s}_{key}.png", robot, estimates, lad)
            if p is not None:
                figures[f"{s}_{key}"], captions[f"{s}_{key}"] = p, cap

    reps = tables.repetitions_table(rows)
    summary = tables.summary_table(reps) if len(reps) else pd.DataFrame()
    ladder = pd.concat([x for x in ladders if not x.empty], ignore_index=True) \
        if any(not x.empty for x in ladders) else pd.DataFrame()

    p = fg.figure_final_error(reps, out_dir / "final_error.png", window)
    if p is not None:
        figures["final_error"] = p
        captions["final_error"] = ("Final-position error of each repetition, from where the plan "
                                   "leaves the object, against the target window's half-width "
                                   "(dotted): look for bars below the line; a red cross is a "
                                   "repetition without an outcome.")
    p = fg.figure_by_experiment(reps, out_dir / "final_error_by_experiment.png") \
        if len(reps) else None
    if p is not None:
        figures["final_error_by_experiment"] = p
        captions["final_error_by_experiment"] = ("All experiments side by side, one bar per "
                                                 "repetition, mean ± std (diamond): look for "
                                                 "which push lands closest and most repeatably.")

    csv = {"repetitions": out_dir / "repetitions.csv", "summary": out_dir / "summary.csv"}
    reps.to_csv(csv["repetitions"], index=False)
    summary.to_csv(csv["summary"], index=False)
    if not ladder.empty:
        csv["time_scaling"] = out_dir / "time_scaling.csv"
        ladder.to_csv(csv["time_scaling"], index=False)
    sections = [x(reps, out_dir) if callable(x) else x for x in extra]
    html_path = out_dir / "report.html"
    page.render(html_path, runs, figures, captions, reps, summary, ladder, estimates,
                robot_notes, slugs, [x for x in sections if x is not None])
    return Report(out_dir=out_dir, html=html_path, figures=figures, csv=csv, repetitions=reps,
                  summary=summary, time_scaling=ladder, runs=runs)
