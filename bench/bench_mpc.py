"""NMPC benchmark (Algorithm 5.1, `lab mpc`): per-step solve times and the closed-loop comparison.

    .venv/bin/python bench/bench_mpc.py [--protocol protocols/exp2.yaml] [--plan PLAN]
        [--solvers ipopt_branch ipopt_warm] [--timing-latency measured]
        [--trials 5] [--disturb none displaced impulse friction delay] [--json OUT]
        [--baseline REV] [--rounds R] [--trial-solver NAME] [--max-iter N]
        [--branch-rounds R] [--accept-constr-viol V]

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

``--baseline REV`` adds the solver ``sqp_rti@REV``: planners/sqp.py and the sqp_rti of
planners/mpc.py as of git revision REV, on the same planner — old and new real-time
iterations side by side in one invocation (the machine is shared: only ratios within one
run compare).  ``--rounds R`` repeats the timing runs R times, solvers interleaved.
"""
from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import subprocess
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab.mpc import mpc as lab_mpc                 # noqa: E402
from lab.protocol import protocol as P             # noqa: E402
from planners import mpc as M                      # noqa: E402
from planners import plan as plan_file             # noqa: E402
from planners.planning import PlanningProblem       # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def solvers(names):
    return {n: M.SOLVERS[n] for n in names if n in M.SOLVERS}


def _module_at(rev: str, path: str, name: str):
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{path}"], check=True,
                         capture_output=True, text=True).stdout
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod                      # dataclasses look their module up
    exec(compile(src, f"{rev}:{path}", "exec"), mod.__dict__)
    return mod


def baseline_solver(rev: str):
    """sqp_rti as of git revision ``rev`` (its planners/sqp.py SQP and planners/mpc.py
    sqp_rti), on the current planner: the planner is wrapped so that ``sqp()`` returns the
    old SQP, built with the options planners.solve.Planner.sqp gives it."""
    old_sqp = _module_at(rev, "planners/sqp.py", f"baseline_sqp_{rev}")
    old_mpc = _module_at(rev, "planners/mpc.py", f"baseline_mpc_{rev}")
    wrapped: dict[int, object] = {}

    def solve(planner, *args, **kw):
        if id(planner) not in wrapped:
            st = planner.settings
            sqp = old_sqp.SQP(planner, "exact", "hpipm", old_sqp.SQPOptions(
                tol=st.branch_tol, constr_viol_tol=st.constr_viol_tol,
                max_iter=min(st.max_iter, 100)))
            proxy = copy.copy(planner)
            proxy.sqp = lambda hessian="exact": sqp
            wrapped[id(planner)] = (planner, proxy)      # keep planner alive: ids stay unique
        return old_mpc.SOLVERS["sqp_rti"](wrapped[id(planner)][1], *args, **kw)
    return solve


