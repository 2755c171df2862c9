"""The NMPC's solves along the offline plan's own joint states: which steps fail, and where.

    PYTHONPATH=TREE .venv/bin/python bench/mpc_steps.py [--protocol protocols/exp2.yaml]
        --plan PLAN [--horizon-stages 12] [--max-iter 50] [--solver ipopt_branch]

No plant: at every sampling instant t_k = k·h the controller (planners.mpc.MpcController,
Algorithm 5.1) is given the plan's q, q̇ at t_k as the measurement — perfect tracking, so a
failure is the online problem's, not the loop's.  The deadline is lifted (every answer is
used), so later steps see what a fast-enough solver would have left them.  Prints one line
per step (status, iterations, wall time, whether the window reaches past T) and the
fallbacks before the contact, during it and after it, and past T.  ``TREE`` is the source
tree to run (this one, or an older revision's worktree), for side-by-side counts.
"""
from __future__ import annotations

import argparse

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", default="protocols/exp2.yaml")
    ap.add_argument("--plan", required=True, help="offline plan with multipliers (lab plan)")
    ap.add_argument("--horizon-stages", type=int, default=None)
    ap.add_argument("--max-iter", type=int, default=50)
    ap.add_argument("--solver", default="ipopt_branch")
    args = ap.parse_args(argv)

    from lab import protocol as P
    from planners import plan as plan_file
    from planners.mpc import MpcController, MpcSettings
    from planners.problem import PlanningProblem

    proto = P.load(args.protocol)
    plan = plan_file.load(args.plan)
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
    mpc = MpcController(problem, plan, MpcSettings(
        horizon_stages=args.horizon_stages, max_iter=args.max_iter, solver=args.solver,
        budget_s=float("inf")))
    h, nr, N = float(plan.h), problem.task.nr, mpc.N
    q, v = np.asarray(plan.q), np.asarray(plan.v)
    phases = {"before contact": [], "contact": [], "after contact": [], "window past T": []}
    for k in range(plan.N - 1):
        r = mpc.step(k * h, q[k, :nr], v[k, :nr])
        past = r.t + (N - 1) * h > plan.horizon + 1e-9
        phase = ("after contact" if r.task_done else
                 "contact" if mpc.contact_started else "before contact")
        phases[phase].append(r.fallback)
        if past:
            phases["window past T"].append(r.fallback)
        print(f"t = {r.t:.3f} s  {r.status:30s} {r.iterations:4d} it  "
              f"{r.solve_time_s * 1e3:7.1f} ms  {phase}{', past T' if past else ''}", flush=True)
    times = [s.solve_time_s * 1e3 for s in mpc.history]
    print(f"\n{proto.name}, {N} stages, {args.solver}, max_iter {args.max_iter}: "
          f"median {np.median(times):.1f} ms")
    for name, fb in phases.items():
        print(f"  {name}: {sum(fb)} fallbacks in {len(fb)} steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
