"""How many bytes a step of `lab run` writes: the free-space check before each step.

The runner stops (status ``disk_full``, exit 1) before a step when the run folder's file
system has less free space than :func:`step_bytes` says the step writes::

    bytes = MARGIN × (files × (FILE_BYTES + plan JSON) + rate_hz × seconds × BYTES_PER_CYCLE)
            + summary.json's rewrite (RESERVE_BYTES)

* ``BYTES_PER_CYCLE`` (700 B): what one control cycle adds to an MCAP — measured 500–600 B
  on the simulated rig at 1 kHz (13 messages a cycle: 5 + 5 CAN frames, joint states,
  references, the F/T wrench; the block pose and the 3D scene every 10th cycle; zstd chunks of
  64 KiB and their message index).  ``MARGIN`` (1.5) on top covers a noisier real sensor.
* ``FILE_BYTES`` (256 KiB) per MCAP: header, metadata, the protocol and calibration
  attachments, the robot description, the index at the end; the plan attachment counted at its
  JSON size.
* ``seconds``: what the step moves for, with the step's own formulas
  (:mod:`lab.procedure.steps`): arming at the start (0.05 s, a minimum-jerk move to the start
  configuration, 0.3 s), placing (IK to the block's face, there and back, 0.8 s of holds),
  tracking (k × horizon + 0.5 s; in execute up to ``sim.max_settle_s`` more) and execute's
  move back (+ 0.3 s).  A move's length comes from the farthest the procedure takes the arm
  from its start configuration (the plan's joint path, the placement pose); the run's first
  move, from wherever the arm stands, from the whole joint range.
* Steps that record nothing: friction 64 kB; plan 1 MiB; report 4 MiB + 1 MiB per MCAP
  in the folder (figures, CSVs, the page with the figures inside).
"""
from __future__ import annotations

import numpy as np

from lab.procedure.motion import IKError, min_jerk_duration, placement_target, solve_ik

BYTES_PER_CYCLE = 700
MARGIN = 1.5
FILE_BYTES = 256 * 1024
FIXED_BYTES = {"friction": 64 * 1024, "plan": 1 << 20}
REPORT_BYTES, REPORT_PER_FILE = 4 << 20, 1 << 20
ARM_HOLDS_S, PLACE_HOLDS_S, RETURN_HOLD_S, TRACK_TAIL_S = 0.35, 0.8, 0.3, 0.5


def step_bytes(runner, step) -> tuple[int, str]:
    """(bytes, how they were counted) that ``step`` (a protocol step) will write."""
    from lab.procedure.summary import RESERVE_BYTES
    name, cfg = step.name, step.config
    if name in FIXED_BYTES:
        return FIXED_BYTES[name] + RESERVE_BYTES, "its files"
    if name == "report":
        n = len(list(runner.run_dir.glob("*.mcap")))
        return REPORT_BYTES + n * REPORT_PER_FILE + RESERVE_BYTES, f"a report of {n} MCAP files"
    files, seconds = _recordings(runner, name, cfg)
    if not files:
        return RESERVE_BYTES, "nothing recorded"
    plan_bytes = 0
    if runner.plan is not None:
        from planners import plan as plan_file
        plan_bytes = len(plan_file.dumps(runner.plan))
    cycles = runner.rate_hz * seconds
    total = MARGIN * (files * (FILE_BYTES + plan_bytes) + cycles * BYTES_PER_CYCLE)
    return int(total) + RESERVE_BYTES, (f"{files} MCAP file(s), {seconds:.0f} s of control at "
                                        f"{runner.rate_hz:g} Hz, {BYTES_PER_CYCLE} B a cycle, "
                                        f"margin {MARGIN:g}")


def _recordings(runner, name: str, cfg) -> tuple[int, float]:
    """(files, seconds of control) of a recording step."""
    horizon = runner.plan.horizon if runner.plan is not None else 0.0
    first = not any(runner.run_dir.glob("*.mcap"))
    if name == "place_block":
        return 1, _arm(runner, 0.1, first) + _place(runner, cfg.placement)
    if name == "time_scaling":
        s = 0.0
        for i, k in enumerate(cfg.ladder):
            s += _arm(runner, 0.1, first and i == 0) + k * horizon + TRACK_TAIL_S
        return len(cfg.ladder), s
    if name == "execute":
        settle = runner.proto.sim.max_settle_s
        s = 0.0
        for i in range(cfg.repetitions):
            s += (_arm(runner, 0.1, first and i == 0) + _place(runner, cfg.placement)
                  + horizon + TRACK_TAIL_S + settle + _move(runner, _reach(runner), 0.1)
                  + RETURN_HOLD_S)
        return cfg.repetitions, s
    return 0, 0.0


def _move(runner, span, fraction: float) -> float:
    """The minimum-jerk move of ``span`` [rad per joint] at ``fraction`` of the speed limits."""
    m = runner.robot_model
    return min_jerk_duration(np.zeros(m.nq), span, m.v_max, fraction)


def _arm(runner, fraction: float, first: bool) -> float:
    """Arming at the start: from the whole joint range the first time, else from the
    farthest the procedure takes the arm."""
    m = runner.robot_model
    span = (np.minimum(np.asarray(m.q_upper) - np.asarray(m.q_lower), 2 * np.pi) if first
            else _reach(runner))
    return ARM_HOLDS_S + _move(runner, span, fraction)


def _place(runner, placement) -> float:
    q0 = np.asarray(runner.proto.robot.q_start, float)
    try:
        tool = placement_target(runner.proto.robot, runner.task_cfg, placement)
        span = np.abs(solve_ik(runner.robot_model, tool, q0).q - q0)
    except (IKError, AttributeError):              # the step will say why; count a wide move
        m = runner.robot_model
        span = np.minimum(np.asarray(m.q_upper) - np.asarray(m.q_lower), 2 * np.pi)
    return 2 * _move(runner, span, placement.speed_fraction) + PLACE_HOLDS_S


def _reach(runner) -> np.ndarray:
    """Per joint, the farthest from the start configuration the plan takes the arm."""
    q0 = np.asarray(runner.proto.robot.q_start, float)
    if runner.plan is None:
        return np.zeros_like(q0)
    return np.max(np.abs(np.asarray(runner.plan.q) - q0), axis=0)
