"""The emulated rig in real time (issue 26): control-loop timing per setting, and exp2 on the
emulated rig against the lock-step sim rig with the same plan.

    python bench/bench_realtime.py [--seconds 60] [--rates 1000,500] [--skip-exp2] [--record]
    python bench/bench_realtime.py --variants 2 --seconds 20 --rates 1000 --record
    python bench/bench_realtime.py --variants 2 --seconds 20 --rates 1000 --record --compare spin

Part 1, per rate: exp2's rig (its two-bus split, each bus its own pty and wire in the emulator
process) holds the start pose, then tracks a slow minimum-jerk swing of every joint and back,
for ``--seconds`` of control; the watchdog is widened (rig.watchdog_cycles 1000) so a run of
missed replies is measured, not stopped.  Reported: cycle period p50/p99/max and jitter
(|period − nominal| p99), missed cycles (periods no cycle started in), command-to-reply
latency p50/p99 per bus, replies missed / early (an earlier cycle's) per bus, and CPU per cycle
of the host process (time.process_time) and of the emulator process (resource, its children's
usage once reaped).

Part 2: `lab run protocols/exp2.yaml --json` with ``--rig sim`` and ``--rig emulated`` (the same
cached plan: the plan key does not depend on the rig) — tracking error, final error, impulse
ratio (measured / planned), inside the window.  If the emulated run at the protocol's rate
stops with a fault, the comparison is repeated at 500 Hz with rig.watchdog_cycles 25 (both
rigs, a temporary protocol).  Prints markdown tables.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


#: variants compared side by side (``--compare SET``), each: knob -> value, {} as the code ships
VARIANT_SETS = {
    # the live loop's remedies of 2026-12-24 (bench/RESULTS.md, issue 26), and their absence
    "remedies": {"without": {"handoff_s": 0.0, "grace_s": 0.0, "switch_s": 5e-3, "defer": False},
                 "with": {}},
    # how long the host's clock busy-waits before each tick (RealTimeClock.SPIN_NS)
    "spin": {"spin 100 us": {"spin_ns": 100_000}, "spin 30 us": {"spin_ns": 30_000}},
}
VARIANTS = {name: v for vs in VARIANT_SETS.values() for name, v in vs.items()}


def _variant(name: str | None):
    """Set one variant's knobs; returns a function restoring the shipped ones."""
    import drivers.frame_io as frame_io
    import lab.rig.rig as rig_mod
    from drivers.slcan_rig import ChunkedSlcanBus
    from lab.control.clock import RealTimeClock
    saved = (ChunkedSlcanBus.handoff_s, frame_io.FrameIO.grace_s, rig_mod.SWITCH_INTERVAL_S,
             rig_mod.Rig.defer_recording, RealTimeClock.SPIN_NS)
    v = VARIANTS.get(name or "with", {})
    ChunkedSlcanBus.handoff_s = v.get("handoff_s", saved[0])
    frame_io.FrameIO.grace_s = v.get("grace_s", saved[1])
    rig_mod.SWITCH_INTERVAL_S = v.get("switch_s", saved[2])
    rig_mod.Rig.defer_recording = v.get("defer", saved[3])
    RealTimeClock.SPIN_NS = v.get("spin_ns", saved[4])

    def restore():
        (ChunkedSlcanBus.handoff_s, frame_io.FrameIO.grace_s, rig_mod.SWITCH_INTERVAL_S,
         rig_mod.Rig.defer_recording, RealTimeClock.SPIN_NS) = saved
    return restore


