"""MCAP run recorder: one file per step / repetition (:func:`run_file_name`).

Topics (schema name in brackets; Foxglove schemas where one fits), JSON-encoded:

=========================  ==========================================
``/can/tx``, ``/can/rx``   every command / reply frame [lab.CanFrame]
``/joint_states``          decoded drive replies [foxglove.JointStates]
``/controller/reference``  clamped references sent [lab.JointReference]
``/ft/wrench``             F/T samples [lab.Wrench]
``/events``                arm, fault, e-stop, ... [foxglove.Log + kind, drive]
``/block/pose``            block centre and yaw, 100 Hz (simulated rig) [lab.BlockPose]
``/outcome``               one repetition's result, once [lab.Outcome]
``/drives/status``         drive temperature, error code on change [lab.DriveStatus]
``/bus/stats``             each CAN channel's statistics, end of a motion [lab.BusStats]
=========================  ==========================================

and, for Foxglove's 3D panel (:mod:`lab.sim.replay3d`), ``/robot_description`` (JSON) and the
protobuf-encoded ``/tf`` [foxglove.FrameTransforms] and ``/scene`` [foxglove.SceneUpdate]
written through :meth:`Recorder.log_foxglove`; :func:`read_messages` decodes both encodings.

Timestamps: ``log_time`` / ``publish_time`` in ns from the recorder's clock
(monotonic by default, sim time in simulation; the wall-clock/monotonic pair
at start is in the ``recording`` metadata record); message ``timestamp`` fields
use the Foxglove ``{sec, nsec}`` layout.

Crash safety: messages go into chunks that are closed and flushed to the OS
every ``chunk_size`` bytes (default 64 KiB) and optionally every
``flush_every`` messages, so a process killed with SIGKILL leaves a file whose
messages up to the last complete chunk read back with :func:`read_messages`
(:mod:`lab.logs.recording`, a stream reader that stops cleanly at the truncation).  Protocol,
calibration and plan go in as metadata (``add_metadata``) or attachments
(``add_attachment``).

A write that fails (a full disk: ``ENOSPC``) raises its OSError once, where it happened; the
recorder then keeps it in :attr:`Recorder.error`, closes its file as it is (truncated at the
last complete chunk: :mod:`lab.logs.recovery` makes it whole once there is space) and drops
every later message without raising (counted in ``messages_dropped``), so that the safe
sequence of the drives, which logs its frames, is never interrupted by the full disk.
:meth:`Recorder.check` raises the error again for whoever must stop on it (the runner asks
every control cycle).

Deferred writes (:meth:`Recorder.defer`, a live loop; :mod:`lab.logs.deferral`): the per-cycle
messages are queued and encoded while the loop's frames are on the wire; ``flush`` and
``close`` write the queues first.  A killed process loses them, as it loses the open chunk.

Live view: a recorder made inside :func:`mirrored_to` hands every message it writes — topic,
encoding, schema and bytes as the file gets them — to that tee as well (``lab --live``:
:mod:`lab.logs.live`); the tee, not the recorder, keeps that from costing the loop.
"""

from __future__ import annotations

import json
import os
import threading
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, BinaryIO, Callable, Mapping, Protocol, Sequence

from mcap.writer import CompressionType, Writer

from lab.logs.deferral import Deferral, deferrable
from lab.logs.mcap_sink import MessageSink
from lab.logs.schemas import SCHEMAS, TOPICS
from lab.system.stop_signals import held

_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def _num(x) -> float | None:
    """float, or None (JSON null) for NaN/inf, which JSON cannot carry."""
    x = float(x)
    return x if x - x == 0.0 else None


def _jf(x) -> str:
    """A float as json.dumps(allow_nan=True) writes it."""
    x = float(x)
    if x - x == 0.0:
        return repr(x)
    return "NaN" if x != x else ("Infinity" if x > 0 else "-Infinity")


def stamp(t_ns: int) -> dict[str, int]:
    """ns -> Foxglove ``{sec, nsec}``."""
    t = int(t_ns)
    return {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}


