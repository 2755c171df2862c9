"""ATI Net F/T force/torque sensor, RDT (Raw Data Transfer) over UDP.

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
(:data:`MAX_DATAGRAM_SIZE`, 1819 records = 65484 bytes).  The client reads one
byte more than that, so a larger datagram is recognised instead of being parsed
from a truncated part: it is dropped and counted in ``stats.oversize``.  A datagram
whose length is not a positive whole number of records is dropped and counted in
``stats.malformed``.  The two counters never count the same datagram.

Packet loss is computed from gaps in rdt_sequence (uint32, wraps).  A
background thread receives datagrams, timestamps each sample with a pluggable
clock (monotonic ns by default, a sim clock's ``now_ns`` in simulation) and
appends it to a bounded buffer.

Sequence discontinuities: a record more than ``resync_gap`` ahead of the last
one, or behind it, does not fit the stream.  It is held back as a candidate;
if the next record follows it (within ``resync_gap``) the stream has really
moved -- a sensor restart (sequence behind: ``stats.restarts``) or a jump
(ahead: ``stats.jumps``) -- and both are delivered; otherwise it was a stray
record (``stats.stray``) or a late one (``stats.out_of_order``) and is dropped.
So one bad record never stops the good ones, and :meth:`NetFT.latest` never
stays at a bad value.  :meth:`NetFT.age_s` says how old the newest sample is.
"""

from __future__ import annotations

import math
import numbers
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

RDT_PORT = 49152
RDT_HEADER = 0x1234
CMD_STOP = 0x0000
CMD_START_REALTIME = 0x0002
CMD_SET_BIAS = 0x0042
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">IIIiiiiii")
RECORD_SIZE = RECORD.size  # 36
_SEQ_MOD = 1 << 32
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
_STOP_JOIN_S = 5.0   # how long stop() waits for the reader thread
_U16, _U32 = (1 << 16) - 1, _SEQ_MOD - 1
_I32 = (-(1 << 31), (1 << 31) - 1)


class NetFTError(RuntimeError):
    pass


# ------------------------------------------------------------ argument checks
def _int_arg(owner: str, name: str, x, lo: int, hi: int | None = None) -> int:
    """``x`` as an int in ``lo..hi``; TypeError unless an integer (bool is not one),
    ValueError outside the range; both messages name ``owner``'s parameter ``name``."""
    need = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{owner}: {name} must be {need}, got {x!r}")
    if x < lo or (hi is not None and x > hi):
        raise ValueError(f"{owner}: {name} must be {need}, got {x!r}")
    return int(x)


