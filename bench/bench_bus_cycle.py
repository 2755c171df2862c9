"""Host cycle overhead of the drive bus: 5 MIT drives on python-can's virtual bus.

Rows (median and p99 per cycle over N cycles, microseconds, wall clock):

* lock-step, full        -- DriveBus.cycle() with the emulated rig as on_sent hook
                             (5 drive emulators + IdealJointPlant step);
* lock-step, host part   -- the same minus the time spent inside the hook;
* lock-step, hook part   -- emulators + plant only;
* host-only              -- DriveBus.cycle() against a trivial responder that just
                             sends 5 pre-packed reply frames (pack + clamp + send +
                             receive + decode + checks, no emulator, no plant);
* host-only + recorder   -- as above, logging every frame/state/reference to MCAP;
* pack+unpack only       -- 5 x pack_command + 5 x unpack_reply, no bus;
* python-can virtual only -- 5 frames sent and 5 received each way on the
                             virtual bus, nothing else (the transport's floor).

Usage: .venv/bin/python bench/bench_bus_cycle.py [--cycles 5000]
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.drive_bus import DriveBus  # noqa: E402
from drivers.emulators import EmulatedRig  # noqa: E402
from drivers.joint_command import JointCommand  # noqa: E402
from drivers.mit_protocol import (MINI_CHEETAH, MitCommand, MitReply, pack_command,  # noqa: E402
                                  pack_reply, unpack_reply)
from drivers.plant import IdealJointPlant  # noqa: E402
from drivers.testing import example_config  # noqa: E402
from lab.control.clock import SimClock  # noqa: E402

N_DRIVES = 5


def _cmds(k: int) -> list[JointCommand]:
    t = k * 1e-3
    q = 0.3 * np.sin(2 * np.pi * t)
    v = 0.6 * np.pi * np.cos(2 * np.pi * t)
    return [JointCommand(float(q), float(v), 50.0, 1.0, 0.0)] * N_DRIVES


class TimedHook:
    def __init__(self, fn):
        self.fn = fn
        self.last_ns = 0

    def __call__(self):
        t0 = time.perf_counter_ns()
        self.fn()
        self.last_ns = time.perf_counter_ns() - t0


def bench_lockstep(n: int) -> tuple[np.ndarray, np.ndarray]:
    cfg = example_config(N_DRIVES)
    plant = IdealJointPlant(N_DRIVES)
    clock = SimClock()
    rig = EmulatedRig.from_config(plant, cfg, clock=clock)
    hook = TimedHook(rig.on_sent)
    bus = DriveBus(cfg, on_sent=hook, time_ns=clock.now_ns)
    total = np.empty(n, dtype=np.int64)
    inside = np.empty(n, dtype=np.int64)
    try:
        bus.configure()
        bus.arm()
        for k in range(200):  # warm-up
            bus.cycle(_cmds(k))
        for k in range(n):
            c = _cmds(k)
            t0 = time.perf_counter_ns()
            bus.cycle(c)
            total[k] = time.perf_counter_ns() - t0
            inside[k] = hook.last_ns
        bus.disarm()
    finally:
        bus.close()
        rig.close()
    return total, inside


def bench_host_only(n: int, record: bool = False) -> np.ndarray:
    cfg = example_config(N_DRIVES)
    responder = can.Bus(interface="virtual", channel=cfg.bus.channel)
    replies = [can.Message(arbitration_id=0, is_extended_id=False,
                           data=pack_reply(MitReply(d.can_id, 0.1, 0.0, 0.0), d.model))
               for d in cfg.drives]

    def respond():
        while responder.recv(timeout=0) is not None:
            pass
        for m in replies:
            responder.send(m)

    tmp = tempfile.TemporaryDirectory()
    rec = None
    if record:
        from lab.logs.recorder import Recorder
        rec = Recorder(Path(tmp.name) / "bench.mcap")
    bus = DriveBus(cfg, on_sent=respond, recorder=rec)
    out = np.empty(n, dtype=np.int64)
    try:
        bus.configure()
        bus.arm()
        for k in range(200):
            bus.cycle(_cmds(k))
        for k in range(n):
            c = _cmds(k)
            t0 = time.perf_counter_ns()
            bus.cycle(c)
            out[k] = time.perf_counter_ns() - t0
    finally:
        bus.close()
        responder.shutdown()
        if rec is not None:
            rec.close()
        tmp.cleanup()
    return out


def bench_pack(n: int) -> np.ndarray:
    m = MINI_CHEETAH
    reply = pack_reply(MitReply(1, 0.1, 0.2, 0.3), m)
    out = np.empty(n, dtype=np.int64)
    for k in range(n):
        c = MitCommand(0.3 * np.sin(k * 1e-3), 0.1, 50.0, 1.0, 0.0)
        t0 = time.perf_counter_ns()
        for _ in range(N_DRIVES):
            pack_command(c, m)
            unpack_reply(reply, m)
        out[k] = time.perf_counter_ns() - t0
    return out


def bench_raw_virtual(n: int) -> np.ndarray:
    """python-can alone: 5 frames out, 5 frames back, no packing or checks."""
    ch = example_config(1).bus.channel
    a = can.Bus(interface="virtual", channel=ch)
    b = can.Bus(interface="virtual", channel=ch)
    cmd = can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False)
    rep = can.Message(arbitration_id=0, data=bytes(6), is_extended_id=False)
    out = np.empty(n, dtype=np.int64)
    try:
        for k in range(n):
            t0 = time.perf_counter_ns()
            for _ in range(N_DRIVES):
                a.send(cmd)
            while b.recv(timeout=0) is not None:
                pass
            for _ in range(N_DRIVES):
                b.send(rep)
            while a.recv(timeout=0) is not None:
                pass
            out[k] = time.perf_counter_ns() - t0
    finally:
        a.shutdown()
        b.shutdown()
    return out


def row(name: str, ns: np.ndarray) -> str:
    us = ns / 1e3
    return f"| {name:<28} | {np.median(us):9.1f} | {np.percentile(us, 99):9.1f} | {us.max():9.1f} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=5000)
    n = ap.parse_args().cycles
    total, inside = bench_lockstep(n)
    host = bench_host_only(n)
    host_rec = bench_host_only(n, record=True)
    pack = bench_pack(n)
    raw = bench_raw_virtual(n)
    print(f"bus cycle benchmark: {N_DRIVES} drives, python-can {can.__version__} virtual bus, "
          f"{n} cycles, Python {platform.python_version()} on {platform.machine()}")
    print(f"| {'per cycle [us]':<28} | {'median':>9} | {'p99':>9} | {'max':>9} |")
    print(f"|{'-' * 30}|{'-' * 11}|{'-' * 11}|{'-' * 11}|")
    print(row("lock-step, full", total))
    print(row("lock-step, host part", total - inside))
    print(row("lock-step, hook (emu+plant)", inside))
    print(row("host-only", host))
    print(row("host-only + MCAP recorder", host_rec))
    print(row("pack+unpack only (5 drives)", pack))
    print(row("python-can virtual only", raw))
    sim_rate = 1e6 / np.median(total / 1e3)
    print(f"lock-step simulated rig: {sim_rate:.0f} cycles/s "
          f"({sim_rate / 1000:.1f}x real time at 1 kHz)")


if __name__ == "__main__":
    main()