def control_timing(rate_hz: float, seconds: float, record: bool = False,
                   variant: str | None = None) -> dict:
    from lab.control.controller import DriveCommand
    from lab.logs.recorder import Recorder
    from lab.planning import preflight
    from lab.procedure.motion import min_jerk
    from lab.rig.emulated import EmulatedRig
    proto = preflight.protocol(str(REPO / "protocols" / "exp2.yaml"), "emulated")
    proto = dataclasses.replace(
        proto, controller=dataclasses.replace(proto.controller, rate_hz=rate_hz),
        rig=dataclasses.replace(proto.rig, watchdog_cycles=1000))
    model = preflight.robot_model(proto)
    c = proto.controller
    kp, kd = np.asarray(c.kp, float), np.asarray(c.kd, float)
    q0 = np.asarray(proto.robot.q_start, float)
    q1 = q0 + np.array([0.3, 0.2, -0.2, 0.3, 0.3])
    swing = 4.0                                     # s out, 4 s back
    n = int(round(seconds * rate_hz))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)   # cumulative: this run's share
    restore = _variant(variant)
    rig = EmulatedRig(proto, model, proto.task)
    rec = None
    tmp = tempfile.TemporaryDirectory()
    try:
        rig.start()
        if record:                                  # as a procedure's step records
            rec = Recorder(Path(tmp.name) / "hold.mcap", time_ns=rig.clock.now_ns)
            rig.attach(rec)
        rig.arm()
        rig.mark_bus_stats()
        cpu0, t0 = time.process_time(), time.monotonic()
        for i in range(n):
            t = (i / rate_hz) % (2 * swing)
            if t < 1.0:
                q, v = q0, np.zeros(5)                       # hold
            elif t < 1.0 + swing - 1.0:
                q, v = min_jerk(q0, q1, swing - 1.0, t - 1.0)
            else:
                q, v = min_jerk(q1, q0, swing + 1.0, t - (swing - 1.0) - 1.0)
            rig.cycle(DriveCommand(q, v, kp, kd, model.gravity(q)))
        cpu, wall = time.process_time() - cpu0, time.monotonic() - t0
        buses = rig.bus_report()
        periods = [st.since(rig._stats_marks[ch][0])[0] for ch, st in rig.bus.stats.items()]
        adapter = rig.adapter
    finally:
        if rec is not None:
            rig.attach(None)
            rec.close()
        rig.close()
        restore()
        tmp.cleanup()
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = periods[0] * 1e-6
    return {"rate_hz": rate_hz, "cycles": n, "wall_s": wall,
            "period_ms": buses[next(iter(buses))]["period_ms"],
            "jitter_p99_ms": float(np.percentile(np.abs(p - 1e3 / rate_hz), 99)),
            "missed_cycles": buses[next(iter(buses))].get("missed_cycles", 0),
            "buses": {ch: {k: b.get(k) for k in ("latency_ms", "missed_replies",
                                                 "early_replies", "stale_frames", "load")}
                      for ch, b in buses.items()},
            "host_cpu_us_per_cycle": 1e6 * cpu / n,
            "emulator_cpu_us_per_cycle": 1e6 * (child.ru_utime + child.ru_stime
                                                - before.ru_utime - before.ru_stime) / n,
            "emulator_pid": adapter.pid,
            # each loop's largest share of its CPU in a second (the kernel stops a real-time
            # thread past rt_share_limit for the rest of that second)
            "cpu_share_max": {k: buses[next(iter(buses))].get(k) for k in
                              ("host_cpu_share_max", "emulator_cpu_share_max", "rt_share_limit")}}


def _shares(b: dict) -> str:
    """'0.81 / 0.88 (0.95)': the loops' largest CPU share in a second and the kernel's limit."""
    f = lambda x: "—" if x is None else f"{x:.2f}"
    return (f"{f(b.get('host_cpu_share_max'))} / {f(b.get('emulator_cpu_share_max'))} "
            f"({f(b.get('rt_share_limit'))})")


def lab_run(protocol: Path, rig: str, runs: Path) -> dict:
    r = subprocess.run([sys.executable, "-m", "lab.cli", "run", str(protocol), "--rig", rig,
                        "--json", "--quiet"], capture_output=True, text=True, cwd=REPO,
                       env=dict(os.environ, LAB_RUNS_DIR=str(runs)), timeout=3600)
    try:
        return json.loads(r.stdout)
    except json.JSONDecodeError:
        return {"status": f"no JSON (exit {r.returncode})", "message": r.stderr[-500:]}


