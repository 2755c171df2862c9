"""The report's figures (matplotlib, Agg canvas, PNG): joints, tool path, contact force and
time-scaling ladder per run (thesis Figs 6.6–6.8), final-position errors (Fig 6.18)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lab.report import metrics
from lab.report.force import ForceEstimate, contact_recorded
from lab.report.runs import Run
from lab.report.tables import fk_samples, in_view, plan_tool, tool_positions
from planners.plan import Plan

_COLORS = ["C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9", "C7"]


def _new_figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, format="png", dpi=100)
    return path


def _time_stack(fig: Figure, axes, title: str, path: Path) -> Path:
    """Finish a column of panels over time: grids, one legend, one time axis, the title."""
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3, loc="best")
    axes[-1].set_xlabel("time from trajectory start [s]")
    fig.suptitle(title)
    return _save(fig, path)


def figure_joints(run: Run, path: Path) -> Path | None:
    reps = [f for f in run.executes if len(f.t_js)]
    if not reps:
        return None
    names = reps[0].joint_names
    fig = _new_figure(9, 1.9 * len(names) + 0.8)
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    ref_rep = next((f for f in reps if len(f.t_ref)), None)
    plan = next((f.plan for f in reps if f.plan is not None), None)
    for j, ax in enumerate(axes):
        for c, f in enumerate(reps):
            m = in_view(f, f.t_js)
            ax.plot(f.t_js[m], f.q_js[m, j], color=_COLORS[c % 10], lw=1.2,
                    label=f"measured, {f.label}" + ("" if f.complete else " (truncated)"))
        if ref_rep is not None:
            m = in_view(ref_rep, ref_rep.t_ref)
            ax.plot(ref_rep.t_ref[m], ref_rep.q_ref[m, j], "k--", lw=1.0, label="reference")
        if plan is not None:
            ax.plot(plan.t, plan.q[:, j], "k.", ms=4, label="plan stages")
        ax.set_ylabel(f"{names[j]} [rad]")
    return _time_stack(fig, axes, f"{run.name}: joint positions against references "
                       "(cf. thesis Fig 6.6)", path)


def figure_tool(run: Run, path: Path, robot) -> Path | None:
    reps = [f for f in run.executes if len(f.t_js)]
    if robot is None or not reps:
        return None
    fig = _new_figure(9, 7)
    axes = fig.subplots(3, 1, sharex=True)
    plan = next((f.plan for f in reps if f.plan is not None), None)
    for c, f in enumerate(reps):
        t, q = fk_samples(f)
        tool = tool_positions(robot, q, f.joint_names)
        for a, ax in enumerate(axes):
            ax.plot(t, tool[:, a], color=_COLORS[c % 10], lw=1.2,
                    label=f"FK of measured q, {f.label}")
    if plan is not None:
        pt = plan_tool(robot, plan)
        for a, ax in enumerate(axes):
            ax.plot(plan.t, pt[:, a], "k--.", lw=1.0, ms=4, label="plan")
    for a, ax in enumerate(axes):
        ax.set_ylabel(f"tool {'xyz'[a]} [m]")
    return _time_stack(fig, axes, f"{run.name}: tool position by forward kinematics vs plan "
                       "(cf. Fig 6.7)", path)


def _zoh(plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """λ_k held over [t_k, t_k+1): step-plot arrays."""
    t = np.append(plan.t, plan.t[-1])
    lam = np.append(plan.lam[:-1], [0.0, 0.0])
    return t, lam


def figure_force(run: Run, path: Path, estimates: dict[Path, ForceEstimate]) -> Path | None:
    reps = [f for f in run.executes if f.path in estimates]
    if not reps:
        return None
    n = len(reps)
    fig = _new_figure(9, min(2.3 * n + 2.6, 30))
    axes = fig.subplots(n + 1, 1, squeeze=False)[:, 0]
    for ax, f in zip(axes, reps):
        est = estimates[f.path]
        ax.plot(est.t, est.raw_magnitude, color="0.7", lw=0.6, label="|F| raw")
        ax.plot(est.t, est.magnitude, color="C0", lw=1.5,
                label=f"|F| Kalman/RTS ({est.bandwidth_hz:g} Hz, σ={est.sigma:.2f} N)")
        for a, b in est.windows:
            ax.axvspan(a, b, color="C0", alpha=0.08)
        whole = contact_recorded(f)
        value = metrics.recorded_contact(f, est)         # the numbers of repetitions.csv
        text = (f"∫F dt = {value['impulse_measured_Ns']:.3f} N·s" if whole
                else "contact not fully recorded")
        if f.plan is not None:
            tz, lz = _zoh(f.plan)
            ax.step(tz, lz, where="post", color="k", lw=1.2, label="plan λ (ZOH)")
            text += f"\n∫λ dt = {f.plan.impulse():.3f} N·s"
        ax.set_xlim(*f.view)
        ax.text(0.99, 0.95, text + (f"\npeak {value['peak_force_N']:.1f} N" if whole else ""),
                transform=ax.transAxes,
                ha="right", va="top", fontsize=8,
                bbox=dict(boxstyle="round", fc="white", alpha=0.8))
        ax.set_ylabel("normal force [N]")
        ax.set_title(f"{f.label}" + ("" if f.complete else " (truncated file)"), fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    axes[n - 1].set_xlabel("time from trajectory start [s]")
    ax = axes[n]
    x = np.arange(n)
    meas = [metrics.recorded_contact(f, estimates[f.path])["impulse_measured_Ns"] for f in reps]
    planned = [f.plan.impulse() if f.plan is not None else np.nan for f in reps]
    ax.bar(x - 0.2, meas, 0.4, label="measured ∫F dt")
    ax.bar(x + 0.2, planned, 0.4, color="k", label="plan ∫λ dt")
    ax.set_xticks(x, [f.label for f in reps])
    ax.set_ylabel("impulse [N·s]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{run.name}: normal contact force, measured vs planned (cf. Fig 6.8)")
    return _save(fig, path)


def figure_ladder(run: Run, table: pd.DataFrame, path: Path) -> Path | None:
    if table.empty:
        return None
    fig = _new_figure(7, 4.2)
    ax = fig.subplots()
    cols = [c for c in table.columns if c.startswith("max_err_")]
    for c, col in enumerate(cols):
        ax.plot(table["k"], 1000 * table[col], "o-", color=_COLORS[c % 10],
                label=col[len("max_err_"):-len("_rad")])
    ax.set_xlabel("time-scaling factor k (k = 1: the plan as solved)")
    ax.set_ylabel("max |q_ref − q| [mrad]")
    ax.set_xticks(sorted(table["k"].dropna().unique()))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, title="joint")
    fig.suptitle(f"{run.name}: time-scaling ladder, largest tracking error per joint")
    return _save(fig, path)


def figure_final_error(reps: pd.DataFrame, path: Path, window: float | None) -> Path | None:
    if reps.empty:
        return None
    runs = list(dict.fromkeys(reps["run"]))
    fig = _new_figure(max(6.0, 1.2 + 0.45 * len(reps) + 0.4 * len(runs)), 4.2)
    ax = fig.subplots()
    width = 0.8 / max(len(runs), 1)
    reps_all = sorted({int(r) for r in reps["repetition"].dropna()}) or [1]
    labelled = False
    for c, run in enumerate(runs):
        sub = reps[reps["run"] == run]
        x = sub["repetition"].fillna(0).astype(float).to_numpy() + (c - (len(runs) - 1) / 2) * width
        err = 100 * sub["error_m"].to_numpy(float)
        proto = sub["protocol"].iloc[0]
        ax.bar(x, np.nan_to_num(err), width * 0.95, color=_COLORS[c % 10],
               label=f"{proto} ({run})" if len(runs) > 1 else proto)
        missing = ~np.isfinite(err)
        if missing.any():
            ax.plot(x[missing], np.zeros(missing.sum()), "x", color="r", ms=9, mew=2,
                    clip_on=False, label=None if labelled else "no outcome (truncated)")
            labelled = True
    if window:
        ax.axhline(100 * window, color="k", ls=":", lw=1,
                   label=f"target window ± {100 * window:g} cm")
    ax.set_xticks(reps_all)
    ax.set_xlabel("repetition")
    ax.set_ylabel("final-position error [cm]")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    fig.suptitle("final-position error per repetition (cf. thesis Fig 6.18)")
    return _save(fig, path)


def figure_by_experiment(reps: pd.DataFrame, path: Path) -> Path | None:
    runs = list(dict.fromkeys(reps["run"]))
    if len(runs) < 2:
        return None
    fig = _new_figure(max(6.0, 1.6 * len(runs) + 1.5), 4.5)
    ax = fig.subplots()
    labels = []
    labelled = False
    for c, run in enumerate(runs):
        sub = reps[reps["run"] == run]
        err = 100 * sub["error_m"].to_numpy(float)
        ok = np.isfinite(err)
        n = len(err)
        offs = (np.arange(n) - (n - 1) / 2) * (0.7 / max(n, 1))
        ax.bar(c + offs[ok], err[ok], 0.7 / max(n, 1) * 0.9, color=_COLORS[c % 10], alpha=0.85)
        if (~ok).any():
            ax.plot(c + offs[~ok], np.zeros((~ok).sum()), "x", color="r", ms=9, mew=2,
                    clip_on=False, label=None if labelled else "no outcome (truncated)")
            labelled = True
        if ok.any():
            ax.errorbar(c, np.mean(err[ok]), yerr=np.std(err[ok], ddof=1) if ok.sum() > 1 else 0,
                        fmt="D", color="k", capsize=6, ms=6)
        labels.append(f"{sub['protocol'].iloc[0]}\n{run}\n{int(ok.sum())}/{n} with outcome")
    ax.set_xticks(range(len(runs)), labels, fontsize=7)
    ax.set_ylabel("final-position error [cm]")
    ax.grid(alpha=0.3, axis="y")
    ax.plot([], [], "D", color="k", label="mean ± std")
    ax.legend(fontsize=8)
    fig.suptitle("final-position error per experiment, one bar per repetition (cf. Fig 6.18)")
    return _save(fig, path)
