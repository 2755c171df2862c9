"""`lab report`: figures, statistics and one self-contained HTML page from recorded runs.

Input: one or more run folders ``data/runs/<UTC>-<protocol>/`` as the lab runner writes them;
only their MCAP files are read (:mod:`lab.report.runs`).  Outputs (in ``--out``, default
``RUN_DIR/report/`` or ``report-<UTC>/`` next to the first of several folders):

* ``<run>_joints.png``, ``<run>_tool.png``, ``<run>_force.png``, ``<run>_time_scaling.png``
  (thesis Figs 6.6–6.8 and the time-scaling ladder) and ``final_error.png`` (Fig 6.18; with
  several folders also ``final_error_by_experiment.png``), :mod:`lab.report.figures`;
* ``repetitions.csv`` (one row per execute repetition; the columns of
  :data:`REPETITION_COLUMNS` first), ``summary.csv`` per protocol, ``time_scaling.csv``
  (:mod:`lab.report.tables`); the metrics are those of :mod:`lab.report.metrics`, the same
  numbers as the run's ``summary.json``;
* ``report.html`` with every figure embedded and the tables (:mod:`lab.report.html`).

Modules: ``runs`` (reading), ``force`` (Kalman/RTS force estimation), ``metrics`` (each
outcome metric, once: also what the runner, `lab sim` and `lab mpc` measure), ``tables``,
``figures``, ``task_figures``, ``html`` (also the page of `lab sim`, `lab mpc` and sweep
reports), ``build`` (:func:`build_report`).

Imports lab.logs (the MCAP reader) and lab.protocol (a run's protocol file) and no other
package of lab/.
"""
from __future__ import annotations

import importlib

# Names are loaded on first use: lab.report.metrics (runner, `lab sim`) imports lab.report.force
# and lab.report.runs, which must not pull in matplotlib and pandas with the package.
_EXPORTS = {
    "Report": "build", "build_report": "build", "default_out_dir": "build",
    "Section": "html",
    "ReportError": "runs", "Run": "runs", "RunFile": "runs", "load_run": "runs",
    "plan_from_bytes": "runs", "read_run_file": "runs", "USED_STEPS": "runs",
    "ForceEstimate": "force", "contact_recorded": "force", "force_estimate": "force",
    "kalman_rts": "force", "q_from_bandwidth": "force", "smooth_force": "force",
    "CONTACT_PAD_S": "force", "DEFAULT_FT_NOISE_STD": "force", "BANDWIDTHS_HZ": "force",
    "REPETITION_COLUMNS": "tables", "tool_positions": "tables",
    "tracking_errors": "metrics",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return __all__
