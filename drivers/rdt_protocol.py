"""The ATI Net F/T RDT (Raw Data Transfer) wire format: requests, records, datagram bounds,
the counts-to-SI calibration, and the argument checks the client and the emulator share.

Request (host -> sensor port 49152), 8 bytes ``>HHI``: header 0x1234, command,
sample count (0 = infinite).  Commands: 0x0000 stop streaming, 0x0002 start
high-speed real-time streaming, 0x0042 set software bias (the sensor subtracts
its current reading from all following ones).

Record (sensor -> host), 36 bytes ``>IIIiiiiii``: rdt_sequence, ft_sequence,
status, Fx, Fy, Fz, Tx, Ty, Tz in counts; a datagram may hold several records.
Counts are converted with the configured counts per force / torque (defaults
1e6 counts/N and 1e6 counts/(N m), the Net F/T defaults; read the real values
from the sensor's calibration page).  Both are positive, finite scales.

Datagram size: nothing in the request bounds the records per datagram, so the
bound is the IPv4 UDP payload limit rounded down to whole records
(:data:`MAX_DATAGRAM_SIZE`, 1819 records = 65484 bytes).
"""

from __future__ import annotations

import functools
import math
import numbers
import struct
from dataclasses import dataclass

import numpy as np

RDT_PORT = 49152
RDT_HEADER = 0x1234
CMD_STOP = 0x0000
CMD_START_REALTIME = 0x0002
CMD_SET_BIAS = 0x0042
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">IIIiiiiii")
RECORD_SIZE = RECORD.size  # 36
SEQ_MOD = 1 << 32
# Largest datagram the protocol allows.  The RDT request carries one number, the total
# sample count (0 = until stopped); it has no per-datagram record count, and how many
# records the sensor packs into one datagram (batching) is a sensor-side setting the
# client neither sets nor can read over RDT.  So the protocol itself does not bound a
# datagram: the bound is what one UDP datagram can carry over IPv4 (65535 - 20 IP header
# - 8 UDP header = 65507 bytes; the socket is AF_INET), rounded down to whole records.
UDP_MAX_PAYLOAD = 65507
MAX_RECORDS_PER_DATAGRAM = UDP_MAX_PAYLOAD // RECORD_SIZE      # 1819
MAX_DATAGRAM_SIZE = MAX_RECORDS_PER_DATAGRAM * RECORD_SIZE     # 65484 bytes
# One byte more than the largest valid datagram: the kernel silently cuts a datagram to
# the buffer, so a read of MAX_DATAGRAM_SIZE + 1 bytes means "larger than allowed".
RECV_BUFFER_SIZE = MAX_DATAGRAM_SIZE + 1
U16, U32 = (1 << 16) - 1, SEQ_MOD - 1
_I32 = (-(1 << 31), (1 << 31) - 1)


def int_arg(owner: str, name: str, x, lo: int, hi: int | None = None) -> int:
    """``x`` as an int in ``lo..hi``; TypeError unless an integer (bool is not one),
    ValueError outside the range; both messages name ``owner``'s parameter ``name``."""
    need = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{owner}: {name} must be {need}, got {x!r}")
    if x < lo or (hi is not None and x > hi):
        raise ValueError(f"{owner}: {name} must be {need}, got {x!r}")
    return int(x)


def real_arg(owner: str, name: str, x, *, gt: float | None = None, ge: float | None = None,
              le: float | None = None) -> float:
    """``x`` as a finite float with ``x > gt`` / ``x >= ge`` / ``x <= le``; TypeError
    unless a real number (bool is not one), ValueError if non-finite or out of range."""
    need = "a finite number" + "".join(f" {op} {v:g}" for op, v in
                                       ((">", gt), (">=", ge), ("<=", le)) if v is not None)
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise TypeError(f"{owner}: {name} must be {need}, got {x!r}")
    v = float(x)
    if not (math.isfinite(v) and (gt is None or v > gt) and (ge is None or v >= ge)
            and (le is None or v <= le)):
        raise ValueError(f"{owner}: {name} must be {need}, got {x!r}")
    return v


def vector6_arg(owner: str, name: str, x, *, nonnegative: bool = False) -> np.ndarray:
    """``x`` as 6 finite floats (``nonnegative``: >= 0); TypeError unless numeric (bool
    is not), ValueError for another shape or a non-finite / negative element."""
    need = "6 finite numbers" + (" >= 0" if nonnegative else "")
    a = np.asarray(x)
    if a.dtype.kind not in "iuf":
        raise TypeError(f"{owner}: {name} must be {need}, got {x!r}")
    a = a.astype(float)
    if a.shape != (6,) or not np.all(np.isfinite(a)) or (nonnegative and np.any(a < 0)):
        raise ValueError(f"{owner}: {name} must be {need}, got {x!r}")
    return a


def timeout_arg(owner: str, x) -> float:
    return real_arg(owner, "timeout", x, ge=0.0)


# ----------------------------------------------------------------- wire format
def pack_request(command: int, sample_count: int = 0) -> bytes:
    """The 8-byte request; ``command`` is a uint16, ``sample_count`` a uint32
    (0 = stream until stopped)."""
    command = int_arg("pack_request", "command", command, 0, U16)
    sample_count = int_arg("pack_request", "sample_count", sample_count, 0, U32)
    return REQUEST.pack(RDT_HEADER, command, sample_count)


