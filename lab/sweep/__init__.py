"""`lab sweep`: many plan + simulate runs of one protocol on Dask distributed
(:mod:`~lab.sweep.sweep`: preparing, running and resuming a sweep folder, and the predicted
error band of a `lab run`), what a sweep computes (:mod:`~lab.sweep.sweep_spec`: modes,
points, rows, seeds and worlds), the pure functions its workers run
(:mod:`~lab.sweep.sweep_tasks`), its Parquet table and summary (:mod:`~lab.sweep.sweep_table`)
and its figures (:mod:`~lab.sweep.sweep_figures`).

Imports lab.protocol, lab.planning (plans, the plan cache, preflight), lab.sim (every row is
simulated), lab.report (the page) and lab.logs (a run's recordings against the prediction);
used by the CLI and the runner (``lab run --predict``).
"""
