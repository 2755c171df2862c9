"""Emulated devices for the simulated rig.

* :class:`DriveEmulator` -- one MIT-mode drive (one CAN id): motor-mode state
  machine, the drive's PD + tau_ff law (thesis eq. 4.13) on one joint of a
  :class:`~drivers.plant.JointPlant`, replies quantised exactly like a real
  drive (same 16/12-bit fields and scaling), fault injection.
* :class:`EmulatedRig` -- the drive side of a (virtual) CAN bus: all drive
  emulators, the plant and an optional sim clock, stepped in lock-step from the
  drive bus' ``on_sent`` hook.  Everything runs in the caller's thread, so a run
  is deterministic and as fast as the plant.
* :class:`~drivers.ati_emulator.AtiEmulator` (re-exported) -- the Net F/T on
  UDP loopback.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass
from typing import Callable, Sequence

import can
import numpy as np

from .ati_emulator import AtiEmulator
from .drive_config import DriveBusConfig, DriveSpec
from .mit_protocol import (COMMAND_LENGTH, DriveModel, MitCommand, drive_torque,
                           pack_reply_values, special_frame_kind, unpack_command)
from .plant import IdealJointPlant, JointPlant

__all__ = ["AtiEmulator", "DriveEmulator", "EmulatedRig", "FaultMode", "IdealJointPlant",
           "JointPlant", "ReceivedFrame"]


class FaultMode(enum.Enum):
    NONE = "none"
    SILENT = "silent"                # process frames, never answer
    WRONG_LENGTH = "wrong_length"    # answer with a 4-byte frame instead of the reply
    GARBAGE_ID = "garbage_id"        # answer with a reply naming an unknown drive id
    EXTRA_GARBAGE = "extra_garbage"  # correct reply plus a short frame and an unknown-id frame
    EXTENDED_ID = "extended_id"      # the correct reply bytes, but in a 29-bit (extended) frame
    WRONG_DLC = "wrong_dlc"          # reply bytes plus one, a length no MIT drive sends


@dataclass(frozen=True)
class ReceivedFrame:
    """What a drive emulator received: kind is 'command', 'enter_motor_mode',
    'exit_motor_mode', 'zero_position' or 'malformed'.  ``command`` is the
    decoded (quantised) command; ``accepted`` False if ignored (not in motor
    mode)."""

    step: int
    kind: str
    command: MitCommand | None = None
    accepted: bool = True


class DriveEmulator:
    """One MIT-mode drive.

    State machine: at rest (torque 0, commands ignored but answered) until the
    enter-motor-mode frame; in motor mode the last command is applied with
    eq. (4.13), saturated to the model torque range and the drive's configured limit
    (``torque_limit``: the joint's effort limit when built from a DriveSpec); exit -> rest, zero torque,
    command cleared; zero-position makes the current position read 0.
    Every frame addressed to the drive is answered (like the reference firmware)
    with the state measured when it was received.
    """

    GARBAGE_DRIVE_ID = 0xEE

    def __init__(self, can_id: int, model: DriveModel, joint_index: int, *, host_id: int = 0,
                 reply_length: int = 6, temperature_raw: int = 65, error_code: int = 0,
                 log_size: int = 100000, torque_limit: float | None = None):
        self.can_id = int(can_id)
        self.model = model
        # the drive's configured current limit as a joint torque (a rig sets it to the
        # joint's effort limit at bring-up): the output never exceeds it, whatever the
        # PD law asks; None: the model's torque range alone
        lim = (model.t_min, model.t_max) if torque_limit is None else (
            max(model.t_min, -abs(torque_limit)), min(model.t_max, abs(torque_limit)))
        self.torque_range = lim
        self._delayed: deque[MitCommand] | None = None   # set_latency: commands in flight
        self.joint_index = int(joint_index)
        self.host_id = int(host_id)
        self.reply_length = int(reply_length)
        self.temperature_raw = temperature_raw
        self.error_code = error_code
        self.motor_mode = False
        self.command = MitCommand()
        self.position_offset = 0.0  # plant q at the last zero-position frame
        self.log: deque[ReceivedFrame] = deque(maxlen=log_size)
        self.step_index = 0
        self.last_torque = 0.0
        self._pending = 0
        self._zero_requested = False
        self._fault = FaultMode.NONE
        self._fault_left: int | None = None

    # ---------------------------------------------------------- fault injection
    def inject(self, mode: FaultMode, count: int | None = None) -> None:
        """Apply ``mode`` to the next ``count`` replies (None: until cleared)."""
        self._fault = FaultMode(mode)
        self._fault_left = count

    def clear_fault(self) -> None:
        self.inject(FaultMode.NONE)

    def set_status(self, temperature_c: float | None = None, error_code: int | None = None) -> None:
        """What the following 8-byte replies say: temperature [°C] (encoded with the
        model's offset) and error code (0: none).  None leaves a value as it is."""
        if temperature_c is not None:
            self.temperature_raw = self.model.temperature_raw(temperature_c)
        if error_code is not None:
            self.error_code = int(error_code) & 0xFF

    # ------------------------------------------------------------------ frames
    def handle(self, data: bytes) -> None:
        """Ingest one frame addressed to this drive."""
        if len(data) != COMMAND_LENGTH:
            self.log.append(ReceivedFrame(self.step_index, "malformed", None, False))
            return
        kind = special_frame_kind(data)
        if kind == "enter_motor_mode":
            self.motor_mode = True
        elif kind == "exit_motor_mode":
            self.motor_mode = False
            self.command = MitCommand()
        elif kind == "zero_position":
            self._zero_requested = True
        if kind is not None:
            self.log.append(ReceivedFrame(self.step_index, kind))
        else:
            cmd = unpack_command(data, self.model)
            if self.motor_mode:
                self.command = cmd
            self.log.append(ReceivedFrame(self.step_index, "command", cmd, self.motor_mode))
        self._pending += 1

    def set_latency(self, steps: int) -> None:
        """Apply every command ``steps`` torque evaluations (plant steps) after it arrived —
        the latency of the command path (bus, firmware) — while the PD law (4.13) acts on the
        current state, as a drive's inner loop does; 0: at once.  Zero gains and torque until
        the first delayed command is due."""
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"latency steps must be ≥ 0, got {steps}")
        self._delayed = deque([MitCommand()] * steps, maxlen=steps + 1) if steps else None

    def torque(self, q: float, v: float) -> float:
        """Drive output torque for plant joint state (q, v): thesis eq. (4.13)
        tau = Kp (p_ref - q) + Kd (v_ref - v) + tau_ff in the drive's (zeroed)
        frame, saturated to [t_min, t_max]; 0 at rest."""
        if not self.motor_mode:
            self.last_torque = 0.0
            return 0.0
        cmd = self.command
        if self._delayed is not None:
            self._delayed.append(cmd)
            cmd = self._delayed[0]
        tau = drive_torque(cmd, q - self.position_offset, v)
        self.last_torque = min(max(tau, self.torque_range[0]), self.torque_range[1])
        return self.last_torque

    def take_replies(self, q: float, v: float, tau: float) -> list[can.Message]:
        """One reply per frame ingested since the last call, with the state
        (q, v, applied torque) measured at reception, after fault injection."""
        return [self._msg(data, extended) for data, extended in self.take_reply_data(q, v, tau)]

    def take_reply_data(self, q: float, v: float, tau: float) -> list[tuple[bytes, bool]]:
        """:meth:`take_replies` as (data, extended id) pairs, sent from ``host_id`` (the
        emulated rig's process makes its own wire frames of them)."""
        if self._zero_requested:
            self.position_offset = q
            self._zero_requested = False
        n, self._pending = self._pending, 0
        out: list[tuple[bytes, bool]] = []
        for _ in range(n):
            mode = self._fault
            if mode is not FaultMode.NONE and self._fault_left is not None:
                self._fault_left -= 1
                if self._fault_left <= 0:
                    self._fault, self._fault_left = FaultMode.NONE, None
            if mode is FaultMode.SILENT:
                continue
            data = pack_reply_values(self.can_id, q - self.position_offset, v, tau,
                                     self.temperature_raw, self.error_code, self.model,
                                     self.reply_length)
            if mode is FaultMode.WRONG_LENGTH:
                data = data[:4]
            elif mode is FaultMode.GARBAGE_ID:
                data = bytes((self.GARBAGE_DRIVE_ID,)) + data[1:]
            elif mode is FaultMode.EXTRA_GARBAGE:
                out.append((data[:3], False))
                out.append((bytes((self.GARBAGE_DRIVE_ID,)) + data[1:], False))
            elif mode is FaultMode.WRONG_DLC:
                data = data + b"\x00"
            out.append((data, mode is FaultMode.EXTENDED_ID))
        return out

    def _msg(self, data: bytes, extended: bool = False) -> can.Message:
        return can.Message(arbitration_id=self.host_id, data=data, is_extended_id=extended)

    # ------------------------------------------------------------------ checks
    def kinds(self) -> list[str]:
        return [f.kind for f in self.log]

    @property
    def in_safe_state(self) -> bool:
        """At rest and producing no torque."""
        return not self.motor_mode and self.last_torque == 0.0


class EmulatedRig:
    """Drive emulators + plant on the drive side of a CAN bus, stepped in lock-step.

    Pass :meth:`on_sent` as the drive bus' hook: it reads every frame the host
    sent, dispatches it to the emulator with that CAN id (frames for other ids
    are ignored), sends the replies, applies the drives' torques to the plant,
    steps the plant once, ticks ``clock`` and runs the step callbacks (e.g. an
    ATI emulator's ``emit``).

    :param drives: ``(can_id, model)`` pairs or :class:`DriveSpec` objects;
        drive *i* acts on plant joint *i* unless ``joint_indices`` is given.
    :param bus: the drive-side bus; or ``channel`` of a virtual bus to open.
    """

    def __init__(self, plant: JointPlant, drives: Sequence[DriveSpec | tuple[int, DriveModel]], *,
                 channel: str | None = None, bus: can.BusABC | None = None, host_id: int = 0,
                 clock=None, joint_indices: Sequence[int] | None = None, reply_length: int = 6):
        if (bus is None) == (channel is None):
            raise ValueError("give exactly one of bus= or channel=")
        self.plant = plant
        self.clock = clock
        self.emulators: list[DriveEmulator] = []
        self._links: list[tuple[can.BusABC, dict[int, DriveEmulator], bool]] = []
        self._bus_of: dict[int, can.BusABC] = {}          # id(emulator) -> its bus
        self.add_bus(drives, bus=bus, channel=channel, host_id=host_id,
                     joint_indices=joint_indices, reply_length=reply_length)
        self.bus = self._links[0][0]
        self.step_callbacks: list[Callable[[], None]] = []
        self.steps = 0
        self.ignored_frames = 0

    def add_bus(self, drives: Sequence[DriveSpec | tuple[int, DriveModel]], *,
                channel: str | None = None, bus: can.BusABC | None = None, host_id: int = 0,
                joint_indices: Sequence[int] | None = None, reply_length: int = 6) -> None:
        """Drives on one more bus, acting on the same plant (one world, several CAN
        channels): :meth:`on_sent` reads every bus, the world steps once."""
        if (bus is None) == (channel is None):
            raise ValueError("give exactly one of bus= or channel=")
        idx = list(range(len(drives))) if joint_indices is None else list(joint_indices)
        taken = {e.joint_index for e in self.emulators}
        if len(idx) != len(drives) or any(not 0 <= j < self.plant.n_joints or j in taken
                                          for j in idx):
            raise ValueError(f"joint indices {idx} do not fit {len(drives)} drives / "
                             f"{self.plant.n_joints} joints (taken: {sorted(taken)})")
        owns = bus is None
        bus = bus if bus is not None else can.Bus(interface="virtual", channel=channel)
        by_id: dict[int, DriveEmulator] = {}
        for d, j in zip(drives, idx):
            can_id, model = (d.can_id, d.model) if isinstance(d, DriveSpec) else d
            length = getattr(d, "reply_length", None) or reply_length  # the drive's own, if set
            limit = d.limits.tau_max if isinstance(d, DriveSpec) else None
            emu = DriveEmulator(can_id, model, j, host_id=host_id, reply_length=length,
                                torque_limit=limit)
            by_id[emu.can_id] = emu
            self.emulators.append(emu)
            self._bus_of[id(emu)] = bus
        if len(by_id) != len(drives):
            if owns:
                bus.shutdown()
            raise ValueError("duplicate CAN ids")
        self._links.append((bus, by_id, owns))

    @classmethod
    def from_config(cls, plant: JointPlant, config: DriveBusConfig, **kw) -> "EmulatedRig":
        kw.setdefault("host_id", config.bus.host_id or 0)
        if "bus" not in kw:
            kw.setdefault("channel", config.bus.channel)
        return cls(plant, config.drives, **kw)

    @classmethod
    def from_configs(cls, plant: JointPlant, configs: Sequence[DriveBusConfig],
                     buses: Sequence[can.BusABC] | None = None,
                     joint_names: Sequence[str] | None = None, **kw) -> "EmulatedRig":
        """One world behind several buses (a :class:`~drivers.drive_group.DriveGroup`'s):
        config *k*'s drives on ``buses[k]`` (or its virtual channel), each acting on the plant
        joint of its name's index in ``joint_names`` (default: the configs' drives in order)."""
        names = list(joint_names) if joint_names is not None else [
            d.name for c in configs for d in c.drives]
        rig = None
        for k, c in enumerate(configs):
            where = ({"bus": buses[k]} if buses is not None else {"channel": c.bus.channel})
            idx = [names.index(d.name) for d in c.drives]
            if rig is None:
                rig = cls(plant, c.drives, host_id=c.bus.host_id or 0, joint_indices=idx,
                          **where, **kw)
            else:
                rig.add_bus(c.drives, host_id=c.bus.host_id or 0, joint_indices=idx,
                            reply_length=kw.get("reply_length", 6), **where)
        return rig

    def emulator(self, can_id: int) -> DriveEmulator:
        found = [by_id[can_id] for _, by_id, _ in self._links if can_id in by_id]
        if len(found) != 1:
            raise KeyError(f"CAN id {can_id} is on {len(found)} buses")
        return found[0]

    def on_sent(self) -> None:
        """The lock-step hook (see class doc)."""
        for bus, by_id, _ in self._links:
            while (msg := bus.recv(timeout=0)) is not None:
                emu = by_id.get(msg.arbitration_id)
                if emu is None or msg.is_error_frame:
                    self.ignored_frames += 1
                    continue
                emu.handle(bytes(msg.data))
        self.step()

    def step(self) -> None:
        """Reply to ingested frames, apply torques, advance the world one period."""
        q, v, tau_applied = self.plant.joint_state()
        tau = np.zeros(self.plant.n_joints)
        for emu in self.emulators:
            j = emu.joint_index
            bus = self._bus_of[id(emu)]
            for m in emu.take_replies(float(q[j]), float(v[j]), float(tau_applied[j])):
                bus.send(m)
            tau[j] = emu.torque(float(q[j]), float(v[j]))
            emu.step_index = self.steps + 1
        self.plant.set_torques(tau)
        self.plant.step()
        self.steps += 1
        if self.clock is not None:
            self.clock.tick()
        for cb in self.step_callbacks:
            cb()

    def all_in_safe_state(self) -> bool:
        return all(e.in_safe_state for e in self.emulators)

    def close(self) -> None:
        for bus, _, owns in self._links:
            if owns:
                bus.shutdown()

    def __enter__(self) -> "EmulatedRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

