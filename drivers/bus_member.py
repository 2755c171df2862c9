"""One bus's part in a :class:`~drivers.drive_group.DriveGroup`: the transaction halves and
book-keeping of a :class:`~drivers.drive_bus.DriveBus`, without its policy.

A group owns the policy over all its buses (one lock-step hook per cycle, one safe state for
every drive, the e-stop), as :class:`~drivers.drive_bus.DriveBus` owns it over one bus: these
methods only pack, send, collect and book this bus's frames, and never send a safe sequence
or change the bus' state on their own (:meth:`GroupMember.member_mark` mirrors the group's).
"""
from __future__ import annotations

from typing import Mapping, Sequence

from .command_frames import damping_frames
from .faults import DriveFault
from .frame_io import Replies
from .joint_command import JointCommand
from .joint_states import JointState
from .mit_protocol import EXIT_MOTOR_MODE


class GroupMember:
    """Mixed into :class:`~drivers.drive_bus.DriveBus` (its helpers ``_packer``, ``_frames``,
    ``_replies``, ``stats``, ``_bus``)."""

    @property
    def channel(self) -> str:
        return self.config.bus.channel

    @property
    def member_open(self) -> bool:
        """A python-can bus is open (configured, not closed)."""
        return self._bus is not None

    def member_pack(self, commands: Sequence[JointCommand] | Mapping[str, JointCommand]
                    ) -> tuple[list[bytes], list[tuple[float, ...]]]:
        """(frames, references as sent) of one cycle, in drive order: checked, clamped,
        packed.  A bad command raises its fault; nothing is sent."""
        packer = self._packer
        frames, refs, clamped = packer.pack(packer.ordered(commands))
        self.stats.frames.clamped += clamped
        return frames, refs

    def member_send(self, frames: Sequence[bytes]) -> tuple[int, int]:
        """Send frames[i] to drive i: (t_ns at send, monotonic ns at send); raises
        can.CanError on a send error."""
        return self._frames.send(self._bus, frames)

    def member_collect(self, t0: int, hooked: bool) -> tuple[Replies, int | None]:
        return self._frames.collect(self._bus, t0, hooked)

    def member_book(self, replies: Replies, check: bool
                    ) -> tuple[list[JointState], list[str], bool, DriveFault | None]:
        """Book one transaction's replies: (last states, missing drives, status changed,
        the fault an armed cycle's replies call for if ``check``, else None)."""
        missing, changed = self._replies.update(replies)
        fault = self._replies.check(replies) if check else None
        return list(self._replies.last), missing, changed, fault

    def member_safe_frames(self) -> list[list[bytes]]:
        """The safe sequence: damping (Kp=0, Kd=damping, tau_ff=0) ``safe_damping_cycles``
        times, then exit motor mode."""
        damp = damping_frames(self.drives, self._safe_kd)
        return [damp] * self.config.bus.safe_damping_cycles + [[EXIT_MOTOR_MODE] * len(self.drives)]

    def member_send_all(self, frames: Sequence[bytes]) -> bool:
        """Every frame attempted (safe state); True if all were sent."""
        return self._frames.send_all(self._bus, frames)

    def member_collect_any(self, hooked: bool) -> None:
        self._frames.collect_any(self._bus, hooked)

    def member_reset_watchdog(self) -> None:
        self._replies.reset_watchdog()

    def member_mark(self, state, fault: DriveFault | None = None) -> None:
        """Take the group's state (and fault): no frame is sent."""
        self._state, self._fault = state, fault
