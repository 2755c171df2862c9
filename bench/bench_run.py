"""The whole procedure in simulation: `lab run` of exp1–3 (5 repetitions each).

    .venv/bin/python bench/bench_run.py [--only exp2] [--no-cache] [--rig-speed-only]

Prints the wall time of each step of every run and the 3 experiments × 5 repetitions error
table (the analogue of the thesis's Fig 6.18), then builds one report over all run folders,
and how fast the lock-step simulated rig runs against real time: the first run's plan tracked
on a fresh SimRig, recorded as a run records it (MCAP with every frame and the 3D replay) and
unrecorded, wall and CPU time per 1 kHz cycle.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab import report                   # noqa: E402
from lab.procedure.runner import Runner  # noqa: E402
from lab.protocol import protocol as P   # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def rig_speed(name: str, plan_path: Path, repeats: int = 3) -> None:
    """Median wall/CPU per cycle of the plan tracked on the recorded and unrecorded SimRig."""
    import tempfile

    from lab.control.tracking import track
    from lab.logs.recorder import Recorder
    from lab.rig.kinds import open_rig
    from lab.sim.objects.block import BlockSpec
    from lab.sim.replay3d import Scene
    from planners import plan as plan_file
    from planners.objects.block import push_normal

    proto = P.load(REPO / "protocols" / f"{name}.yaml")
    plan = plan_file.load(plan_path)
    rows = {}
    for recorded in (True, False):
        samples = []
        for _ in range(repeats):
            runner = Runner(proto, quiet=True, log=lambda m: None)
            rig = open_rig(proto, runner.robot_model, proto.task)
            try:
                rig.start()
                rig.arm()
                with tempfile.TemporaryDirectory() as tmp:
                    rec = Recorder(Path(tmp) / "speed.mcap", time_ns=rig.clock.now_ns)
                    if recorded:
                        rig.attach(rec, Scene(rec, proto.robot, runner.robot_model,
                                              BlockSpec.from_task(proto.task), plan,
                                              rig.clock.now_ns()))
                    n0, t0, c0 = rig.clock.cycles, time.perf_counter(), time.process_time()
                    track(rig, plan, proto.controller, runner.robot_model.tau_max,
                          push_normal(proto.task.block.yaw), extra_s=0.5)
                    n = rig.clock.cycles - n0
                    samples.append(((time.perf_counter() - t0) / n, (time.process_time() - c0) / n))
                    rig.attach(None)
                    rec.close()
            finally:
                rig.close()
        rows[recorded] = np.median(np.array(samples), axis=0)
    print(f"\nlock-step simulated rig, {name} plan tracked ({n} cycles at "
          f"{proto.controller.rate_hz:g} Hz), median of {repeats}:")
    print("| rig | wall µs/cycle | CPU µs/cycle | × real time (wall) |")
    print("|---|---|---|---|")
    period = 1.0 / proto.controller.rate_hz
    for recorded in (True, False):
        wall, cpu = rows[recorded]
        print(f"| {'recorded (MCAP + 3D replay)' if recorded else 'unrecorded'} | "
              f"{wall * 1e6:.0f} | {cpu * 1e6:.0f} | {period / wall:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", default=["exp1", "exp2", "exp3"])
    ap.add_argument("--no-cache", action="store_true", help="plan again instead of the cache")
    ap.add_argument("--rig-speed-only", metavar="PLAN", help="only the rig speed, on this plan "
                                                            "of the first --only protocol")
    args = ap.parse_args()
    if args.rig_speed_only:
        rig_speed(args.only[0], Path(args.rig_speed_only))
        return
    runs = []
    for name in args.only:
        proto = P.load(REPO / "protocols" / f"{name}.yaml")
        if args.no_cache:
            steps = tuple(dataclasses.replace(s, config=dataclasses.replace(s.config, cache=False))
                          if s.name == "plan" else s for s in proto.steps)
            proto = dataclasses.replace(proto, steps=steps)
        t0 = time.perf_counter()
        summary = Runner(proto, quiet=True, log=lambda m: None).run()
        runs.append((name, summary, time.perf_counter() - t0))

    print("| protocol | " + " | ".join(["friction", "plan", "place_block", "time_scaling",
                                         "execute", "report"]) + " | total s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, s, total in runs:
        t = s.step_times_s
        print(f"| {name} | " + " | ".join(f"{t.get(k, float('nan')):.1f}" for k in
                                          ("friction", "plan", "place_block", "time_scaling",
                                           "execute", "report")) + f" | {total:.1f} |")

    print("\n| protocol | rep | final (x, y) [m] | planned (x, y) [m] | error [cm] | in window | "
          "peak F [N] | ∫F dt / ∫λ dt [N·s] |")
    print("|---|---|---|---|---|---|---|---|")
    for name, s, _ in runs:
        for r in s.repetitions:
            print(f"| {name} | {r['repetition']} | ({r['final_position'][0]:+.3f}, "
                  f"{r['final_position'][1]:+.3f}) | ({r['planned_final_position'][0]:+.3f}, "
                  f"{r['planned_final_position'][1]:+.3f}) | {r['error_m'] * 100:.1f} | "
                  f"{'yes' if r['within_target'] else 'NO'} | {r['peak_force_N']:.0f} | "
                  f"{r['impulse_measured_Ns']:.2f} / {r['impulse_plan_Ns']:.2f} |")
    print("\n| protocol | mean error [cm] | std [cm] | in window |")
    print("|---|---|---|---|")
    for name, s, _ in runs:
        e = np.array([r["error_m"] for r in s.repetitions]) * 100
        ok = sum(r["within_target"] for r in s.repetitions)
        print(f"| {name} | {e.mean():.1f} | {e.std(ddof=1) if len(e) > 1 else 0:.1f} | "
              f"{ok}/{len(e)} |")
    rep = report.build_report([Path(s.run_dir) for _, s, _ in runs])
    print(f"\nreport over all runs: {rep}")
    rig_speed(runs[0][0], Path(runs[0][1].run_dir) / "plan.plan.json")


if __name__ == "__main__":
    main()
