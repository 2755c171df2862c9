"""What a `lab run` says of itself: ``summary.json`` (:class:`RunSummary`), one execute
repetition's outcome in it (:class:`Repetition`) and the stop on purpose (:class:`RunAborted`)."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path


class RunAborted(RuntimeError):
    """The procedure stopped on purpose (failed plan, tracking limit, operator said no)."""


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
    plan: dict = field(default_factory=dict)
    time_scaling: list = field(default_factory=list)
    repetitions: list = field(default_factory=list)
    predicted: dict = field(default_factory=dict)      # lab.sweep.sweep.prediction_for_run
    step_times_s: dict = field(default_factory=dict)
    status: str = "running"
    message: str = ""
    report: str = ""
    traceback: str = ""            # when status is "crashed"

    def write(self, path: Path) -> None:
        from planners.atomic import write_atomic
        write_atomic(path, json.dumps(dataclasses.asdict(self), indent=1, default=float))
