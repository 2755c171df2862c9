"""Per-cycle timing statistics and frame counters of the drive bus."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FrameCounters:
    sent: int = 0
    received: int = 0
    malformed_length: int = 0   # reply length (or DLC) not one the drive sends
    unknown_id: int = 0         # reply naming a drive id that is not configured
    foreign_id: int = 0         # frame on an arbitration id other than host_id
    error_frames: int = 0
    extended_id: int = 0        # 29-bit frame: never a drive's reply
    remote_frames: int = 0      # remote-transmission request: carries no reply
    duplicates: int = 0         # second reply of one drive within a cycle
    stale: int = 0              # frames already queued when a cycle started
    early: int = 0              # replies sooner than the wire can carry them: an earlier cycle's
    clamped: int = 0            # commands changed by the per-joint clamps
    send_errors: int = 0


class _Tape:
    """A growing int64 record (doubling, amortised O(1) per value)."""

    def __init__(self, capacity: int = 4096):
        self._a = np.zeros(capacity, dtype=np.int64)
        self.n = 0

    def append(self, value: int) -> None:
        if self.n == self._a.size:
            self._a = np.concatenate([self._a, np.zeros_like(self._a)])
        self._a[self.n] = value
        self.n += 1

    def values(self) -> np.ndarray:
        return self._a[: self.n].copy()


class CycleStats:
    """Ring buffers of the last ``window`` cycles (wall-clock, monotonic ns):

    * period: start-to-start time of consecutive ``cycle()`` calls; jitter is
      ``period - nominal``;
    * latency: first command sent -> last reply received (with the lock-step
      hook this includes the simulated world step);
    * duration: whole ``cycle()`` time.

    Plus :class:`FrameCounters` and missed replies per drive.
    """

    def __init__(self, drive_names: list[str], nominal_period_s: float, window: int = 10000):
        self.nominal_period_ns = int(round(nominal_period_s * 1e9))
        self.window = int(window)
        self.frames = FrameCounters()
        self.missed_replies: dict[str, int] = {n: 0 for n in drive_names}
        self.cycles = 0
        self._period = np.zeros(self.window, dtype=np.int64)
        self._latency = np.zeros(self.window, dtype=np.int64)
        self._duration = np.zeros(self.window, dtype=np.int64)
        self._n_period = 0
        self._n_latency = 0
        self._n_duration = 0
        self._last_start_ns: int | None = None
        self._tape: tuple[_Tape, _Tape] | None = None
        self._marks = 0

    def record_cycle(self, start_ns: int, end_ns: int, latency_ns: int | None) -> None:
        w = self.window
        if self._last_start_ns is not None:
            self._period[self._n_period % w] = start_ns - self._last_start_ns
            self._n_period += 1
            if self._tape is not None:
                self._tape[0].append(start_ns - self._last_start_ns)
        self._last_start_ns = start_ns
        if latency_ns is not None:
            self._latency[self._n_latency % w] = latency_ns
            self._n_latency += 1
            if self._tape is not None:
                self._tape[1].append(latency_ns)
        self._duration[self._n_duration % w] = end_ns - start_ns
        self._n_duration += 1
        self.cycles += 1

    def break_period(self) -> None:
        """Next cycle does not count a period (after arm/pauses)."""
        self._last_start_ns = None

    def mark(self) -> int:
        """Start a tape: from here every period and latency is kept (not only the last
        ``window``) until the next mark; returns its id for :meth:`since` / :meth:`timing`."""
        self._tape = (_Tape(), _Tape())
        self._marks += 1
        return self._marks

    def since(self, mark: int | None) -> tuple[np.ndarray, np.ndarray]:
        """The periods and latencies [ns] recorded after ``mark`` (all of them while it is the
        newest mark; None or an older mark: the ring buffers' last ``window``)."""
        if mark is not None and mark == self._marks and self._tape is not None:
            return self._tape[0].values(), self._tape[1].values()
        return self.periods_ns(), self.latencies_ns()

    def timing(self, mark: int | None = None) -> dict:
        """Period [ms] p50 / p99 / max, missed cycles (control periods in which no cycle
        started: Σ max(0, round(period / nominal) − 1)) and latency [ms] p50 / p99, since
        ``mark``."""
        p, lat = self.since(mark)
        nominal = self.nominal_period_ns
        out: dict = {"cycles": int(p.size + (1 if p.size else 0)),
                     "nominal_period_ms": nominal * 1e-6}
        if p.size:
            out["period_ms"] = {"p50": float(np.percentile(p, 50)) * 1e-6,
                                "p99": float(np.percentile(p, 99)) * 1e-6,
                                "max": float(p.max()) * 1e-6}
            out["missed_cycles"] = int(np.maximum(0, np.rint(p / nominal) - 1).sum())
        if lat.size:
            out["latency_ms"] = {"p50": float(np.percentile(lat, 50)) * 1e-6,
                                 "p99": float(np.percentile(lat, 99)) * 1e-6}
        return out

    def periods_ns(self) -> np.ndarray:
        return self._period[: min(self._n_period, self.window)].copy()

    def latencies_ns(self) -> np.ndarray:
        return self._latency[: min(self._n_latency, self.window)].copy()

    def durations_ns(self) -> np.ndarray:
        return self._duration[: min(self._n_duration, self.window)].copy()

    def summary(self) -> dict[str, float | int | dict]:
        """Plain dict (for logs / metadata): medians, p99 and max in ns."""
        out: dict[str, float | int | dict] = {"cycles": self.cycles}
        p = self.periods_ns()
        if p.size:
            jit = p - self.nominal_period_ns
            out.update(period_mean_ns=float(p.mean()), period_std_ns=float(p.std()),
                       jitter_p99_abs_ns=float(np.percentile(np.abs(jit), 99)),
                       jitter_max_abs_ns=int(np.abs(jit).max()))
        for name, arr in (("latency", self.latencies_ns()), ("duration", self.durations_ns())):
            if arr.size:
                out[f"{name}_median_ns"] = float(np.median(arr))
                out[f"{name}_p99_ns"] = float(np.percentile(arr, 99))
                out[f"{name}_max_ns"] = int(arr.max())
        out["frames"] = dict(vars(self.frames))
        out["missed_replies"] = dict(self.missed_replies)
        return out