def unpack_request(data: bytes) -> tuple[int, int]:
    """-> (command, sample_count); raises ValueError on a bad request."""
    if len(data) != REQUEST.size:
        raise ValueError(f"RDT request must be {REQUEST.size} bytes, got {len(data)}")
    header, command, count = REQUEST.unpack(data)
    if header != RDT_HEADER:
        raise ValueError(f"bad RDT header 0x{header:04x}")
    return command, count


@dataclass(frozen=True)
class RdtRecord:
    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]  # Fx Fy Fz Tx Ty Tz


@functools.lru_cache(maxsize=8)
def _scale(counts_per_force: float, counts_per_torque: float) -> np.ndarray:
    return np.array([counts_per_force] * 3 + [counts_per_torque] * 3)


def pack_record(r: RdtRecord) -> bytes:
    """The 36-byte record; sequences wrap modulo 2**32, ``status`` is a uint32 and
    the six counts int32 (TypeError for a non-integer or a bool, ValueError out of range)."""
    values = (r.rdt_sequence, r.ft_sequence, r.status, *r.counts)
    if len(values) != 9:
        raise ValueError(f"pack_record: counts must be 6 integers, got {r.counts!r}")
    if not all(type(v) is int for v in values):      # fast path: plain ints
        for name, v in zip(("rdt_sequence", "ft_sequence", "status", "counts"),
                           (*values[:3], values[3:])):
            for e in (v if name == "counts" else (v,)):
                if isinstance(e, bool) or not isinstance(e, numbers.Integral):
                    raise TypeError(f"pack_record: {name} must be integers, got {v!r}")
    if not 0 <= r.status <= U32:
        raise ValueError(f"pack_record: status must be an integer in 0..{U32}, got {r.status!r}")
    lo, hi = _I32
    if not all(lo <= c <= hi for c in values[3:]):
        raise ValueError(f"pack_record: counts must be integers in {lo}..{hi}, got {r.counts!r}")
    return RECORD.pack(r.rdt_sequence % SEQ_MOD, r.ft_sequence % SEQ_MOD, r.status,
                       *values[3:])


def unpack_records(data: bytes) -> list[RdtRecord]:
    """Split a datagram into records; raises ValueError unless its length is a
    positive multiple of 36 and at most :data:`MAX_DATAGRAM_SIZE`."""
    if len(data) > MAX_DATAGRAM_SIZE:
        raise ValueError(f"RDT datagram of {len(data)} bytes exceeds the protocol's maximum "
                         f"of {MAX_DATAGRAM_SIZE} ({MAX_RECORDS_PER_DATAGRAM} records)")
    if not data or len(data) % RECORD_SIZE:
        raise ValueError(f"RDT datagram of {len(data)} bytes is not a multiple of {RECORD_SIZE}")
    out = []
    for off in range(0, len(data), RECORD_SIZE):
        v = RECORD.unpack_from(data, off)
        out.append(RdtRecord(v[0], v[1], v[2], tuple(v[3:])))
    return out


@dataclass(frozen=True)
class FTCalibration:
    """Counts per unit of the sensor's calibration.

    Both factors must be finite and > 0.  In the Net F/T's calibration, "counts per
    force / torque" is the magnitude of a scale: the sign of a reading travels in the
    signed counts themselves (int32 Fx..Tz), so a negative factor has no meaning in the
    protocol (it would silently mirror every axis), and zero or a non-finite factor
    would turn every reading into inf/nan."""

    counts_per_force: float = 1e6    # counts / N
    counts_per_torque: float = 1e6   # counts / (N m)

    def __post_init__(self):
        for name in ("counts_per_force", "counts_per_torque"):
            object.__setattr__(self, name,
                               real_arg("FTCalibration", name, getattr(self, name), gt=0.0))

    @classmethod
    def from_dict(cls, d: dict) -> "FTCalibration":
        """From ``{"counts_per_force": ..., "counts_per_torque": ...}`` (numbers, or
        strings of numbers; missing keys take the defaults)."""
        def num(key):
            v = d.get(key, 1e6)
            if isinstance(v, str):
                try:
                    return float(v)
                except ValueError:
                    raise TypeError(f"FTCalibration: {key} must be a finite number > 0, "
                                    f"got {v!r}") from None
            return v
        return cls(num("counts_per_force"), num("counts_per_torque"))

    def to_wrench(self, counts) -> np.ndarray:
        c = np.asarray(counts, dtype=float)
        return np.concatenate((c[:3] / self.counts_per_force, c[3:] / self.counts_per_torque))

    def to_counts(self, wrench) -> tuple[int, ...]:
        """Wrench (6 finite values, N and N m) -> int32 counts, saturating at the int32
        range as the sensor's counts do."""
        w = wrench
        if not (type(w) is np.ndarray and w.dtype == np.float64 and w.shape == (6,)
                and math.isfinite(w.sum())):        # fast path: the emulator's 1 kHz stream
            w = vector6_arg("FTCalibration.to_counts", "wrench", wrench)
        lo, hi = _I32
        return tuple(lo if c < lo else hi if c > hi else int(c)
                     for c in np.rint(w * _scale(self.counts_per_force,
                                                 self.counts_per_torque)).tolist())
