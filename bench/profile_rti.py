"""Where a real-time iteration step (planners.mpc.sqp_rti) spends its time, part by part.

    PYTHONPATH=TREE .venv/bin/python bench/profile_rti.py [--protocol protocols/ball.yaml]
        --plan PLAN [--horizon-stages 12] [--solver sqp_rti] [--reps 3]

One undisturbed NMPC + PD run (lab mpc, simulated clock) records the solver's calls; they are
replayed ``--reps`` times with the SQP's parts wrapped in CPU-time clocks (``process_time``:
on a shared machine the other processes' load counts less than in wall time).  Prints the
median and p99 step time and each part's mean per step.  ``TREE`` is the source tree to
profile (this one, or an older revision's ``git archive``): the script imports ``planners``
and ``lab`` from the path and wraps only the parts that tree has.
"""
from __future__ import annotations

import argparse
import collections
import time
from dataclasses import replace

import numpy as np

#: SQP methods timed when the profiled tree has them (older trees name some differently)
PARTS = ("_evaluate", "_fg", "determined_states", "_kkt", "_qp_step", "hessian_blocks",
         "_hess_dm", "_hess_nz")
MODES = ("modes_at", "branch_multipliers", "branch_bounds")


def _clocked(fn, key, clock):
    def run(*a, **k):
        t = time.process_time()
        out = fn(*a, **k)
        clock[key].append(time.process_time() - t)
        return out
    return run


class _ClockedQP:
    """The QP solver callable (a CasADi Function or its buffered wrapper) with a clock."""

    def __init__(self, fn, clock):
        self.fn, self.clock = fn, clock

    def __call__(self, *a, **k):
        t = time.process_time()
        out = self.fn(*a, **k)
        self.clock["HPIPM call"].append(time.process_time() - t)
        return out

    def stats(self):
        return self.fn.stats()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", default="protocols/ball.yaml")
    ap.add_argument("--plan", required=True, help="offline plan with multipliers")
    ap.add_argument("--horizon-stages", type=int, help="online horizon (default the task's N)")
    ap.add_argument("--solver", default="sqp_rti", help="a planners.mpc.SOLVERS key")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args(argv)

    from lab.mpc import mpc as lab_mpc
    from lab.protocol import protocol as P
    from planners import modes
    from planners import mpc as M
    from planners import plan as plan_file
    from planners.planning import PlanningProblem

    proto = P.load(args.protocol)
    cfg = replace(proto.mpc, latency="fixed", fixed_latency_ms=0.0)
    if args.horizon_stages:
        cfg = replace(cfg, horizon_stages=args.horizon_stages)
    proto = replace(proto, mpc=cfg)
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
    plan = plan_file.load(args.plan)
    solver = M.SOLVERS[args.solver]
    calls: list = []

    def record(planner, *a, **k):
        calls.append((planner, a, k))
        return solver(planner, *a, **k)
    lab_mpc.run(proto, problem, plan, mode="nmpc_pd", disturbance="none", solve_fn=record)
    planner = calls[0][0]
    for planner_, a, k in calls:                 # first calls build the SQP(s)
        solver(planner_, *a, **k)
    clock: dict[str, list[float]] = collections.defaultdict(list)
    for sqp in [s for s in planner._solvers.values() if hasattr(s, "determined_states")]:
        for name in PARTS:
            if hasattr(sqp, name):
                setattr(sqp, name, _clocked(getattr(sqp, name), name, clock))
        qp_attr = "_qp_buf" if hasattr(sqp, "_qp_buf") else "qp"
        setattr(sqp, qp_attr, _ClockedQP(getattr(sqp, qp_attr), clock))
    for name in MODES:
        setattr(modes, name, _clocked(getattr(modes, name), name, clock))
    ocp = planner.ocp
    ocp.constraint_values = _clocked(ocp.constraint_values, "ocp.constraint_values", clock)
    total = []
    for _ in range(args.reps):
        for planner_, a, k in calls:
            t = time.process_time()
            solver(planner_, *a, **k)
            total.append(time.process_time() - t)
    n = len(total)
    ms = np.array(total) * 1e3
    print(f"# {proto.name}, online horizon {ocp.N} stages, {args.solver}: {len(calls)} calls "
          f"× {args.reps}; CPU ms per step: median {np.median(ms):.2f}, p90 "
          f"{np.percentile(ms, 90):.2f}, p99 {np.percentile(ms, 99):.2f}\n")
    print("(nested: _qp_step holds hessian_blocks, the H nonzeros and the HPIPM call)\n")
    print("| part | ms per step | calls per step |\n|---|---|---|")
    for name, v in sorted(clock.items(), key=lambda kv: -sum(kv[1])):
        print(f"| {name} | {sum(v) / n * 1e3:.2f} | {len(v) / n:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