def _real_arg(owner: str, name: str, x, *, gt: float | None = None, ge: float | None = None,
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


def _vector6_arg(owner: str, name: str, x, *, nonnegative: bool = False) -> np.ndarray:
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


def _timeout_arg(owner: str, x) -> float:
    return _real_arg(owner, "timeout", x, ge=0.0)


# ----------------------------------------------------------------- wire format
def pack_request(command: int, sample_count: int = 0) -> bytes:
    """The 8-byte request; ``command`` is a uint16, ``sample_count`` a uint32
    (0 = stream until stopped)."""
    command = _int_arg("pack_request", "command", command, 0, _U16)
    sample_count = _int_arg("pack_request", "sample_count", sample_count, 0, _U32)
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
    if not 0 <= r.status <= _U32:
        raise ValueError(f"pack_record: status must be an integer in 0..{_U32}, got {r.status!r}")
    lo, hi = _I32
    if not all(lo <= c <= hi for c in values[3:]):
        raise ValueError(f"pack_record: counts must be integers in {lo}..{hi}, got {r.counts!r}")
    return RECORD.pack(r.rdt_sequence % _SEQ_MOD, r.ft_sequence % _SEQ_MOD, r.status,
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
                               _real_arg("FTCalibration", name, getattr(self, name), gt=0.0))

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
        w = _vector6_arg("FTCalibration.to_counts", "wrench", wrench)
        scale = np.array([self.counts_per_force] * 3 + [self.counts_per_torque] * 3)
        c = np.clip(np.rint(w * scale), -(1 << 31), (1 << 31) - 1).astype(np.int64)
        return tuple(int(x) for x in c)


@dataclass(frozen=True)
class FTSample:
    t_ns: int
    rdt_sequence: int
    ft_sequence: int
    status: int
    wrench: np.ndarray  # (6,) Fx Fy Fz [N], Tx Ty Tz [N m]


@dataclass
class FTStats:
    datagrams: int = 0
    samples: int = 0
    lost: int = 0            # rdt_sequence numbers skipped
    out_of_order: int = 0    # duplicates or older than the last one
    malformed: int = 0       # datagrams of a bad length (not a positive multiple of 36 bytes)
    oversize: int = 0        # datagrams longer than MAX_DATAGRAM_SIZE (dropped, not in malformed)
    foreign: int = 0         # datagrams from another address
    buffer_overflow: int = 0  # oldest samples dropped from the bounded buffer
    status_errors: int = 0   # samples with a non-zero status word
    callback_errors: int = 0  # exceptions raised by on_sample
    stray: int = 0           # records far off the stream that nothing followed (dropped)
    restarts: int = 0        # resynchronised onto a sequence behind the old one (sensor restart)
    jumps: int = 0           # resynchronised onto a sequence far ahead of the old one


class NetFT:
    """Net F/T RDT client.

    :param host: sensor address; :param port: RDT port (49152), 1..65535.
    :param calibration: an :class:`FTCalibration`.
    :param buffer_size: samples kept for :meth:`read_samples` (>= 1).
    :param time_ns: sample timestamp clock.
    :param on_sample: called from the reader thread for every sample (e.g. a
        recorder), before the sample is counted and buffered; must be quick and
        thread safe; exceptions are counted in ``stats.callback_errors``.
    :param local_address: (host, port) to bind, port 0..65535 (0: any free one).
    :param recv_timeout_s: the reader's receive timeout, in (0, 5] s: > 0 because 0
        would make the socket non-blocking, <= 5 s because that is how long
        :meth:`stop` waits for the reader to notice it.
    :param resync_gap: largest sequence step still taken as the same stream,
        1..2**31-1.

    Bad arguments raise TypeError (not a number, or a bool) or ValueError (out of
    range, non-finite), naming the parameter.
    """

    def __init__(self, host: str, port: int = RDT_PORT, *,
                 calibration: FTCalibration = FTCalibration(), buffer_size: int = 10000,
                 time_ns: Callable[[], int] = time.monotonic_ns,
                 on_sample: Callable[[FTSample], None] | None = None,
                 local_address: tuple[str, int] | None = None, recv_timeout_s: float = 0.05,
                 resync_gap: int = 1000):
        who = "NetFT"
        if not isinstance(host, str) or not host:
            raise TypeError(f"{who}: host must be a non-empty string, got {host!r}")
        port = _int_arg(who, "port", port, 1, 65535)
        if not isinstance(calibration, FTCalibration):
            raise TypeError(f"{who}: calibration must be an FTCalibration, got {calibration!r}")
        buffer_size = _int_arg(who, "buffer_size", buffer_size, 1)
        if not callable(time_ns):
            raise TypeError(f"{who}: time_ns must be callable, got {time_ns!r}")
        if on_sample is not None and not callable(on_sample):
            raise TypeError(f"{who}: on_sample must be callable or None, got {on_sample!r}")
        if local_address is not None:
            if (not isinstance(local_address, tuple) or len(local_address) != 2
                    or not isinstance(local_address[0], str)):
                raise TypeError(f"{who}: local_address must be a (host, port) tuple, "
                                f"got {local_address!r}")
            local_address = (local_address[0],
                             _int_arg(who, "local_address port", local_address[1], 0, 65535))
        self._recv_timeout = _real_arg(who, "recv_timeout_s", recv_timeout_s, gt=0.0,
                                       le=_STOP_JOIN_S)
        self.resync_gap = _int_arg(who, "resync_gap", resync_gap, 1, _SEQ_MOD // 2 - 1)
        self._candidate: FTSample | None = None
        self._candidate_counter = ""
        self._start_ns: int | None = None
        self.address = (host, port)
        self.calibration = calibration
        self.time_ns = time_ns
        self.on_sample = on_sample
        self.stats = FTStats()
        self._buf: deque[FTSample] = deque(maxlen=buffer_size)
        self._cond = threading.Condition()
        self._latest: FTSample | None = None
        self._last_seq: int | None = None
        self._local = local_address or (("127.0.0.1", 0) if host.startswith("127.") else ("", 0))
        self._rx: memoryview | None = None   # receive buffer, RECV_BUFFER_SIZE bytes
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._peer_ip = host

    # -------------------------------------------------------------- lifecycle
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, sample_count: int = 0, reader: bool = True) -> None:
        """Open the socket, start the reader thread, request high-speed
        real-time streaming (``sample_count`` 0 = until stopped).  Without
        ``reader`` (lock-step simulation) datagrams are received in the
        caller's thread by :meth:`wait_for_samples`, with no thread hand-off."""
        sample_count = _int_arg("NetFT.start", "sample_count", sample_count, 0, _U32)
        if self.running:
            raise NetFTError("already streaming")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            sock.bind(self._local)
            sock.settimeout(self._recv_timeout)
        except OSError:
            sock.close()
            raise
        self._peer_ip = socket.gethostbyname(self.address[0])
        self._sock = sock
        self._rx = memoryview(bytearray(RECV_BUFFER_SIZE))
        self._stop.clear()
        self._error = None
        self._last_seq = None
        self._candidate = None
        self._start_ns = self.time_ns()
        if reader:
            self._thread = threading.Thread(target=self._reader, name="netft-reader",
                                            daemon=True)
            self._thread.start()
        self._send(CMD_START_REALTIME, sample_count)

    def stop(self) -> None:
        """Request stop, end the reader thread, close the socket.  Idempotent."""
        if self._sock is None:
            return
        try:
            self._send(CMD_STOP, 0)
        except OSError:
            pass
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=_STOP_JOIN_S)
        self._sock.close()
        self._sock = None
        self._thread = None
        with self._cond:
            self._cond.notify_all()

    def bias(self) -> None:
        """Software bias (tare) in the sensor: following readings are relative
        to the current one."""
        self._send(CMD_SET_BIAS, 0)

    def __enter__(self) -> "NetFT":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ---------------------------------------------------------------- reading
    def latest(self) -> FTSample | None:
        return self._latest

    def age_s(self) -> float | None:
        """Age of the newest sample [s] on the client's clock (since :meth:`start`
        while none has arrived); None before :meth:`start`."""
        s = self._latest
        t = s.t_ns if s is not None else self._start_ns
        return None if t is None else (self.time_ns() - t) * 1e-9

    def read_samples(self, max_n: int | None = None) -> list[FTSample]:
        """Remove and return buffered samples (oldest first), at most ``max_n`` (>= 0)."""
        if max_n is not None:
            max_n = _int_arg("NetFT.read_samples", "max_n", max_n, 0)
        with self._cond:
            n = len(self._buf) if max_n is None else min(max_n, len(self._buf))
            return [self._buf.popleft() for _ in range(n)]

    def wait_for_samples(self, total: int, timeout: float = 2.0) -> bool:
        """Block until ``stats.samples >= total`` (cumulative); False on timeout
        (``timeout`` finite, >= 0 s)."""
        total = _int_arg("NetFT.wait_for_samples", "total", total, 0)
        deadline = time.monotonic() + _timeout_arg("NetFT.wait_for_samples", timeout)
        if self._thread is None and self._sock is not None:     # no reader: receive here
            sock, rx = self._sock, self._rx
            while self.stats.samples < total:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                try:
                    n, addr = sock.recvfrom_into(rx)
                except socket.timeout:
                    continue
                self._handle(rx[:n], addr)
            return True
        with self._cond:
            while self.stats.samples < total:
                left = deadline - time.monotonic()
                if left <= 0 or (self._sock is None):
                    return self.stats.samples >= total
                self._cond.wait(left)
            return True

    # -------------------------------------------------------------- internals
    def _send(self, command: int, count: int) -> None:
        if self._sock is None:
            raise NetFTError("not started")
        self._sock.sendto(pack_request(command, count), self.address)

    def _reader(self) -> None:
        sock, rx = self._sock, self._rx
        assert sock is not None and rx is not None
        try:
            while not self._stop.is_set():
                try:
                    n, addr = sock.recvfrom_into(rx)
                except socket.timeout:
                    continue
                except OSError:
                    if self._stop.is_set():
                        return
                    raise
                self._handle(rx[:n], addr)
        except BaseException as e:  # noqa: BLE001 - surfaced through .error
            self._error = e

    def _sequence(self, s: FTSample) -> list[FTSample]:
        """The samples ``s`` lets through (0, 1, or 2 with a confirmed candidate)."""
        st, gap = self.stats, self.resync_gap
        seq = s.rdt_sequence
        if self._last_seq is None:
            self._last_seq = seq
            return [s]
        d = (seq - self._last_seq) % _SEQ_MOD
        if d == 0:                                   # duplicate
            st.out_of_order += 1
            return []
        if d <= gap:                                 # the stream goes on
            st.lost += d - 1
            self._last_seq = seq
            self._candidate = None  # (it was counted as late or stray when it came)
            return [s]
        c = self._candidate
        if c is not None and 1 <= (seq - c.rdt_sequence) % _SEQ_MOD <= gap:
            # two records agree on a new stream: resynchronise onto it, deliver both
            setattr(st, self._candidate_counter, getattr(st, self._candidate_counter) - 1)
            behind = (self._last_seq - c.rdt_sequence) % _SEQ_MOD < _SEQ_MOD // 2
            if behind:
                st.restarts += 1
            else:
                st.jumps += 1
            st.lost += (seq - c.rdt_sequence) % _SEQ_MOD - 1
            self._last_seq = seq
            self._candidate = None
            return [c, s]
        # off the stream: late (a little behind) or stray (far off); held as candidate
        late = _SEQ_MOD - d <= gap
        self._candidate_counter = "out_of_order" if late else "stray"
        setattr(st, self._candidate_counter, getattr(st, self._candidate_counter) + 1)
        self._candidate = s
        return []

    @property
    def error(self) -> BaseException | None:
        """Exception that ended the reader thread, if any."""
        return self._error

    def _handle(self, data, addr) -> None:
        """One received datagram (bytes or a memoryview of the receive buffer, at most
        RECV_BUFFER_SIZE long: a longer datagram arrives cut to that size)."""
        st = self.stats
        t_ns = self.time_ns()
        if addr[1] != self.address[1] or addr[0] != self._peer_ip:
            st.foreign += 1
            return
        if len(data) > MAX_DATAGRAM_SIZE:   # larger than the protocol allows: never parse
            st.oversize += 1                # the part that fitted the buffer
            return
        try:
            records = unpack_records(data)
        except ValueError:
            st.malformed += 1
            return
        st.datagrams += 1
        cal = self.calibration
        new = []
        for r in records:
            sample = FTSample(t_ns, r.rdt_sequence, r.ft_sequence, r.status,
                              cal.to_wrench(r.counts))
            new.extend(self._sequence(sample))
        for s in new:
            if s.status:
                st.status_errors += 1
        if not new:
            return
        if self.on_sample is not None:  # before waiters are woken: counted => delivered
            for s in new:
                try:
                    self.on_sample(s)
                except Exception:  # noqa: BLE001 - a bad callback must not stop the reader
                    st.callback_errors += 1
        with self._cond:
            for s in new:
                if len(self._buf) == self._buf.maxlen:
                    st.buffer_overflow += 1
                self._buf.append(s)
            st.samples += len(new)
            self._latest = new[-1]
            self._cond.notify_all()

