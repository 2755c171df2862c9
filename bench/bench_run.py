"""The whole procedure in simulation: `lab run` of exp1–3 (5 repetitions each).

    .venv/bin/python bench/bench_run.py [--only exp2] [--no-cache]

Prints the wall time of each step of every run and the 3 experiments × 5 repetitions error
table (the analogue of the thesis's Fig 6.18), then builds one report over all run folders.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab import protocol as P          # noqa: E402
from lab import report                 # noqa: E402
from lab.runner import Runner          # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", default=["exp1", "exp2", "exp3"])
    ap.add_argument("--no-cache", action="store_true", help="plan again instead of the cache")
    args = ap.parse_args()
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


if __name__ == "__main__":
    main()
