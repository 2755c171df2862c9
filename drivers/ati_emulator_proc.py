"""The emulated Net F/T as a process of its own (e.g. in a network namespace), and the
parent's handle on it.

``python -m drivers.ati_emulator_proc --bind IP --port P --rate HZ --loss L --delay-ms D
[--jitter-ms J] [--seed S] [--wave sine|constant] [--ready-fd N]`` streams
:func:`synthetic_wrench` of the sensor's sample counter (ft_sequence), so a client can
check every sample it gets against the one the sensor made, lost ones in between or not.
When bound it writes one JSON line ``{"address": [ip, port], "pid": ...}`` to fd N (stdout
without ``--ready-fd``).  Control: one JSON object a line on stdin, one JSON reply a line on
stdout: ``{"cmd": "set", "loss": 0.3, "delay_s": 0.05, "jitter_s": 0}`` (any subset) and
``{"cmd": "counters"}`` reply with :meth:`AtiEmulator.counters`; ``{"cmd": "drain",
"timeout_s": 5}`` replies once every delayed datagram has left (``"drained": false`` if
not within the timeout, at most 60 s); ``{"cmd": "quit"}`` or the
end of stdin ends it.  A bad request gets ``{"error": ...}`` and changes nothing.  Bad
options exit 2 naming the option and what is allowed.

:class:`EmulatorProcess` starts it (with a command prefix such as
:meth:`drivers.netns.RigNetns.exec_prefix`) and waits for it to be ready, with bounded
timeouts everywhere.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from .ati_emulator import AtiEmulator
from .rdt_protocol import RDT_PORT, FTCalibration

WAVES = ("sine", "constant")
WAVE_PERIOD = 1000       # samples per period of the sine
_MEAN = np.array([1.0, -2.0, 9.81, 0.1, -0.2, 0.05])      # N, N m: a 1 kg weight along z
_AMPLITUDE = np.array([5.0, 5.0, 5.0, 0.5, 0.5, 0.5])


def synthetic_wrench(ft_sequence: int, wave: str = "sine") -> np.ndarray:
    """The emulator process's true wrench for sample ``ft_sequence`` (N, N m): constant, or
    that plus a sine of period :data:`WAVE_PERIOD` samples, each axis a sixth out of phase."""
    if wave == "constant":
        return _MEAN.copy()
    phase = 2 * math.pi * ft_sequence / WAVE_PERIOD + np.arange(6) * math.pi / 3
    return _MEAN + _AMPLITUDE * np.sin(phase)


# ------------------------------------------------------------------- the process
def _number(lo: float, hi: float, scale: float = 1.0):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number in [{lo:g}, {hi:g}], "
                                             f"got {text!r}") from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"must be a number in [{lo:g}, {hi:g}], got {text!r}")
        return v * scale
    return parse


def _integer(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in {lo}..{hi}, got {text!r}")
        return v
    return parse


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m drivers.ati_emulator_proc",
                                description="Emulated ATI Net F/T streaming a synthetic wrench")
    p.add_argument("--bind", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=_integer(0, 65535), default=RDT_PORT,
                   help=f"UDP port, 0 for a free one (default {RDT_PORT})")
    p.add_argument("--rate", type=_number(1.0, 10_000.0), default=1000.0,
                   help="samples per second while streaming (default 1000)")
    p.add_argument("--loss", type=_number(0.0, 1.0), default=0.0,
                   help="fraction of datagrams lost (default 0)")
    p.add_argument("--delay-ms", type=_number(0.0, 10_000.0, 1e-3), default=0.0,
                   dest="delay_s", help="one-way delay of every datagram [ms]")
    p.add_argument("--jitter-ms", type=_number(0.0, 10_000.0, 1e-3), default=0.0,
                   dest="jitter_s", help="extra delay, uniform in [0, J) ms")
    p.add_argument("--seed", type=_integer(0, 2**63 - 1), default=0)
    p.add_argument("--wave", choices=WAVES, default="sine")
    p.add_argument("--ready-fd", type=_integer(3, 1 << 20), default=None,
                   help="fd to write the ready line to (default stdout)")
    return p


def _reply(out, obj: dict) -> None:
    out.write(json.dumps(obj) + "\n")
    out.flush()


def _control(emu, request: dict) -> dict:
    cmd = request.get("cmd") if isinstance(request, dict) else None
    if cmd == "set":
        unknown = set(request) - {"cmd", "loss", "delay_s", "jitter_s"}
        if unknown:
            return {"error": f"set: unknown fields {sorted(unknown)}; allowed: loss, delay_s, "
                             "jitter_s"}
        try:
            emu.set_link(request.get("loss"), request.get("delay_s"), request.get("jitter_s"))
        except (TypeError, ValueError) as e:
            return {"error": str(e)}
        return emu.counters()
    if cmd == "counters":
        return emu.counters()
    if cmd == "drain":
        t = request.get("timeout_s", 5.0)
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t <= 60:
            return {"error": f"drain: timeout_s must be a number in [0, 60], got {t!r}"}
        drained = emu.wait_link_empty(t)
        return {**emu.counters(), "drained": drained}
    return {"error": f"unknown request {request!r}; allowed cmd: set, counters, drain, quit"}


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    holder: list = []
    try:
        emu = AtiEmulator(lambda: synthetic_wrench(holder[0].ft_sequence, args.wave),
                          calibration=FTCalibration(), host=args.bind, port=args.port,
                          rate_hz=args.rate, seed=args.seed, loss=args.loss,
                          delay_s=args.delay_s, jitter_s=args.jitter_s)
    except OSError as e:
        print(f"ati_emulator: cannot bind {args.bind}:{args.port}: {e}", file=sys.stderr)
        return 2
    holder.append(emu)
    try:
        ready = {"address": list(emu.address), "pid": os.getpid()}
        if args.ready_fd is None:
            _reply(sys.stdout, ready)
        else:
            with os.fdopen(args.ready_fd, "w") as f:
                _reply(f, ready)
        for line in sys.stdin:
            try:
                request = json.loads(line)
            except ValueError:
                _reply(sys.stdout, {"error": f"not JSON: {line.strip()[:80]!r}"})
                continue
            if isinstance(request, dict) and request.get("cmd") == "quit":
                _reply(sys.stdout, emu.counters())
                break
            _reply(sys.stdout, _control(emu, request))
    except (BrokenPipeError, KeyboardInterrupt):
        pass
    finally:
        emu.close()
    return 0


# --------------------------------------------------------------- the parent's handle
class EmulatorProcess:
    """``python -m drivers.ati_emulator_proc`` started as ``[*prefix, python, -m, ...]`` (e.g.
    ``RigNetns.exec_prefix()``); ready when this returns.  ``address`` is where it listens.
    RuntimeError (with its stderr) if it exits or stays silent for ``timeout_s``."""

    def __init__(self, prefix: Sequence[str] = (), *, bind: str = "127.0.0.1",
                 port: int = RDT_PORT, rate_hz: float = 1000.0, loss: float = 0.0,
                 delay_s: float = 0.0, jitter_s: float = 0.0, seed: int = 0,
                 wave: str = "sine", timeout_s: float = 10.0):
        self.timeout_s = timeout_s
        root = str(Path(__file__).resolve().parent.parent)   # this checkout's drivers/
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [root, *filter(None, [os.environ.get("PYTHONPATH")])]))
        r, w = os.pipe()
        cmd = [*prefix, sys.executable, "-m", "drivers.ati_emulator_proc", "--bind", bind,
               "--port", str(port), "--rate", repr(rate_hz), "--loss", repr(loss),
               "--delay-ms", repr(delay_s * 1e3), "--jitter-ms", repr(jitter_s * 1e3),
               "--seed", str(seed), "--wave", wave, "--ready-fd", str(w)]
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, pass_fds=(w,), cwd=root,
                                         env=env, text=True)
        finally:
            os.close(w)
        try:
            line = _read_line(r, timeout_s)
        finally:
            os.close(r)
        if not line:
            self._fail("was not ready")
        ready = json.loads(line)
        self.address: tuple[str, int] = (ready["address"][0], int(ready["address"][1]))
        self.pid = int(ready["pid"])

    def request(self, obj: dict) -> dict:
        """One control request -> its reply (RuntimeError if none within ``timeout_s``)."""
        try:
            self.proc.stdin.write(json.dumps(obj) + "\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            self._fail("has exited")
        line = _read_line(self.proc.stdout.fileno(), self.timeout_s, self.proc.stdout)
        if not line:
            self._fail(f"did not answer {obj!r}")
        return json.loads(line)

    def set_link(self, loss: float | None = None, delay_s: float | None = None,
                 jitter_s: float | None = None) -> dict:
        req = {"cmd": "set", **{k: v for k, v in (("loss", loss), ("delay_s", delay_s),
                                                  ("jitter_s", jitter_s)) if v is not None}}
        reply = self.request(req)
        if "error" in reply:
            raise ValueError(reply["error"])
        return reply

    def counters(self) -> dict:
        return self.request({"cmd": "counters"})

    def drain(self, timeout_s: float = 5.0) -> bool:
        """Wait until every delayed datagram has left the emulator; False on timeout."""
        return bool(self.request({"cmd": "drain", "timeout_s": timeout_s})["drained"])

    def close(self) -> int:
        """Ask it to quit (then terminate, then kill, each bounded); -> its exit code."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(json.dumps({"cmd": "quit"}) + "\n")
                self.proc.stdin.close()
            except (BrokenPipeError, ValueError):
                pass
            for stop in (lambda: None, self.proc.terminate, self.proc.kill):
                stop()
                try:
                    self.proc.wait(timeout=self.timeout_s / 2)
                    break
                except subprocess.TimeoutExpired:
                    continue
        for f in (self.proc.stdout, self.proc.stderr):
            f.close()
        return self.proc.returncode

    def __enter__(self) -> "EmulatorProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _fail(self, what: str):
        if self.proc.poll() is None:
            self.proc.kill()
        try:
            _, err = self.proc.communicate(timeout=self.timeout_s)
        except (subprocess.TimeoutExpired, ValueError):
            err = ""
        raise RuntimeError(f"F/T emulator process {what} (exit {self.proc.returncode}): "
                           f"{(err or '').strip()[-2000:]}")


def _read_line(fd: int, timeout_s: float, stream=None) -> str:
    """One line from ``fd`` (or its text ``stream``) within ``timeout_s``; '' on EOF/timeout."""
    deadline = time.monotonic() + timeout_s
    if stream is not None:
        left = deadline - time.monotonic()
        if select.select([fd], [], [], max(left, 0.0))[0]:
            return stream.readline()
        return ""
    buf = b""
    while not buf.endswith(b"\n"):
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            return ""
        chunk = os.read(fd, 4096)
        if not chunk:
            return ""
        buf += chunk
    return buf.decode()


if __name__ == "__main__":
    sys.exit(main())
