"""Simulation benchmark for exp1–3 (issue: pybullet world, tracking controller, outcome).

    .venv/bin/python bench/bench_sim.py [--only exp2] [--seed 0] [--models free planar]
                                        [--plans DIR] [--json OUT]

Per experiment, the plan with Newton's restitution law (4.19) and without it (thesis §6.2,
Figs 6.4/6.5), each tracked with the protocol's controller in pybullet with each block model
(free: a rigid box that can tip; planar: the planner's 3-DOF block).  Markdown tables: planned
and simulated final block position, error, window, tipping, impulse ∫λ dt against ∫F_n dt,
maximum tracking error per joint, wall time against simulated time.  ``--plans DIR`` reuses
``DIR/<exp>.plan.json`` / ``DIR/<exp>-norest.plan.json`` when present (and writes them if not).

Diagnostic: ``--planner-face-height H`` plans as if the block's face ended at height H (the bound
of (6.4), λ (H − z_E) ≥ 0) while the simulated block keeps the protocol's size — to see what a
lower contact does to tipping and to the impulse, without touching the planner.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab.planning import experiment                # noqa: E402
from lab.protocol import protocol as P             # noqa: E402
from lab.sim import sim as S                       # noqa: E402
from planners import plan as plan_file             # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def get_plan(proto, restitution: bool, seed: int, cache: Path | None):
    tag = "" if restitution else "-norest"
    h = proto.task.block.size[2]
    path = cache / f"{proto.name}{tag}-h{h:.3f}.plan.json" if cache else None
    if path is not None and path.is_file():
        return plan_file.load(path), 0.0
    t0 = time.perf_counter()
    plan = experiment.plan_protocol(proto, seed=seed, restitution=restitution)
    took = time.perf_counter() - t0
    if path is not None:
        plan_file.save(plan, path)
    return plan, took


def fmt_xy(xy) -> str:
    return "(" + ", ".join(f"{v:+.3f}" for v in xy) + ")"


def run(name: str, seed: int, models: list[str], cache: Path | None,
        face_height: float | None = None) -> list[dict]:
    proto = P.load(REPO / "protocols" / f"{name}.yaml")
    planned = proto
    if face_height is not None:
        b = proto.task.block
        planned = replace(proto, task=replace(proto.task, block=replace(
            b, size=(b.size[0], b.size[1], face_height))))
    rows = []
    for on in (True, False):
        plan, plan_s = get_plan(planned, on, seed, cache)
        for model in models:
            row = {"experiment": name, "restitution": on, "block_model": model,
                   "plan_status": plan.status, "plan_time_s": plan_s,
                   "contact_stages": plan.contact_stages,
                   "planned_final": plan.final_object_position.tolist(),
                   "impulse_plan_Ns": plan.impulse(), "target": list(plan.target),
                   "window": plan.window}
            if plan.usable:
                task = replace(proto.task, restitution=on)
                out = S.simulate(plan, proto.robot, task, proto.controller,
                                 replace(proto.sim, block_model=model), seed=seed,
                                 source=f"{name} restitution {'on' if on else 'off'}")
                row.update(out.summary())
            rows.append(row)
    return rows


def table(name: str, rows: list[dict]) -> str:
    r0 = rows[0]
    head = (f"### {name}: target {fmt_xy(r0['target'])} ± {r0['window']:.2f} m\n\n"
            "| restitution | block | plan | contact stages | planned final (x, y) | "
            "simulated final (x, y, θ) | error [m] | in window | max tilt [rad] / upright | "
            "∫λdt plan [N·s] | ∫F_n dt sim [N·s] | ratio | max tracking error per joint [rad] "
            "| wall / simulated [s] |\n|" + "---|" * 14)
    lines = [head]
    for r in rows:
        common = (f"| {'on' if r['restitution'] else 'off'} | {r['block_model']} | "
                  f"{r['plan_status']} | {r['contact_stages']} | {fmt_xy(r['planned_final'])} | ")
        if "final_object_pose" not in r:
            lines.append(common + "not run (plan not solved) |" + " |" * 8)
            continue
        lines.append(
            common + f"{fmt_xy(r['final_object_pose'])} | {r['error_m']:.3f} | "
            f"{'yes' if r['within_target'] else 'NO'} | {r['max_tilt_rad']:.2f} / "
            f"{'yes' if r['upright'] else 'NO'} | {r['impulse_plan_Ns']:.3f} | "
            f"{r['impulse_sim_Ns']:.3f} | {r['impulse_ratio']:.2f} | "
            + " ".join(f"{e:.3f}" for e in r["max_tracking_error_rad"])
            + f" | {r['sim_wall_time_s']:.2f} / {r['simulated_time_s']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", help="experiment name (repeatable)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--models", nargs="+", default=["free", "planar"],
                    choices=["free", "planar"])
    ap.add_argument("--plans", type=Path, help="directory to reuse / store the plans in")
    ap.add_argument("--json", type=Path, help="also write all rows as JSON")
    ap.add_argument("--planner-face-height", type=float, metavar="H",
                    help="diagnostic: plan with the (6.4) face-height bound at H [m]")
    args = ap.parse_args(argv)
    if args.plans:
        args.plans.mkdir(parents=True, exist_ok=True)
    names = args.only or ["exp1", "exp2", "exp3"]
    print(f"# bench_sim — {platform.platform()}, Python {platform.python_version()}, "
          f"seed {args.seed}\n")
    print("Controller: protocol defaults (thesis Gazebo gains Kp = [20 50 50 50 50], "
          "Kd = [10 15 15 1 1], 1 kHz); pybullet 1 kHz; block at rest when < 1 mm/s for 0.1 s."
          + (f" DIAGNOSTIC: planned with the face-height bound at {args.planner_face_height} m, "
             "simulated with the protocol's block." if args.planner_face_height else "") + "\n")
    everything = []
    for name in names:
        t0 = time.perf_counter()
        rows = run(name, args.seed, args.models, args.plans, args.planner_face_height)
        everything += rows
        print(table(name, rows))
        plan_s = sorted({r["plan_time_s"] for r in rows})
        print(f"\n(planning {' + '.join(f'{s:.1f}' for s in plan_s if s)} s; "
              f"experiment total {time.perf_counter() - t0:.1f} s)\n", flush=True)
    if args.json:
        args.json.write_text(json.dumps(everything, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
