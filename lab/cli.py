"""`lab` command line: plan (and, as the issues land, sim, run, report, friction-id)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from planners.plan import PlanError
from planners.schema import ConfigError

REPO = Path(__file__).resolve().parent.parent
EXIT_FAILED, EXIT_BAD_INPUT = 1, 2


def _eprint(*args) -> None:
    print(*args, file=sys.stderr, flush=True)


def default_plan_path(name: str) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return REPO / "data" / "plans" / f"{name}-{stamp}.plan.json"


class _Progress:
    """One tqdm bar over the homotopy rungs of every attempt (stderr, never stdout)."""

    def __init__(self, total: int, quiet: bool):
        from tqdm import tqdm
        self.bar = tqdm(total=total, desc="planning", unit="solve", file=sys.stderr,
                        disable=quiet, leave=False)

    def __call__(self, step: dict) -> None:
        self.bar.set_postfix_str(f"ε={step['relax']:.0e} {step['status']} {step['iterations']} it")
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def cmd_plan(args) -> int:
    from lab import protocol as P
    from planners import plan as plan_file
    from planners.problem import PlanningProblem

    proto = P.load(args.protocol)
    warm = plan_file.load(args.warm) if args.warm else None
    _eprint(f"building the NLP for {proto.name} …")
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(args.protocol))
    size = problem.ocp.count()
    _eprint(f"built in {problem.build_time_s:.1f} s: {size['variables']} variables, "
            f"{size['equalities']} equalities, {size['inequalities']} inequalities")
    bar = _Progress(len(proto.solver.schedule) * proto.solver.restarts, args.json)
    try:
        plan = problem.plan(seed=args.seed, warm=warm, on_step=bar)
    finally:
        bar.close()
    plan.source["protocol_name"] = proto.name
    out = Path(args.out) if args.out else default_plan_path(proto.name)
    plan_file.save(plan, out)
    summary = {**plan.summary(), "plan_path": str(out)}
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        r = plan.residuals
        print(f"{proto.name}: {plan.status} after {summary['iterations']} iterations, "
              f"{summary['solve_time_s']:.1f} s (build {summary['build_time_s']:.1f} s)")
        fx, fy = summary["final_object_position"]
        tx, ty = summary["target"]
        print(f"  block lands at ({fx:.3f}, {fy:.3f}) m, target ({tx:.3f}, {ty:.3f}) ± "
              f"{plan.window:.2f} m: {'inside' if plan.within_target else 'OUTSIDE'} the window")
        print(f"  contact stages {summary['contact_stages']}, impulse {plan.impulse():.3f} N·s")
        print(f"  residuals: dynamics {r['dynamics']:.1e}, φλ {r['complementarity']:.1e}, "
              f"restitution {r['restitution']:.1e}, friction {r['friction']:.1e}, "
              f"min φ {r['min_gap']:.1e}")
        print(f"  plan: {out}" + ("" if plan.usable else "  (NOT usable: it will not be run)"))
    return 0 if plan.usable else EXIT_FAILED


def cmd_friction_id(args) -> int:
    import numpy as np

    from calibration import friction as F
    from calibration import wizard

    pull = None
    if args.rig == "sim":
        from calibration.sim_pull import PullTest
        test = PullTest(mu_s=args.sim_mu, mass=args.mass or 1.4)
        rng = np.random.default_rng(args.seed)
        pull = lambda: test.run(rng)                           # noqa: E731
        args.mass = args.mass or 1.4
    try:
        cal = wizard.run(sys.stdin, sys.stderr if args.reading or pull else sys.stdout,
                         mass=args.mass, unit=args.unit, readings=args.reading or None, pull=pull,
                         pulls=args.pulls, min_pulls=args.min_pulls,
                         max_relative_std=args.max_spread, note=args.note,
                         source="sim" if pull else "wizard")
    except wizard.WizardAbort as exc:
        _eprint(f"error: {exc}; nothing written")
        return EXIT_BAD_INPUT
    path = F.save(cal, args.out)
    print(f"wrote {path}: μ_s = {cal.mu_s:.4f}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lab", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plan", help="solve the contact-implicit plan of a protocol")
    p.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    p.add_argument("--out", help="plan file to write (default data/plans/<name>-<UTC>.plan.json)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random initial guesses")
    p.add_argument("--warm", metavar="PLAN", help="warm-start from a stored plan")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_plan)

    f = sub.add_parser("friction-id", help="identify μ_s block–table by pull tests (§6.1)")
    f.add_argument("--mass", type=float, help="block mass [kg] (asked if not given)")
    f.add_argument("--reading", type=float, action="append",
                   help="a breakaway reading (repeat the flag for each pull; non-interactive)")
    f.add_argument("--unit", choices=("kg", "N"), default="kg", help="unit of the scale readings")
    f.add_argument("--note", help="operator note (asked if not given interactively)")
    f.add_argument("--out", default=str(REPO / "data" / "calibration" / "friction.yaml"))
    f.add_argument("--min-pulls", type=int, default=3)
    f.add_argument("--max-spread", type=float, default=0.10,
                   help="largest std of μ_s relative to the mean before asking for more pulls")
    f.add_argument("--rig", choices=("operator", "sim"), default="operator",
                   help="sim: pull the simulated block instead of asking for readings")
    f.add_argument("--sim-mu", type=float, default=0.13, help="true μ_s of the simulated table")
    f.add_argument("--pulls", type=int, default=5, help="pulls of the simulated test")
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(func=cmd_friction_id)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    try:
        code = args.func(args)
    except (ConfigError, PlanError) as exc:
        _eprint(f"error: {exc}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _eprint("interrupted")
        return 130
    _eprint(f"done in {time.perf_counter() - t0:.1f} s")
    return code


if __name__ == "__main__":
    sys.exit(main())
