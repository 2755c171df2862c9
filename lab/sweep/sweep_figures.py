"""Figures of sweep folders (`lab report SWEEP_DIR …`) and the predicted band of a run.

* ``predicted_error_histogram.png`` — a predict sweep's final error with its 5/50/95 % and the
  target window, and the final block positions inside the window;
* ``error_vs_displacement.png`` — error against the requested displacement, like thesis
  Fig 6.18, from grid sweeps over displacement and/or predict sweeps of exp1–3;
* ``sensitivity.png`` — error against each world or task value that varied (μ_s, mass,
  placement, …) with its least-squares slope;
* ``throughput_vs_workers.png`` — rows per second of each session against its workers;
* ``multistart_objective.png`` — objective of the cold seeds that solved.

:func:`predicted_overlay` puts the measured repetitions of a `lab run` (read from its MCAP
files) on the predicted distribution and says whether they fall inside its 90 % band.
"""
from __future__ import annotations

import base64
import html
import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from lab.sweep import sweep_table as ST

SENSITIVITY_FIELDS = (("mu_s", "μ_s", 1.0), ("mass", "mass [kg]", 1.0),
                      ("offset_x", "placement x [mm]", 1e3), ("offset_y", "placement y [mm]", 1e3),
                      ("yaw_offset", "placement yaw [mrad]", 1e3),
                      ("length", "block length [m]", 1.0), ("width", "block width [m]", 1.0),
                      ("height", "block height [m]", 1.0))


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _ok(df):
    return df[df["status"] == "ok"]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _window_box(ax, target, window, **kw):
    tx, ty = target
    ax.plot([tx - window, tx + window, tx + window, tx - window, tx - window],
            [ty - window, ty - window, ty + window, ty + window, ty - window], **kw)


