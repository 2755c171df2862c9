"""An emulated slcan USB-CAN adapter with MIT-mode drives behind it, run as its own
process in wall-clock time: the hardware path of the rig, over a pseudo-terminal.

The process holds the master side of a pty (``os.openpty()``); the host opens the
slave path with python-can's ``slcan`` interface, as it would a CANable.  Lines
are answered by :class:`~drivers.slcan_protocol.SlcanChannel`; frames the host
transmits go on the emulated wire (:class:`~drivers.can_wire.CanWire`: arbitration
order, the configured bitrate, frame overhead and stuffing); a command frame
reaches its :class:`~drivers.emulators.DriveEmulator` when the wire has carried
it, the drive's reply (the state measured then) queues on the same wire, and the
adapter writes it to the pty when the wire has delivered it.  The drives' PD law
acts on a :class:`~drivers.plant.JointPlant` stepped at a fixed physics step on
the monotonic clock (:class:`~drivers.slcan_drives.DriveSide`); the plant is made by a factory named
``"module:callable"`` (default :class:`~drivers.plant.IdealJointPlant`), so a
pybullet world can take its place.

Control: a JSON-lines socket (``--control-fd``; :mod:`drivers.slcan_rig` is the
host's end): ``stats``, ``reset_stats``, ``frames`` (what the drives received),
``drives``, ``set_status`` / ``heat`` (temperature, error code), ``inject``
(:class:`~drivers.emulators.FaultMode`), ``sync`` (answered once the wire is
idle, everything written to the pty and a physics step has followed the last
frame), ``close_pty``, ``quit``.  The first line is ``{"event": "ready", "slave":
path}`` (also written to ``--ready-fd``), the last ``{"event": "exit", "stats":
...}``.

Lifecycle: the host closing the port closes the channel and the adapter waits for
the next open (the drives and the plant go on); SIGSTOP freezes the whole emulated
world (on SIGCONT it resumes where it was; the stall is counted); SIGTERM, ``quit``
or the control socket closing end the process cleanly (exit status 0).

Run: ``python -m drivers.slcan_adapter --drives 1,2,3,4,5 --bitrate 1000000
--ready-fd N`` (or ``--config adapter.json``; see
:class:`~drivers.slcan_drives.AdapterConfig`).
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import gc
import json
import os
import select
import signal
import socket
import sys
import termios
import time
import tty
from dataclasses import replace
from typing import Any

from .can_wire import CanWire, WireFrame
from .emulators import FaultMode
from .plant import JointPlant
from .slcan_drives import AdapterConfig, AdapterDrive, DriveSide, make_plant
from .slcan_protocol import FLAG_DATA_OVERRUN, SlcanChannel, format_frame

__all__ = ["AdapterConfig", "AdapterDrive", "SlcanAdapter", "main", "tune_scheduling"]


def tune_scheduling(realtime_priority: int | None = None) -> str:
    """Linux: 1 ns timer slack, so select() wakes at a frame's delivery time rather
    than up to 50 µs later; with ``realtime_priority``, SCHED_FIFO (the emulated
    wire keeps its timing on a loaded machine).  Returns the policy in force."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass
    if realtime_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(realtime_priority)))
        except (OSError, AttributeError) as e:
            return f"other (SCHED_FIFO refused: {e})"
        return f"fifo:{int(realtime_priority)}"
    return "other"


