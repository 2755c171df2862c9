"""ATI Net F/T force/torque sensor, RDT (Raw Data Transfer) over UDP.

Request (host -> sensor port 49152), 8 bytes ``>HHI``: header 0x1234, command,
sample count (0 = infinite).  Commands: 0x0000 stop streaming, 0x0002 start
high-speed real-time streaming, 0x0042 set software bias (the sensor subtracts
its current reading from all following ones).

Record (sensor -> host), 36 bytes ``>IIIiiiiii``: rdt_sequence, ft_sequence,
status, Fx, Fy, Fz, Tx, Ty, Tz in counts; a datagram may hold several records.
Counts are converted with the configured counts per force / torque (defaults
1e6 counts/N and 1e6 counts/(N m), the Net F/T defaults; read the real values
from the sensor's calibration page).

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


class NetFTError(RuntimeError):
    pass


def pack_request(command: int, sample_count: int = 0) -> bytes:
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
    return RECORD.pack(r.rdt_sequence % _SEQ_MOD, r.ft_sequence % _SEQ_MOD, r.status, *r.counts)


def unpack_records(data: bytes) -> list[RdtRecord]:
    """Split a datagram into records; raises ValueError unless its length is a
    positive multiple of 36."""
    if not data or len(data) % RECORD_SIZE:
        raise ValueError(f"RDT datagram of {len(data)} bytes is not a multiple of {RECORD_SIZE}")
    out = []
    for off in range(0, len(data), RECORD_SIZE):
        v = RECORD.unpack_from(data, off)
        out.append(RdtRecord(v[0], v[1], v[2], tuple(v[3:])))
    return out


@dataclass(frozen=True)
class FTCalibration:
    counts_per_force: float = 1e6    # counts / N
    counts_per_torque: float = 1e6   # counts / (N m)

    @classmethod
    def from_dict(cls, d: dict) -> "FTCalibration":
        return cls(float(d.get("counts_per_force", 1e6)), float(d.get("counts_per_torque", 1e6)))

    def to_wrench(self, counts) -> np.ndarray:
        c = np.asarray(counts, dtype=float)
        return np.concatenate((c[:3] / self.counts_per_force, c[3:] / self.counts_per_torque))

    def to_counts(self, wrench) -> tuple[int, ...]:
        w = np.asarray(wrench, dtype=float)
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
    malformed: int = 0       # datagrams of a bad length
    foreign: int = 0         # datagrams from another address
    buffer_overflow: int = 0  # oldest samples dropped from the bounded buffer
    status_errors: int = 0   # samples with a non-zero status word
    callback_errors: int = 0  # exceptions raised by on_sample
    stray: int = 0           # records far off the stream that nothing followed (dropped)
    restarts: int = 0        # resynchronised onto a sequence behind the old one (sensor restart)
    jumps: int = 0           # resynchronised onto a sequence far ahead of the old one


class NetFT:
    """Net F/T RDT client.

    :param host: sensor address; :param port: RDT port (49152).
    :param time_ns: sample timestamp clock.
    :param on_sample: called from the reader thread for every sample (e.g. a
        recorder), before the sample is counted and buffered; must be quick and
        thread safe; exceptions are counted in ``stats.callback_errors``.
    """

    def __init__(self, host: str, port: int = RDT_PORT, *,
                 calibration: FTCalibration = FTCalibration(), buffer_size: int = 10000,
                 time_ns: Callable[[], int] = time.monotonic_ns,
                 on_sample: Callable[[FTSample], None] | None = None,
                 local_address: tuple[str, int] | None = None, recv_timeout_s: float = 0.05,
                 resync_gap: int = 1000):
        if not 1 <= int(resync_gap) < _SEQ_MOD // 2:
            raise ValueError(f"resync_gap must be in 1..{_SEQ_MOD // 2 - 1}, got {resync_gap}")
        self.resync_gap = int(resync_gap)
        self._candidate: FTSample | None = None
        self._candidate_counter = ""
        self._start_ns: int | None = None
        self.address = (host, int(port))
        self.calibration = calibration
        self.time_ns = time_ns
        self.on_sample = on_sample
        self.stats = FTStats()
        self._buf: deque[FTSample] = deque(maxlen=int(buffer_size))
        self._cond = threading.Condition()
        self._latest: FTSample | None = None
        self._last_seq: int | None = None
        self._local = local_address or (("127.0.0.1", 0) if host.startswith("127.") else ("", 0))
        self._recv_timeout = recv_timeout_s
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
            self._thread.join(timeout=5.0)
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
        """Remove and return buffered samples (oldest first)."""
        with self._cond:
            n = len(self._buf) if max_n is None else min(max_n, len(self._buf))
            return [self._buf.popleft() for _ in range(n)]

    def wait_for_samples(self, total: int, timeout: float = 2.0) -> bool:
        """Block until ``stats.samples >= total`` (cumulative); False on timeout."""
        deadline = time.monotonic() + timeout
        if self._thread is None and self._sock is not None:     # no reader: receive here
            sock = self._sock
            while self.stats.samples < total:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                try:
                    data, addr = sock.recvfrom(4096)
                except socket.timeout:
                    continue
                self._handle(data, addr)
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
        sock = self._sock
        assert sock is not None
        try:
            while not self._stop.is_set():
                try:
                    data, addr = sock.recvfrom(4096)
                except socket.timeout:
                    continue
                except OSError:
                    if self._stop.is_set():
                        return
                    raise
                self._handle(data, addr)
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

    def _handle(self, data: bytes, addr) -> None:
        st = self.stats
        t_ns = self.time_ns()
        if addr[1] != self.address[1] or addr[0] != self._peer_ip:
            st.foreign += 1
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

