"""report.html: one self-contained page (figures embedded as base64 PNG) that reads like a
results section: a headline per protocol, tables with units in the headings, one line per
figure saying what to look for, the method last."""
from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from lab.report.force import ForceEstimate
from lab.report.runs import Run
from lab.report.tables import files_table


@dataclass
class Section:
    """An optional extra section of the page (e.g. a predicted distribution next to the
    measured one): a title, a paragraph and figures as (PNG path, what to look for)."""

    title: str
    text: str = ""
    figures: list[tuple[Path, str]] = field(default_factory=list)


@dataclass(frozen=True)
class Col:
    """A table column: heading with its unit, the CSV column(s) it shows, how to print them
    (``fmt`` takes one value per name)."""

    heading: str
    name: str | tuple[str, ...]
    fmt: Callable[..., str] = str
    wrap_at_underscores: bool = False      # long file names may break there on a narrow page

    def cell(self, row) -> str:
        out = html.escape(self.fmt(*(row[n] for n in self.names)))
        return out.replace("_", "_<wbr>") if self.wrap_at_underscores else out

    @property
    def names(self) -> tuple[str, ...]:
        return self.name if isinstance(self.name, tuple) else (self.name,)


def _missing(v) -> bool:
    return v is None or v is pd.NA or (isinstance(v, float) and math.isnan(v))


def num(digits: int, scale: float = 1.0) -> Callable[[object], str]:
    def f(v) -> str:
        if _missing(v):
            return "—"
        out = f"{float(v) * scale:.{digits}f}"
        return out[1:] if out.startswith("-") and not out.strip("-0.") else out   # no "-0.000"
    return f


def yes_no(v) -> str:
    return "—" if _missing(v) else ("yes" if v else "no")


def text(v) -> str:
    return "—" if _missing(v) else str(v)


def pair(f: Callable[[object], str], sep: str = " / ") -> Callable[[object, object], str]:
    """Two values in one cell: "a / b"."""
    return lambda a, b: f"{f(a)}{sep}{f(b)}"


def _mean_std(digits: int, scale: float) -> Callable[[object, object], str]:
    def f(mean, std) -> str:
        if _missing(mean):
            return "—"
        show = num(digits, scale)
        return show(mean) + ("" if _missing(std) else f" ± {show(std)}")
    return f


def _rep_or_k(rep, k) -> str:
    """An execute file's repetition, else a time-scaling file's factor k."""
    if not _missing(rep):
        return f"{int(rep)}"
    return "—" if _missing(k) else f"k = {float(k):g}"


CM, MRAD, MM = 100.0, 1000.0, 1000.0
SUMMARY_COLS = (
    Col("protocol", "protocol", text), Col("runs", "runs", text),
    Col("repetitions (with outcome)", ("repetitions", "with_outcome"),
        lambda n, k: f"{n} ({k})"),
    Col("inside window", "success_count", text),
    Col("final error, mean ± std [cm]", ("error_mean_m", "error_std_m"), _mean_std(1, CM)),
    Col("final error, min – max [cm]", ("error_min_m", "error_max_m"), pair(num(1, CM), " – ")),
    Col("impulse, measured / planned [N·s]", ("impulse_measured_mean_Ns", "impulse_plan_mean_Ns"),
        pair(num(2))),
    Col("peak force, mean [N]", "peak_force_mean_N", num(1)),
    Col("largest tracking error [mrad]", "max_tracking_error_rad", num(1, MRAD)))
REPETITION_COLS = (
    Col("rep", "repetition", text),
    Col("final position (x, y) [m]", ("final_x", "final_y"), pair(num(3), ", ")),
    Col("final error [cm]", "error_m", num(1, CM)),
    Col("inside window", "within_target", yes_no),
    Col("peak force [N]", "peak_force_N", num(1)),
    Col("impulse, measured / planned [N·s]", ("impulse_measured_Ns", "impulse_plan_Ns"),
        pair(num(2))),
    Col("tracking error [mrad]", "max_tracking_error_rad", num(1, MRAD)),
    Col("tool path error [mm]", "max_tool_error_m", num(0, MM)),
    Col("complete file", "complete", yes_no))
