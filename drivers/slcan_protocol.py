"""The adapter side of the slcan (Lawicel CAN232/CANUSB, CANable, USBtin) serial
line protocol: one command per line, ``\\r`` terminated; ``\\r`` (or ``z\\r`` /
``Z\\r`` after a transmit) answers OK, ``\\a`` (BELL) an error.

:class:`SlcanChannel` is the adapter's state (bitrate, open / listen-only /
closed, timestamps, status flags) and answers one command line at a time.
Commands implemented (what python-can's ``slcanBus`` sends, and the usual
queries):

=========  =====================================================  ==============
command    meaning                                                answer
=========  =====================================================  ==============
``Sn``     bitrate n (python-can's table: S0 10k .. S8 1M, S9     ``\\r`` (closed)
           83.3k; S7 750k as on the CANable)
``sxxyy``  SJA1000 BTR0/BTR1 at 8 MHz                             ``\\r`` (closed)
``O``      open the channel                                       ``\\r`` (closed)
``L``      open listen-only (no transmit)                         ``\\r`` (closed)
``C``      close the channel                                      ``\\r``
``tiiil…`` transmit a standard frame (id 3 hex, dlc, data hex)    ``z\\r`` (open)
``Tiiiiiiiil…`` extended frame / ``riiil``, ``Riiiiiiiil`` remote ``Z\\r``/``z\\r``
``V``      hardware / software version                            ``Vhhss\\r``
``N``      serial number                                          ``Nxxxx\\r``
``F``      status flags (read clears)                             ``Fxx\\r``
``Zn``     receive timestamps off / on (ms, 4 hex digits)         ``\\r`` (closed)
``Xn``     auto-poll (always on here)                             ``\\r``
(empty)    python-can sends it for "no data bitrate"              ``\\r``
=========  =====================================================  ==============

Anything else (CAN FD ``Yn``/``d``/``b`` frames, acceptance filters ``M``/``m``,
malformed lines, ``O`` while open, a frame while closed or listen-only, a full
transmit queue) answers BELL and is counted.  Frames received from the bus are
forwarded as ``tiiil…[tttt]\\r`` (:func:`format_frame`).
"""

from __future__ import annotations

import re
from collections import Counter
from typing import Callable

from .can_wire import WireFrame

__all__ = [
    "BELL",
    "BITRATES",
    "OK",
    "SlcanChannel",
    "btr_bitrate",
    "format_frame",
    "parse_frame",
]

OK = b"\r"
BELL = b"\a"

#: S-command digit -> bit/s, as python-can's slcanBus maps them
BITRATES = {"0": 10000, "1": 20000, "2": 50000, "3": 100000, "4": 125000, "5": 250000,
            "6": 500000, "7": 750000, "8": 1000000, "9": 83300}

# status flag bits of the F command (Lawicel)
FLAG_TX_FIFO_FULL = 0x02
FLAG_DATA_OVERRUN = 0x08

_HEX = frozenset("0123456789abcdefABCDEF")


def btr_bitrate(btr: str, f_clock: float = 8e6) -> float:
    """Bitrate of SJA1000 bus timing registers ``xxyy`` (BTR0, BTR1) as python-can's
    :class:`can.BitTiming` computes them for slcan (``f_clock`` 8 MHz):
    ``f_clock / (BRP * (1 + TSEG1 + TSEG2))``."""
    btr0, btr1 = int(btr[:2], 16), int(btr[2:4], 16)
    brp = (btr0 & 0x3F) + 1
    tseg1 = (btr1 & 0x0F) + 1
    tseg2 = ((btr1 >> 4) & 0x07) + 1
    return f_clock / (brp * (1 + tseg1 + tseg2))


_FRAME_LINE = re.compile(r"([tr])([0-9A-Fa-f]{3})([0-9])([0-9A-Fa-f]*)|"
                         r"([TR])([0-9A-Fa-f]{8})([0-9])([0-9A-Fa-f]*)")


def parse_frame(line: str) -> WireFrame | None:
    """A ``t``/``T``/``r``/``R`` line (without ``\\r``) as a frame; None if malformed."""
    m = _FRAME_LINE.fullmatch(line)
    if m is None:
        return None
    g = m.groups()
    kind, head, digit, body = g[:4] if g[0] else g[4:]
    extended = kind in ("T", "R")
    remote = kind in ("r", "R")
    can_id = int(head, 16)
    dlc = int(digit)
    if dlc > 8 or can_id >= (1 << (29 if extended else 11)):
        return None
    if remote:
        if body:
            return None
        return WireFrame(can_id, b"", extended, True, dlc, source="host")
    if len(body) != 2 * dlc:
        return None
    return WireFrame(can_id, bytes.fromhex(body), extended, False, dlc, source="host")