class SlcanAdapter:
    """The adapter process' state and event loop (see module doc)."""

    def __init__(self, cfg: AdapterConfig, control: socket.socket | None = None,
                 plant: JointPlant | None = None):
        self.cfg = cfg
        self.control = control
        now = time.monotonic()
        self.drive_side = DriveSide(cfg, plant if plant is not None else make_plant(cfg), now)
        self.channel = SlcanChannel(cfg.bitrate)
        self.wire = CanWire(cfg.bitrate, cfg.stuffing, self._delivered, cfg.tx_queue)
        self.wire.reset_stats(now)
        self.master, slave = os.openpty()
        tty.setraw(slave)                   # no echo, no line editing: bytes as they are
        self.slave_path = os.ttyname(slave)
        os.close(slave)                     # the host's open is the only one: EIO when it closes
        os.set_blocking(self.master, False)
        self.connected = False
        self._inbuf = bytearray()
        self._outbuf = bytearray()
        self._ctlbuf = bytearray()
        self._syncs: list[Any] = []
        self._step_at_delivery = 0
        self.counters = {"frames_from_host": 0, "frames_to_host": 0, "dropped_closed": 0,
                         "dropped_tx_queue": 0, "bytes_in": 0, "bytes_out": 0, "hangups": 0,
                         "opens": 0, "out_overrun_bytes": 0,
                         "delivery_lag_sum_s": 0.0, "delivery_lag_max_s": 0.0}
        self.stop_reason: str | None = None

    # --------------------------------------------------------------- the wire
    def _delivered(self, f: WireFrame) -> None:
        self._step_at_delivery = self.drive_side.steps
        if f.source == "host":
            for r in self.drive_side.receive(f):
                self.wire.submit(r)
            return
        if not self.channel.is_open:
            self.counters["dropped_closed"] += 1
            return
        ts = int(f.t_end * 1000) if self.channel.timestamps else None
        self._send(format_frame(f, ts))
        c = self.counters
        c["frames_to_host"] += 1
        lag = time.monotonic() - f.t_end   # how much later than the wire the host gets it
        c["delivery_lag_sum_s"] += lag
        c["delivery_lag_max_s"] = max(c["delivery_lag_max_s"], lag)

    def _transmit(self, f: WireFrame) -> bool:
        f.t_ready = time.monotonic()
        if not self.wire.submit(f):
            self.counters["dropped_tx_queue"] += 1
            return False
        self.counters["frames_from_host"] += 1
        return True

    def _set_bitrate(self, rate: float) -> None:
        self.wire.bitrate = rate

    # ---------------------------------------------------------------- the pty
    def _send(self, data: bytes) -> None:
        if not self.connected:
            return
        if len(self._outbuf) + len(data) > self.cfg.out_buffer:
            self.counters["out_overrun_bytes"] += len(data)
            self.channel.flags |= FLAG_DATA_OVERRUN
            return
        self._outbuf += data

    def _flush(self) -> None:
        while self._outbuf and self.connected:
            try:
                n = os.write(self.master, self._outbuf)
            except BlockingIOError:
                return
            except OSError:
                self._hangup()
                return
            self.counters["bytes_out"] += n
            del self._outbuf[:n]

    def _read_pty(self) -> None:
        try:
            data = os.read(self.master, 65536)
        except BlockingIOError:
            if not self.connected:         # the slave is open again
                self.connected = True
                self.counters["opens"] += 1
            return
        except OSError as e:
            if e.errno == errno.EIO:       # no process has the slave open
                if self.connected:
                    self._hangup()
                return
            raise
        if not self.connected:
            self.connected = True
            self.counters["opens"] += 1
        self.counters["bytes_in"] += len(data)
        buf = self._inbuf
        buf += data
        while True:
            i = buf.find(b"\r")
            if i < 0:
                break
            line = buf[:i].replace(b"\n", b"").decode("ascii", "replace")
            del buf[:i + 1]
            ans = self.channel.command(line, self._transmit, self._set_bitrate)
            if ans == b"z\r" or ans == b"Z\r":
                ans = ans if self.cfg.tx_ack else b"\r"
            self._send(ans)

    def _hangup(self) -> None:
        self.connected = False
        self.counters["hangups"] += 1
        self.channel.reset()
        self.wire.clear()
        self._inbuf.clear()
        self._outbuf.clear()
        try:
            termios.tcflush(self.master, termios.TCIOFLUSH)
        except termios.error:
            pass

    def close_pty(self) -> None:
        if self.master >= 0:
            os.close(self.master)
            self.master = -1
            self.connected = False

    # ---------------------------------------------------------------- control
    def stats(self) -> dict:
        now = time.monotonic()
        return {"pid": os.getpid(), "module": __file__, "slave": self.slave_path,
                "connected": self.connected,
                "wire": self.wire.stats_dict(now), "slcan": self.channel.stats(),
                "adapter": dict(self.counters), "physics": self.drive_side.stats()}

    def _reply(self, msg: dict) -> None:
        if self.control is None:
            return
        try:
            self.control.setblocking(True)
            self.control.sendall((json.dumps(msg) + "\n").encode())
            self.control.setblocking(False)
        except OSError:
            self.control = None
            self.stop_reason = self.stop_reason or "control socket lost"

    def _read_control(self) -> None:
        try:
            data = self.control.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self.control = None
            self.stop_reason = self.stop_reason or "control socket closed"
            return
        self._ctlbuf += data
        while (i := self._ctlbuf.find(b"\n")) >= 0:
            line = bytes(self._ctlbuf[:i])
            del self._ctlbuf[:i + 1]
            try:
                req = json.loads(line)
                out = self._handle(req)
            except Exception as e:  # noqa: BLE001 - a bad request must not end the world
                self._reply({"ok": False, "error": repr(e)})
                continue
            if out is not None:
                self._reply(out)

    def _handle(self, req: dict) -> dict | None:
        op = req.get("op")
        ds = self.drive_side
        if op == "stats":
            return {"ok": True, "stats": self.stats()}
        if op == "reset_stats":
            self.wire.reset_stats(time.monotonic())
            return {"ok": True}
        if op == "frames":
            frames = list(ds.received)
            if req.get("clear", True):
                ds.received.clear()
            return {"ok": True, "frames": frames}
        if op == "drives":
            return {"ok": True, "drives": ds.drives()}
        if op == "set_status":
            ds.set_status(int(req["can_id"]), req.get("temperature_c"), req.get("error_code"))
            return {"ok": True}
        if op == "heat":
            ds.heat(int(req["can_id"]), req["rate_c_per_s"], req["to_c"])
            return {"ok": True}
        if op == "inject":
            ds.by_id[int(req["can_id"])].inject(FaultMode(req["mode"]), req.get("count"))
            return {"ok": True}
        if op == "sync":
            self._syncs.append(req)
            return None
        if op == "close_pty":
            self.close_pty()
            return {"ok": True}
        if op == "quit":
            self.stop_reason = "quit"
            return {"ok": True}
        raise ValueError(f"unknown op {op!r}")

    # ------------------------------------------------------------------- loop
    def run(self, wakeup_fd: int | None = None) -> dict:
        """The event loop until SIGTERM / quit / control closed; returns the stats."""
        self.counters["scheduling"] = tune_scheduling(self.cfg.realtime_priority)
        gc.collect()
        gc.freeze()      # start-up objects out of the collector's way: shorter gen-2 pauses
        self.drive_side.t_next = time.monotonic() + self.drive_side.dt  # the world starts now
        if self.control is not None:
            self.control.setblocking(False)
        while self.stop_reason is None:
            now = time.monotonic()
            nxt = self.wire.next_event()
            deadline = self.drive_side.t_next if nxt is None else min(nxt,
                                                                      self.drive_side.t_next)
            rlist = [fd for fd in (wakeup_fd, self.control) if fd is not None]
            if self.connected:
                rlist.append(self.master)
            wlist = [self.master] if self._outbuf and self.connected else []
            timeout = max(0.0, deadline - now)
            try:
                r, _, _ = select.select(rlist, wlist, [], timeout)
            except InterruptedError:
                r = []
            if wakeup_fd is not None and wakeup_fd in r:
                os.read(wakeup_fd, 512)
            if self.master >= 0 and (self.master in r or not self.connected):
                self._read_pty()             # not connected: probe for the next open
            now = time.monotonic()
            self.wire.advance(now)
            self.drive_side.step_until(now)
            self._flush()
            if self.control is not None and self.control in r:
                self._read_control()
            if self._syncs and self.wire.idle and not self._outbuf \
                    and self.drive_side.steps > self._step_at_delivery:  # torques updated
                for req in self._syncs:
                    self._reply({"ok": True, "t_ns": time.monotonic_ns()})
                self._syncs.clear()
        stats = self.stats()
        stats["stop_reason"] = self.stop_reason
        self._reply({"event": "exit", "stats": stats})
        self.close_pty()
        return stats


