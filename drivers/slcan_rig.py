"""The host's end of the emulated slcan rig: start an adapter process
(:mod:`drivers.slcan_adapter`), talk to it over its control socket, and open the
python-can bus on its pty.

* :func:`start_adapter_process` -- spawn ``python -m drivers.slcan_adapter`` with
  a control socket, wait (bounded) for its ready line, return an
  :class:`AdapterProcess` (``.proc``, ``.slave_path``, control requests, signals,
  clean stop with the exit statistics).
* :func:`open_host_bus` -- ``can.Bus(interface="slcan", channel=slave_path,
  bitrate=...)`` without python-can's 2 s sleep after opening (a pty needs none),
  optionally with :class:`ChunkedSlcanBus`.
* :class:`ChunkedSlcanBus` -- python-can's ``slcanBus`` whose receive path reads
  all waiting bytes at once and waits in ``select`` with the exact timeout; the
  stock one reads the port one byte per system call (~7 µs a byte here, ~0.8 ms
  for five 8-byte replies) and blocks a whole port timeout in ``recv(timeout=0)``.
  The protocol is unchanged.
"""

from __future__ import annotations

import ctypes
import itertools
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can
from can.interfaces.slcan import slcanBus

from .slcan_drives import AdapterConfig

__all__ = ["AdapterError", "AdapterProcess", "AdapterTimeout", "ChunkedSlcanBus", "open_host_bus",
           "start_adapter_process"]

_ROOT = Path(__file__).resolve().parent.parent


class AdapterError(RuntimeError):
    """The adapter process failed to start, refused a request or went away."""


class AdapterTimeout(AdapterError):
    """No answer in time (the process may be stopped); a late answer is dropped."""


