"""Emulated ATI Net F/T on UDP (loopback by default, ephemeral port).

Streams ``wrench_source() + sensor_bias + noise`` (seeded Gaussian) minus the
software bias, in counts, as RDT records.  Honours start (0x0002, with sample
count), stop (0x0000) and set-bias (0x0042).  Emission is lock-step by default
(:meth:`AtiEmulator.emit`, e.g. as an :class:`~drivers.emulators.EmulatedRig`
step callback) or free-running at ``rate_hz`` in its own thread.  Packet drops
are injected by skipping rdt_sequence numbers: exactly (:meth:`AtiEmulator.drop_next`,
``drop_every``) or as a link would (:meth:`AtiEmulator.set_link`: a seeded loss fraction
and a delay with jitter, drawn per datagram by :class:`drivers.link_impairment.ImpairedSender`;
delayed datagrams leave in order when due, without holding up the stream).  Counters:
``sent`` (left the socket), ``dropped`` (never sent: injected or lost), ``delayed``.
``python -m drivers.ati_emulator_proc`` runs one as a process.

Bad arguments raise TypeError (not a number, or a bool) or ValueError (out of range,
non-finite), naming the parameter.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Callable

import numpy as np

from .link_impairment import ImpairedSender, Impairment
from .rdt_protocol import (CMD_SET_BIAS, CMD_START_REALTIME, CMD_STOP, SEQ_MOD, U16,
                           FTCalibration, RdtRecord, int_arg, pack_record, real_arg, timeout_arg,
                           unpack_request, vector6_arg)

_SEQ_MAX = SEQ_MOD - 1


class AtiEmulator:
    """:param wrench_source: callable -> the true wrench (6 values, N and N m).
    :param noise_std: Gaussian noise std per axis (a number or 6), finite, >= 0.
    :param sensor_bias: constant offset (6 finite values).
    :param seed: noise seed, an integer >= 0.
    :param port: UDP port to bind, 0..65535 (0: a free one).
    :param rate_hz: free-running emission rate, finite and > 0 (None: lock-step).
    :param first_rdt_sequence: 0..2**32-1.
    :param loss, delay_s, jitter_s: the link's initial :class:`Impairment`.
    :param time_ns: the clock delays are on, integer ns (monotonic; a sim clock's
        ``now_ns``: lock-step delays, released by :meth:`emit`).
    """

    def __init__(self, wrench_source: Callable[[], np.ndarray], *,
                 noise_std: float | np.ndarray = 0.0, sensor_bias: np.ndarray | None = None,
                 seed: int = 0, calibration: FTCalibration = FTCalibration(),
                 host: str = "127.0.0.1", port: int = 0, rate_hz: float | None = None,
                 first_rdt_sequence: int = 1, loss: float = 0.0, delay_s: float = 0.0,
                 jitter_s: float = 0.0, time_ns: Callable[[], int] = time.monotonic_ns):
        who = "AtiEmulator"
        if not callable(wrench_source):
            raise TypeError(f"{who}: wrench_source must be callable, got {wrench_source!r}")
        noise = np.asarray(noise_std)
        if noise.ndim == 0 and noise.dtype.kind in "iuf":
            noise = np.full(6, noise, dtype=float)
        self.noise_std = vector6_arg(who, "noise_std", noise, nonnegative=True)
        self.sensor_bias = (np.zeros(6) if sensor_bias is None
                            else vector6_arg(who, "sensor_bias", sensor_bias))
        seed = int_arg(who, "seed", seed, 0)
        if not isinstance(calibration, FTCalibration):
            raise TypeError(f"{who}: calibration must be an FTCalibration, got {calibration!r}")
        if not isinstance(host, str) or not host:
            raise TypeError(f"{who}: host must be a non-empty string, got {host!r}")
        port = int_arg(who, "port", port, 0, 65535)
        if rate_hz is not None:
            rate_hz = real_arg(who, "rate_hz", rate_hz, gt=0.0)
        first_rdt_sequence = int_arg(who, "first_rdt_sequence", first_rdt_sequence, 0, _SEQ_MAX)
        link = Impairment(loss, delay_s, jitter_s)
        self.wrench_source = wrench_source
        self.calibration = calibration
        self.rate_hz = rate_hz
        self._rng = np.random.default_rng(seed)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.settimeout(0.05)
        self.address: tuple[str, int] = self._sock.getsockname()
        self._net = ImpairedSender(self._sock.sendto, seed, link, time_ns)
        self._lock = threading.Condition()
        self._client: tuple[str, int] | None = None
        self._streaming = False
        self._remaining = 0          # 0: infinite
        self._tare = np.zeros(6)
        self._rdt_seq = first_rdt_sequence
        self._ft_seq = 0
        self._drop_next = 0
        self._drop_every: int | None = None
        self.commands: list[tuple[int, int]] = []
        self._injected = 0           # drops by drop_next / drop_every
        self.bad_requests = 0
        self._stop = threading.Event()
        self._cmd_thread = threading.Thread(target=self._command_loop, name="ati-emu-cmd",
                                            daemon=True)
        self._cmd_thread.start()
        self._stream_thread = None
        if rate_hz is not None:
            self._stream_thread = threading.Thread(target=self._stream_loop,
                                                   name="ati-emu-stream", daemon=True)
            self._stream_thread.start()

    # -------------------------------------------------------------- control
    @property
    def streaming(self) -> bool:
        return self._streaming

    @property
    def drop_every(self) -> int | None:
        """Drop every packet whose rdt_sequence is a multiple of this (>= 1); None: off."""
        return self._drop_every

    @drop_every.setter
    def drop_every(self, n: int | None) -> None:
        self._drop_every = None if n is None else int_arg("AtiEmulator", "drop_every", n, 1)

    @property
    def sent(self) -> int:
        return self._net.sent

    @property
    def dropped(self) -> int:
        return self._injected + self._net.dropped

    @property
    def delayed(self) -> int:
        return self._net.delayed

    @property
    def ft_sequence(self) -> int:
        """The sensor's sample counter: the sample being made (in ``wrench_source``) or
        the last one made; it counts dropped samples too."""
        return self._ft_seq

    @property
    def link(self) -> Impairment:
        return self._net.impairment

    def set_link(self, loss: float | None = None, delay_s: float | None = None,
                 jitter_s: float | None = None) -> Impairment:
        """Change the link's loss fraction (0..1), delay and jitter (0..10 s) while it
        runs; None keeps a value.  Bad values raise naming the field, changing nothing."""
        old = self._net.impairment
        new = Impairment(old.loss if loss is None else loss,
                         old.delay_s if delay_s is None else delay_s,
                         old.jitter_s if jitter_s is None else jitter_s)
        self._net.impairment = new
        return new

    def wait_link_empty(self, timeout: float = 2.0) -> bool:
        """Wait until every delayed datagram has left (free-running: the stream thread
        sends them; lock-step: :meth:`emit` does); False on timeout (``timeout`` >= 0 s)."""
        return self._net.wait_empty(timeout)

    def counters(self) -> dict:
        """Plain numbers for a control reply: the link's counters
        (:meth:`ImpairedSender.snapshot`, ``dropped`` including the injected drops), the
        next rdt_sequence, the last ft_sequence, streaming, requests processed, and the
        link's settings."""
        link = self._net.impairment
        with self._lock:
            net = self._net.snapshot()          # sent + pending = delayed, at one instant
            return {**net, "dropped": self._injected + net["dropped"],
                    "next_rdt_sequence": self._rdt_seq, "ft_sequence": self._ft_seq,
                    "streaming": self._streaming, "commands": len(self.commands),
                    "loss": link.loss, "delay_s": link.delay_s, "jitter_s": link.jitter_s}

    def drop_next(self, k: int = 1) -> None:
        """Skip the next ``k`` (>= 0) rdt_sequence numbers (those packets are not sent)."""
        k = int_arg("AtiEmulator.drop_next", "k", k, 0)
        with self._lock:
            self._drop_next += k

    def restart(self, first_rdt_sequence: int = 1) -> None:
        """A sensor reboot as the client sees it: both sequences start over."""
        seq = int_arg("AtiEmulator.restart", "first_rdt_sequence", first_rdt_sequence, 0,
                       _SEQ_MAX)
        with self._lock:
            self._rdt_seq = seq
            self._ft_seq = 0

    def send_stray(self, rdt_sequence: int, wrench=(0.0,) * 6) -> None:
        """One record with an arbitrary rdt_sequence (a corrupted or foreign-stream
        record), outside the emulator's own sequence (``rdt_sequence`` 0..2**32-1)."""
        rdt_sequence = int_arg("AtiEmulator.send_stray", "rdt_sequence", rdt_sequence, 0,
                                _SEQ_MAX)
        counts = self.calibration.to_counts(wrench)
        with self._lock:
            client = self._client
        if client is None:
            raise RuntimeError("no client has started streaming")
        rec = RdtRecord(rdt_sequence, 0, 0, counts)
        self._sock.sendto(pack_record(rec), client)

    def wait_streaming(self, streaming: bool = True, timeout: float = 2.0) -> bool:
        """Wait until a start (or stop) request has been processed (``timeout`` >= 0 s)."""
        timeout = timeout_arg("AtiEmulator.wait_streaming", timeout)
        with self._lock:
            return self._lock.wait_for(lambda: self._streaming == streaming, timeout)

    def wait_for_command(self, command: int, n: int = 1, timeout: float = 2.0) -> bool:
        """Wait until ``n`` (>= 1) requests with ``command`` (uint16) have been
        processed (``timeout`` >= 0 s)."""
        who = "AtiEmulator.wait_for_command"
        command = int_arg(who, "command", command, 0, U16)
        n = int_arg(who, "n", n, 1)
        timeout = timeout_arg(who, timeout)
        with self._lock:
            return self._lock.wait_for(
                lambda: sum(1 for c, _ in self.commands if c == command) >= n, timeout)

    def close(self) -> None:
        self._stop.set()
        self._cmd_thread.join(timeout=2.0)
        if self._stream_thread is not None:
            self._stream_thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> "AtiEmulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------- emission
    def reading(self) -> np.ndarray:
        """What the sensor measures now (before the software bias)."""
        noise = self._rng.standard_normal(6) * self.noise_std
        return np.asarray(self.wrench_source(), dtype=float) + self.sensor_bias + noise

    def emit(self, n: int = 1) -> int:
        """Produce ``n`` (>= 0) samples (if streaming); returns the datagrams not dropped
        (sent, or queued by the link's delay).  First sends the delayed ones now due."""
        n = int_arg("AtiEmulator.emit", "n", n, 0)
        self._net.pump()
        sent = 0
        for _ in range(n):
            with self._lock:
                if not self._streaming or self._client is None:
                    return sent
                seq = self._rdt_seq
                self._rdt_seq = (self._rdt_seq + 1) % (1 << 32)
                self._ft_seq = (self._ft_seq + 1) % (1 << 32)
                every = self._drop_every
                drop = self._drop_next > 0 or (every is not None and seq % every == 0)
                if self._drop_next > 0:
                    self._drop_next -= 1
                w = self.reading() - self._tare
                rec = RdtRecord(seq, self._ft_seq, 0, self.calibration.to_counts(w))
                client = self._client
                if self._remaining:
                    self._remaining -= 1
                    if self._remaining == 0:
                        self._streaming = False
                        self._lock.notify_all()
            if drop:
                self._injected += 1
                continue
            sent += self._net.submit(pack_record(rec), client)
        return sent

    # ------------------------------------------------------------- threads
    def _command_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(64)
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                cmd, count = unpack_request(data)
            except ValueError:
                self.bad_requests += 1
                continue
            with self._lock:
                if cmd == CMD_START_REALTIME:
                    self._client = addr
                    self._remaining = count
                    self._streaming = True
                elif cmd == CMD_STOP:
                    self._streaming = False
                elif cmd == CMD_SET_BIAS:
                    self._tare = self.reading()
                else:
                    self.bad_requests += 1
                self.commands.append((cmd, count))
                self._lock.notify_all()

    def _stream_loop(self) -> None:
        period = 1.0 / float(self.rate_hz)
        nxt = time.monotonic()
        while not self._stop.is_set():
            nxt += period
            self.emit(1)
            while True:            # until the next sample, send the delayed ones when due
                wait = nxt - time.monotonic()
                due = self._net.pump()
                if wait <= 0:
                    break
                if self._stop.wait(wait if due is None else min(wait, max(due, 0.0))):
                    return
            if wait < -period:     # fell behind (a loaded machine): do not burst to catch up
                nxt = time.monotonic()

