"""Reading MCAP run recordings, also truncated ones: a stream reader that stops cleanly at the
truncation of a crashed writer (lab.logs.recorder writes them; lab.logs.recovery rewrites them
whole).  JSON-encoded messages come back as dicts, protobuf-encoded ones (the Foxglove 3D
replay) are decoded from the schema stored in the file."""
from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Iterable, Iterator

from mcap.exceptions import McapError
from mcap.records import Attachment, Chunk, Footer, Metadata
from mcap.records import Message as McapMessage
from mcap.records import Channel as McapChannel
from mcap.records import Schema as McapSchema
from mcap.stream_reader import StreamReader, breakup_chunk

from lab.logs.protobuf_decode import Decoder
from planners.textfile import open_regular


# ============================================================== reading
@dataclass
class RecordingContents:
    messages: list[tuple[str, int, dict]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    complete: bool = False  # footer reached (file closed properly)
    started: bool = False   # the file begins with the MCAP magic (False: an empty file,
    #                         nothing was recorded)


MCAP_MAGIC = b"\x89MCAP0\r\n"
#: the largest MCAP file a reader opens.  Decoded, a recording takes ~20 times its size in
#: memory (exp3's 9 MB repetition at 1 kHz with the 3-D replay: 200 MB and 3.7 s): 256 MiB is
#: ~5 GB and a minute or two, ~30 times the longest shipped repetition
MAX_MCAP_BYTES = 256 << 20
#: ... and of its chunks decompressed, at most this in all (exp3's repetition: 44 MB from 9 MB
#: of zstd, decoded into 200 MB of messages): a few kB of zeros can claim gigabytes
MAX_RECORD_BYTES = 1 << 30


class RecordingError(ValueError):
    """A path that is no recording to read: not a regular file (a directory, a device, a
    FIFO, a socket, a link to one), too large, or without the MCAP magic."""


def open_recording(path: str | os.PathLike) -> BinaryIO:
    """``path`` opened for reading, checked first (planners.textfile.open_regular): a regular
    file of at most MAX_MCAP_BYTES — a link to /dev/zero would stream without end."""
    return open_regular(path, "MCAP", MAX_MCAP_BYTES,
                        lambda src, _field, message: RecordingError(f"{src}: {message}"))


class _StrictFile:
    """File wrapper whose short reads count as end of file (a truncated record
    then ends the stream instead of being parsed half); at most MAX_MCAP_BYTES in all
    (a file still being written may grow)."""

    def __init__(self, fh: BinaryIO):
        self._fh = fh
        self._left = MAX_MCAP_BYTES

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0 or n > self._left:
            return b""
        data = self._fh.read(n)
        self._left -= len(data)
        if len(data) < n:
            return b""
        return data


def _iter_records(path: str | os.PathLike, state: dict) -> Iterator[Any]:
    with open_recording(path) as fh:
        magic = fh.read(len(MCAP_MAGIC))
        if len(magic) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(magic):
            return  # killed before the header was written: nothing to read
        if magic != MCAP_MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (magic {magic[:8]!r})")
        state["started"] = True
        reader = StreamReader(_StrictFile(fh), skip_magic=True, emit_chunks=True,
                              record_size_limit=MAX_MCAP_BYTES)
        it = reader.records
        unpacked = 0
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except (McapError, ValueError, struct.error, UnicodeDecodeError):
                return  # truncated / torn tail: stop cleanly
            if isinstance(rec, Chunk):
                unpacked += rec.uncompressed_size
                if unpacked > MAX_RECORD_BYTES:
                    raise RecordingError(f"{path}: its chunks decompress to more than "
                                         f"{MAX_RECORD_BYTES} bytes: too large to read")
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception:  # noqa: BLE001 - torn or corrupt last chunk
                    return
                yield from inner
            else:
                if isinstance(rec, Footer):
                    state["complete"] = fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
                yield rec


def _decode_stream(path, topics: frozenset[str] | None = None) -> Iterator[tuple[str, Any]]:
    state: dict = {}
    schemas: dict[int, McapSchema] = {}
    channels: dict[int, McapChannel] = {}
    decoders: dict[int, Decoder] = {}
    for rec in _iter_records(path, state):
        if isinstance(rec, McapSchema):
            schemas[rec.id] = rec
        elif isinstance(rec, McapChannel):
            channels[rec.id] = rec
        elif isinstance(rec, McapMessage):
            ch = channels.get(rec.channel_id)
            if ch is None or (topics is not None and ch.topic not in topics):
                continue                # (a topic not asked for is never decoded)
            if ch.message_encoding == "json":
                yield "message", (ch.topic, rec.log_time, json.loads(rec.data))
            elif ch.message_encoding == "protobuf" and ch.schema_id in schemas:
                schema = schemas[ch.schema_id]
                if schema.id not in decoders:
                    decoders[schema.id] = Decoder(schema.data)
                yield "message", (ch.topic, rec.log_time,
                                  decoders[schema.id].decode(schema.name, rec.data))
            else:
                yield "message", (ch.topic, rec.log_time, {"_raw": rec.data})
        elif isinstance(rec, Metadata):
            yield "metadata", (rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment):
            yield "attachment", (rec.name, rec.media_type, rec.data)
    yield "end", (state.get("complete", False), state.get("started", False))


def read_messages(path: str | os.PathLike) -> Iterator[tuple[str, int, dict]]:
    """Yield ``(topic, log_time_ns, decoded dict)`` in file order from a
    complete or truncated MCAP (stops cleanly at the last complete record /
    chunk; a torn chunk is dropped whole)."""
    for kind, payload in _decode_stream(path):
        if kind == "message":
            yield payload


def read_recording(path: str | os.PathLike,
                   topics: Iterable[str] | None = None) -> RecordingContents:
    """Everything readable in one pass: messages (of ``topics`` only, if given), metadata,
    attachments and whether the file is complete (closed properly)."""
    out = RecordingContents()
    for kind, payload in _decode_stream(path, None if topics is None else frozenset(topics)):
        if kind == "message":
            out.messages.append(payload)
        elif kind == "metadata":
            out.metadata[payload[0]] = payload[1]
        elif kind == "attachment":
            out.attachments[payload[0]] = (payload[1], payload[2])
        elif kind == "end":
            out.complete, out.started = payload
    return out


__all__ = ["MAX_MCAP_BYTES", "MCAP_MAGIC", "RecordingContents", "RecordingError",
           "open_recording", "read_messages", "read_recording"]