FILE_COLS = (
    Col("file", "file", text, wrap_at_underscores=True),
    Col("step", "step", lambda v: text(v).replace("_", " ")),
    Col("rep / k", ("repetition", "k"), lambda rep, k: _rep_or_k(rep, k)),
    Col("complete", "complete", text), Col("messages", "messages", text),
    Col("plan", "plan", text), Col("outcome", "outcome", text),
    Col("faults", "faults/e-stops", text),
    Col("F/T σ [N]", "F/T σ [N]", num(2)), Col("band [Hz]", "smoother band [Hz]", num(0)),
    Col("notes", "notes", text))


def table(df: pd.DataFrame, cols, css: str = "stats") -> str:
    """An HTML table of ``df``'s columns ``cols`` (each heading's tooltip names its CSV
    column)."""
    cols = [c for c in cols if set(c.names) <= set(df.columns)]
    if df.empty or not cols:
        return "<p><em>none</em></p>"
    head = "".join(f'<th title="{html.escape(" / ".join(c.names))}">{html.escape(c.heading)}'
                   "</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{c.cell(row)}</td>" for c in cols) + "</tr>"
                   for _, row in df.iterrows())
    return f'<table class="{css}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def ladder_cols(ladder: pd.DataFrame) -> tuple[Col, ...]:
    joints = [c for c in ladder.columns if c.startswith("max_err_")]
    return (Col("k", "k", lambda v: f"{float(v):g}"),
            Col("largest [mrad]", "max_tracking_error_rad", num(1, MRAD)),
            *(Col(f"{c[len('max_err_'):-len('_rad')]} [mrad]", c, num(1, MRAD)) for c in joints),
            Col("complete file", "complete", yes_no))


def _mean_std_cm(e: np.ndarray) -> str:
    if not len(e):
        return "no final error (no repetition with an outcome)"
    std = f" ± {np.std(e, ddof=1) * CM:.1f}" if len(e) > 1 else ""
    return f"{np.mean(e) * CM:.1f}{std} cm (mean ± std over {len(e)})"


def headline(protocol: str, reps: pd.DataFrame, runs: list[Run]) -> str:
    """The result of one protocol in a sentence or three."""
    sub = reps[reps["protocol"] == protocol]
    f = next((f for r in runs for f in r.executes if f.protocol == protocol), None)
    doc = (f.protocol_doc if f is not None else None) or {}
    plan = f.plan if f is not None else None
    task = doc.get("description") or protocol
    goal = f" Rig: {f.rig}." if f is not None and f.rig else ""
    if plan is not None and plan.target:
        goal = (f" Target ({plan.target[0]:.3f}, {plan.target[1]:.3f}) m, window "
                f"± {plan.window * CM:g} cm." + goal)
    e = sub["error_m"].astype(float).dropna().to_numpy()
    inside = int((sub["within_target"] == True).sum())  # noqa: E712 - nullable booleans
    meas, planned = sub["impulse_measured_Ns"].mean(), sub["impulse_plan_Ns"].mean()
    impulse = (f"Impulse measured / planned: {meas:.2f} / {planned:.2f} N·s "
               f"(ratio {meas / planned:.2f})." if np.isfinite(meas) and planned > 0 else
               "Impulse: not measured." if not np.isfinite(meas) else "")
    peak = sub["peak_force_N"].mean()
    return (f'<div class="headline"><p class="task"><b>{html.escape(protocol)}</b>: '
            f"{html.escape(task)}.{html.escape(goal)}</p>"
            f'<p class="result"><b>{inside} of {len(sub)}</b> repetitions inside the window. '
            f"Final error <b>{_mean_std_cm(e)}</b>. {impulse}"
            + (f" Peak force {peak:.1f} N." if np.isfinite(peak) else "") + "</p></div>")


