"""`lab run`: the experimental procedure of §6.1–6.2 on a rig, from one protocol file.

friction → plan → place_block → time_scaling → execute (R repetitions) → report.  Everything
a run produces lands in ``data/runs/<UTC>-<name>/``: the protocol and calibration as used, the
plan, one MCAP per step and repetition, ``summary.json`` and the report.  Nothing moves before
the protocol, the calibration and the plan are known to be good; on the hardware rig every
motion step asks first; SIGINT (Ctrl-C), SIGTERM and SIGHUP are an e-stop at any moment, and
what was recorded is kept.

The run folder is the run's own (issue 24): created under a name no other run has
(:func:`lab.logs.ownership.create_run_dir`; ``runs_dir``, else ``$LAB_RUNS_DIR``, else
``data/runs``), locked while the run writes it (:mod:`lab.logs.ownership`: `lab report` and
`lab recover` refuse it meanwhile), with summary.json reserved at once for the last word
(:mod:`lab.procedure.summary`).  A full disk is a safe stop, status ``disk_full``: before
each step the free space is checked against what the step writes (:mod:`lab.procedure.budget`),
and an ENOSPC anywhere during a step (an MCAP chunk, the plan file, a figure) puts the drives
in the safe state and ends the run with :class:`~lab.procedure.summary.DiskFull`.
"""
from __future__ import annotations

import os
import signal
import sys
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from calibration import friction
from drivers.faults import DriveFault, EmergencyStop
from lab.logs import ownership
from lab.planning import preflight
from lab.procedure import budget
from lab.procedure.steps import Steps
from lab.procedure.summary import DiskFull, RunAborted, RunSummary
from lab.protocol.protocol import Protocol
from lab.system import disk, stop_signals
from planners.constants import REPO
from planners.plan import Plan


#: the environment variable naming the folder run folders go into (default data/runs)
RUNS_DIR_ENV = "LAB_RUNS_DIR"

#: what the drives were left in, by the fault's ``safe_state_reached``
_SAFE = {True: "all drives damped and motor mode exited",
         False: "safe-state frames could not all be sent", None: "no drive was commanded"}


def runs_folder(runs_dir: str | os.PathLike | None = None) -> Path:
    """Where run folders go: ``runs_dir``, else ``$LAB_RUNS_DIR``, else ``data/runs``."""
    if runs_dir:
        return Path(runs_dir)
    env = os.environ.get(RUNS_DIR_ENV)
    return Path(env) if env else REPO / "data" / "runs"


