"""ATI Net F/T force/torque sensor client: RDT over UDP (the wire format is
drivers.rdt_protocol).

Datagrams: the wire format bounds them (drivers.rdt_protocol.MAX_DATAGRAM_SIZE).  The client
reads one byte more than that, so a larger datagram is recognised instead of being parsed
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
stays at a bad value.

Time: an RDT record carries no sensor timestamp (rdt_sequence, ft_sequence, status and
counts only), so every time here is the client's receive time.  :meth:`NetFT.age_s` is
how long the client has heard nothing usable (a lossy or dead link makes it grow;
:func:`check_sample_age` turns that into a :class:`~drivers.faults.StaleSensorFault`);
:meth:`NetFT.start_latency_s` is the one latency the client can measure, from its start
request to the first sample: the link's round trip plus up to one sensor period.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .faults import DriveFault, StaleSensorFault
from .rdt_protocol import (CMD_SET_BIAS, CMD_START_REALTIME, CMD_STOP, MAX_DATAGRAM_SIZE,
                           RDT_PORT, RECV_BUFFER_SIZE, SEQ_MOD, U32, FTCalibration, int_arg,
                           pack_request, real_arg, timeout_arg, unpack_records)

_STOP_JOIN_S = 5.0   # how long stop() waits for the reader thread

class NetFTError(RuntimeError):
    pass


def _raise(fault: DriveFault) -> None:
    raise fault


def check_sample_age(ft, max_age_s: float, trip: Callable[[DriveFault], None] = _raise
                     ) -> float | None:
    """The rig's F/T watchdog: if ``ft.age_s()`` exceeds ``max_age_s`` (rig.ft_max_age_s),
    hand a :class:`StaleSensorFault` to ``trip`` (a drive bus's ``trip`` puts the drives in
    the safe state first, then raises it; by default it is raised).  -> the age."""
    age = ft.age_s()      # a silent sensor must stop the arm, not feed it stale forces
    if age is not None and age > max_age_s:
        trip(StaleSensorFault(f"newest F/T sample is {age:.3f} s old "
                              f"(rig.ft_max_age_s {max_age_s:g} s)",
                              safe_state_reached=None if trip is _raise else True))
    return age


# ------------------------------------------------------------ argument checks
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
        port = int_arg(who, "port", port, 1, 65535)
        if not isinstance(calibration, FTCalibration):
            raise TypeError(f"{who}: calibration must be an FTCalibration, got {calibration!r}")
        buffer_size = int_arg(who, "buffer_size", buffer_size, 1)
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
                             int_arg(who, "local_address port", local_address[1], 0, 65535))
        self._recv_timeout = real_arg(who, "recv_timeout_s", recv_timeout_s, gt=0.0,
                                       le=_STOP_JOIN_S)
        self.resync_gap = int_arg(who, "resync_gap", resync_gap, 1, SEQ_MOD // 2 - 1)
        self._candidate: FTSample | None = None
        self._candidate_counter = ""
        self._start_ns: int | None = None
        self._first_ns: int | None = None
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
        sample_count = int_arg("NetFT.start", "sample_count", sample_count, 0, U32)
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
        self._first_ns = None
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

    @property
    def lost(self) -> int:
        """Records lost on the way (rdt_sequence gaps; a gap shows once the record after
        it arrives)."""
        return self.stats.lost

    @property
    def started_ns(self) -> int | None:
        """The client's clock when the last start request was sent (None: never)."""
        return self._start_ns

    def start_latency_s(self) -> float | None:
        """From the last start request to the first sample after it [s] (None: none yet)."""
        f, t0 = self._first_ns, self._start_ns
        return None if f is None or t0 is None else (f - t0) * 1e-9

    def age_s(self) -> float | None:
        """Age of the newest sample [s] on the client's clock (since :meth:`start`
        while none has arrived); None before :meth:`start`."""
        s = self._latest
        t = s.t_ns if s is not None else self._start_ns
        return None if t is None else (self.time_ns() - t) * 1e-9

    def read_samples(self, max_n: int | None = None) -> list[FTSample]:
        """Remove and return buffered samples (oldest first), at most ``max_n`` (>= 0)."""
        if max_n is not None:
            max_n = int_arg("NetFT.read_samples", "max_n", max_n, 0)
        with self._cond:
            n = len(self._buf) if max_n is None else min(max_n, len(self._buf))
            return [self._buf.popleft() for _ in range(n)]

    def wait_for_samples(self, total: int, timeout: float = 2.0) -> bool:
        """Block until ``stats.samples >= total`` (cumulative); False on timeout
        (``timeout`` finite, >= 0 s)."""
        total = int_arg("NetFT.wait_for_samples", "total", total, 0)
        deadline = time.monotonic() + timeout_arg("NetFT.wait_for_samples", timeout)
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
        d = (seq - self._last_seq) % SEQ_MOD
        if d == 0:                                   # duplicate
            st.out_of_order += 1
            return []
        if d <= gap:                                 # the stream goes on
            st.lost += d - 1
            self._last_seq = seq
            self._candidate = None  # (it was counted as late or stray when it came)
            return [s]
        c = self._candidate
        if c is not None and 1 <= (seq - c.rdt_sequence) % SEQ_MOD <= gap:
            # two records agree on a new stream: resynchronise onto it, deliver both
            setattr(st, self._candidate_counter, getattr(st, self._candidate_counter) - 1)
            behind = (self._last_seq - c.rdt_sequence) % SEQ_MOD < SEQ_MOD // 2
            if behind:
                st.restarts += 1
            else:
                st.jumps += 1
            st.lost += (seq - c.rdt_sequence) % SEQ_MOD - 1
            self._last_seq = seq
            self._candidate = None
            return [c, s]
        # off the stream: late (a little behind) or stray (far off); held as candidate
        late = SEQ_MOD - d <= gap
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
            if self._first_ns is None:
                self._first_ns = t_ns
            self._latest = new[-1]
            self._cond.notify_all()