def outcome(doc: dict) -> dict:
    reps = doc.get("repetitions") or []
    col = lambda k: np.array([float(x[k]) for x in reps]) if reps else np.array([np.nan])
    return {"status": doc.get("status"), "message": doc.get("message", "")[:160],
            "tracking_rad": float(np.nanmean(col("max_tracking_error_rad"))),
            "final_error_cm": 100 * float(np.nanmean(col("error_m"))),
            "final_error_std_cm": 100 * float(np.nanstd(col("error_m"))),
            "impulse_ratio": float(np.nanmean(col("impulse_measured_Ns")
                                               / col("impulse_plan_Ns"))),
            "inside": f"{doc.get('inside')}/{len(reps)}", "buses": doc.get("buses", {})}


def exp2_comparison(runs: Path) -> list[tuple[str, dict]]:
    import yaml
    base = REPO / "protocols" / "exp2.yaml"
    out = [("sim 1 kHz", outcome(lab_run(base, "sim", runs))),
           ("emulated 1 kHz", outcome(lab_run(base, "emulated", runs)))]
    if out[-1][1]["status"] != "completed":
        data = yaml.safe_load(base.read_text())
        data.setdefault("controller", {})["rate_hz"] = 500.0
        data["rig"]["watchdog_cycles"] = 25
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "exp2.yaml"
            path.write_text(yaml.safe_dump(data))
            cal = REPO / "data" / "calibration"
            (Path(tmp) / "data").mkdir()
            os.symlink(cal, Path(tmp) / "data" / "calibration")
            out += [("sim 500 Hz, watchdog 25", outcome(lab_run(path, "sim", runs))),
                    ("emulated 500 Hz, watchdog 25", outcome(lab_run(path, "emulated", runs)))]
    return out


