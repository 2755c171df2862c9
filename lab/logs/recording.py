"""Reading MCAP run recordings, also truncated ones: a stream reader that stops cleanly at the
truncation of a crashed writer (lab.logs.recorder writes them; lab.logs.recovery rewrites them
whole).  JSON-encoded messages come back as dicts, protobuf-encoded ones (the Foxglove 3D
replay) are decoded from the schema stored in the file."""
from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Iterator

from mcap.exceptions import McapError
from mcap.records import Attachment, Chunk, Footer, Metadata
from mcap.records import Message as McapMessage
from mcap.records import Channel as McapChannel
from mcap.records import Schema as McapSchema
from mcap.stream_reader import StreamReader, breakup_chunk

from lab.logs.protobuf_decode import Decoder


# ============================================================== reading
@dataclass
class RecordingContents:
    messages: list[tuple[str, int, dict]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    complete: bool = False  # footer reached (file closed properly)


MCAP_MAGIC = b"\x89MCAP0\r\n"


class _StrictFile:
    """File wrapper whose short reads count as end of file (a truncated record
    then ends the stream instead of being parsed half)."""

    def __init__(self, fh: BinaryIO):
        self._fh = fh

    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(n)
        if n is not None and n >= 0 and len(data) < n:
            return b""
        return data


def _iter_records(path: str | os.PathLike, state: dict) -> Iterator[Any]:
    with open(path, "rb") as fh:
        magic = fh.read(len(MCAP_MAGIC))
        if len(magic) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(magic):
            return  # killed before the header was written: nothing to read
        if magic != MCAP_MAGIC:
            raise ValueError(f"{path}: not an MCAP file (magic {magic!r})")
        reader = StreamReader(_StrictFile(fh), skip_magic=True, emit_chunks=True,
                              record_size_limit=1 << 31)
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except (McapError, ValueError, struct.error, UnicodeDecodeError):
                return  # truncated / torn tail: stop cleanly
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception:  # noqa: BLE001 - torn or corrupt last chunk
                    return
                yield from inner
            else:
                if isinstance(rec, Footer):
                    state["complete"] = fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
                yield rec


def _decode_stream(path) -> Iterator[tuple[str, Any]]:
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
            if ch is None:
                continue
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
    yield "end", state.get("complete", False)


def read_messages(path: str | os.PathLike) -> Iterator[tuple[str, int, dict]]:
    """Yield ``(topic, log_time_ns, decoded dict)`` in file order from a
    complete or truncated MCAP (stops cleanly at the last complete record /
    chunk; a torn chunk is dropped whole)."""
    for kind, payload in _decode_stream(path):
        if kind == "message":
            yield payload


def read_recording(path: str | os.PathLike) -> RecordingContents:
    """Everything readable in one pass: messages, metadata, attachments and
    whether the file is complete (closed properly)."""
    out = RecordingContents()
    for kind, payload in _decode_stream(path):
        if kind == "message":
            out.messages.append(payload)
        elif kind == "metadata":
            out.metadata[payload[0]] = payload[1]
        elif kind == "attachment":
            out.attachments[payload[0]] = (payload[1], payload[2])
        elif kind == "end":
            out.complete = bool(payload)
    return out


__all__ = ["MCAP_MAGIC", "RecordingContents", "read_messages", "read_recording"]
