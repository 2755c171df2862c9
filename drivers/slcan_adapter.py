"""Emulated slcan USB-CAN adapters with MIT-mode drives behind them, run as one
process in wall-clock time: the hardware path of the rig, over pseudo-terminals.

The process holds one pty per bus (:class:`~drivers.slcan_port.SlcanPort`: its own
channel and wire at its own bitrate, ``AdapterConfig.bus_bitrates``; a drive's
``bus`` says which), all drives acting on one plant.  For each, the host opens the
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
host's end): ``stats`` (per bus in ``buses``; bus 0's at the top), ``reset_stats``,
``frames`` (what the drives received), ``drives``, ``set_status`` / ``heat``
(temperature, error code), ``inject`` (:class:`~drivers.emulators.FaultMode`),
``plant`` (the plant's ``control(method, args)``: a world's block), ``ft`` (the
in-process Net F/T, :mod:`drivers.ft_side`, when ``AdapterConfig.ft`` is set),
``sync`` (answered once every wire is idle, everything written to the ptys and a
physics step has followed the last frame), ``close_pty``, ``quit``; ``bus`` (an
index) selects one bus where it matters (a CAN id alone must then be unique), and
an answer carries its request's ``id``.  The first line is ``{"event": "ready",
"slave": path, "slaves": [paths], "ft": [host, port]}`` (also written to
``--ready-fd``), the last ``{"event": "exit", "stats": ...}``.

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
import json
import os
import select
import signal
import socket
import sys
import time
from dataclasses import replace
from typing import Any

from .emulators import FaultMode
from .ft_side import FtSide
from .plant import JointPlant
from .realtime import (QuietCollector, ShareMeter, gives_way, rt_share_limit, timer_slack,
                       track_cost)
from .slcan_drives import AdapterConfig, AdapterDrive, DriveSide, make_plant
from .slcan_port import SlcanPort

__all__ = ["AdapterConfig", "AdapterDrive", "SlcanAdapter", "main", "tune_scheduling"]


def tune_scheduling(realtime_priority: int | None = None, cpu: int | None = None) -> str:
    """Linux: 1 ns timer slack, so select() wakes at a frame's delivery time rather
    than up to 50 µs later; with ``realtime_priority``, SCHED_FIFO (the emulated
    wire keeps its timing on a loaded machine).  Returns the policy in force."""
    timer_slack(1)
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {int(cpu)})
        except OSError:
            pass
    if realtime_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(realtime_priority)))
        except (OSError, AttributeError) as e:
            return f"other (SCHED_FIFO refused: {e})"
        return f"fifo:{int(realtime_priority)}"
    return "other"


#: how long a control request may wait for the wire to leave it time [s]
CONTROL_WAIT_MAX_S = 2e-3


class SlcanAdapter:
    """The adapter process' state and event loop (see module doc): one
    :class:`~drivers.slcan_port.SlcanPort` per bus, one drive side, one plant."""

    def __init__(self, cfg: AdapterConfig, control: socket.socket | None = None,
                 plant: JointPlant | None = None):
        self.cfg = cfg
        self.control = control
        # before any thread starts (the F/T's): they inherit it, and a normal-priority thread
        # holding the GIL would stall the real-time loop behind the machine's other load
        self.scheduling = tune_scheduling(cfg.realtime_priority, cfg.cpu)
        now = time.monotonic()
        self.drive_side = DriveSide(cfg, plant if plant is not None else make_plant(cfg), now)
        ds = self.drive_side
        self.ports = [SlcanPort(i, cfg.bus_bitrate(i), stuffing=cfg.stuffing,
                                tx_queue=cfg.tx_queue, tx_ack=cfg.tx_ack,
                                out_buffer=cfg.out_buffer,
                                on_command=lambda bus, f: ds.receive(f, bus),
                                steps=lambda: ds.steps)
                      for i in range(cfg.n_buses)]
        self.slave_path = self.ports[0].slave_path
        self.ft = FtSide(ds.plant, cfg.ft) if cfg.ft is not None else None
        if self.ft is not None:
            ds.on_step = self.ft.sample
        self._ctlbuf = bytearray()
        self._control_since: float | None = None  # a request waits since (_control_waits)
        self._control_cost_s = 2e-4               # what answering one costs, estimated
        self._syncs: list[Any] = []
        self.stop_reason: str | None = None
        self.cpu_share = ShareMeter()   # the loop's share of its CPU per second (reset_stats)

    def _port(self, req: dict) -> list[SlcanPort]:
        """The request's ``bus`` (an index), all ports when it names none."""
        bus = req.get("bus")
        return self.ports if bus is None else [self.ports[int(bus)]]

    # ---------------------------------------------------------------- control
    def stats(self) -> dict:
        now = time.monotonic()
        buses = [p.stats(now) for p in self.ports]
        first = buses[0]
        out = {"pid": os.getpid(), "module": __file__, "slave": first["slave"],
               "connected": first["connected"], "wire": first["wire"],
               "slcan": first["slcan"], "adapter": first["adapter"],
               "buses": buses, "physics": self.drive_side.stats(),
               "cpu_share_max": self.cpu_share.peak(), "cpu_share_windows": self.cpu_share.windows,
               "rt_share_limit": rt_share_limit()}
        if self.ft is not None:
            out["ft"] = self.ft.stats()
        return out

    def _reply(self, msg: dict) -> None:
        if self.control is None:
            return
        try:
            self.control.setblocking(True)
            self.control.sendall((json.dumps(msg, default=_jsonable) + "\n").encode())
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
            req: dict = {}
            try:
                req = json.loads(line)
                out = self._handle(req)
            except Exception as e:  # noqa: BLE001 - a bad request must not end the world
                self._reply(_answer(req, {"ok": False, "error": repr(e)}))
                continue
            if out is not None:
                self._reply(_answer(req, out))

    def _control_waits(self, now: float, frame: float | None) -> bool:
        """A waiting control request is left for later: a frame is due before answering it
        would end (a block's pose, an at-rest question: JSON and pybullet, 0.1-0.3 ms), and it
        has waited less than ``CONTROL_WAIT_MAX_S`` (the host asks them every few cycles; a
        reply held up behind one, five cycles in a row, stopped exp2 on the watchdog)."""
        return self._control_since is not None and gives_way(
            now, frame, self._control_cost_s, now - self._control_since, CONTROL_WAIT_MAX_S)

    def _handle(self, req: dict) -> dict | None:
        op = req.get("op")
        ds = self.drive_side
        bus = req.get("bus")
        if op == "stats":
            return {"ok": True, "stats": self.stats()}
        if op == "reset_stats":
            now = time.monotonic()
            for p in self._port(req):
                p.wire.reset_stats(now)
            if req.get("bus") is None:
                self.cpu_share.reset()
            return {"ok": True}
        if op == "frames":
            return {"ok": True, "frames": ds.frame_log(bus, req.get("clear", True))}
        if op == "drives":
            return {"ok": True, "drives": ds.drives()}
        if op == "set_status":
            ds.set_status(int(req["can_id"]), req.get("temperature_c"), req.get("error_code"),
                          bus=bus)
            return {"ok": True}
        if op == "heat":
            ds.heat(int(req["can_id"]), req["rate_c_per_s"], req["to_c"], bus=bus)
            return {"ok": True}
        if op == "inject":
            ds.drive(int(req["can_id"]), bus).inject(FaultMode(req["mode"]), req.get("count"))
            return {"ok": True}
        if op == "plant":               # the plant's own questions (a world: its block)
            control = getattr(ds.plant, "control", None)
            if control is None:
                raise ValueError(f"{type(ds.plant).__name__} answers no plant requests")
            result = control(str(req["method"]), req.get("args") or {})
            ds.changed()
            return {"ok": True, "result": result}
        if op == "ft":
            if self.ft is None:
                raise ValueError("no F/T sensor in this adapter")
            return {"ok": True, "result": self.ft.control(req)}
        if op == "sync":
            self._syncs.append(req)
            return None
        if op == "close_pty":
            for p in self._port(req):
                p.close_pty()
            return {"ok": True}
        if op == "quit":
            self.stop_reason = "quit"
            return {"ok": True}
        raise ValueError(f"unknown op {op!r}")

    # ------------------------------------------------------------------- loop
    def run(self, wakeup_fd: int | None = None) -> dict:
        """The event loop until SIGTERM / quit / control closed; returns the stats."""
        self.ports[0].counters["scheduling"] = self.scheduling
        collector = QuietCollector()        # no collector pauses in the wire's loop
        collector.quiet()
        ds = self.drive_side
        ds.t_next = time.monotonic() + ds.dt  # the world starts now
        if self.control is not None:
            self.control.setblocking(False)
        ports = self.ports
        share = self.cpu_share
        share.reset()
        try:
            while self.stop_reason is None:
                self._once(ports, ds, wakeup_fd)
                share.tick()
        finally:
            stats = self.stats()
            stats["stop_reason"] = self.stop_reason
            stats["cyclic_garbage"] = collector.loud()
            self._reply({"event": "exit", "stats": stats})
            for p in ports:
                p.close_pty()
            if self.ft is not None:
                self.ft.close()
        return stats

    def _once(self, ports: list[SlcanPort], ds: DriveSide, wakeup_fd: int | None) -> None:
        now = time.monotonic()
        frame = _next_frame(ports)
        deadline = ds.step_due(now, frame)
        if frame is not None and frame < deadline:
            deadline = frame
        control = None if self._control_waits(now, frame) else self.control
        rlist = [fd for fd in (wakeup_fd, control) if fd is not None]
        rlist += [p.master for p in ports if p.connected]
        wlist = [p.master for p in ports if p.outbuf and p.connected]
        try:
            r, _, _ = select.select(rlist, wlist, [], max(0.0, deadline - now))
        except InterruptedError:
            r = []
        if wakeup_fd is not None and wakeup_fd in r:
            os.read(wakeup_fd, 512)
        for p in ports:
            if p.master >= 0 and (p.master in r or not p.connected):
                p.read()                     # not connected: probe for the next open
        now = time.monotonic()
        for p in ports:
            p.wire.advance(now)
            p.flush()                        # the replies out before the physics step's time
        frame = _next_frame(ports)           # (neither a step nor a flush adds one)
        ds.step_until(now, frame)
        for p in ports:
            p.flush()
        if self.control is not None and (self.control in r or self._control_since is not None):
            now = time.monotonic()
            if self._control_since is None:
                self._control_since = now
            if not self._control_waits(now, frame):
                self._read_control()
                self._control_cost_s = track_cost(self._control_cost_s, time.monotonic() - now)
                self._control_since = None
        if self._syncs and all(p.quiet for p in ports) \
                and ds.steps > max(p.step_at_delivery for p in ports):  # torques updated
            for req in self._syncs:
                self._reply(_answer(req, {"ok": True, "t_ns": time.monotonic_ns()}))
            self._syncs.clear()


