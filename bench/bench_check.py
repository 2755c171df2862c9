"""What the physics check inside planning costs (issue 22), per shipped protocol, side by side
in one run: planning with the check (lab.plan_check, as `lab plan` does) and without it
(`lab plan --no-check`), same seed, same process; how many starts the checked plan needed and
what the check measured.

    .venv/bin/python bench/bench_check.py [--only exp2,finger_ellipse] [--json]
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_check.py      # issue 22's variations
    CIO_COMPILE=0 .venv/bin/python bench/bench_check.py --only finger_ellipse,leg_kick

The problem is built once per protocol (its build time is reported apart); the unchecked plan
is solved first, so both solves meet a warm cache of compiled code equally.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab import plan_check                          # noqa: E402
from lab import protocol as P                       # noqa: E402
from planners.planning import PlanningProblem      # noqa: E402

REPO = Path(__file__).resolve().parent.parent
PROTOCOLS = ("exp1", "exp2", "exp3", "ur5_push", "ball", "ball_30", "door", "finger_ellipse",
             "leg_kick")


def measure(name: str, seed: int = 0) -> dict:
    proto = P.load(REPO / "protocols" / f"{name}.yaml")
    t0 = time.perf_counter()
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    bare = plan_check.plan(problem, proto, seed=seed, check=False, robot_model=problem.robot)
    t_bare = time.perf_counter() - t0
    t0 = time.perf_counter()
    checked = plan_check.plan(problem, proto, seed=seed, robot_model=problem.robot)
    t_checked = time.perf_counter() - t0
    c = checked.check
    runs = [a for a in checked.solver["attempts"] if a["check"] is not None]
    return {"protocol": name, "build_s": build, "plan_s_no_check": t_bare,
            "plan_s_check": t_checked, "status_no_check": bare.status,
            "attempts_no_check": len(bare.solver["attempts"]),
            "status": checked.status, "passed": c.get("passed"),
            "starts": len(checked.solver["attempts"]),
            "start": (c.get("start") or {}).get("attempt"),
            "checks_run": len(runs), "checks_failed": sum(not a["check"]["passed"] for a in runs),
            "error": c.get("error_m", (c.get("final_error") or [None])[0])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated protocol names")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    names = args.only.split(",") if args.only else PROTOCOLS
    env = {k: os.environ.get(k, "") for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                             "CIO_COMPILE")}
    print(f"# {time.strftime('%Y-%m-%d %H:%M')} load {os.getloadavg()[0]:.1f}, env {env}",
          file=sys.stderr)
    rows = []
    for n in names:
        rows.append(measure(n, args.seed))
        r = rows[-1]
        print(f"{r['protocol']:15s} build {r['build_s']:6.1f} s | no check {r['plan_s_no_check']:6.1f}"
              f" s ({r['status_no_check']}, {r['attempts_no_check']} starts) | check "
              f"{r['plan_s_check']:6.1f} s ({r['status']}, {r['starts']} starts, passed on start "
              f"{r['start']}, {r['checks_failed']}/{r['checks_run']} checks failed, error "
              f"{r['error'] if r['error'] is None else format(r['error'], '.4g')}) | ratio {r['plan_s_check'] / r['plan_s_no_check']:.2f}",
              file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(rows))
    return 0 if all(r["passed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
