"""One channel of the emulated slcan adapter: a pty, its :class:`SlcanChannel` and its own
:class:`CanWire` (bitrate, arbitration order), as one USB-CAN adapter is one bus.

:class:`SlcanPort` holds the master side of a pty (``os.openpty()``; the host opens the
slave path with python-can's ``slcan`` interface).  Lines from the host are answered by the
channel; a frame the host transmits is submitted to this port's wire; when the wire has
carried it, ``on_command`` (the drive side) gets it and returns the replies, which queue on the
same wire; a reply the wire has delivered is written to the pty.  The adapter process
(:mod:`drivers.slcan_adapter`) runs one port per bus and one event loop over all of them.
"""

from __future__ import annotations

import errno
import os
import termios
import time
import tty
from typing import Callable

from .can_wire import CanWire, WireFrame
from .slcan_protocol import FLAG_DATA_OVERRUN, SlcanChannel, format_frame

__all__ = ["SlcanPort"]


class SlcanPort:
    """One bus: pty + slcan channel + wire (see module doc).

    :param index: the bus' number in the adapter (0, 1, ...).
    :param on_command: ``(port index, frame) -> replies`` for a host frame the wire carried.
    :param steps: the drive side's physics step count (a ``sync`` waits for one after the
        last delivery, so that the torques of the last command have acted).
    """

    def __init__(self, index: int, bitrate: float, *, stuffing: str, tx_queue: int,
                 tx_ack: bool, out_buffer: int,
                 on_command: Callable[[int, WireFrame], list[WireFrame]],
                 steps: Callable[[], int]):
        self.index = index
        self.tx_ack = tx_ack
        self.out_buffer = out_buffer
        self._on_command = on_command
        self._steps = steps
        now = time.monotonic()
        self.channel = SlcanChannel(bitrate)
        self.wire = CanWire(bitrate, stuffing, self._delivered, tx_queue)
        self.wire.reset_stats(now)
        self.master, slave = os.openpty()
        tty.setraw(slave)                   # no echo, no line editing: bytes as they are
        self.slave_path = os.ttyname(slave)
        os.close(slave)                     # the host's open is the only one: EIO when it closes
        os.set_blocking(self.master, False)
        self.connected = False
        self.step_at_delivery = 0
        self._inbuf = bytearray()
        self.outbuf = bytearray()
        self.counters = {"frames_from_host": 0, "frames_to_host": 0, "dropped_closed": 0,
                         "dropped_tx_queue": 0, "bytes_in": 0, "bytes_out": 0, "hangups": 0,
                         "opens": 0, "out_overrun_bytes": 0,
                         "delivery_lag_sum_s": 0.0, "delivery_lag_max_s": 0.0}

    # --------------------------------------------------------------- the wire
    def _delivered(self, f: WireFrame) -> None:
        self.step_at_delivery = self._steps()
        if f.source == "host":
            for r in self._on_command(self.index, f):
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
        if len(self.outbuf) + len(data) > self.out_buffer:
            self.counters["out_overrun_bytes"] += len(data)
            self.channel.flags |= FLAG_DATA_OVERRUN
            return
        self.outbuf += data

    def flush(self) -> None:
        while self.outbuf and self.connected:
            try:
                n = os.write(self.master, self.outbuf)
            except BlockingIOError:
                return
            except OSError:
                self._hangup()
                return
            self.counters["bytes_out"] += n
            del self.outbuf[:n]

    def read(self) -> None:
        """Read what the host wrote (or, while not connected, probe for its next open)."""
        if self.master < 0:
            return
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
        self.take(data)

    def take(self, data: bytes) -> None:
        """Answer the complete lines in what the host wrote (the rest waits for more)."""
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
                ans = ans if self.tx_ack else b"\r"
            self._send(ans)

    def _hangup(self) -> None:
        self.connected = False
        self.counters["hangups"] += 1
        self.channel.reset()
        self.wire.clear()
        self._inbuf.clear()
        self.outbuf.clear()
        try:
            termios.tcflush(self.master, termios.TCIOFLUSH)
        except termios.error:
            pass

    def close_pty(self) -> None:
        if self.master >= 0:
            os.close(self.master)
            self.master = -1
            self.connected = False

    @property
    def quiet(self) -> bool:
        """Nothing on or for the wire and nothing left to write to the host."""
        return self.wire.idle and not self.outbuf

    def stats(self, now: float) -> dict:
        return {"bus": self.index, "slave": self.slave_path, "connected": self.connected,
                "wire": self.wire.stats_dict(now), "slcan": self.channel.stats(),
                "adapter": dict(self.counters)}
