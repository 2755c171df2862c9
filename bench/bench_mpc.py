"""NMPC benchmark (Algorithm 5.1, `lab mpc`): per-step solve times and the closed-loop comparison.

    .venv/bin/python bench/bench_mpc.py [--protocol protocols/exp2.yaml] [--plan PLAN]
        [--solvers ipopt_branch ipopt_warm] [--timing-latency measured]
        [--trials 5] [--disturb none displaced impulse friction delay] [--json OUT]

Timing table: one undisturbed NMPC + PD run per online solve method (the methods of
planners.mpc.SOLVERS, plus planners.sqp's when that module exists), with the protocol's
iteration budget and its deadline (default one sampling period ≈ h): per-step solve time
median / p99 / max, iterations, deadline misses, fallbacks (not converged), outcome.  With
``--timing-latency fixed`` the solve time still is measured but never makes a deadline miss
(the loop's answers apply at once): the closed loop is then the one of a fast-enough solver.

Comparison table (Figs 5.16–5.18 and issue 11 item 4): per disturbance, ``--trials`` seeded
runs of NMPC + PD and of the open-loop plan + PD in the same worlds (simulated clock, answers
apply at once, so the NMPC's result does not depend on this machine's load): success rate,
mean and worst final error, L2 norm of the input torque.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab import mpc as lab_mpc                     # noqa: E402
from lab import protocol as P                      # noqa: E402
from planners import mpc as M                      # noqa: E402
from planners import plan as plan_file             # noqa: E402
from planners.problem import PlanningProblem       # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def solvers(names):
    return {n: M.SOLVERS[n] for n in names if n in M.SOLVERS}


def timing_row(name, out, budget_ms: float) -> dict:
    s = out.summary()
    it = [st["iterations"] for st in out.steps if st["solved"]]
    over = sum(st["solve_ms"] > budget_ms for st in out.steps if st["solved"])
    return {"solver": name, "steps": s["steps"], **{f"solve_{k}_ms": v for k, v in
                                                    s["solve_ms"].items()},
            "iter_median": float(np.median(it)) if it else None,
            "iter_max": int(max(it)) if it else None,
            "deadline_misses": s["deadline_misses"], "over_budget": over,
            "skipped": s["skipped_samples"], "fallbacks": s["fallbacks"],
            "success": s["success"], "error_m": s["error_m"], "l2_torque": s["l2_torque"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", default=str(REPO / "protocols" / "exp2.yaml"))
    ap.add_argument("--plan", help="offline plan with multipliers (default: plan now)")
    ap.add_argument("--solvers", nargs="*", default=["ipopt_branch", "ipopt_warm", "sqp_rti"])
    ap.add_argument("--timing-latency", choices=("measured", "fixed"), default="measured")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--disturb", nargs="*", default=list(lab_mpc.DISTURBANCES))
    ap.add_argument("--horizon-stages", type=int, help="online horizon (default the task's N)")
    ap.add_argument("--max-iter", type=int, help="override mpc.max_iter")
    ap.add_argument("--json", help="write all rows here")
    ap.add_argument("--figures", metavar="PNG", help="the three modes, undisturbed, as one "
                                                     "figure (Figs 5.16–5.18) in this file")
    ap.add_argument("--skip-timing", action="store_true")
    args = ap.parse_args(argv)

    proto = P.load(args.protocol)
    cfg = proto.mpc
    if args.max_iter:
        cfg = replace(cfg, max_iter=args.max_iter)
    if args.horizon_stages:
        cfg = replace(cfg, horizon_stages=args.horizon_stages)
    proto = replace(proto, mpc=cfg)
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
    if args.plan:
        plan = plan_file.load(args.plan)
        if plan.warm_start.get("lam_x") is None:
            plan = problem.plan(warm=plan)
    else:
        plan = problem.plan(seed=0)
    print(f"# bench_mpc: {proto.name}, N = {plan.N}, h = {plan.h * 1e3:.2f} ms, online "
          f"horizon {cfg.horizon_stages or plan.N} stages, max_iter {cfg.max_iter}; "
          f"{platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d %H:%M')}\n")
    rows = {"timing": [], "comparison": []}

    print(f"## Per-step solve time (NMPC + PD, no disturbance, latency {args.timing_latency})\n")
    budget_ms = cfg.budget_ms if cfg.budget_ms is not None else (
        1e3 / cfg.rate_hz if cfg.rate_hz else plan.h * 1e3)
    print(f"(budget {budget_ms:.1f} ms per solve; 'over budget': solves longer than that)\n")
    print("| solver | steps | median ms | p99 ms | max ms | it. median | it. max | deadline "
          "misses | over budget | skipped samples | fallbacks | success | error m | L2 τ |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, fn in ({} if args.skip_timing else solvers(args.solvers)).items():
        c = replace(cfg, latency=args.timing_latency, fixed_latency_ms=0.0)
        out = lab_mpc.run(replace(proto, mpc=c), problem, plan, mode="nmpc_pd",
                          disturbance="none", solve_fn=fn)
        r = timing_row(name, out, budget_ms)
        rows["timing"].append(r)
        f = lambda x, d=1: "–" if x is None else f"{x:.{d}f}"      # noqa: E731
        print(f"| {name} | {r['steps']} | {f(r['solve_median_ms'])} | {f(r['solve_p99_ms'])} | "
              f"{f(r['solve_max_ms'])} | {f(r['iter_median'], 0)} | {r['iter_max']} | "
              f"{r['deadline_misses']} | {r['over_budget']} | {r['skipped']} | "
              f"{r['fallbacks']} | {r['success']} | "
              f"{r['error_m']:.3f} | {r['l2_torque']:.2f} |", flush=True)

    if args.figures:
        from lab.mpc_figures import comparison
        c = replace(cfg, latency="fixed", fixed_latency_ms=0.0)
        outs = {m: lab_mpc.run(replace(proto, mpc=c), problem, plan, mode=m, disturbance="none")
                for m in lab_mpc.MODES}
        comparison(outs).savefig(args.figures, dpi=110)
        print("\n| mode | success | error m | L2 τ | L2 τ_PD |\n|---|---|---|---|---|")
        for m, o in outs.items():
            d = o.summary()
            print(f"| {m} | {d['success']} | {d['error_m']:.3f} | {d['l2_torque']:.2f} | "
                  f"{d['l2_pd_torque']:.2f} |")
        print(f"\nfigure: {args.figures}")

    print(f"\n## NMPC + PD vs open loop + PD, {args.trials} seeded trials per disturbance "
          "(simulated clock: answers apply at once)\n")
    print("| disturbance | mode | success | mean error m | max error m | mean L2 τ | "
          "fallbacks/run |")
    print("|---|---|---|---|---|---|---|")
    c = replace(cfg, latency="fixed", fixed_latency_ms=0.0)
    for kind in args.disturb:
        for mode in ("nmpc_pd", "open_loop_pd"):
            outs = [lab_mpc.run(replace(proto, mpc=c), problem, plan, mode=mode,
                                disturbance=kind, seed=seed) for seed in range(args.trials)]
            err = [o.error_m for o in outs]
            r = {"disturbance": kind, "mode": mode, "trials": len(outs),
                 "success": sum(o.success for o in outs), "mean_error_m": float(np.mean(err)),
                 "max_error_m": float(np.max(err)),
                 "mean_l2_torque": float(np.mean([o.l2_torque for o in outs])),
                 "fallbacks_per_run": float(np.mean([o.summary()["fallbacks"] for o in outs])),
                 "errors_m": err}
            rows["comparison"].append(r)
            print(f"| {kind} | {mode} | {r['success']}/{r['trials']} | {r['mean_error_m']:.3f} | "
                  f"{r['max_error_m']:.3f} | {r['mean_l2_torque']:.2f} | "
                  f"{r['fallbacks_per_run']:.1f} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