def _parse_args(argv: list[str] | None) -> tuple[AdapterConfig, argparse.Namespace]:
    p = argparse.ArgumentParser(prog="python -m drivers.slcan_adapter",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="AdapterConfig JSON file (other options override it)")
    p.add_argument("--drives", help="CAN ids, comma separated (mini-cheetah model)")
    p.add_argument("--reply-length", type=int, choices=(6, 8))
    p.add_argument("--bitrate", type=float)
    p.add_argument("--stuffing", choices=("exact", "worst", "none"))
    p.add_argument("--physics-dt", type=float)
    p.add_argument("--q0", help="initial joint positions [rad], comma separated")
    p.add_argument("--ready-fd", type=int, help="write the ready line here, then close it")
    p.add_argument("--control-fd", type=int, help="a connected stream socket (JSON lines)")
    p.add_argument("--stats-file", help="write the exit stats (JSON) here")
    a = p.parse_args(argv)
    if a.config:
        with open(a.config) as fh:
            cfg = AdapterConfig.from_json(fh.read())
    elif a.drives:
        cfg = AdapterConfig(drives=tuple(AdapterDrive(int(x)) for x in a.drives.split(",")))
    else:
        p.error("give --config or --drives")
    if a.drives and a.config:
        p.error("give --drives or --config, not both")
    kw: dict[str, Any] = {}
    if a.reply_length:
        cfg = replace(cfg, drives=tuple(replace(d, reply_length=a.reply_length)
                                        for d in cfg.drives))
    if a.bitrate:
        kw["bitrate"] = a.bitrate
    if a.stuffing:
        kw["stuffing"] = a.stuffing
    if a.physics_dt:
        kw["physics_dt_s"] = a.physics_dt
    if a.q0:
        kw["plant_kwargs"] = {**cfg.plant_kwargs, "q0": [float(x) for x in a.q0.split(",")]}
    return replace(cfg, **kw), a


def main(argv: list[str] | None = None) -> int:
    cfg, a = _parse_args(argv)
    control = socket.socket(fileno=a.control_fd) if a.control_fd is not None else None
    adapter = SlcanAdapter(cfg, control)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)

    def on_term(signum, frame):
        adapter.stop_reason = adapter.stop_reason or signal.Signals(signum).name

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    ready = {"event": "ready", "slave": adapter.slave_path, "pid": os.getpid()}
    if a.ready_fd is not None:
        os.write(a.ready_fd, (json.dumps(ready) + "\n").encode())
        os.close(a.ready_fd)
    if control is not None:
        adapter._reply(ready)
    if a.ready_fd is None and control is None:
        print(json.dumps(ready), flush=True)
    stats = adapter.run(wake_r)
    if a.stats_file:
        with open(a.stats_file, "w") as fh:
            json.dump(stats, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
