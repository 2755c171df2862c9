"""Command frames of the drive bus: one cycle's commands (or arrays of their
fields) put in drive order, checked, clamped to the per-joint limits and packed
into MIT frames; and the safe-state damping frames.

Each helper does one job and raises the fault that names what is wrong
(:class:`~drivers.faults.InvalidCommandFault`,
:class:`~drivers.faults.NonFiniteCommandFault`); what follows (safe state,
FAULTED) is the bus' decision.  Nothing here sends a frame.
"""

from __future__ import annotations

import math
import warnings
from typing import Mapping, Sequence

import numpy as np

from .drive_config import DriveBusConfig, DriveSpec
from .faults import InvalidCommandFault, NonFiniteCommandFault
from .joint_command import COMMAND_FIELDS, JointCommand
from .mit_protocol import MitCommand, pack_command

_NOT_NUMBERS = (bool, np.bool_, str, bytes)  # float() takes them (float("1"), float(True))


class CommandPacker:
    """The per-joint clamps of the configured drives and the packing of one
    cycle's commands (one per drive, in drive order)."""

    def __init__(self, drives: Sequence[DriveSpec]):
        self.drives: tuple[DriveSpec, ...] = tuple(drives)
        self.names: tuple[str, ...] = tuple(d.name for d in self.drives)
        self._by_name = {d.name: i for i, d in enumerate(self.drives)}
        self._clamps = [(d.limits.q_min, d.limits.q_max, d.limits.v_max, d.kp_max, d.kd_max,
                         d.limits.tau_max) for d in self.drives]

    def ordered(self, commands: Sequence[JointCommand] | Mapping[str, JointCommand]
                ) -> list[JointCommand]:
        """The commands in drive order (a mapping is read by drive name).
        Raises :class:`InvalidCommandFault` unless there is exactly one per drive."""
        if isinstance(commands, Mapping):
            missing = [n for n in self.names if n not in commands]
            extra = [n for n in commands if n not in self._by_name]
            if missing or extra:
                raise InvalidCommandFault(
                    f"commands by name: missing {missing}, unknown {extra}")
            return [commands[n] for n in self.names]
        cmds = list(commands)
        if len(cmds) != len(self.drives):
            raise InvalidCommandFault(
                f"need {len(self.drives)} commands (one per drive), got {len(cmds)}")
        return cmds

    def pack(self, cmds: list[JointCommand]
             ) -> tuple[list[bytes], list[tuple[float, float, float, float, float]], int]:
        """Refuse non-finite values and fields that are no number (the fault names the
        drive and field), clamp, pack.  Returns (one frame per drive, the references as
        sent, how many commands were clamped)."""
        isfinite = math.isfinite
        rows = []
        for d, c in zip(self.drives, cmds):
            if type(c) is JointCommand:  # checked when made; finite once more, cheaply
                row = (c.position, c.velocity, c.kp, c.kd, c.torque_ff)
                if not isfinite(row[0] + row[1] + row[2] + row[3] + row[4]):
                    row = checked_row(d, c)
            else:  # any other object: every field is looked at
                row = checked_row(d, c)
            rows.append(row)
        frames = []
        refs = []
        clamped = 0
        for d, lim, (p0, v0, kp0, kd0, t0) in zip(self.drives, self._clamps, rows):
            q_min, q_max, v_max, kp_max, kd_max, t_max = lim
            p = q_min if p0 < q_min else (q_max if p0 > q_max else p0)
            v = -v_max if v0 < -v_max else (v_max if v0 > v_max else v0)
            kp = 0.0 if kp0 < 0.0 else (kp_max if kp0 > kp_max else kp0)
            kd = 0.0 if kd0 < 0.0 else (kd_max if kd0 > kd_max else kd0)
            t = -t_max if t0 < -t_max else (t_max if t0 > t_max else t0)
            if p != p0 or v != v0 or kp != kp0 or kd != kd0 or t != t0:
                clamped += 1
            frames.append(pack_command(MitCommand(p, v, kp, kd, t), d.model))
            refs.append((p, v, kp, kd, t))
        return frames, refs, clamped