# ------------------------------------------------------------------------------ per figure
def error_histogram(df, title: str, path: Path) -> Path:
    plt = _plt()
    ok = _ok(df)
    err = ok["error_m"].to_numpy() * 100
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.hist(err, bins=max(5, min(40, len(err) // 3)), color="tab:blue", alpha=0.75)
    for q, ls in zip(np.percentile(err, [5, 50, 95]), (":", "-", ":")):
        a.axvline(q, color="k", ls=ls, lw=1)
    w = float(ok["window"].iloc[0]) * 100
    a.axvline(w, color="tab:red", lw=1.5, label=f"window half-width {w:.0f} cm")
    a.set_xlabel("final error |p − p_plan| [cm]")
    a.set_ylabel("rows")
    a.set_title(f"{title}: {len(err)} rows, 5/50/95 % {np.percentile(err, 5):.1f} / "
                f"{np.percentile(err, 50):.1f} / {np.percentile(err, 95):.1f} cm", fontsize=9)
    a.legend(fontsize=8)
    b.scatter(ok["final_x"], ok["final_y"], s=8, alpha=0.6, label="final block centre")
    b.plot(ok["planned_x"].iloc[0], ok["planned_y"].iloc[0], "k+", ms=12, label="plan")
    _window_box(b, (ok["target_x"].iloc[0], ok["target_y"].iloc[0]), ok["window"].iloc[0],
                color="tab:red", label="target window")
    b.set_aspect("equal")
    b.set_xlabel("x [m]")
    b.set_ylabel("y [m]")
    b.set_title(f"inside the window: {ok['within_target'].mean():.0%}", fontsize=9)
    b.legend(fontsize=8)
    return _save(fig, path)


def error_vs_displacement(groups: list[tuple[str, float, np.ndarray, np.ndarray]],
                          path: Path) -> Path:
    """``groups``: (label, displacement [m], |error| [m], signed along-push error [m])."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for label, d, err, along in groups:
        for ax, y in ((a, err), (b, along)):
            ax.scatter(np.full(len(y), d), y * 100, s=10, alpha=0.4, color="tab:blue")
            ax.errorbar(d, y.mean() * 100, yerr=y.std(ddof=1) * 100 if len(y) > 1 else 0,
                        fmt="o", color="k", capsize=4)
            ax.annotate(label, (d, y.mean() * 100), textcoords="offset points", xytext=(6, 6),
                        fontsize=8)
    a.set_ylabel("final error [cm]")
    b.set_ylabel("along the push [cm] (< 0: short of the plan)")
    b.axhline(0.0, color="grey", lw=0.8)
    for ax in (a, b):
        ax.set_xlabel("requested displacement [m]")
    a.set_title("final error vs displacement (cf. thesis Fig 6.18): mean ± std", fontsize=9)
    b.set_title("signed error along the push", fontsize=9)
    return _save(fig, path)


def sensitivity(df, title: str, path: Path) -> Path | None:
    plt = _plt()
    ok = _ok(df)
    cols = [(c, lab, s) for c, lab, s in SENSITIVITY_FIELDS
            if c in ok and np.isfinite(ok[c]).all() and ok[c].nunique() > 1]
    if not cols or len(ok) < 3:
        return None
    fig, axes = plt.subplots(1, len(cols), figsize=(3.6 * len(cols), 3.6), squeeze=False)
    y = ok["error_m"].to_numpy() * 100
    for ax, (c, label, scale) in zip(axes[0], cols):
        x = ok[c].to_numpy() * scale
        ax.scatter(x, y, s=10, alpha=0.6)
        slope, icpt = np.polyfit(x, y, 1)
        xs = np.linspace(x.min(), x.max(), 2)
        ax.plot(xs, slope * xs + icpt, "k-", lw=1)
        ax.set_xlabel(label)
        ax.set_title(f"{slope:+.3g} cm per unit", fontsize=9)
    axes[0][0].set_ylabel("final error [cm]")
    fig.suptitle(f"{title}: sensitivity of the final error", fontsize=10)
    return _save(fig, path)


def throughput(sessions: list[dict], path: Path) -> Path | None:
    pts = [(s["workers"], s["rows_computed"] / s["compute_s"]) for s in sessions
           if s.get("workers") and s.get("rows_computed") and s.get("compute_s")]
    if not pts:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    w, r = np.array(pts, float).T
    ax.plot(w, r, "o", label="session (rows / s, submission to last row)")
    one = r[w == w.min()].mean() / w.min()
    ws = np.arange(1, w.max() + 1)
    ax.plot(ws, one * ws, "k:", label="linear in workers")
    ax.set_xlabel("workers")
    ax.set_ylabel("rows per second")
    ax.set_xticks(ws)
    ax.legend(fontsize=8)
    return _save(fig, path)


def multistart_objective(df, title: str, path: Path) -> Path | None:
    solved = df[df["plan_status"] == "solved"]["plan_objective"].to_numpy()
    if not len(solved):
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.hist(solved, bins=max(3, min(30, len(solved))), color="tab:green", alpha=0.8)
    ax.axvline(solved.min(), color="k", ls="--", label="best (kept)")
    ax.set_xlabel("objective")
    ax.set_ylabel("seeds")
    ax.set_title(f"{title}: {len(solved)}/{len(df)} cold seeds solved", fontsize=9)
    ax.legend(fontsize=8)
    return _save(fig, path)


# ------------------------------------------------------------------------------ the report
def build_report(folders: list[Path], out: str | Path | None = None) -> Path:
    """Figures and an HTML page for sweep folders; returns the HTML path."""
    folders = [Path(f) for f in folders]
    if out is None:
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        out = folders[0] / "report" if len(folders) == 1 else \
            folders[0].parent / f"sweep-report-{stamp}"
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[Path] = []
    groups, all_sessions, rows = [], [], []
    for f in folders:
        d = ST.definition(f)
        df = ST.Table(f).read()
        mode, name = d["sweep"]["mode"], d["protocol"]
        tag = f"{len(rows) + 1}-{name}-{mode}" if len(folders) > 1 else ""
        pre = f"{tag}_" if tag else ""
        ok = _ok(df)
        if mode == "predict" and len(ok):
            figures.append(error_histogram(df, f"{name} predicted",
                                           out / f"{pre}predicted_error_histogram.png"))
        if mode == "grid" and df["displacement"].notna().any():
            for disp, g in _ok(df).groupby("displacement"):
                groups.append((f"{name} {disp:.2f} m", float(disp), g["error_m"].to_numpy(),
                               g["along_error_m"].to_numpy()))
        elif len(ok) and mode == "predict":
            groups.append((name, float(d["task_as_planned"]["displacement"]),
                           ok["error_m"].to_numpy(), ok["along_error_m"].to_numpy()))
        if len(ok):
            figures.append(sensitivity(df, f"{name} {mode}", out / f"{pre}sensitivity.png"))
        if mode == "multistart":
            figures.append(multistart_objective(df, name, out / f"{pre}multistart_objective.png"))
        all_sessions += ST.sessions(f)
        rows.append((f, ST.summarize(f)))
    if len({g[1] for g in groups}) > 1:
        figures.append(error_vs_displacement(groups, out / "error_vs_displacement.png"))
    figures.append(throughput(all_sessions, out / "throughput_vs_workers.png"))
    return _html([p for p in figures if p is not None], rows, out / "report.html")


def _html(figures: list[Path], rows, path: Path) -> Path:
    head = ["sweep", "mode", "rows ok / all", "error mean [cm]", "5–95 % [cm]", "inside window"]
    body = []
    for f, s in rows:
        e = s["error_m"]
        band = "—" if e["mean"] is None else f"{e['p5'] * 100:.1f} – {e['p95'] * 100:.1f}"
        mean = "—" if e["mean"] is None else f"{e['mean'] * 100:.1f}"
        inside = "—" if s["p_inside_window"] is None else f"{s['p_inside_window']:.0%}"
        body.append([f.name, s["mode"], f"{s['done']} / {s['samples']}", mean, band, inside])
    table = "<table border=1 cellpadding=4><tr>" + "".join(f"<th>{h}</th>" for h in head) + \
        "</tr>" + "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) +
                          "</tr>" for r in body) + "</table>"
    imgs = "".join(f"<h3>{p.stem}</h3><img src='data:image/png;base64,"
                   f"{base64.b64encode(p.read_bytes()).decode()}'>" for p in figures)
    path.write_text(f"<html><head><meta charset='utf-8'><title>sweep report</title></head>"
                    f"<body><h1>Sweep report</h1>{table}{imgs}</body></html>")
    return path


# ------------------------------------------------------------------------------ a run's band
def measured_repetitions(run_dir: Path) -> list[dict]:
    """The /outcome message of each execute repetition, from the run's MCAP files."""
    from lab.logs.recorder import read_recording
    out = []
    for f in sorted(Path(run_dir).glob("execute_rep*.mcap")):
        try:                   # what is no recording the report lists as skipped already
            msgs = [m for t, _, m in read_recording(f).messages if t == "/outcome"]
        except (OSError, ValueError):
            continue
        if msgs:
            out.append({"file": f.name, **msgs[-1]})
    return out


def _prediction_table(run_dir: Path, sweeps_dir: Path | None) -> Path | None:
    summary = run_dir / "summary.json"
    doc = json.loads(summary.read_text()) if summary.is_file() else {}
    table = (doc.get("predicted") or {}).get("table")
    if table:
        return Path(table)
    key = (doc.get("plan") or {}).get("cache_key")
    if key is None:
        return None
    from lab.sweep.sweep import SWEEPS_DIR, find_folder
    folder = find_folder(sweeps_dir or SWEEPS_DIR, lambda d: d.get("plan_key") == key and
                         d["sweep"]["mode"] == "predict" and not d["sweep"]["vary"])
    return folder / ST.RESULTS if folder is not None and (folder / ST.RESULTS).is_file() \
        else None


def predicted_overlay(run_dir, sweep_table=None, out_dir=None, sweeps_dir=None):
    """The measured repetitions of ``run_dir`` on the predicted distribution (``sweep_table``,
    else the run's summary 'predicted', else a predict sweep of the same plan in
    data/sweeps).  Returns (PNG path, verdict) — (None, None) with no prediction."""
    import pandas as pd

    run_dir = Path(run_dir)
    table = Path(sweep_table) if sweep_table is not None else _prediction_table(run_dir,
                                                                                sweeps_dir)
    measured = measured_repetitions(run_dir)
    if table is None or not measured:
        return None, None
    pred = _ok(pd.read_parquet(table))
    err, along = pred["error_m"].to_numpy(), pred["along_error_m"].to_numpy()
    band = np.percentile(err, [5, 95])
    along_band = np.percentile(along, [5, 95])
    m_err = np.array([m["error_m"] for m in measured])
    planned = np.array([m["planned_final_position"] for m in measured])
    final = np.array([m["final_position"] for m in measured])
    from planners.objects.block import push_normal
    yaw = ST.definition(table.parent)["task_as_planned"]["block"]["yaw"]
    m_along = (final - planned) @ push_normal(yaw)[:2]
    inside = (m_err >= band[0]) & (m_err <= band[1])
    verdict = {
        "band_m": band.tolist(), "along_band_m": along_band.tolist(), "samples": int(len(err)),
        "measured_m": m_err.tolist(), "measured_along_m": m_along.tolist(),
        "inside": inside.tolist(), "n_inside": int(inside.sum()), "n": int(len(m_err)),
        "all_inside": bool(inside.all()), "table": str(table),
        "text": (f"{int(inside.sum())} of {len(m_err)} measured repetitions inside the "
                 f"predicted 90 % band of the final error, {band[0] * 100:.1f}–"
                 f"{band[1] * 100:.1f} cm ({len(err)} simulated rows)")}
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.hist(err * 100, bins=max(5, min(40, len(err) // 3)), color="tab:blue", alpha=0.6,
           label="predicted")
    a.axvspan(band[0] * 100, band[1] * 100, color="tab:blue", alpha=0.12, label="90 % band")
    for e, ok in zip(m_err, inside):
        a.axvline(e * 100, color="tab:green" if ok else "tab:red", lw=2)
    a.plot([], [], color="tab:green", lw=2, label="measured, inside")
    a.plot([], [], color="tab:red", lw=2, label="measured, outside")
    a.set_xlabel("final error [cm]")
    a.set_ylabel("predicted rows")
    fig.suptitle(verdict["text"], fontsize=9)
    a.set_title("final error: predicted rows and the measured repetitions", fontsize=8)
    a.legend(fontsize=8)
    b.scatter(pred["final_x"], pred["final_y"], s=8, alpha=0.4, label="predicted")
    b.scatter(final[:, 0], final[:, 1], s=50, c=["tab:green" if o else "tab:red"
                                                   for o in inside], marker="x", label="measured")
    b.plot(planned[0, 0], planned[0, 1], "k+", ms=12, label="plan")
    target = measured[0]["target"]
    _window_box(b, target, measured[0].get("window", pred["window"].iloc[0]), color="tab:red",
                label="target window")
    b.set_aspect("equal")
    b.set_xlabel("x [m]")
    b.set_ylabel("y [m]")
    b.legend(fontsize=8)
    out = Path(out_dir) if out_dir is not None else run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    return _save(fig, out / f"predicted_vs_measured_{run_dir.name}.png"), verdict


def predicted_section(run_dir):
    """A `lab report` extra section (lab.report.build.Extra): the run's measured repetitions
    against its predicted distribution, or nothing when the run has no prediction."""
    def section(reps, out_dir):
        from lab.report.html import Section
        png, verdict = predicted_overlay(run_dir, out_dir=out_dir)
        if png is None:
            return None
        return Section(f"Predicted and measured: {Path(run_dir).name}", verdict["text"] + ".",
                       [(png, "Left: the simulated final errors (blue, 90 % band shaded) and "
                              "each measured repetition (green inside the band, red outside); "
                              "right: where the block came to rest. Look for measured errors "
                              "inside the band; all short of it point at something the "
                              "simulation does not model.")])
    return section
