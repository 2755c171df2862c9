"""`lab sweep` on Dask: rows per second with 1 and 2 workers, the cost Dask adds per task
against calling the task function directly, memory per worker, and a warm-started grid.

    .venv/bin/python bench/bench_sweep.py [--protocol protocols/exp2.yaml] [--rows 24]

Every sweep goes to a temporary folder; the plan comes from the plan cache (planned once if
it is not there).  Rows/s is measured from the first submission to the last row (cluster
start-up excluded, shown on its own); the task time is what the worker spent inside the
function (``task_s`` of each row).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from lab.protocol import protocol as P   # noqa: E402
from lab.sweep import sweep as W         # noqa: E402
from lab.sweep import sweep_spec as SP   # noqa: E402
from lab.sweep import sweep_table as ST  # noqa: E402
from lab.sweep import sweep_tasks as T   # noqa: E402


def _q(xs, q):
    return float(np.percentile(np.asarray(xs, float), q))


def direct(sweep, n: int) -> list[float]:
    """The task function called in this process, n rows (the plan loaded once)."""
    plan = T.obtain_plan(sweep.proto, sweep.task_cfg, sweep.plan_seed, sweep.plan_key,
                         sweep.plan_text)
    times = []
    for r in range(n):
        row = W._row(sweep, r, {})
        pert = W._perturbation(sweep, r, sweep.task_cfg, {})
        t0 = time.perf_counter()
        T.simulate_row(sweep.proto, sweep.task_cfg, plan, row, pert)
        times.append(time.perf_counter() - t0)
    return times


def rss_mb() -> float:
    import psutil
    return psutil.Process().memory_info().rss / 2 ** 20


def noop_ms(client, n: int = 200) -> float:
    """Wall time per trivial task through the scheduler: Dask's own cost per task."""
    from distributed import wait
    t0 = time.perf_counter()
    wait([client.submit(abs, -i, key=f"noop-{i}-{time.monotonic_ns()}") for i in range(n)])
    return (time.perf_counter() - t0) / n * 1e3


def on_cluster(proto, spec, workers: int, base: Path) -> dict:
    t0 = time.perf_counter()
    with W.connect(workers=workers) as client:
        start = time.perf_counter() - t0
        noop = noop_ms(client)
        sweep = W.prepare(proto, spec)
        session = W.run(sweep, sweeps_dir=base / f"w{workers}-{spec.mode}", client=client,
                        quiet=True)
        mem = list(client.run(rss_mb).values())
    df = ST.Table(session.folder).read()
    task = df["task_s"].to_numpy()
    rate = session.computed / session.wall_s
    return {"workers": workers, "mode": spec.mode, "rows": session.computed,
            "start_s": start, "wall_s": session.wall_s, "rows_per_s": rate,
            "task_median_s": float(np.median(task)), "task_p90_s": _q(task, 90),
            "cost_per_row_s": session.wall_s * workers / session.computed,
            "rss_mb": mem, "noop_ms": noop, "plan_solve_s": df.drop_duplicates("point")["plan_solve_s"].tolist(),
            "folder": session.folder}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--protocol", default=str(REPO / "protocols" / "exp2.yaml"))
    ap.add_argument("--rows", type=int, default=24, help="predict rows per cluster size")
    ap.add_argument("--direct", type=int, default=8, help="rows called directly")
    ap.add_argument("--grid", type=int, default=3, help="grid points over displacement, "
                                                         "odd (0: skip the grid)")
    args = ap.parse_args(argv)
    proto = P.load(args.protocol)
    os.environ.setdefault("CIO_CACHE", str(REPO / ".cache" / "casadi"))
    sweep = W.prepare(proto, SP.SweepSpec("predict", args.rows, seed=proto.seed))
    if sweep.plan_text is None:
        print("planning once (not in the plan cache) …", file=sys.stderr)
        from lab.planning import plan_cache
        from planners import plan as plan_file
        plan = T.obtain_plan(proto, sweep.task_cfg, sweep.plan_seed, sweep.plan_key)
        plan_file.save(plan, plan_cache.path(proto.name, sweep.plan_key))
        sweep = W.prepare(proto, SP.SweepSpec("predict", args.rows, seed=proto.seed))
    t_direct = direct(sweep, args.direct)
    rss_direct = rss_mb()
    spec = SP.SweepSpec("predict", args.rows, seed=proto.seed)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            results.append(on_cluster(proto, spec, workers, Path(tmp)))
        if args.grid:
            d = proto.task.displacement
            vary = SP.parse_vary([f"displacement={d - 0.05}:{d + 0.05}:{args.grid}"], "grid")
            assert args.grid % 2, "an odd number of points keeps the protocol's own as the root"
            results.append(on_cluster(proto, SP.SweepSpec("grid", 1, vary, proto.seed), 2,
                                      Path(tmp)))
        from lab.sweep import sweep_figures
        fig = sweep_figures.throughput([s for r in results if r["mode"] == "predict"
                                        for s in ST.sessions(r["folder"])],
                                       Path(tempfile.gettempdir()) / "sweep_throughput.png")
    med = statistics.median(t_direct)
    print(f"lab sweep benchmark: {proto.name}, {os.cpu_count()} cores, Dask LocalCluster of "
          f"single-threaded worker processes; direct call: {args.direct} rows, median "
          f"{med * 1e3:.0f} ms, p90 {_q(t_direct, 90) * 1e3:.0f} ms, process RSS "
          f"{rss_direct:.0f} MB")
    print("| mode | workers | rows | cluster start s | wall s | rows/s | task median ms | "
          "task p90 ms | wall×workers per row ms | outside the task per row ms | "
          "no-op task ms | RSS per worker MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        over = (r["cost_per_row_s"] - r["task_median_s"]) * 1e3
        print(f"| {r['mode']} | {r['workers']} | {r['rows']} | {r['start_s']:.1f} | "
              f"{r['wall_s']:.1f} | {r['rows_per_s']:.2f} | {r['task_median_s'] * 1e3:.0f} | "
              f"{r['task_p90_s'] * 1e3:.0f} | {r['cost_per_row_s'] * 1e3:.0f} | {over:.0f} | "
              f"{r['noop_ms']:.1f} | "
              + " / ".join(f"{m:.0f}" for m in r["rss_mb"]) + " |")
    grid = [r for r in results if r["mode"] == "grid"]
    if grid:
        solves = [s for s in grid[0]["plan_solve_s"] if np.isfinite(s)]
        print(f"grid: {len(solves)} points, plan solve per point [s]: "
              + ", ".join(f"{s:.2f}" for s in solves) + " (the middle one, the protocol's own, "
              "from the plan cache)")
    if fig is not None:
        print(f"figure: {fig}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
