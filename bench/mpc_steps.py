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
import sys

import numpy as np


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be ≥ 1, got {value}")
    return value


def main(argv=None) -> int:
    from planners.mpc import SOLVERS, MpcController, MpcSettings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", default="protocols/exp2.yaml")
    ap.add_argument("--plan", required=True, help="offline plan with multipliers (lab plan)")
    ap.add_argument("--horizon-stages", type=_positive, default=None)
    ap.add_argument("--max-iter", type=_positive, default=50)
    ap.add_argument("--solver", default="ipopt_branch", choices=sorted(SOLVERS))
    args = ap.parse_args(argv)

    from lab.planning import preflight
    from planners.plan import PlanError
    from planners.planning import PlanningProblem
    from planners.schema import ConfigError

    try:                      # what lab mpc checks: the protocol, and a solved plan that fits it
        proto = preflight.protocol(args.protocol)
        problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
        plan = preflight.plan(args.plan, proto, problem.robot)
        if args.horizon_stages is not None and not 3 <= args.horizon_stages <= plan.N:
            raise ConfigError("--horizon-stages", "value",
                              f"between 3 and the plan's N = {plan.N}, got {args.horizon_stages}")
    except (ConfigError, PlanError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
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
    from lab.system import stop_signals
    try:                        # Ctrl-C, SIGTERM, SIGHUP: nothing moves or is written, said so
        with stop_signals.raising() as stopped:
            code = main()
    except KeyboardInterrupt:
        name, code = stop_signals.stopped_by(stopped)
        print(f"stopped by {name}", file=sys.stderr)
    raise SystemExit(code)
