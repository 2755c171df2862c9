"""How long bytes written to a pty take to reach the process on the other side while the writer
goes on computing under SCHED_FIFO, with and without the hand-off nap of
:class:`drivers.slcan_rig.ChunkedSlcanBus` (``handoff_s``), side by side in one run.

    sudo .venv/bin/python bench/bench_pty_handoff.py [--lines 3000] [--compute-us 300]

The writer (the lab's control loop) is on CPU 0 at SCHED_FIFO 10, the reader (the adapter
emulator) on the last CPU at SCHED_FIFO 10, blocked in ``select``.  Each line carries the
writer's monotonic time; after writing, the writer computes for ``--compute-us`` (a control
loop's next command) without blocking, then sleeps 0.5 ms.  The kernel hands pty bytes on from a
worker thread of normal priority: a real-time writer that does not block starves it.  Methods
alternate line by line so both see the same machine.  Prints p50 / p90 / p99 / max of the
delivery latency per method and their ratio.  Needs Linux, two CPUs and the right to use
SCHED_FIFO (root); otherwise says so and exits 2.
"""
from __future__ import annotations

import argparse
import os
import pty
import select
import sys
import time
import tty

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from drivers.realtime import timer_slack  # noqa: E402
from drivers.slcan_rig import ChunkedSlcanBus  # noqa: E402

METHODS = ("no nap", "hand-off nap")


def _fifo(cpu: int) -> None:
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    timer_slack(1)                                # 1 ns, as the rig


def _reader(master: int, n: int, out_w: int) -> None:
    _fifo(max(os.sched_getaffinity(0)))
    buf, got = b"", 0
    with os.fdopen(out_w, "w") as out:
        while got < n:
            select.select([master], [], [])
            t = time.monotonic_ns()
            buf += os.read(master, 65536)
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                method, t_sent = line.split(b" ")
                out.write(f"{int(method)} {t - int(t_sent)}\n")
                got += 1


def _pct(xs: list[int], q: float) -> float:
    return xs[min(len(xs) - 1, int(q * len(xs)))] / 1e3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--lines", type=int, default=3000)
    p.add_argument("--compute-us", type=float, default=300.0)
    a = p.parse_args(argv)
    if a.lines < 2 or a.compute_us < 0:
        p.error("--lines must be >= 2 and --compute-us >= 0")
    if not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2:
        print("bench_pty_handoff: needs Linux and two CPUs", file=sys.stderr)
        return 2
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        print("bench_pty_handoff: SCHED_FIFO not permitted (run as root)", file=sys.stderr)
        return 2
    master, slave = pty.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    out_r, out_w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(out_r)
        try:
            _reader(master, a.lines, out_w)
        finally:
            os._exit(0)
    os.close(out_w)
    _fifo(0)
    nap = ChunkedSlcanBus.handoff_s
    time.sleep(0.1)                                # the reader is in select
    for i in range(a.lines):
        method = i % 2
        os.write(slave, b"%d %d\n" % (method, time.monotonic_ns()))
        if method == 1:
            time.sleep(nap)
        end = time.monotonic_ns() + int(a.compute_us * 1e3)
        while time.monotonic_ns() < end:            # the next command, computed
            pass
        time.sleep(5e-4)
    with os.fdopen(out_r) as fh:
        rows = [tuple(map(int, line.split())) for line in fh]
    os.waitpid(pid, 0)
    lat = {m: sorted(t for k, t in rows if k == m) for m in range(2)}
    print(f"pty delivery latency [µs], writer SCHED_FIFO computing {a.compute_us:g} µs after "
          f"each write, {a.lines} lines alternating, hand-off nap {nap * 1e6:g} µs\n")
    print("| method | lines | p50 | p90 | p99 | max |")
    print("|---|---|---|---|---|---|")
    for m, name in enumerate(METHODS):
        xs = lat[m]
        print(f"| {name} | {len(xs)} | {_pct(xs, .5):.0f} | {_pct(xs, .9):.0f} | "
              f"{_pct(xs, .99):.0f} | {xs[-1] / 1e3:.0f} |")
    print(f"\nratio no nap / nap: p50 {_pct(lat[0], .5) / _pct(lat[1], .5):.1f}, "
          f"p99 {_pct(lat[0], .99) / _pct(lat[1], .99):.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