def format_frame(f: WireFrame, timestamp_ms: int | None = None) -> bytes:
    """A received frame as the adapter sends it to the host."""
    dlc = f.dlc if f.dlc is not None else len(f.data)
    if f.remote:
        s = f"R{f.can_id:08X}{dlc}" if f.extended else f"r{f.can_id:03X}{dlc}"
    else:
        s = (f"T{f.can_id:08X}{dlc}" if f.extended else f"t{f.can_id:03X}{dlc}") \
            + f.data.hex().upper()
    if timestamp_ms is not None:
        s += f"{timestamp_ms % 60000:04X}"
    return s.encode("ascii") + OK


class SlcanChannel:
    """The adapter's channel state; :meth:`command` answers one line.

    :param bitrate: bit/s before the host sets one.
    :param version: ``V`` answer digits (hardware, software).
    :param serial: ``N`` answer.
    """

    def __init__(self, bitrate: float = 1_000_000, version: str = "1013",
                 serial: str = "EMU1"):
        self.bitrate = float(bitrate)
        self.is_open = False
        self.listen_only = False
        self.timestamps = False
        self.flags = 0
        self.version = version
        self.serial = serial
        self.commands: Counter[str] = Counter()
        self.bells = 0
        self.bell_reasons: Counter[str] = Counter()

    def _bell(self, why: str) -> bytes:
        self.bells += 1
        self.bell_reasons[why] += 1
        return BELL

    def reset(self) -> None:
        """The host went away: the channel closes (a USB adapter re-enumerates)."""
        self.is_open = False
        self.listen_only = False

    def command(self, line: str, transmit: Callable[[WireFrame], bool],
                set_bitrate: Callable[[float], None] | None = None) -> bytes:
        """Answer one command line (without its ``\\r``).  A frame goes to
        ``transmit`` (False: the transmit queue is full); a new bitrate to
        ``set_bitrate``."""
        c = line[:1]
        self.commands[c or "<empty>"] += 1
        if c == "":
            return OK
        if c in "tTrR":
            if not self.is_open or self.listen_only:
                return self._bell("frame while closed" if not self.is_open else
                                  "frame in listen-only")
            f = parse_frame(line)
            if f is None:
                return self._bell("malformed frame")
            if not transmit(f):
                self.flags |= FLAG_TX_FIFO_FULL
                return self._bell("transmit queue full")
            return b"Z\r" if f.extended else b"z\r"
        if c in "SsOLZ" and self.is_open:
            return self._bell(f"{c} while open")
        if c == "S":
            rate = BITRATES.get(line[1:])
            if rate is None:
                return self._bell("unknown bitrate")
            return self._new_bitrate(rate, set_bitrate)
        if c == "s":
            if len(line) != 5 or not set(line[1:]) <= _HEX:
                return self._bell("malformed BTR")
            return self._new_bitrate(btr_bitrate(line[1:]), set_bitrate)
        if c in "OL" and len(line) == 1:
            self.is_open, self.listen_only = True, c == "L"
            return OK
        if c == "C" and len(line) == 1:
            self.is_open = self.listen_only = False
            return OK
        if c == "V" and len(line) == 1:
            return f"V{self.version}\r".encode()
        if c == "N" and len(line) == 1:
            return f"N{self.serial}\r".encode()
        if c == "F" and len(line) == 1:
            flags, self.flags = self.flags, 0
            return f"F{flags:02X}\r".encode()
        if c == "Z" and line[1:] in ("0", "1"):
            self.timestamps = line[1:] == "1"
            return OK
        if c == "X" and line[1:] in ("0", "1"):
            return OK
        return self._bell(f"unsupported command {c!r}")

    def _new_bitrate(self, rate: float, set_bitrate) -> bytes:
        self.bitrate = float(rate)
        if set_bitrate is not None:
            set_bitrate(self.bitrate)
        return OK

    def stats(self) -> dict:
        return {"open": self.is_open, "listen_only": self.listen_only,
                "bitrate": self.bitrate, "commands": dict(self.commands), "bells": self.bells,
                "bell_reasons": dict(self.bell_reasons)}
