"""Figures of one plan and one simulation of it, for every task (after the thesis's figures):
contact force, gaps and lateral offset against time (Figs 5.9, 5.12), joint tracking (Fig 5.15)
and the object's path against the plan (Figs 5.13/5.14).  Everything is read by name from the
plan (its force array, its ``gap_signals``, ``psi`` if the task has one, its ``final_signals``)
and from the simulation's time series (:func:`lab.sim.sim_report.series`), so no task is named.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.report.figures import _new_figure, _save, _time_stack, _zoh
from planners.plan import Plan


def figure_contact(plan: Plan, series: dict[str, np.ndarray], path: Path,
                   title: str) -> Path:
    """λ of the plan (held over each interval) against the simulated normal force; every gap
    signal; ψ where the task has it."""
    gaps = [g for g in plan.gap_signals if g in plan.signals]
    lateral = [s for s in ("psi",) if s in plan.signals]
    rows = 1 + bool(gaps) + bool(lateral)
    fig = _new_figure(9, 2.2 * rows + 0.8)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    t, lam = _zoh(plan)
    axes[0].step(t, lam, where="post", color="k", lw=1.2, label=f"plan {plan.force_name}")
    if "normal_force" in series:
        axes[0].plot(series["t"], series["normal_force"], color="C0", lw=1.0,
                     label="simulated normal force")
    axes[0].set_ylabel("force [N]")
    i = 1
    if gaps:
        for c, g in enumerate(gaps):
            axes[i].plot(plan.t, plan.signals[g], ".-", color=f"C{c}", lw=1.0, ms=3, label=g)
        axes[i].axhline(0.0, color="k", lw=0.6)
        axes[i].set_ylabel("gap [m]")
        i += 1
    if lateral:
        axes[i].plot(plan.t, plan.signals["psi"], ".-", color="C3", lw=1.0, ms=3, label="ψ")
        axes[i].set_ylabel("ψ [m]")
    return _time_stack(fig, axes, title + ": contact force and gaps (cf. thesis Figs 5.9, 5.12)",
                       path)


def figure_joints(plan: Plan, series: dict[str, np.ndarray], path: Path, title: str) -> Path:
    """Measured joint positions against the reference and the plan's stages."""
    n = len(plan.joint_names)
    fig = _new_figure(9, 1.7 * n + 0.8)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    for j, ax in enumerate(axes):
        name = plan.joint_names[j]
        if f"q_{j}" in series:
            ax.plot(series["t"], series[f"q_{j}"], color="C0", lw=1.2, label="simulated")
        if f"q_ref_{j}" in series:
            ax.plot(series["t"], series[f"q_ref_{j}"], "k--", lw=1.0, label="reference")
        ax.plot(plan.t, plan.q[:, j], "k.", ms=4, label="plan stages")
        ax.set_ylabel(f"{name} [rad]")
    return _time_stack(fig, axes, title + ": joint tracking (cf. thesis Fig 5.15)", path)


def figure_path(plan: Plan, series: dict[str, np.ndarray], path: Path, title: str) -> Path:
    """The object against the plan: its path in the plane when the outcome is a position
    (x, y), its outcome signals against time otherwise; target and window drawn."""
    names = list(plan.final_signals)
    target = np.asarray(plan.target, float)
    sim = [series.get(f"object_{i}") for i in range(len(names))]
    if len(names) == 2:
        fig = _new_figure(6.5, 6)
        ax = fig.subplots()
        ax.plot(plan.signals[names[0]], plan.signals[names[1]], "k.-", ms=4, label="plan")
        if all(s is not None for s in sim):
            ax.plot(sim[0], sim[1], color="C0", lw=1.2, label="simulated")
        if target.size == 2:
            w = plan.window
            ax.add_patch(_rectangle(target - w, 2 * w))
            ax.plot(*target, "r+", ms=10, label="target")
        ax.set_xlabel(f"{names[0]} [m]")
        ax.set_ylabel(f"{names[1]} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.suptitle(title + ": object path, plan against simulation (cf. Figs 5.13/5.14)")
        return _save(fig, path)
    fig = _new_figure(9, 2.2 * len(names) + 0.8)
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, name) in enumerate(zip(axes, names)):
        ax.plot(plan.t, plan.signals[name], "k.-", ms=4, label="plan")
        if sim[i] is not None:
            ax.plot(series["t"], sim[i], color="C0", lw=1.2, label="simulated")
        if i < target.size:
            ax.axhspan(target[i] - plan.window, target[i] + plan.window, color="g", alpha=0.15,
                       label="target window")
        ax.set_ylabel(name)
    return _time_stack(fig, axes, title + ": object against the plan (cf. Figs 5.13/5.14)", path)


def _rectangle(corner, side):
    from matplotlib.patches import Rectangle
    return Rectangle(tuple(corner), side, side, fill=True, alpha=0.15, color="g",
                     label="target window")