class Runner(Steps):
    """Carries out a protocol on a rig.  ``ask`` talks to the operator (input() by default)."""

    def __init__(self, protocol: Protocol, *, runs_dir: Path | None = None,
                 ask: Callable[[str], str] = input, quiet: bool = False, gui: bool = False,
                 on_cycle: Callable[["Runner", str, int], None] | None = None,
                 log: Callable[[str], None] | None = None, predict: int = 0,
                 no_check: bool = False, reality=None):
        from lab.sim import reality as R
        self.proto = protocol
        self.no_check = no_check              # plan without the physics check, and track anyway
        self.predict = predict                # rows of a predicted distribution (0: look one up)
        self.ask = ask
        self.quiet, self.gui = quiet, gui
        self.on_cycle = on_cycle              # test hook: (runner, step name, cycle index)
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        self.runs_base = runs_folder(runs_dir)
        self._folder_name = f"{stamp}-{protocol.name}"
        self.run_dir = self.runs_base / self._folder_name     # its final name: claim()
        self._lock: ownership.Lock | None = None
        # validation before anything: robot model, calibration (a ConfigError, no folder yet)
        self.robot_model = preflight.for_run(protocol)
        # the world the simulated rig plays (sim.reality, checked here: no folder yet); none on
        # the hardware, where the world is what it is
        self.reality = (R.NOMINAL if protocol.rig.kind != "sim" else
                        reality if reality is not None else R.of_protocol(protocol))
        self.summary = RunSummary(str(self.run_dir), protocol.name, protocol.rig.kind)
        self.summary.reality = self.reality.record()
        self.rig = None
        self.plan: Plan | None = None
        self.task_cfg = protocol.task
        self.calibration: friction.FrictionCalibration | None = None
        self.rng = np.random.default_rng(protocol.seed)
        self.rate_hz = protocol.controller.rate_hz
        self._stop_signal = None                    # see run(): stop signals

    # ------------------------------------------------------------------ the whole procedure
    def claim(self) -> Path:
        """The run folder, the run's own: created under a unique name, locked, summary.json
        reserved (status ``running``), the protocol written.  Raises :class:`DiskFull` (the
        folder removed again) when there is no space even for that.  Idempotent."""
        if self._lock is not None:
            return self.run_dir
        created = False
        try:
            self.run_dir = ownership.create_run_dir(self.runs_base, self._folder_name)
            created = True
            self.summary.run_dir = str(self.run_dir)
            self._lock = ownership.acquire(self.run_dir, wait_s=10.0)
            self.summary.write(self.run_dir / "summary.json")
            (self.run_dir / "protocol.yaml").write_text(
                yaml.safe_dump(self.proto.to_dict(), sort_keys=False, allow_unicode=True))
            if self.reality.path is not None:         # the reality as it was read
                from lab.sim.reality import resolve
                (self.run_dir / "reality.yaml").write_bytes(resolve(self.reality.path)
                                                            .read_bytes())
        except (OSError, ownership.FolderBusy) as exc:
            if self._lock is not None:
                self._lock.release()
                self._lock = None
            if created:
                import shutil
                shutil.rmtree(self.run_dir, ignore_errors=True)
            if isinstance(exc, ownership.FolderBusy):
                raise RunAborted(f"{exc}: the new run folder was taken over") from None
            full = disk.no_space(exc)
            if full is None:
                raise
            raise DiskFull(f"{disk.describe(full)}: cannot start the run in {self.runs_base} "
                           f"({disk.size(disk.free_bytes(self.runs_base))} free); nothing "
                           "moved") from None
        return self.run_dir

    def run(self) -> RunSummary:
        """Carry out the steps.  summary.json always ends with the outcome: ``completed``,
        ``estop`` (a signal or an e-stop), ``fault`` (a drive fault), ``aborted`` (a step
        stopped the procedure), ``disk_full`` (not enough space for a step, or none left:
        raised as :class:`DiskFull`) or ``crashed`` (any other exception, with its text)."""
        self.claim()
        s = self.summary
        previous = self._catch_stop_signals()
        failed = True
        try:
            for step in self.proto.steps:
                # (its budget solves each placement's IK: 0.36 s for exp2's execute step, with
                # the arm time scaling left armed held meanwhile)
                self._holding(lambda: self._check_space(step))
                t0 = time.perf_counter()
                getattr(self, f"step_{step.name}")(step.config)
                s.step_times_s[step.name] = time.perf_counter() - t0
            s.status = "completed"
            failed = False
        except BaseException as exc:
            stop = self._ended(exc)
            if stop is not None:
                raise stop from None
            raise
        finally:
            self._stop_signal = self._stop_signal or "closing"    # a late signal: no raise
            try:
                if self.rig is not None:
                    self.rig.close()
            finally:
                stop_signals.restore(previous)
                s.safe_state = s.safe_state or self._safe_state()
                try:
                    s.write(self.run_dir / "summary.json")
                except OSError as exc:       # (a full disk is written into the reserve)
                    if not failed:
                        raise
                    self.log(f"error: {self.run_dir / 'summary.json'}: not written: {exc}")
                finally:
                    self._lock.release()
                    self._lock = None
        return s

    def _ended(self, exc: BaseException) -> DiskFull | None:
        """The summary's outcome for the exception that ended the run; a full disk (also as
        the cause of a drive fault) becomes a :class:`DiskFull` safe stop, returned."""
        s = self.summary
        signal_stop = isinstance(exc, KeyboardInterrupt) or (
            isinstance(exc, EmergencyStop) and self.stop_signal is not None)
        full = None if signal_stop or not isinstance(exc, Exception) else disk.no_space(exc)
        if isinstance(exc, DiskFull) or full is not None:
            why = str(exc) if full is None else self._no_space(full)
            s.safe_state = self._safe_stop(f"disk full: {why}")
            s.status, s.message = "disk_full", f"{why}; {s.safe_state}"
            return DiskFull(s.message)
        if isinstance(exc, EmergencyStop):
            s.status, s.message = "estop", str(exc)
        elif isinstance(exc, DriveFault):
            s.status, s.message = "fault", str(exc)
            s.set_fault(exc)
        elif isinstance(exc, RunAborted):
            s.status, s.message = "aborted", str(exc)
        elif isinstance(exc, KeyboardInterrupt):  # Ctrl-C, or a stop signal a solver reported
            s.status, s.message = "estop", self._stop_signal or "Ctrl-C"
        else:
            s.status, s.message = "crashed", f"{type(exc).__name__}: {exc}"
            s.traceback = traceback.format_exc()
        return None

    def _check_space(self, step) -> None:
        """Stop before ``step`` if the run folder's disk has less free space than it writes."""
        need, how = budget.step_bytes(self, step)
        free = disk.free_bytes(self.run_dir)
        if free < need:
            raise DiskFull(f"not enough free space for step {step.name!r}: "
                           f"{disk.size(free)} free in {self.run_dir}, the step writes up to "
                           f"{disk.size(need)} ({how})")

    def _no_space(self, err: OSError) -> str:
        try:
            free = disk.size(disk.free_bytes(self.run_dir))
        except OSError:
            free = "?"
        return f"{disk.describe(err)}; {free} free in {self.run_dir}"

    def _safe_stop(self, reason: str) -> str:
        """The e-stop's safe sequence on the drives (if a rig is open); what they are left in."""
        if self.rig is not None:
            try:
                self.rig.estop(reason[:200])
            except Exception:  # noqa: BLE001 - already faulted: the bus is in the safe state
                pass
        return self._safe_state()

    def _safe_state(self) -> str:
        if self.rig is None:
            return "drives: none commanded (the rig was not opened)"
        fault = self.rig.bus.fault
        if fault is None:
            return "drives: out of motor mode (the rig was closed)"
        return f"drives: {_SAFE.get(fault.safe_state_reached, 'unknown')}"

    def _catch_stop_signals(self) -> dict:
        """Install the e-stop handler for the stop signals (Ctrl-C, kill, a closed terminal;
        main thread only); the old handlers.
        It waits while an MCAP file opens, writes or closes (lab.system.stop_signals.held)."""
        self._stop_signal = None
        return stop_signals.install(self._on_stop_signal)

    def _on_stop_signal(self, signum, frame) -> None:
        """E-stop: the safe sequence (damping, then drives off) at once — or, inside a bus
        operation, as soon as it ends, which then raises EmergencyStop itself; otherwise
        EmergencyStop is raised here, wherever the procedure is (planning, operator prompt)."""
        if self._stop_signal is not None:
            return                                    # the stop is under way
        name = self._stop_signal = signal.Signals(signum).name
        rig = self.rig
        reached = None
        if rig is not None:
            rig.estop(name)
            fault = rig.bus.fault
            if fault is None:                         # deferred to the end of the bus operation
                return
            reached = fault.safe_state_reached
        raise EmergencyStop(name, safe_state_reached=reached)

    @property
    def stop_signal(self) -> str | None:
        """The name of the signal that stopped the run, if one did."""
        sig = self._stop_signal
        return sig if sig in stop_signals.STOP_SIGNALS else None
