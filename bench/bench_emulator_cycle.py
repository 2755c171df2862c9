"""CPU time of the emulated rig's process per control cycle, in process and without its event
loop: exp2's two buses, five MIT commands as slcan lines, the wire played out (arbitration,
frame times, the drives' replies formatted for the host), one physics step and one F/T sample.

    .venv/bin/python bench/bench_emulator_cycle.py [--cycles 3000]
    .venv/bin/python bench/bench_emulator_cycle.py --against REV [--rounds 5]

At 1 kHz the process has 1 ms for all this plus its select loop; what it spends here is the
floor of its CPU share.  ``--against REV`` runs the same measurement on a git worktree of REV
and on this tree, alternating ``--rounds`` times (each round a fresh process of each), and prints
both side by side with their ratio: a change of the emulator is judged on one machine in one run.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PARTS = ("read+parse", "wire+drives+format", "physics+ft", "total")


def measure(cycles: int) -> dict:
    """Per part, the per-cycle times [µs] (p50, p90, p99) of ``cycles`` cycles."""
    import numpy as np

    from drivers.ft_side import FtSide
    from drivers.mit_protocol import MitCommand, pack_command
    from drivers.slcan_drives import DriveSide, make_plant
    from drivers.slcan_port import SlcanPort
    from lab.planning import preflight
    from lab.rig.buses import bus_config
    from lab.rig.emulated import adapter_config

    proto = preflight.protocol(str(REPO / "protocols" / "exp2.yaml"), "emulated")
    model = preflight.robot_model(proto)
    cfgs = bus_config(model, proto.rig, proto.controller.rate_hz, "slcan")
    acfg = adapter_config(proto, model, proto.task, cfgs)
    ds = DriveSide(acfg, make_plant(acfg), time.monotonic())
    ft = FtSide(ds.plant, acfg.ft)
    ds.on_step = ft.sample
    ports = [SlcanPort(i, acfg.bus_bitrate(i), stuffing=acfg.stuffing, tx_queue=acfg.tx_queue,
                       tx_ack=acfg.tx_ack, out_buffer=acfg.out_buffer,
                       on_command=lambda bus, f: ds.receive(f, bus), steps=lambda: ds.steps)
             for i in range(acfg.n_buses)]
    by_bus: dict[int, list] = {}
    for d in acfg.drives:
        by_bus.setdefault(d.bus, []).append(d)

    def feed(data_of) -> None:
        """The host's lines on every port, answered as SlcanPort.read answers them."""
        for b, p in enumerate(ports):
            p.take("".join(f"t{d.can_id:03X}{len(data_of(b, d))}"
                           f"{data_of(b, d).hex().upper()}\r" for d in by_bus[b]).encode())

    def play_out() -> None:
        for p in ports:                      # every frame of the cycle delivered, in wire time
            while (t := p.wire.next_event()) is not None:
                p.wire.advance(t)
            p.outbuf.clear()                 # (the pty write is the event loop's, not timed)

    for p in ports:
        p.connected = True
        p.channel.command("S8", p._transmit, p._set_bitrate)
        p.channel.command("O", p._transmit)
    feed(lambda b, d: bytes([0xFF] * 7 + [0xFC]))           # enter motor mode
    play_out()
    q0 = np.asarray(proto.robot.q_start, float)
    g = model.gravity(q0)
    emu = {(b, e.can_id): e for b, e in zip(ds.buses, ds.emulators)}
    frames = {k: pack_command(MitCommand(q0[e.joint_index], 0.0, 20.0, 1.0,
                                         g[e.joint_index]), e.model) for k, e in emu.items()}
    times = {k: [] for k in PARTS}
    for _ in range(cycles):
        t0 = time.perf_counter()
        feed(lambda b, d: frames[(b, d.can_id)])
        t1 = time.perf_counter()
        play_out()
        t2 = time.perf_counter()
        ds._step()
        t3 = time.perf_counter()
        for k, dt in zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
            times[k].append(dt * 1e6)
    replies = sum(p.counters["frames_to_host"] for p in ports)
    if replies < 5 * cycles:
        raise SystemExit(f"only {replies} replies for {cycles} cycles of 5 commands")
    return {k: [float(np.percentile(v, q)) for q in (50, 90, 99)] for k, v in times.items()}


def _run_tree(root: Path, cycles: int) -> dict:
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--cycles", str(cycles),
                        "--json", "--root", str(root)], capture_output=True, text=True,
                       cwd=root, timeout=600)
    if r.returncode:
        raise SystemExit(f"{root}: exit {r.returncode}\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--against", help="a git revision to compare with (a worktree of it)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--root", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.cycles < 100 or a.rounds < 1:
        ap.error("--cycles must be >= 100 and --rounds >= 1")
    if a.root:                                   # one measurement, in that tree
        sys.path.insert(0, a.root)
        os.chdir(a.root)
        print(json.dumps(measure(a.cycles)))
        return
    sys.path.insert(0, str(REPO))
    if not a.against:
        res = measure(a.cycles)
        print("| part | p50 | p90 | p99 [µs per cycle] |\n|---|---|---|---|")
        for k, (p50, p90, p99) in res.items():
            print(f"| {k} | {p50:.0f} | {p90:.0f} | {p99:.0f} |")
        return
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        made = subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(old),
                               a.against], capture_output=True, text=True)
        if made.returncode:
            why = (made.stderr.strip().splitlines() or ["git failed"])[-1]
            ap.error(f"--against {a.against!r}: not a revision of this repository ({why})")
        try:
            (old / "data").exists() or os.symlink(REPO / "data", old / "data")
            runs = {"old": [], "new": []}
            for _ in range(a.rounds):            # alternating: both see the same machine
                runs["old"].append(_run_tree(old, a.cycles))
                runs["new"].append(_run_tree(REPO, a.cycles))
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(old)],
                           capture_output=True)
    import numpy as np
    print(f"{a.rounds} rounds x {a.cycles} cycles, alternating; medians over rounds [µs per "
          f"cycle]\n\n| part | {a.against} p50 / p90 / p99 | this tree p50 / p90 / p99 | "
          f"ratio p50 |\n|---|---|---|---|")
    for k in PARTS:
        o = np.median([r[k] for r in runs["old"]], axis=0)
        n = np.median([r[k] for r in runs["new"]], axis=0)
        print(f"| {k} | {o[0]:.0f} / {o[1]:.0f} / {o[2]:.0f} | {n[0]:.0f} / {n[1]:.0f} / "
              f"{n[2]:.0f} | {o[0] / n[0]:.2f} |")


if __name__ == "__main__":
    main()
