"""The hardware path in wall-clock time: the DriveBus over python-can's slcan
interface on a pty, the drives in emulated adapter processes (drivers.slcan_adapter).

For each setting, N drives (default 5) tracking a sinusoid under PD at the requested
rate for a fixed time, on one bus (one adapter process) or split over two (two
adapter processes = two buses, cycled concurrently: one in a helper thread), with
python-can's stock slcan bus or drivers.slcan_rig.ChunkedSlcanBus on the host.
Printed per setting:

* period p50 / p99 / max (start to start, wall clock) and missed cycles (cycles
  that ended after their deadline, one period after their scheduled start; a late
  cycle is followed at once by the next, so the loop then runs slower than asked);
* command-to-reply latency p50 / p99 (DriveBus: first command sent -> last reply
  received, per bus), the whole ``cycle()`` call's time, and cycles with a
  missing reply;
* the computed bus load per bus at the requested rate (can_timing.bus_load, no /
  worst-case stuffing) and the wire's measured busy fraction (exact stuffing, at
  the rate achieved);
* the load average of the machine before and after.

Usage: .venv/bin/python bench/bench_slcan.py [--seconds 20] [--rate 1000]
       [--bitrate 1000000] [--drives 5] [--splits 1 2] [--hosts stock chunked] [--rt]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.can_timing import MAX_LOAD, bus_load, cycle_bits  # noqa: E402
from drivers.drive_bus import DriveBus  # noqa: E402
from drivers.drive_config import DriveBusConfig  # noqa: E402
from drivers.faults import DriveFault  # noqa: E402
from drivers.joint_command import JointCommand  # noqa: E402
from drivers.slcan_adapter import tune_scheduling  # noqa: E402
from drivers.slcan_drives import AdapterConfig  # noqa: E402
from drivers.slcan_rig import open_host_bus, start_adapter_process  # noqa: E402
from drivers.testing import example_config  # noqa: E402


def split_config(cfg: DriveBusConfig, parts: int) -> list[DriveBusConfig]:
    """The drives dealt over ``parts`` buses (3 + 2 for 5 over 2)."""
    k = math.ceil(len(cfg.drives) / parts)
    return [replace(cfg, drives=cfg.drives[i:i + k]) for i in range(0, len(cfg.drives), k)]


def commands(n: int, t: float) -> list[JointCommand]:
    q = 0.3 * math.sin(2 * math.pi * t)
    v = 0.6 * math.pi * math.cos(2 * math.pi * t)
    return [JointCommand(q, v, 50.0, 1.0, 0.0)] * n


def run_setting(args, split: int, host: str) -> dict:
    period = 1.0 / args.rate
    base = example_config(args.drives, channel="(pty)", interface="slcan", bitrate=args.bitrate,
                          period_s=period, reply_timeout_s=args.reply_timeout,
                          watchdog_cycles=args.watchdog)
    rigs = []
    try:
        for cfg in split_config(base, split):
            acfg = AdapterConfig.from_bus_config(cfg, realtime_priority=10 if args.rt else None)
            acfg = replace(acfg, drives=tuple(replace(d, reply_length=args.reply_length)
                                              for d in acfg.drives))
            ad = start_adapter_process(acfg)
            hb = open_host_bus(ad.slave_path, args.bitrate, chunked=host == "chunked")
            rigs.append((ad, hb, DriveBus(cfg, bus=hb)))
        # SCHED_FIFO for the host only now: a child spawned by a real-time process
        # inherits its policy, and the next adapter's imports would then starve this one
        sched = tune_scheduling(10 if args.rt else None)
        for _, _, b in rigs:
            b.configure()
            for _ in range(20):           # the first answers of a fresh process may be late
                if not b.read_states().missing:
                    break
            b.arm()
        for ad, _, _ in rigs:
            ad.reset_stats()
        gc.collect()
        gc.freeze()                        # as the adapter does: shorter collector pauses
        load0 = os.getloadavg()
        pool = ThreadPoolExecutor(1) if split > 1 else None
        starts, missing, missed, fault = [], 0, 0, None
        t0 = time.monotonic()
        slot, t_stop = t0, t0 + args.seconds
        while slot < t_stop:
            wait = slot - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            start = time.monotonic()
            starts.append(start)
            t = start - t0
            try:
                futs = [pool.submit(b.cycle, commands(len(b.drives), t)) for _, _, b in rigs[1:]]
                results = [rigs[0][2].cycle(commands(len(rigs[0][2].drives), t))]
                results += [f.result() for f in futs]
            except DriveFault as e:
                fault = f"{type(e).__name__}: {e}"
                break
            missing += any(r.missing for r in results)
            end = time.monotonic()
            if end > slot + period:        # overran its period: the deadline is missed
                missed += 1
            slot = max(slot + period, end)  # late: the next cycle starts at once
        elapsed = time.monotonic() - t0
        load1 = os.getloadavg()
        full = [ad.stats() for ad, _, _ in rigs]
        wire = [st["wire"] for st in full]
        lat = np.concatenate([b.stats.latencies_ns() for _, _, b in rigs]) * 1e-3
        dur = np.concatenate([b.stats.durations_ns() for _, _, b in rigs]) * 1e-3
        per = np.diff(np.array(starts)) * 1e6
        if pool is not None:
            pool.shutdown()
        n_bus = [len(b.drives) for _, _, b in rigs]
        out = {
            "split": split, "host": host, "rt": args.rt, "host_scheduling": sched, "rate_hz": args.rate,
            "bitrate": args.bitrate, "drives_per_bus": n_bus, "cycles": len(starts),
            "elapsed_s": elapsed, "achieved_hz": len(starts) / elapsed,
            "period_us": _pct(per), "missed_cycles": missed, "cycles_missing_reply": missing,
            "latency_us": _pct(lat), "duration_us": _pct(dur), "fault": fault,
            "load_none": [bus_load(n, args.rate, args.bitrate, 8, args.reply_length, "none")
                          for n in n_bus],
            "load_worst": [bus_load(n, args.rate, args.bitrate, 8, args.reply_length, "worst")
                           for n in n_bus],
            "wire_busy": [w["busy_fraction"] for w in wire],
            "adapter": [{k: st["adapter"][k] for k in ("frames_to_host", "delivery_lag_max_s",
                                                      "dropped_tx_queue", "out_overrun_bytes")}
                        | {"delivery_lag_mean_s": st["adapter"]["delivery_lag_sum_s"]
                           / max(1, st["adapter"]["frames_to_host"]),
                           "physics_stalls": st["physics"]["stalls"],
                           "stall_log": st["physics"]["stall_log"],
                           "physics_max_lag_s": st["physics"]["max_lag_s"]} for st in full],
            "stale_frames": sum(b.stats.frames.stale for _, _, b in rigs),
            "loadavg_before": load0[0], "loadavg_after": load1[0],
        }
        return out
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        for ad, hb, b in rigs:
            try:
                b.close()
                hb.shutdown()
            finally:
                ad.close()


def _pct(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"p50": float(np.median(x)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max())}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--bitrate", type=int, default=1_000_000)
    p.add_argument("--drives", type=int, default=5)
    p.add_argument("--reply-length", type=int, default=6, choices=(6, 8))
    p.add_argument("--reply-timeout", type=float, default=0.005,
                   help="DriveBus reply_timeout_s (default 5 ms: above one bus' wire time)")
    p.add_argument("--watchdog", type=int, default=50, help="DriveBus watchdog_cycles")
    p.add_argument("--splits", type=int, nargs="+", default=[1, 2])
    p.add_argument("--hosts", nargs="+", default=["stock", "chunked"],
                   choices=("stock", "chunked"))
    p.add_argument("--rt", action="store_true",
                   help="SCHED_FIFO for the host and the adapter processes")
    p.add_argument("--switch-interval", type=float, default=None,
                   help="sys.setswitchinterval [s] (GIL hand-over between the bus threads)")
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args()
    if args.switch_interval:
        sys.setswitchinterval(args.switch_interval)
    rows = []
    for split in args.splits:
        for host in args.hosts:
            r = run_setting(args, split, host)
            rows.append(r)
            per, lat = r["period_us"], r["latency_us"]
            print(f"\n{args.drives} drives on {split} bus(es) {r['drives_per_bus']}, "
                  f"{host} slcan host bus, {args.rate:g} Hz requested, "
                  f"{args.bitrate / 1e6:g} Mbit/s, host scheduling {r['host_scheduling']}")
            print(f"  cycles {r['cycles']} in {r['elapsed_s']:.1f} s "
                  f"({r['achieved_hz']:.0f} Hz achieved); missed cycles {r['missed_cycles']}; "
                  f"cycles with a missing reply {r['cycles_missing_reply']}"
                  + (f"; FAULT {r['fault']}" if r["fault"] else ""))
            print(f"  period   p50 {per['p50']:7.0f} us  p99 {per['p99']:7.0f} us  "
                  f"max {per['max']:7.0f} us")
            print(f"  latency  p50 {lat['p50']:7.0f} us  p99 {lat['p99']:7.0f} us   "
                  f"(whole cycle() p50 {r['duration_us']['p50']:.0f} us, "
                  f"p99 {r['duration_us']['p99']:.0f} us)")
            print("  computed bus load per bus at the requested rate: "
                  + ", ".join(f"{a:.0%} (none) / {b:.0%} (worst)"
                              for a, b in zip(r["load_none"], r["load_worst"]))
                  + f"  [limit {MAX_LOAD:.0%}]")
            us = [(cycle_bits(n, 8, args.reply_length, "none") / args.bitrate * 1e6,
                   cycle_bits(n, 8, args.reply_length, "worst") / args.bitrate * 1e6)
                  for n in r["drives_per_bus"]]
            print("  wire time of one cycle per bus: "
                  + ", ".join(f"{a:.0f}..{b:.0f} us" for a, b in us)
                  + " (no .. worst-case stuffing)")
            print("  measured wire busy fraction: "
                  + ", ".join(f"{w:.0%}" for w in r["wire_busy"])
                  + f"; load average {r['loadavg_before']:.2f} -> {r['loadavg_after']:.2f}")
            print("  adapter: reply written to the pty after its wire time by "
                  + ", ".join(f"{a['delivery_lag_mean_s'] * 1e6:.0f} us mean / "
                              f"{a['delivery_lag_max_s'] * 1e6:.0f} us max" for a in r["adapter"])
                  + f"; physics stalls {[a['physics_stalls'] for a in r['adapter']]}"
                  + f"; late (stale) replies at the host {r['stale_frames']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