class Tee(Protocol):
    """What a recorder mirrors its messages to (:class:`lab.logs.live.LiveView`); neither
    call may raise or block."""

    def channel(self, topic: str, message_encoding: str, schema_name: str,
                schema_encoding: str, schema_data: bytes) -> Any: ...

    def message(self, channel: Any, data: bytes, t_ns: int) -> None: ...


_tee: Tee | None = None          # the tee of the recorders made now (mirrored_to)


@contextmanager
def mirrored_to(tee: Tee | None):
    """Every :class:`Recorder` made inside mirrors its messages to ``tee``."""
    global _tee
    before, _tee = _tee, tee
    try:
        yield tee
    finally:
        _tee = before


def json_schema_bytes(schema: Mapping[str, Any]) -> bytes:
    """A JSON schema as the recorder stores it (and a tee advertises it)."""
    return json.dumps(dict(schema)).encode()


def standard_channels() -> list[tuple[str, str, str, str, bytes]]:
    """(topic, message encoding, schema name, schema encoding, schema bytes) of the JSON topics
    of :data:`TOPICS`, as a recorder registers them (for a tee to announce them early)."""
    return [(topic, "json", name, "jsonschema", json_schema_bytes(SCHEMAS[name]))
            for topic, name in TOPICS.items()]


def run_file_name(step: str, repetition: int | None = None, k: float = 1.0) -> str:
    """A file in a run folder (the runner's, the report's): ``<step>_rep<NN>.mcap`` per
    repetition, ``<step>_k<k>.mcap`` per time scale (``execute_rep01.mcap``,
    ``time_scaling_k1.50.mcap``)."""
    return (f"{step}_rep{repetition:02d}.mcap" if repetition is not None
            else f"{step}_k{k:.2f}.mcap")


def run_file_path(directory: str | os.PathLike, run: str, repetition: int | None = None,
                  when: datetime | None = None) -> Path:
    """A recording outside a run folder: ``<directory>/<run>[_rep<NNN>]_<UTC timestamp>.mcap``
    (one file per run or repetition)."""
    when = when or datetime.now(timezone.utc)
    rep = "" if repetition is None else f"_rep{repetition:03d}"
    return Path(directory) / f"{run}{rep}_{when.strftime('%Y%m%dT%H%M%S%fZ')}.mcap"


