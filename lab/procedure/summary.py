"""What a `lab run` says of itself: ``summary.json`` (:class:`RunSummary`), one execute
repetition's outcome in it (:class:`Repetition`) and the stops on purpose (:class:`RunAborted`,
:class:`DiskFull`).

summary.json is reserved at the start of a run, so that the last word fits on a full disk:
every write pads the document with spaces (valid JSON whitespace) to at least
:data:`RESERVE_BYTES`, so the file always holds that many bytes of real, allocated blocks (the
padding is written, not a hole).  A write goes to a temporary file renamed over the old one
(readers see the old or the new document, never a part); when that write finds no space left
(ENOSPC), the document is written in place into the reserved bytes instead — the full one if it
fits, else a short one (:meth:`RunSummary.short`: the outcome, the safe state, the repetitions
if they fit) — overwriting blocks the file already has, which needs no free space.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.system import disk

#: summary.json is never smaller than this (its reserve for a full disk)
RESERVE_BYTES = 64 * 1024


class RunAborted(RuntimeError):
    """The procedure stopped on purpose (failed plan, tracking limit, operator said no)."""


class DiskFull(RunAborted):
    """Not enough free space for the next step, or none left (ENOSPC) during one: a safe
    stop (status ``disk_full``)."""


@dataclass
class Repetition:
    repetition: int
    final_position: list
    planned_final_position: list
    target: list
    error_m: float
    within_target: bool
    peak_force_N: float
    impulse_measured_Ns: float
    impulse_plan_Ns: float
    max_tracking_error_rad: float
    max_tracking_error_per_joint_rad: list
    mcap: str
    mu_s: float
    mass: float


@dataclass
class RunSummary:
    run_dir: str
    protocol: str
    rig: str
    calibration: dict = field(default_factory=dict)
    reality: dict = field(default_factory=dict)        # lab.sim.reality.Reality.record
    plan: dict = field(default_factory=dict)
    time_scaling: list = field(default_factory=list)
    repetitions: list = field(default_factory=list)
    predicted: dict = field(default_factory=dict)      # lab.sweep.sweep.prediction_for_run
    step_times_s: dict = field(default_factory=dict)
    buses: dict = field(default_factory=dict)      # per channel: timing over the execute step
    ft: dict = field(default_factory=dict)         # the F/T link over the execute step (live rigs)
    fault: dict = field(default_factory=dict)      # a drive fault's kind, drive, channel (fault_record)
    status: str = "running"
    message: str = ""
    safe_state: str = ""           # what the drives were left in when the run ended
    report: str = ""
    traceback: str = ""            # when status is "crashed"
    inside: int | None = None      # repetitions inside the target window (set with each one)
    error_m: dict = field(default_factory=dict)   # {mean, std} of the repetitions' final error

    def set_fault(self, fault) -> None:
        """The fault that ended the run, as fields (:func:`fault_record`)."""
        self.fault = fault_record(fault)

    def add_repetition(self, rep: "Repetition") -> None:
        """Record one execute repetition and the run's outcome so far (:func:`outcome`)."""
        self.repetitions.append(dataclasses.asdict(rep))
        out = outcome(self.repetitions)
        self.inside, self.error_m = out["inside"], out["error_m"]

    def document(self) -> dict:
        return dataclasses.asdict(self)

    def short(self, level: int = 0) -> dict:
        """The last word on a full disk: outcome and safe state, with the repetitions and the
        time-scaling rungs (``level`` 0), their count only (1), or the outcome alone (2)."""
        doc = {k: getattr(self, k) for k in ("run_dir", "protocol", "rig", "status", "message",
                                             "safe_state")}
        doc["short"] = ("the disk was full: this is the short summary; every repetition's "
                        "outcome is also in its MCAP file (/outcome)")
        if level == 0:
            doc.update(repetitions=self.repetitions, time_scaling=self.time_scaling,
                       plan={k: self.plan[k] for k in ("status", "cache_key") if k in self.plan},
                       step_times_s=self.step_times_s, report=self.report)
        elif level == 1:
            doc.update(repetitions_count=len(self.repetitions),
                       time_scaling_count=len(self.time_scaling))
        return doc

    def write(self, path: Path) -> None:
        """Write summary.json (see the module doc: padded, atomic; in place on a full disk)."""
        from planners.atomic import write_atomic
        data = _padded(self.document(), RESERVE_BYTES)
        try:
            write_atomic(path, data)
        except OSError as exc:
            if disk.no_space(exc) is None:
                raise
            self._write_in_place(Path(path), exc)

    def _write_in_place(self, path: Path, exc: OSError) -> None:
        try:
            fd = os.open(path, os.O_WRONLY)
        except OSError:
            raise exc from None                  # nothing reserved: nowhere to write
        try:
            room = os.fstat(fd).st_size
            for doc in (self.document(), self.short(0), self.short(1), self.short(2)):
                data = _padded(doc, room)
                if len(data) <= room:
                    os.pwrite(fd, data, 0)
                    os.fsync(fd)
                    return
            raise exc
        finally:
            os.close(fd)


def outcome(repetitions: list[dict]) -> dict:
    """``inside`` (repetitions inside the target window), ``error_m`` {mean, std} of the final
    errors (std with ddof 1, 0 for one repetition) and their count: the one summary of a set of
    repetitions that the run's table, summary.json and ``lab run --json`` all show."""
    errs = np.array([r["error_m"] for r in repetitions], float)
    return {"inside": int(sum(bool(r["within_target"]) for r in repetitions)),
            "error_m": {"mean": float(errs.mean()) if errs.size else None,
                        "std": float(errs.std(ddof=1)) if errs.size > 1 else 0.0},
            "count": int(errs.size)}


def _padded(doc: dict, size: int) -> bytes:
    """``doc`` as JSON, padded with spaces and a newline to ``size`` bytes if it is shorter."""
    raw = json.dumps(doc, indent=1, default=float).encode()
    return raw + b" " * max(0, size - len(raw) - 1) + b"\n"


def fault_record(fault) -> dict:
    """A :class:`drivers.faults.DriveFault` as fields: ``kind`` (watchdog, sensor_stale, …),
    ``drive``, ``channel`` (the CAN channel its reason names, ``on can0: …``; None for a fault
    not of one bus, e.g. the F/T sensor's), ``safe_state_reached`` and ``reason``."""
    import re
    m = re.match(r"on (\S+?): ", fault.reason)
    return {"kind": fault.kind, "drive": fault.drive, "channel": m.group(1) if m else None,
            "device": "ft" if fault.kind == "sensor_stale" else "drives",
            "safe_state_reached": fault.safe_state_reached, "reason": fault.reason}