def _compare_variants(rate: float, seconds: float, n: int, record: bool,
                      which: str = "remedies") -> None:
    variants = VARIANT_SETS[which]
    runs = {name: [] for name in variants}
    for _ in range(n):
        for name in variants:
            runs[name].append(control_timing(rate, seconds, record, name))
    print(f"{rate:g} Hz, {n} × {seconds:g} s per variant, alternating, recorded: {record}\n")
    print("| variant | run | period p50 / p99 / max [ms] | missed cycles | replies missed "
          "can0 / can1 | latency p50 / p99 can0 [ms] | CPU host / emulator [µs/cycle] | "
          "CPU share max host / emulator (limit) |\n|---|---|---|---|---|---|---|---|")
    for name, rs in runs.items():
        for k, r in enumerate(rs):
            p, b = r["period_ms"], r["buses"]
            lat = b["can0"]["latency_ms"] or {"p50": float("nan"), "p99": float("nan")}
            print(f"| {name} | {k + 1} | {p['p50']:.3f} / {p['p99']:.3f} / {p['max']:.2f} | "
                  f"{r['missed_cycles']} ({100 * r['missed_cycles'] / r['cycles']:.2f} %) | "
                  f"{b['can0']['missed_replies']} / {b['can1']['missed_replies']} | "
                  f"{lat['p50']:.3f} / {lat['p99']:.3f} | "
                  f"{r['host_cpu_us_per_cycle']:.0f} / {r['emulator_cpu_us_per_cycle']:.0f} | "
                  f"{_shares(r['cpu_share_max'])} |")
    med = {name: float(np.median([r["period_ms"]["p99"] for r in rs])) for name, rs in runs.items()}
    miss = {name: float(np.median([r["missed_cycles"] for r in rs])) for name, rs in runs.items()}
    first, second = variants
    cpu = {name: float(np.median([r["host_cpu_us_per_cycle"] for r in rs]))
           for name, rs in runs.items()}
    print(f"\nratio {first} / {second}: period p99 {med[first] / med[second]:.2f}, missed "
          f"cycles {miss[first] / max(miss[second], 1):.1f}, host CPU {cpu[first] / cpu[second]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", default="1000,500")
    ap.add_argument("--skip-exp2", action="store_true")
    ap.add_argument("--record", action="store_true",
                    help="record the hold in an MCAP, as a procedure's step does")
    ap.add_argument("--variants", type=int, default=0, metavar="N",
                    help="part 1 only: N alternations of the hold in each variant of --compare, "
                         "side by side")
    ap.add_argument("--compare", choices=sorted(VARIANT_SETS), default="remedies",
                    help="remedies: without and with the live loop's remedies (pty hand-off "
                         "nap, collect grace, 0.1 ms switch interval, deferred recording); "
                         "spin: the clock's busy-wait before each tick, 100 vs 30 us")
    a = ap.parse_args()
    if a.variants < 0 or a.seconds <= 0:
        ap.error("--variants must be >= 0 and --seconds > 0")
    if a.variants:
        _compare_variants(float(a.rates.split(",")[0]), a.seconds, a.variants, a.record,
                          a.compare)
        return
    print("| rate | period p50 / p99 / max [ms] | jitter p99 [ms] | missed cycles | bus | "
          "latency p50 / p99 [ms] | replies missed / early | load | CPU host / emulator "
          "[µs/cycle] | CPU share max host / emulator (limit) |\n"
          "|---|---|---|---|---|---|---|---|---|---|")
    for rate in (float(x) for x in a.rates.split(",")):
        r = control_timing(rate, a.seconds)
        p = r["period_ms"]
        for k, (ch, b) in enumerate(r["buses"].items()):
            lat = b["latency_ms"] or {"p50": float("nan"), "p99": float("nan")}
            head = (f"| {rate:g} Hz ({r['cycles']} cycles, {r['wall_s']:.0f} s) | "
                    f"{p['p50']:.3f} / {p['p99']:.3f} / {p['max']:.2f} | "
                    f"{r['jitter_p99_ms']:.3f} | {r['missed_cycles']} |" if k == 0
                    else "| | | | |")
            cpu = (f"{r['host_cpu_us_per_cycle']:.0f} / {r['emulator_cpu_us_per_cycle']:.0f}"
                   f" | {_shares(r['cpu_share_max'])}" if k == 0 else " |")
            print(f"{head} {ch} | {lat['p50']:.3f} / {lat['p99']:.3f} | "
                  f"{b['missed_replies']} / {b['early_replies']} | {b['load']:.2f} | {cpu} |",
                  flush=True)
    if a.skip_exp2:
        return
    with tempfile.TemporaryDirectory() as runs:
        rows = exp2_comparison(Path(runs))
    print("\n| exp2 | status | max tracking error [rad] | final error [cm] | impulse ratio | "
          "inside |\n|---|---|---|---|---|---|")
    for name, o in rows:
        print(f"| {name} | {o['status']} | {o['tracking_rad']:.3f} | "
              f"{o['final_error_cm']:.1f} ± {o['final_error_std_cm']:.1f} | "
              f"{o['impulse_ratio']:.2f} | {o['inside']} |")
    for name, o in rows:
        if o["status"] != "completed":
            print(f"\n{name}: {o['message']}")
        for ch, b in (o["buses"] or {}).items():
            if isinstance(b, dict) and "period_ms" in b:
                print(f"{name} {ch}: period p99 {b['period_ms']['p99']:.3f} ms, missed cycles "
                      f"{b.get('missed_cycles')}, replies missed {b.get('missed_replies')}, "
                      f"early {b.get('early_replies')}, load {b.get('load', float('nan')):.2f}"
                      + (f", CPU share max host / emulator (limit) {_shares(b)}"
                         if "host_cpu_share_max" in b else ""))


if __name__ == "__main__":
    main()
