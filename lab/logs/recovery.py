"""Make MCAP files of a crashed run readable by standard MCAP readers.

A recorder killed with SIGKILL leaves a file without summary and footer (and maybe a
torn last chunk): :func:`lab.logs.recorder.read_messages` streams it up to the truncation,
but seeking readers such as ``mcap.reader.make_reader`` and the tools built on them
refuse it.  :func:`recover_file` rewrites such a file as a complete, indexed MCAP with
every record up to the last complete chunk -- schemas, channels, messages, metadata and
attachments -- keeps the original beside it as ``<name>.orig`` and swaps the new file
in with one atomic rename.  The new file carries a ``recovery`` metadata record (the
original's name and size, what was kept), so a reader can still tell that the run was
cut short.  Complete files are left alone, so recovering twice is a no-op.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import Writer

from planners.atomic import atomic_path
from lab.logs.recording import MCAP_MAGIC, RecordingError, _iter_records, open_recording


class RecoveryError(ValueError):
    """A file that cannot be recovered (not an MCAP file)."""


@dataclass(frozen=True)
class Recovery:
    path: str
    status: str               # "complete" (left alone), "recovered" or "not_mcap"
    original: str = ""        # where the truncated original was kept
    error: str = ""           # why a file could not be recovered
    messages: int = 0         # messages in the recovered file
    attachments: int = 0
    metadata: int = 0


def is_complete(path: str | os.PathLike) -> bool:
    """True if a seeking reader can open ``path`` (footer and summary intact)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(-len(MCAP_MAGIC), os.SEEK_END)
            if fh.read() != MCAP_MAGIC:
                return False
            fh.seek(0)
            make_reader(fh).get_summary()
        return True
    except Exception:  # noqa: BLE001 - any failure to seek/parse means "not readable"
        return False


def recover_file(path: str | os.PathLike) -> Recovery:
    """Rewrite a truncated MCAP as a complete one (see module doc)."""
    src = Path(path)
    try:                  # a regular file of bounded size (a link to /dev/zero never ends)
        open_recording(src).close()
    except RecordingError as exc:
        raise RecoveryError(str(exc)) from None
    if is_complete(src):
        return Recovery(str(src), "complete")
    kept = _aside(src)
    counts = {"messages": 0, "attachments": 0, "metadata": 0}
    with atomic_path(src) as tmp:
        with open(tmp, "xb") as out:
            try:
                _copy(src, out, counts)
            except RecordingError as exc:
                raise RecoveryError(str(exc)) from None
        if not is_complete(tmp):
            raise RecoveryError(f"{src}: the rewritten file does not read back")
        _keep(src, kept)          # the original stays, under its new name, before the swap
    return Recovery(str(src), "recovered", str(kept), **counts)


def recover_run(run_dir: str | os.PathLike) -> list[Recovery]:
    """:func:`recover_file` on every ``*.mcap`` of a run folder (the files `lab report`
    reads); a file that is no MCAP at all is listed as ``not_mcap`` and left alone."""
    out = []
    for p in sorted(Path(run_dir).glob("*.mcap")):
        try:
            out.append(recover_file(p))
        except RecoveryError as exc:
            out.append(Recovery(str(p), "not_mcap", error=str(exc)))
    return out


def _copy(src: Path, out, counts: dict) -> None:
    """Every record the stream reader gets out of ``src``, re-indexed into ``out``."""
    state: dict = {}
    records = _iter_records(src, state)
    try:
        first = next(records, None)
    except ValueError as exc:  # bad magic
        raise RecoveryError(str(exc)) from None
    w = Writer(out)
    w.start(profile=first.profile if isinstance(first, Header) else "",
            library=(first.library if isinstance(first, Header) else "") + " (recovered)")
    schemas: dict[int, int] = {0: 0}        # old id -> new id (0: no schema)
    channels: dict[int, int] = {}
    for rec in records:
        if isinstance(rec, Schema):
            if rec.id not in schemas:
                schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in channels and rec.schema_id in schemas:
                channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                      schemas[rec.schema_id], dict(rec.metadata))
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is not None:  # a message always follows its channel in a valid stream
                w.add_message(ch, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                counts["messages"] += 1
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            counts["attachments"] += 1
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
            counts["metadata"] += 1
    w.add_metadata("recovery", {"original_name": src.name,
                                "original_bytes": str(src.stat().st_size),
                                "complete_chunks_only": "true",
                                "messages": str(counts["messages"]),
                                "recovered_utc": datetime.now(timezone.utc).isoformat()})
    w.finish()


def _aside(src: Path) -> Path:
    """``<name>.orig`` (or ``.orig.N`` if that exists already)."""
    kept = src.with_name(src.name + ".orig")
    n = 1
    while kept.exists():
        kept = src.with_name(f"{src.name}.orig.{n}")
        n += 1
    return kept


def _keep(src: Path, kept: Path) -> None:
    try:
        os.link(src, kept)        # a second name for the same bytes: instant, no copy
    except OSError:               # (file systems without hard links)
        shutil.copy2(src, kept)