def timing_row(name, out, budget_ms: float) -> dict:
    s = out.summary()
    it = [st["iterations"] for st in out.steps if st["solved"]]
    over = sum(st["solve_ms"] > budget_ms for st in out.steps if st["solved"])
    ms = [st["solve_ms"] for st in out.steps if st["solved"]]
    return {"solver": name, "steps": s["steps"], **{f"solve_{k}_ms": v for k, v in
                                                    s["solve_ms"].items()},
            "solve_p90_ms": float(np.percentile(ms, 90)) if ms else None,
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
    ap.add_argument("--branch-rounds", type=int, help="override mpc.branch_rounds")
    ap.add_argument("--accept-constr-viol", type=float, help="override mpc.accept_constr_viol")
    ap.add_argument("--json", help="write all rows here")
    ap.add_argument("--figures", metavar="PNG", help="the three modes, undisturbed, as one "
                                                     "figure (Figs 5.16–5.18) in this file")
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--baseline", metavar="REV", help="also time sqp_rti as of this git "
                                                      "revision (sqp_rti@REV)")
    ap.add_argument("--rounds", type=int, default=1, help="timing runs per solver, interleaved")
    ap.add_argument("--trial-solver", help="online solver of the comparison trials "
                                           "(default the protocol's mpc.solver)")
    args = ap.parse_args(argv)

    proto = P.load(args.protocol)
    cfg = proto.mpc
    if args.max_iter:
        cfg = replace(cfg, max_iter=args.max_iter)
    if args.horizon_stages:
        cfg = replace(cfg, horizon_stages=args.horizon_stages)
    if args.branch_rounds:
        cfg = replace(cfg, branch_rounds=args.branch_rounds)
    if args.accept_constr_viol is not None:
        cfg = replace(cfg, accept_constr_viol=args.accept_constr_viol)
    proto = replace(proto, mpc=cfg)
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
    if args.plan:
        plan = plan_file.load(args.plan)
        if plan.warm_start.get("lam_x") is None:
            plan = problem.plan(warm=plan)
    else:
        plan = problem.plan(seed=0)
    print(f"# bench_mpc: {proto.name}, N = {plan.N}, h = {plan.h * 1e3:.2f} ms, online "
          f"horizon {cfg.horizon_stages or plan.N} stages, max_iter {cfg.max_iter}, "
          f"branch_rounds {cfg.branch_rounds or problem.planner.settings.branch_rounds}, "
          f"accept_constr_viol {cfg.accept_constr_viol:g}; "
          f"{platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d %H:%M')}\n")
    rows = {"timing": [], "comparison": []}

    print(f"## Per-step solve time (NMPC + PD, no disturbance, latency {args.timing_latency})\n")
    budget_ms = cfg.budget_ms if cfg.budget_ms is not None else (
        1e3 / cfg.rate_hz if cfg.rate_hz else plan.h * 1e3)
    print(f"(budget {budget_ms:.1f} ms per solve; 'over budget': solves longer than that)\n")
    print("| solver | steps | median ms | p90 ms | p99 ms | max ms | it. median | it. max | "
          "deadline misses | over budget | skipped samples | fallbacks | success | error m | "
          "L2 τ |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    timed = {} if args.skip_timing else solvers(args.solvers)
    if args.baseline and not args.skip_timing:
        timed[f"sqp_rti@{args.baseline}"] = baseline_solver(args.baseline)
    for name, fn in [kv for _ in range(args.rounds) for kv in timed.items()]:
        c = replace(cfg, latency=args.timing_latency, fixed_latency_ms=0.0)
        out = lab_mpc.run(replace(proto, mpc=c), problem, plan, mode="nmpc_pd",
                          disturbance="none", solve_fn=fn)
        r = timing_row(name, out, budget_ms)
        rows["timing"].append(r)
        f = lambda x, d=1: "–" if x is None else f"{x:.{d}f}"      # noqa: E731
        print(f"| {name} | {r['steps']} | {f(r['solve_median_ms'])} | {f(r['solve_p90_ms'])} | "
              f"{f(r['solve_p99_ms'])} | "
              f"{f(r['solve_max_ms'])} | {f(r['iter_median'], 0)} | {r['iter_max']} | "
              f"{r['deadline_misses']} | {r['over_budget']} | {r['skipped']} | "
              f"{r['fallbacks']} | {r['success']} | "
              f"{r['error_m']:.3f} | {r['l2_torque']:.2f} |", flush=True)

    if args.figures:
        from lab.mpc.mpc_figures import comparison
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
    trial_fn = M.SOLVERS[args.trial_solver] if args.trial_solver else None
    if args.trial_solver:
        print(f"(online solver {args.trial_solver})\n")
    for kind in args.disturb:
        for mode in ("nmpc_pd", "open_loop_pd"):
            outs = [lab_mpc.run(replace(proto, mpc=c), problem, plan, mode=mode,
                                disturbance=kind, seed=seed,
                                solve_fn=trial_fn if mode == "nmpc_pd" else None)
                    for seed in range(args.trials)]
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
