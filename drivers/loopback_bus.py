"""An in-process CAN link for lock-step simulation: two python-can buses joined back to back.

python-can's ``virtual`` interface deep-copies every frame into a thread-safe queue per
listener (about a third of a simulated 1 kHz cycle with five drives).  In lock-step nothing
runs concurrently and nobody mutates a received frame, so :func:`loopback_pair` hands the
sender's :class:`can.Message` to the other end's inbox as it is: the host and the drive
emulators still exchange the same packed bytes through the python-can API, without copies,
locks or timestamps from the wall clock.
"""
from __future__ import annotations

from collections import deque

import can


class LoopbackBus(can.BusABC):
    """One end of a :func:`loopback_pair`; ``recv`` never waits (the peer has sent or not)."""

    def __init__(self, channel: str = "loopback", **kwargs):
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"loopback {channel}"
        self.inbox: deque[can.Message] = deque()
        self.peer: LoopbackBus | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.peer is None:
            raise can.CanOperationError("loopback bus has no peer (closed?)")
        self.peer.inbox.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        inbox = self.inbox
        while inbox:
            msg = inbox.popleft()
            if self._matches_filters(msg):
                return msg
        return None

    def _recv_internal(self, timeout):              # BusABC's abstract reader (unused)
        return (self.inbox.popleft() if self.inbox else None), False

    def shutdown(self) -> None:
        self.peer = None
        super().shutdown()


def loopback_pair(channel: str = "loopback") -> tuple[LoopbackBus, LoopbackBus]:
    """(host end, device end) of one link."""
    a, b = LoopbackBus(channel), LoopbackBus(channel)
    a.peer, b.peer = b, a
    return a, b
