"""The force/torque sensor inside the emulated rig's process: an
:class:`~drivers.ati_emulator.AtiEmulator` on UDP, one RDT sample per physics step of the plant,
in wall-clock time (the adapter steps the plant on the monotonic clock).

What it measures is the plant's ``tool_wrench()`` (6 values, N and N·m, e.g. a pybullet world's
contact force on the tool; zeros for a plant without one), read once per step in the adapter's
thread and cached, so the emulator's command thread (a set-bias request) never touches the
plant.  Settings (the ``ft`` field of :class:`~drivers.slcan_drives.AdapterConfig`):

``host`` (default 127.0.0.1; e.g. a veth address inside a network namespace), ``port`` (0: an
ephemeral one, reported in the adapter's ready line), ``noise_std`` (σ, one or 6 values),
``seed``, ``counts_per_force`` / ``counts_per_torque`` (the sensor's calibration), ``options``
(further :class:`AtiEmulator` keyword arguments, passed as they are: e.g. ``loss``,
``delay_s``, ``jitter_s``).

Control requests (the adapter's ``ft`` op, ``what``): ``drop_next`` (``k``), ``set_link``
(``loss`` 0..1, ``delay_s``, ``jitter_s``; None keeps a value: the link impaired while the
rig runs) and ``stats`` (the emulator's counters: sent, dropped, delayed, pending, the link).
"""

from __future__ import annotations

import numpy as np

from .ati_emulator import AtiEmulator
from .rdt_protocol import FTCalibration

__all__ = ["FtSide"]


class FtSide:
    def __init__(self, plant, settings: dict):
        s = dict(settings)
        self._source = getattr(plant, "tool_wrench", None)
        self._wrench = np.zeros(6)
        cal = FTCalibration(float(s.get("counts_per_force", 1e6)),
                            float(s.get("counts_per_torque", 1e6)))
        noise = s.get("noise_std", 0.0)
        self.ati = AtiEmulator(lambda: self._wrench, noise_std=np.asarray(noise, float),
                               seed=int(s.get("seed", 0)), calibration=cal,
                               host=str(s.get("host", "127.0.0.1")), port=int(s.get("port", 0)),
                               **dict(s.get("options") or {}))
        self.address = self.ati.address
        self.samples = 0

    def sample(self) -> None:
        """After a plant step: what the sensor feels now, one datagram (if streaming)."""
        if self._source is not None:
            self._wrench = np.asarray(self._source(), float)
        self.ati.emit(1)
        self.samples += 1

    def control(self, req: dict):
        what = req.get("what")
        if what == "drop_next":
            self.ati.drop_next(int(req.get("k", 1)))
            return None
        if what == "set_link":
            link = self.ati.set_link(loss=req.get("loss"), delay_s=req.get("delay_s"),
                                     jitter_s=req.get("jitter_s"))
            return {"loss": link.loss, "delay_s": link.delay_s, "jitter_s": link.jitter_s}
        if what == "stats":
            return self.stats()
        raise ValueError(f"unknown F/T request {what!r}")

    def stats(self) -> dict:
        a = self.ati
        return {**a.counters(), "address": list(self.address), "samples": self.samples,
                "bad_requests": a.bad_requests}

    def close(self) -> None:
        self.ati.close()