def commands_from_arrays(drives: Sequence[DriveSpec], position, velocity, kp, kd,
                         torque_ff) -> list[JointCommand]:
    """One :class:`JointCommand` per drive from arrays of the fields (or scalars
    broadcast to all drives).  Raises :class:`InvalidCommandFault` if they do not fit
    the drives, hold a bool or a string (numpy would read True as 1.0 and '1' as
    1.0) or a negative gain, :class:`NonFiniteCommandFault` for NaN or +-inf (numpy
    reads None as NaN), naming the field (and the drive)."""
    n = len(drives)
    args = (position, velocity, kp, kd, torque_ff)
    for f, x in zip(COMMAND_FIELDS, args):
        if _holds_non_numbers(x):
            raise InvalidCommandFault(f"command arrays for {n} drives: {f}={x!r} holds a bool "
                                      "or a string; give finite numbers")
    try:
        cols = [np.broadcast_to(np.asarray(x, dtype=float), (n,)) for x in args]
    except (TypeError, ValueError) as e:
        raise InvalidCommandFault(f"command arrays for {n} drives: {e}")
    cmds = []
    for d, row in zip(drives, zip(*(c.tolist() for c in cols))):
        for f, x in zip(COMMAND_FIELDS, row):
            if not math.isfinite(x):
                raise NonFiniteCommandFault(
                    f"non-finite {f}={x!r} in command; nothing of this cycle was sent", d.name)
        try:
            cmds.append(JointCommand(*row))
        except ValueError as e:  # a negative gain
            raise InvalidCommandFault(f"{e}; nothing of this cycle was sent", d.name)
    return cmds


def _holds_non_numbers(x) -> bool:
    """True if ``x`` is or holds a bool or a string (a numeric ndarray never does)."""
    if isinstance(x, np.ndarray) and x.dtype.kind in "iuf":
        return False
    try:
        items = np.asarray(x, dtype=object).flat
    except (TypeError, ValueError):
        return False  # the conversion to float says what is wrong
    return any(isinstance(e, _NOT_NUMBERS) for e in items)


def checked_row(d: DriveSpec, c) -> tuple[float, ...]:
    """The slow path of :meth:`CommandPacker.pack`: say which field is wrong."""
    out = []
    for f in COMMAND_FIELDS:
        x = getattr(c, f, None)
        try:
            if isinstance(x, _NOT_NUMBERS):  # a string or a bool in a command is a bug
                raise TypeError
            xf = float(x)
        except (TypeError, ValueError):
            raise InvalidCommandFault(
                f"{f}={x!r} in {type(c).__name__} is not a number (a finite int or float; "
                "not a bool or a string); nothing of this cycle was sent", d.name)
        if not math.isfinite(xf):
            raise NonFiniteCommandFault(
                f"non-finite {f}={x!r} in command; nothing of this cycle was sent", d.name)
        out.append(xf)
    return tuple(out)


def safe_damping(config: DriveBusConfig) -> tuple[list[float], str]:
    """Safe-state Kd per drive, never above the joint's own ``kd_max``, and a note
    naming the drives whose configured damping was clamped (warned once here,
    at the caller of the caller: whoever built the bus)."""
    kds, clamped = [], []
    for d in config.drives:
        want = config.bus.damping_kd if d.damping_kd is None else d.damping_kd
        kd = min(want, d.kd_max)
        if kd < want:
            clamped.append(f"{d.name} {want:g} -> {kd:g}")
        kds.append(kd)
    note = ""
    if clamped:
        note = ("safe-state damping Kd clamped to the joints' kd_max [N m s/rad]: "
                + ", ".join(clamped))
        warnings.warn(note, stacklevel=3)
    return kds, note


def damping_frames(drives: Sequence[DriveSpec], kds: Sequence[float]) -> list[bytes]:
    """The safe-state command per drive: Kp=0, Kd=damping, tau_ff=0."""
    return [pack_command(MitCommand(0.0, 0.0, 0.0, kd, 0.0), d.model)
            for d, kd in zip(drives, kds)]