class AdapterProcess:
    """A running adapter process and its control socket (JSON lines)."""

    def __init__(self, proc: subprocess.Popen, sock: socket.socket):
        self.proc = proc
        self.pid = proc.pid
        self.slave_path: str | None = None  # set by the ready line (bus 0)
        self.slave_paths: list[str] = []    # one pty per bus
        self.ft_address: tuple[str, int] | None = None  # the emulated Net F/T, if any
        self.exit_stats: dict | None = None
        self._sock = sock
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._posted: dict[int, dict | None] = {}  # posted request id -> its answer, once read

    # --------------------------------------------------------------- control
    def _recv(self, timeout: float) -> bool:
        """Take what comes on the control socket within ``timeout`` (0: what waits now);
        False if nothing came."""
        self._sock.settimeout(timeout)
        try:
            data = self._sock.recv(65536)
        except (BlockingIOError, TimeoutError):
            return False
        except OSError as e:
            raise AdapterError(f"adapter {self.pid}: control socket: {e}") from e
        if not data:
            raise AdapterError(f"adapter {self.pid}: control socket closed "
                               f"(exit status {self.proc.poll()})")
        self._buf += data
        return True

    def _pump(self) -> bool:
        """Take what waits on the control socket, without blocking; True if a line is in."""
        self._recv(0.0)
        return self._buf.find(b"\n") >= 0

    def _read_line(self, timeout: float) -> dict:
        deadline = time.monotonic() + timeout
        while (i := self._buf.find(b"\n")) < 0:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AdapterTimeout(f"adapter {self.pid}: no answer within {timeout} s")
            self._recv(left)
        line = bytes(self._buf[:i])
        del self._buf[:i + 1]
        return json.loads(line)

    def request(self, op: str, timeout: float = 5.0, **args: Any) -> dict:
        """Send one request and return its answer (AdapterError if refused)."""
        with self._lock:
            rid = next(self._ids)
            try:
                self._sock.sendall((json.dumps({"op": op, "id": rid, **args}) + "\n").encode())
            except OSError as e:
                raise AdapterError(f"adapter {self.pid}: control socket: {e}") from e
            deadline = time.monotonic() + timeout
            while True:
                msg = self._read_line(max(0.0, deadline - time.monotonic()))
                if "id" in msg and msg["id"] != rid:
                    self._keep(msg)          # a posted request's, or a late one's (dropped)
                    continue
                return self._answer_of(op, msg)

    def _answer_of(self, op: str, msg: dict) -> dict:
        if msg.get("event") == "exit":
            self.exit_stats = msg["stats"]
            raise AdapterError(f"adapter {self.pid} exited ({msg['stats'].get('stop_reason')})")
        if not msg.get("ok"):
            raise AdapterError(f"adapter {self.pid}: {op}: {msg.get('error')}")
        return msg

    def _keep(self, msg: dict) -> None:
        if msg.get("id") in self._posted:
            self._posted[msg["id"]] = msg
        elif msg.get("event") == "exit":
            self.exit_stats = msg["stats"]

    def post(self, op: str, **args: Any) -> int:
        """Send a request without waiting (a control loop's question): its id, for
        :meth:`answer`."""
        with self._lock:
            rid = next(self._ids)
            self._posted[rid] = None
            try:
                self._sock.sendall((json.dumps({"op": op, "id": rid, **args}) + "\n").encode())
            except OSError as e:
                del self._posted[rid]
                raise AdapterError(f"adapter {self.pid}: control socket: {e}") from e
            return rid

    def answer(self, rid: int, op: str = "request") -> dict | None:
        """The answer to posted request ``rid`` if it has come (reads what is waiting, never
        blocks), else None; AdapterError if it was refused or the process exited."""
        with self._lock:
            while self._posted.get(rid) is None:
                if self._buf.find(b"\n") < 0 and not self._pump():
                    return None
                msg = self._read_line(0.0)
                if msg.get("event") == "exit":
                    self.exit_stats = msg["stats"]
                    raise AdapterError(f"adapter {self.pid} exited "
                                       f"({msg['stats'].get('stop_reason')})")
                self._keep(msg)
            return self._answer_of(op, self._posted.pop(rid))

    def stats(self) -> dict:
        """Wire (frames, bytes, busy fraction since the last reset), slcan commands,
        adapter counters, physics."""
        return self.request("stats")["stats"]

    def reset_stats(self, bus: int | None = None) -> None:
        """Restart the wire statistics (of one bus; all by default)."""
        self.request("reset_stats", bus=bus)

    def frames(self, clear: bool = True, bus: int | None = None
               ) -> list[tuple[int, int, bytes]]:
        """Frames the drives received (on ``bus``, or on all): (t_ns on the wire, CAN id,
        data); ``clear`` empties the log (of every bus)."""
        return [(t, i, bytes.fromhex(h)) for t, i, h, _ in
                self.request("frames", clear=clear, bus=bus)["frames"]]

    def drives(self) -> list[dict]:
        return self.request("drives")["drives"]

    def set_status(self, can_id: int, temperature_c: float | None = None,
                   error_code: int | None = None, bus: int | None = None) -> None:
        self.request("set_status", can_id=can_id, temperature_c=temperature_c,
                     error_code=error_code, bus=bus)

    def heat(self, can_id: int, rate_c_per_s: float, to_c: float,
             bus: int | None = None) -> None:
        self.request("heat", can_id=can_id, rate_c_per_s=rate_c_per_s, to_c=to_c, bus=bus)

    def inject(self, can_id: int, mode: str, count: int | None = None,
               bus: int | None = None) -> None:
        self.request("inject", can_id=can_id, mode=mode, count=count, bus=bus)

    def plant(self, method: str, timeout: float = 5.0, **args: Any) -> Any:
        """A request to the plant (its ``control(method, args)``; a world: the block)."""
        return self.request("plant", timeout=timeout, method=method, args=args)["result"]

    def ft(self, what: str, timeout: float = 5.0, **args: Any) -> Any:
        """A request to the in-process Net F/T (:mod:`drivers.ft_side`): ``stats``,
        ``drop_next`` (k), ``set_link`` (loss, delay_s, jitter_s)."""
        return self.request("ft", timeout=timeout, what=what, **args)["result"]

    def sync(self, timeout: float = 5.0) -> None:
        """Wait until the adapter has put every queued frame through the wire."""
        self.request("sync", timeout=timeout)

    def close_pty(self, bus: int | None = None) -> None:
        """Close the pty of ``bus`` (all by default): the USB adapter unplugged."""
        self.request("close_pty", bus=bus)

    # --------------------------------------------------------------- process
    def send_signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def stop(self, wait: bool = True) -> None:
        """SIGSTOP; with ``wait``, return once the process is stopped."""
        os.kill(self.pid, signal.SIGSTOP)
        if wait:
            os.waitpid(self.pid, os.WUNTRACED)

    def cont(self) -> None:
        os.kill(self.pid, signal.SIGCONT)

    def terminate(self, timeout: float = 10.0) -> dict | None:
        """SIGTERM, then the exit statistics (None if they never came); the
        process is reaped (killed if it overstays ``timeout``)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout
            try:
                while self.exit_stats is None:
                    msg = self._read_line(max(0.0, deadline - time.monotonic()))
                    if msg.get("event") == "exit":
                        self.exit_stats = msg["stats"]
            except AdapterError:
                pass
            try:
                self.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._sock.close()
        return self.exit_stats

    def kill(self) -> None:
        """SIGKILL and reap."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.cont()
            self.terminate()
        else:
            self.proc.wait()
            self._sock.close()

    def __enter__(self) -> "AdapterProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent dies (no orphan adapter even if the
    host is SIGKILLed; the closed control socket would end it too, unless it is stopped)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_adapter_process(config: AdapterConfig, *, timeout: float = 30.0,
                          python: str = sys.executable,
                          extra_args: tuple[str, ...] = (),
                          prefix: tuple[str, ...] = ()) -> AdapterProcess:
    """Spawn the adapter for ``config`` and wait for its ready line (no sleep:
    a bounded read on the control socket).  ``prefix`` goes before the interpreter
    (e.g. ``("ip", "netns", "exec", "rig")``: the process, hence its F/T sensor's UDP
    socket, in a network namespace; it must exec the command, keeping the passed fds).
    Raises AdapterError on failure."""
    parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    cfg_r, cfg_w = os.pipe()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(_ROOT)] + [p for p in
                                        env.get("PYTHONPATH", "").split(os.pathsep) if p])
    cmd = [*prefix, python, "-m", "drivers.slcan_adapter", "--config", f"/dev/fd/{cfg_r}",
           "--control-fd", str(child.fileno()), *extra_args]
    try:
        proc = subprocess.Popen(cmd, pass_fds=(child.fileno(), cfg_r), cwd=str(_ROOT), env=env,
                                stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
    finally:
        child.close()
        os.close(cfg_r)
    with os.fdopen(cfg_w, "w") as fh:
        fh.write(config.to_json())
    ap = AdapterProcess(proc, parent)
    try:
        ready = ap._read_line(timeout)
        if ready.get("event") != "ready":
            raise AdapterError(f"adapter {proc.pid}: unexpected first line {ready}")
    except BaseException:
        ap.kill()
        parent.close()
        raise
    ap.slave_path = ready["slave"]
    ap.slave_paths = list(ready.get("slaves", [ready["slave"]]))
    if ready.get("ft"):
        ap.ft_address = (str(ready["ft"][0]), int(ready["ft"][1]))
    return ap


class ChunkedSlcanBus(slcanBus):
    """python-can's slcan bus with a receive path that reads every waiting byte in
    one call and waits in ``select`` for exactly the time left, and :meth:`send_many`:
    a cycle's frames in one write (see module doc)."""

    _batch: list[bytes] | None = None
    #: after a write from a real-time thread, sleep this long [s]: a pty hands written bytes
    #: on from a kernel worker of normal priority, which a SCHED_FIFO loop starves until it
    #: blocks.  Measured here (2 cores, a reader at SCHED_FIFO on the other): a line written
    #: before 0.3 ms of computing reached the reader after 0.33 ms (p50), with this nap
    #: after 0.04 ms.  0: never.
    handoff_s: float = 30e-6

    def _write(self, string: str) -> None:
        if self._batch is not None:      # inside send_many: python-can encodes, we collect
            self._batch.append(string.encode() + self.LINE_TERMINATOR)
            return
        super()._write(string)

    def send_many(self, msgs) -> None:
        """Send ``msgs`` in one write to the adapter, in order (python-can's encoding of each;
        a USB adapter parses the lines as they come).  The stock send writes and drains the
        port once per frame: four system calls a frame."""
        self._batch = []
        try:
            for m in msgs:
                self.send(m)
            data = b"".join(self._batch)
        finally:
            self._batch = None
        fd = self.serialPortOrig.fileno()
        view = memoryview(data)
        try:
            while view:
                try:
                    view = view[os.write(fd, view):]
                except BlockingIOError:
                    select.select([], [fd], [], self.serialPortOrig.write_timeout)
        except (OSError, ValueError) as e:
            raise can.CanOperationError(f"Could not write to serial device: {e}") from e
        if self.handoff_s > 0 and _realtime_thread():
            time.sleep(self.handoff_s)

    def _read(self, timeout: float | None) -> str | None:
        buf = self._buffer
        fd = self.serialPortOrig.fileno()
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            i = _line_end(buf)                # \r (OK / end of line) or \a (BELL)
            if i >= 0:
                line = buf[:i + 1].decode()
                del buf[:i + 1]
                return line
            try:
                left = None if deadline is None else deadline - time.monotonic()
                r, _, _ = select.select([fd], [], [], None if left is None else max(0.0, left))
                if not r:
                    return None
                try:
                    chunk = os.read(fd, 4096)
                except BlockingIOError:       # woken without data: wait again
                    continue
                if not chunk:
                    raise can.CanOperationError("slcan port closed (no data on ready)")
                buf += chunk
            except (OSError, ValueError) as e:  # serial.SerialException is an OSError
                raise can.CanOperationError(f"Could not read from serial device: {e}") from e


def _realtime_thread() -> bool:
    """The calling thread runs under SCHED_FIFO or SCHED_RR (Linux; elsewhere False)."""
    try:
        return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
    except (AttributeError, OSError):
        return False


def _line_end(buf: bytearray) -> int:
    """Index of the first \\r or \\a in ``buf``, −1 if neither."""
    i, j = buf.find(13), buf.find(7)
    return j if i < 0 else (i if j < 0 else min(i, j))


def open_host_bus(slave_path: str, bitrate: int = 1_000_000, *, chunked: bool = False,
                  port_timeout_s: float = 1e-3, **kwargs: Any) -> can.BusABC:
    """The host's python-can bus on the adapter's pty: ``interface="slcan"``
    (``chunked``: :class:`ChunkedSlcanBus`), ``bitrate`` sent as the S command,
    no sleep after opening; ``port_timeout_s`` is pyserial's read timeout (the
    stock bus blocks that long in every ``recv(timeout=0)``)."""
    kwargs.setdefault("sleep_after_open", 0)
    if chunked:
        return ChunkedSlcanBus(channel=slave_path, bitrate=bitrate, timeout=port_timeout_s,
                               **kwargs)
    return can.Bus(interface="slcan", channel=slave_path, bitrate=bitrate,
                   timeout=port_timeout_s, **kwargs)