def _next_frame(ports: list[SlcanPort]) -> float | None:
    """When the next frame on any wire ends or starts (None: every wire idle)."""
    t = None
    for p in ports:
        nxt = p.wire.next_event()
        if nxt is not None and (t is None or nxt < t):
            t = nxt
    return t


def _answer(req, out: dict) -> dict:
    """The answer carries the request's ``id`` (the host drops answers it stopped waiting for)."""
    if isinstance(req, dict) and "id" in req:
        out["id"] = req["id"]
    return out


def _jsonable(x):
    """numpy values in control answers (a plant's poses and forces)."""
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def _drive_arg(text: str) -> AdapterDrive:
    bus, _, can_id = text.rpartition(":")
    return AdapterDrive(int(can_id), bus=int(bus) if bus else 0)


def _parse_args(argv: list[str] | None) -> tuple[AdapterConfig, argparse.Namespace]:
    p = argparse.ArgumentParser(prog="python -m drivers.slcan_adapter",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="AdapterConfig JSON file (other options override it)")
    p.add_argument("--drives", help="CAN ids, comma separated (mini-cheetah model)")
    p.add_argument("--reply-length", type=int, choices=(6, 8))
    p.add_argument("--bitrate", type=float)
    p.add_argument("--bus-bitrates", help="one bitrate per bus (pty), comma separated; "
                   "--drives then takes bus:id items (e.g. 0:1,0:2,1:3)")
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
        cfg = AdapterConfig(drives=tuple(_drive_arg(x) for x in a.drives.split(",")))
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
    if a.bus_bitrates:
        kw["bus_bitrates"] = tuple(float(x) for x in a.bus_bitrates.split(","))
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
    ready = {"event": "ready", "slave": adapter.slave_path, "pid": os.getpid(),
             "slaves": [p.slave_path for p in adapter.ports]}
    if adapter.ft is not None:
        ready["ft"] = list(adapter.ft.address)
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