def _png_data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def figure(path: Path, key: str, caption: str) -> str:
    return (f'<figure><img alt="{html.escape(key)}" src="{_png_data_uri(path)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:1.5em auto;max-width:62em;
color:#222;padding:0 1em;line-height:1.4}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.2em;border-bottom:1px solid #ccc;
padding-bottom:.2em;margin-top:2em}h3{font-size:1em}
.headline{background:#f4f7fb;border-left:4px solid #3a6ea5;padding:.4em 1em;margin:.8em 0}
.headline p{margin:.3em 0}
table{border-collapse:collapse;font-size:.82em;margin:.5em 0;width:100%;table-layout:auto}
th,td{padding:.25em .4em;border-bottom:1px solid #e3e3e3;text-align:right}
th{background:#f3f3f3;font-weight:600;vertical-align:bottom}
table.files td:last-child{overflow-wrap:anywhere}
td:first-child,th:first-child{text-align:left}
table.files td:last-child{text-align:left;font-size:.92em;color:#555}
figure{margin:1.2em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.88em;color:#444}.warn{color:#a40}.small{font-size:.85em;color:#555}
code{background:#f5f5f5;padding:0 .2em;overflow-wrap:anywhere}
"""


def render(path: Path, runs: list[Run], figures: dict[str, Path], captions: dict[str, str],
           reps: pd.DataFrame, summary: pd.DataFrame, ladders: pd.DataFrame,
           estimates: dict[Path, ForceEstimate], robot_notes: dict[str, str],
           slugs: dict[str, str], extra: list[Section]) -> None:
    """Write the page."""
    def fig(key: str) -> str:
        return figure(figures[key], key, captions.get(key, "")) if key in figures else ""

    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    protocols = list(dict.fromkeys(reps["protocol"])) if not reps.empty else []
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'>"
             "<meta name='viewport' content='width=device-width, initial-scale=1'>"
             f"<title>lab report: {html.escape(', '.join(protocols) or 'runs')}</title>"
             f"<style>{CSS}</style></head><body>",
             "<h1>Dynamic pushes: results</h1>"]
    parts += [headline(p, reps, runs) for p in protocols]
    if not protocols:
        parts.append("<p><em>No execute repetition recorded yet.</em></p>")
    parts.append(f"<p class='small'>{now}, <code>lab report</code> from the MCAP files of "
                 + ", ".join(f"<code>{html.escape(str(r.path))}</code>" for r in runs) + "</p>")
    truncated = [f.path.name for r in runs for f in r.files if not f.complete]
    if truncated:
        parts.append("<p class='warn'>Truncated recordings (reported with what they hold): "
                     + ", ".join(html.escape(n) for n in truncated) + "</p>")
    if len(summary) > 1 or len(runs) > 1:
        parts += ["<h2>Summary per protocol</h2>", table(summary, SUMMARY_COLS)]
    parts += [fig("final_error"), fig("final_error_by_experiment")]
    for run in runs:
        s = slugs[run.name]
        parts.append(f"<h2>Run {html.escape(run.name)} (protocol {html.escape(run.protocol)})"
                     "</h2>")
        sub = reps[reps["run"] == run.name] if not reps.empty else reps
        if not sub.empty:
            parts += ["<h3>Repetitions</h3>", table(sub, REPETITION_COLS),
                      "<p class='small'>Final error: distance of the block's final centre "
                      "from the plan's; impulse measured: Σ‖∫F dt‖ of the smoothed F/T force "
                      "over the detected contact windows; planned: ∫λ dt, λ held over each "
                      "interval; tracking error: largest |q_ref − q| over joints and time. "
                      "Hover a heading for its column in <code>repetitions.csv</code>.</p>"]
        if run.name in robot_notes:
            parts.append(f"<p class='warn'>tool figure: {html.escape(robot_notes[run.name])}</p>")
        for key in (f"{s}_joints", f"{s}_tool", f"{s}_force"):
            parts.append(fig(key))
        lad = ladders[ladders["run"] == run.name] if not ladders.empty else ladders
        if not lad.empty:
            parts += ["<h3>Time-scaling ladder</h3>", table(lad, ladder_cols(lad)),
                      fig(f"{s}_time_scaling")]
        else:
            parts.append(fig(f"{s}_time_scaling"))
        parts += ["<h3>Recordings</h3>", table(files_table(run, estimates), FILE_COLS, "files")]
    for sec in extra:
        parts.append(f"<h2>{html.escape(sec.title)}</h2>")
        if sec.text:
            parts.append(f"<p>{html.escape(sec.text)}</p>")
        parts += [figure(p, p.stem, cap) for p, cap in sec.figures]
    parts.append("<h2>Method</h2><p class='small'>Force: per-component constant-velocity Kalman "
                 "filter and RTS smoother (filterpy); measurement noise from the pre-contact "
                 "samples, process noise from a bandwidth chosen by maximum likelihood; the "
                 "normal force is the magnitude of the smoothed vector. The runner computes "
                 "peak force, impulse and tracking error during the run (summary.json, "
                 "<code>/outcome</code>); a recording without them is measured from its own "
                 "samples the same way. Tool position: forward kinematics of the protocol's "
                 "robot model on the measured joint positions.</p></body></html>")
    path.write_text("\n".join(p for p in parts if p), encoding="utf-8")
