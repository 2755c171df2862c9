"""`lab run`: the experimental procedure of §6.1–6.2 on a rig, from one protocol file.

friction → plan → place_block → time_scaling → execute (R repetitions) → report.  Everything
a run produces lands in ``data/runs/<UTC>-<name>/``: the protocol and calibration as used, the
plan, one MCAP per step and repetition, ``summary.json`` and the report.  Nothing moves before
the protocol, the calibration and the plan are known to be good; on the hardware rig every
motion step asks first; SIGINT (Ctrl-C), SIGTERM and SIGHUP are an e-stop at any moment, and
what was recorded is kept.
"""
from __future__ import annotations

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
from lab.planning import preflight
from lab.procedure.steps import Steps
from lab.procedure.summary import RunAborted, RunSummary
from lab.protocol.protocol import Protocol
from lab.system import stop_signals
from planners.constants import REPO
from planners.plan import Plan


class Runner(Steps):
    """Carries out a protocol on a rig.  ``ask`` talks to the operator (input() by default)."""

    def __init__(self, protocol: Protocol, *, runs_dir: Path | None = None,
                 ask: Callable[[str], str] = input, quiet: bool = False, gui: bool = False,
                 on_cycle: Callable[["Runner", str, int], None] | None = None,
                 log: Callable[[str], None] | None = None, predict: int = 0,
                 no_check: bool = False):
        self.proto = protocol
        self.no_check = no_check              # plan without the physics check, and track anyway
        self.predict = predict                # rows of a predicted distribution (0: look one up)
        self.ask = ask
        self.quiet, self.gui = quiet, gui
        self.on_cycle = on_cycle              # test hook: (runner, step name, cycle index)
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        base = runs_dir or REPO / "data" / "runs"
        self.run_dir = base / f"{stamp}-{protocol.name}"
        n = 1
        while self.run_dir.exists():
            n += 1
            self.run_dir = base / f"{stamp}-{protocol.name}-{n}"
        # validation before anything: robot model, calibration (a ConfigError, no folder yet)
        self.robot_model = preflight.for_run(protocol)
        self.summary = RunSummary(str(self.run_dir), protocol.name, protocol.rig.kind)
        self.rig = None
        self.plan: Plan | None = None
        self.task_cfg = protocol.task
        self.calibration: friction.FrictionCalibration | None = None
        self.rng = np.random.default_rng(protocol.seed)
        self.rate_hz = protocol.controller.rate_hz
        self._stop_signal = None                    # see run(): stop signals

    # ------------------------------------------------------------------ the whole procedure
    def run(self) -> RunSummary:
        """Carry out the steps.  summary.json always ends with the outcome: ``completed``,
        ``estop`` (a signal or an e-stop), ``fault`` (a drive fault), ``aborted`` (a step
        stopped the procedure) or ``crashed`` (any other exception, with its text)."""
        self.run_dir.mkdir(parents=True)
        (self.run_dir / "protocol.yaml").write_text(
            yaml.safe_dump(self.proto.to_dict(), sort_keys=False, allow_unicode=True))
        s = self.summary
        previous = self._catch_stop_signals()
        try:
            for step in self.proto.steps:
                t0 = time.perf_counter()
                getattr(self, f"step_{step.name}")(step.config)
                s.step_times_s[step.name] = time.perf_counter() - t0
            s.status = "completed"
        except EmergencyStop as exc:
            s.status, s.message = "estop", str(exc)
            raise
        except DriveFault as exc:
            s.status, s.message = "fault", str(exc)
            raise
        except RunAborted as exc:
            s.status, s.message = "aborted", str(exc)
            raise
        except KeyboardInterrupt:          # Ctrl-C, or a stop signal a solver reported back
            s.status, s.message = "estop", self._stop_signal or "Ctrl-C"
            raise
        except BaseException as exc:
            s.status, s.message = "crashed", f"{type(exc).__name__}: {exc}"
            s.traceback = traceback.format_exc()
            raise
        finally:
            self._stop_signal = self._stop_signal or "closing"    # a late signal: no raise
            try:
                if self.rig is not None:
                    self.rig.close()
            finally:
                stop_signals.restore(previous)
                s.write(self.run_dir / "summary.json")
        return s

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
