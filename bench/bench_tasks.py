"""Every task's planner timing, cold and warm, beside the thesis's figures (issue 10 item 7).

    .venv/bin/python bench/bench_tasks.py [--seeds 5] [--only ball,door]
    .venv/bin/python bench/bench_planner.py --tasks ...        # the same, from the planner bench

Per protocol: build (cached structure), cold solves from seeds 0 … S−1 (one `plan()` each, with
the protocol's restarts), and warm re-solves from the seed-0 plan with the target moved by −2,
−1, +1, +2 cm (or 0.01 rad) along the task's way, from the outcome's start to the target.  Medians and p90 of the
wall time, iterations, success (status solved).  The thesis's figures are quoted beside.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab.protocol import protocol as P             # noqa: E402
from planners.planning import PlanningProblem      # noqa: E402

REPO = Path(__file__).resolve().parent.parent
#: protocol → what the thesis reports for that task
THESIS = {
    "exp2": "FORCES ≈ 0.8 s from a good guess (ch. 6)",
    "ball": "FORCES 365 ms, 387 it (θ = 0, §5.3.2)",
    "ball_30": "FORCES 182 ms, 208 it (θ = −π/6, §5.3.2)",
    "door": "FORCES ≈ 1.5 s, 1279 it (§5.3.1)",
    "finger_ellipse": "FMINCON 45 min for 11 grid points, not converged (§4.2)",
    "leg_kick": "(no time given, §4.4)",
}
SHIFTS = (-0.02, -0.01, 0.01, 0.02)


def pct(xs, q):
    return float(np.percentile(xs, q)) if len(xs) else float("nan")


def bench(name: str, seeds: int) -> dict:
    proto = P.load(REPO / "protocols" / f"{name}.yaml")
    cfg = dataclasses.replace(proto.solver, time_budget_s=60.0)
    t0 = time.perf_counter()
    problem = PlanningProblem(proto.robot, proto.task, cfg, source=name)
    row = {"name": name, "build_s": time.perf_counter() - t0,
           "cached": problem.planner.cached_structure, "size": problem.ocp.count()}
    cold, plans = [], {}
    for seed in range(seeds):
        plan = problem.plan(seed=seed)
        cold.append((plan.usable, plan.solver["solve_time_s"], plan.solver["iterations"]))
        plans[seed] = plan
    row["cold"] = cold
    ref = next((p for p in plans.values() if p.usable), None)
    warm = []
    if ref is not None:
        goal = problem.task.goal
        base = np.array([ref.task["parameters"][n] for n in goal.target_params])
        start = np.array([ref.signals[n][0] for n in goal.final_signals])
        along = (base - start) / max(np.linalg.norm(base - start), 1e-12)   # the task's way
        for d in SHIFTS:
            plan = problem.plan(warm=ref, target=tuple(base + d * along))
            warm.append((plan.usable, plan.solver["solve_time_s"], plan.solver["iterations"]))
    row["warm"] = warm
    return row


def fmt(rows) -> str:
    if not rows:
        return "– | – | –"
    ok = [r for r in rows if r[0]]
    t = [r[1] for r in rows]
    it = [r[2] for r in rows]
    return (f"{len(ok)}/{len(rows)} | {1e3 * pct(t, 50):.0f} / {1e3 * pct(t, 90):.0f} | "
            f"{pct(it, 50):.0f} ({min(it)}–{max(it)})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--only", default=",".join(THESIS))
    args = ap.parse_args()
    print(f"`bench/bench_tasks.py --seeds {args.seeds}` on {platform.node()}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at start\n")
    print("| protocol | variables / eq / ineq | build [s] (cached) | cold solved | cold median / "
          "p90 [ms] | cold it, median (range) | warm ±1–2 cm solved | warm median / p90 [ms] | "
          "warm it | thesis |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.only.split(","):
        r = bench(name.strip(), args.seeds)
        s = r["size"]
        cold, warm = fmt(r["cold"]).split(" | "), fmt(r["warm"]).split(" | ")
        print(f"| {r['name']} | {s['variables']} / {s['equalities']} / {s['inequalities']} | "
              f"{r['build_s']:.1f} ({'yes' if r['cached'] else 'no'}) | {' | '.join(cold)} | "
              f"{' | '.join(warm)} | {THESIS.get(r['name'], '')} |", flush=True)
    print(f"\nload {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