class Recorder(Deferral):
    """Incremental MCAP writer (thread safe: the F/T reader thread and the
    control loop may log concurrently).

    Implements the drive bus' ``BusRecorder`` protocol (:mod:`drivers.bus_recording`).
    """

    def __init__(self, path: str | os.PathLike, *, chunk_size: int = 64 * 1024,
                 flush_every: int | None = None, compression: str = "zstd",
                 time_ns: Callable[[], int] = time.monotonic_ns, profile: str = "",
                 fsync: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._time_ns = time_ns
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}[compression]
        self.error: OSError | None = None      # the failed write (see the module doc)
        self.messages_dropped = 0              # messages given after it
        self._closed = False
        self._fh: BinaryIO = open(self.path, "wb")
        # The writer's own chunking is disabled in favour of ours (it finalises a
        # chunk only when full but never flushes the file object).
        self._w = Writer(self._fh, chunk_size=1 << 62, compression=comp)
        self._sink = MessageSink(self._w)
        self._names: dict[tuple, list[str]] = {}
        self.chunk_size = int(chunk_size)
        self.flush_every = flush_every
        self.fsync = fsync
        # every write holds the lock inside stop_signals.held(): an e-stop handler that fires
        # mid-write (and logs) runs after the write instead of waiting on the lock forever
        self._lock = threading.Lock()
        self._schema_defs: dict[str, dict[str, Any]] = dict(SCHEMAS)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._tee = _tee
        self._tee_channels: dict[int, Any] = {}      # MCAP channel id -> the tee's channel
        self._pending_bytes = 0
        self._pending_msgs = 0
        Deferral.__init__(self)
        self.messages_written = 0      # added to the writer
        self.messages_flushed = 0      # in complete chunks on disk
        self.chunks_written = 0
        with self._io():
            self._w.start(profile=profile, library="cio-lab recorder")
        self.add_metadata("recording", {
            "wall_start_utc": datetime.now(timezone.utc).isoformat(),
            "clock_start_ns": str(self._time_ns()),
            "monotonic_start_ns": str(time.monotonic_ns()),
            "chunk_size": str(self.chunk_size),
        })

    # ------------------------------------------------------------- generic
    def log(self, topic: str, msg: Mapping[str, Any], t_ns: int | None = None,
            schema_name: str | None = None) -> None:
        """Write one JSON message; ``schema_name`` required for unknown topics
        (a schema of that name must be in :data:`SCHEMAS` or registered with
        :meth:`register_schema`)."""
        t = self._time_ns() if t_ns is None else int(t_ns)
        data = json.dumps(msg, separators=(",", ":"), allow_nan=True).encode()
        self._add(topic, data, t, schema_name or TOPICS.get(topic))

    def log_foxglove(self, topic: str, message, t_ns: int) -> None:
        """Write one foxglove-sdk message (``foxglove.messages.*``), protobuf-encoded with the
        SDK's own schema, as Foxglove's panels read it."""
        self._add(topic, message.encode(), int(t_ns), type(message).get_schema)

    def _add(self, topic: str, data: bytes, t: int, schema) -> None:
        """Append one message; ``schema``: a JSON schema's name, or the foxglove-sdk
        ``get_schema`` of a protobuf message (used when the topic's channel is new)."""
        with held(), self._lock:
            if self._closed:
                if self.error is not None:
                    self.messages_dropped += 1
                    return
                self._check_open()
            ch = self._channels.get(topic)
            if ch is None:
                ch = (self._register_protobuf(topic, schema()) if callable(schema)
                      else self._register_channel(topic, schema))
            seq = self._seq[ch] = self._seq[ch] + 1
            self._sink.add(ch, t, data, seq)
            if self._tee is not None:
                self._tee.message(self._tee_channels[ch], data, t)
            self.messages_written += 1
            self._pending_msgs += 1
            self._pending_bytes += len(data) + 31
            if self._pending_bytes >= self.chunk_size or (
                    self.flush_every is not None and self._pending_msgs >= self.flush_every):
                self._flush_locked()

    def register_schema(self, name: str, schema: Mapping[str, Any]) -> None:
        """Make a JSON schema available to :meth:`log` for this recorder."""
        with held(), self._lock:
            self._schema_defs[name] = dict(schema)

    # ------------------------------------------------------------ typed API
    # the per-cycle messages are @deferrable: queued as their arguments while defer() is on
    def log_can_frame(self, direction: str, arbitration_id: int, data: bytes, t_ns: int) -> None:
        if direction not in ("tx", "rx"):
            raise ValueError(f"CAN direction {direction!r}: 'tx' or 'rx'")
        self._can_frame(direction, arbitration_id, data, t_ns)

    @deferrable
    def _can_frame(self, direction: str, arbitration_id: int, data: bytes, t_ns: int) -> None:
        self._log_text(f"/can/{direction}", t_ns, f'"direction":"{direction}",'
                       f'"id":{int(arbitration_id)},"dlc":{len(data)},'
                       f'"data":"{bytes(data).hex()}"')

    @deferrable
    def log_joint_states(self, names: Sequence[str], positions: Sequence[float],
                         velocities: Sequence[float], efforts: Sequence[float], t_ns: int) -> None:
        # foxglove.JointState: position/velocity/effort are optional -> omitted if NaN
        joints = ",".join(
            "{" + ",".join([f'"name":{n}'] + [f'"{k}":{x!r}' for k, x in
                                               (("position", _num(p)), ("velocity", _num(v)),
                                                ("effort", _num(e))) if x is not None]) + "}"
            for n, p, v, e in zip(self._json_names(names), positions, velocities, efforts))
        self._log_text("/joint_states", t_ns, '"joints":[' + joints + "]")

    @deferrable
    def log_reference(self, names: Sequence[str], positions: Sequence[float],
                      velocities: Sequence[float], kp: Sequence[float], kd: Sequence[float],
                      torque_ff: Sequence[float], t_ns: int) -> None:
        joints = ",".join(
            f'{{"name":{n},"position":{_jf(p)},"velocity":{_jf(v)},"kp":{_jf(a)},'
            f'"kd":{_jf(b)},"effort":{_jf(e)}}}'
            for n, p, v, a, b, e in zip(self._json_names(names), positions, velocities, kp, kd,
                                        torque_ff))
        self._log_text("/controller/reference", t_ns, '"joints":[' + joints + "]")

    def log_drive_status(self, names: Sequence[str], temperatures_c: Sequence[float | None],
                         error_codes: Sequence[int | None], t_ns: int) -> None:
        drives = [{"name": n, "temperature_c": None if t is None else _num(t),
                   "error_code": None if e is None else int(e)}
                  for n, t, e in zip(names, temperatures_c, error_codes)]
        self.log("/drives/status", {"timestamp": stamp(t_ns), "drives": drives}, t_ns)

    def log_bus_stats(self, channel: str, summary: Mapping[str, Any], t_ns: int) -> None:
        """One CAN channel's statistics (drivers.bus_stats.CycleStats.summary)."""
        msg = {"timestamp": stamp(t_ns), "channel": str(channel),
               "cycles": int(summary.get("cycles", 0)),
               **{k: summary.get(k) for k in ("latency_median_ns", "latency_p99_ns",
                                              "latency_max_ns")},
               "missed_replies": [{"name": str(n), "count": int(c)} for n, c in
                                  dict(summary.get("missed_replies", {})).items()],
               "frames": {str(k): int(v) for k, v in dict(summary.get("frames", {})).items()}}
        self.log("/bus/stats", msg, t_ns)

    @deferrable
    def log_wrench(self, t_ns: int, wrench: Sequence[float], rdt_sequence: int = 0,
                   ft_sequence: int = 0, status: int = 0, frame_id: str = "ft_sensor") -> None:
        w = ["null" if x is None else repr(x) for x in (_num(x) for x in wrench)]
        self._log_text("/ft/wrench", t_ns,
                       f'"frame_id":{json.dumps(frame_id)},'
                       f'"force":{{"x":{w[0]},"y":{w[1]},"z":{w[2]}}},'
                       f'"torque":{{"x":{w[3]},"y":{w[4]},"z":{w[5]}}},'
                       f'"rdt_sequence":{int(rdt_sequence)},"ft_sequence":{int(ft_sequence)},'
                       f'"status":{int(status)}')

    # the per-cycle messages are formatted, not json.dumps'd (they are most of a cycle's cost)
    def _log_text(self, topic: str, t_ns: int, fields: str) -> None:
        """One message ``{"timestamp": {sec, nsec}, <fields>}`` on a known topic."""
        t = int(t_ns)
        text = f'{{"timestamp":{{"sec":{t // 1_000_000_000},"nsec":{t % 1_000_000_000}}},{fields}}}'
        self._add(topic, text.encode(), t, TOPICS[topic])

    def _json_names(self, names: Sequence[str]) -> list[str]:
        key = tuple(names)
        out = self._names.get(key)
        if out is None:
            out = self._names[key] = [json.dumps(str(n)) for n in key]
        return out

    def log_ft_sample(self, sample) -> None:
        """Adapter for ``drivers.ati_netft.NetFT(on_sample=recorder.log_ft_sample)``."""
        self.log_wrench(sample.t_ns, sample.wrench, sample.rdt_sequence, sample.ft_sequence,
                        sample.status)

    def log_event(self, kind: str, message: str, t_ns: int | None = None,
                  drive: str | None = None, level: str = "info") -> None:
        t = self._time_ns() if t_ns is None else int(t_ns)
        self.log("/events", {"timestamp": stamp(t), "level": _LEVELS.get(level, 0),
                             "message": message, "name": "lab", "file": "", "line": 0,
                             "kind": kind, "drive": drive}, t)
        if level in ("error", "fatal"):
            self.flush()  # faults reach the disk at once

    # ----------------------------------------------------- metadata, files
    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        bad = {k: v for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)}
        if bad:
            raise TypeError(f"metadata {name!r}: keys and values must be str, got {bad}")
        with held(), self._lock:
            if self._check_open():
                with self._io():
                    self._w.add_metadata(name, dict(data))
                    self._fh.flush()

    def add_attachment(self, name: str, media_type: str, data: bytes,
                       t_ns: int | None = None) -> None:
        t = self._time_ns() if t_ns is None else int(t_ns)
        with held(), self._lock:
            if self._check_open():
                with self._io():
                    self._w.add_attachment(create_time=t, log_time=t, name=name,
                                           media_type=media_type, data=bytes(data))
                    self._fh.flush()

    # ------------------------------------------------------------ lifecycle
    def flush(self) -> None:
        """Close the current chunk and push it to the OS."""
        self.write_deferred(None)
        with held(), self._lock:
            if not self._closed:
                self._flush_locked()

    def close(self) -> None:
        """Finish the file (summary, footer).  Idempotent."""
        if not self._closed:
            self.write_deferred(None)
            self._deferred = None
        with held(), self._lock:
            if self._closed:
                return
            self._flush_locked()
            with self._io():
                self._w.finish()
                self._fh.flush()
                if self.fsync:
                    os.fsync(self._fh.fileno())
                self._fh.close()
            self._closed = True

    def check(self) -> None:
        """Raise the failed write's error again (an OSError naming this file), if one failed."""
        if self.error is not None:
            e = self.error
            raise OSError(e.errno, e.strerror or str(e), str(self.path))

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ internals
    def _check_open(self) -> bool:
        """True if the file takes writes; False if a write failed (they are dropped)."""
        if self._closed:
            if self.error is not None:
                return False
            raise ValueError(f"recorder {self.path} is closed")
        return True

    @contextmanager
    def _io(self):
        """Writes to the file: a failure is kept, the file closed as it is, the error raised."""
        try:
            yield
        except OSError as exc:
            if self.error is None:
                self.error = exc if exc.filename else OSError(exc.errno, exc.strerror,
                                                               str(self.path))
            self._closed = True
            try:
                self._fh.close()            # flushes what it can, closes the descriptor anyway
            except OSError:
                pass
            raise self.error from None

    def _register_channel(self, topic: str, schema_name: str | None) -> int:
        if schema_name is None or schema_name not in self._schema_defs:
            raise ValueError(f"topic {topic!r}: unknown schema {schema_name!r}")
        sid = self._schemas.get(schema_name)
        if sid is None:
            sid = self._w.register_schema(schema_name, "jsonschema",
                                          json_schema_bytes(self._schema_defs[schema_name]))
            self._schemas[schema_name] = sid
        return self._new_channel(topic, "json", sid, (schema_name, "jsonschema", lambda:
                                 json_schema_bytes(self._schema_defs[schema_name])))

    def _register_protobuf(self, topic: str, schema) -> int:
        sid = self._schemas.get(schema.name)
        if sid is None:
            sid = self._schemas[schema.name] = self._w.register_schema(
                schema.name, schema.encoding, bytes(schema.data))
        return self._new_channel(topic, "protobuf", sid,
                                 (schema.name, schema.encoding, lambda: bytes(schema.data)))

    def _new_channel(self, topic: str, encoding: str, schema_id: int, schema) -> int:
        ch = self._w.register_channel(topic, encoding, schema_id)
        self._channels[topic] = ch
        self._seq[ch] = 0
        if self._tee is not None:
            name, schema_encoding, data = schema
            self._tee_channels[ch] = self._tee.channel(topic, encoding, name, schema_encoding,
                                                       data())
        return ch

    def _flush_locked(self) -> None:
        if self._pending_msgs:
            with self._io():
                self._w.flush()  # finalise the chunk, write it out, flush the file object
                if self.fsync:
                    os.fsync(self._fh.fileno())
            self.chunks_written += 1
            self.messages_flushed += self._pending_msgs
        self._pending_msgs = 0
        self._pending_bytes = 0


# reading lives in lab.logs.recording; re-exported for the callers that know it from here
from lab.logs.recording import (MCAP_MAGIC, RecordingContents, read_messages,  # noqa: E402,F401
                                read_recording)

__all__ = ["MCAP_MAGIC", "Recorder", "Tee", "json_schema_bytes", "mirrored_to", "standard_channels", "RecordingContents", "SCHEMAS", "TOPICS", "read_messages",
           "read_recording", "run_file_name", "run_file_path", "stamp"]
