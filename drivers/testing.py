"""Helpers for tests, benchmarks and the simulated rig (virtual CAN only)."""

from __future__ import annotations

import uuid
from dataclasses import replace

import can

from .drive_config import BusConfig, DriveBusConfig, DriveSpec, JointLimits
from .mit_protocol import MINI_CHEETAH, DriveModel


def unique_channel(prefix: str = "vcan") -> str:
    """A virtual CAN channel name no other test uses."""
    return f"{prefix}-{uuid.uuid4().hex}"


def example_config(n_drives: int = 5, channel: str | None = None,
                   model: DriveModel = MINI_CHEETAH,
                   limits: JointLimits = JointLimits(q_min=-3.0, q_max=3.0, v_max=20.0,
                                                     tau_max=12.0),
                   **bus_overrides) -> DriveBusConfig:
    """``n_drives`` drives j1..jN with CAN ids 1..N on a virtual bus."""
    bus = replace(BusConfig(interface="virtual", channel=channel or unique_channel()),
                  **bus_overrides)
    drives = tuple(DriveSpec(f"j{i + 1}", i + 1, model, limits) for i in range(n_drives))
    return DriveBusConfig(bus=bus, drives=drives)


class FrameListener:
    """A passive extra node on a virtual channel: sees every frame anybody sends."""

    def __init__(self, channel: str):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[tuple[int, bytes]] = []

    def poll(self) -> list[tuple[int, bytes]]:
        """Drain the queue; returns the new (arbitration_id, data) pairs (also
        appended to :attr:`frames`)."""
        new = []
        while (m := self.bus.recv(timeout=0)) is not None:
            new.append((m.arbitration_id, bytes(m.data)))
        self.frames.extend(new)
        return new

    def close(self) -> None:
        self.bus.shutdown()

    def __enter__(self) -> "FrameListener":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
