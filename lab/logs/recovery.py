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

Only the folder's owner rewrites (issue 24): recovery takes the folder's lock
(:mod:`lab.logs.ownership`) and raises :class:`~lab.logs.ownership.FolderBusy` naming the
owner when `lab run` (or another recovery) holds it — a file still being written is not a
crashed one.  Before rewriting anything it checks that the folder's disk has room for every
rewrite (:data:`REWRITE_FACTOR` × the file + 1 MiB each) and raises :class:`NoSpace` if not;
an ENOSPC during a rewrite removes the partial new file and leaves the original untouched
(also :class:`NoSpace`).  A folder recovered while its writer was still writing (before the
lock existed) holds the truncated copy as ``<name>`` and the writer's complete file as
``<name>.orig``: :func:`best_file` points readers at the complete one, and recovery puts it
back under its name (status ``restored``).  :func:`plan_run` says what recovery would do,
changing nothing.
"""
from __future__ import annotations

import errno
import os
import shutil
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import Writer

from lab.logs import ownership
from lab.logs.recording import MCAP_MAGIC, RecordingError, _iter_records, open_recording
from lab.system import disk
from planners.atomic import atomic_path

#: a rewrite needs this many times the original's size free (+ 1 MiB): the new index, chunks
#: compressed anew
REWRITE_FACTOR = 1.1


class RecoveryError(ValueError):
    """A file that cannot be recovered (not an MCAP file)."""


class NoSpace(OSError):
    """Not enough free space to rewrite the files (nothing was changed)."""


@dataclass(frozen=True)
class Recovery:
    path: str
    status: str               # "complete" (left alone), "recovered", "restored" (the complete
    #                           original put back), "not_mcap"; plan_run: "would_recover",
    #                           "would_restore"
    original: str = ""        # where the truncated original was kept
    error: str = ""           # why a file could not be recovered
    messages: int = 0         # messages in the recovered file
    attachments: int = 0
    metadata: int = 0


def is_complete(path: str | os.PathLike) -> bool:
    """True if a seeking reader can open ``path`` (footer and summary intact); a path that is
    no regular file of bounded size (a link to /dev/zero would be read without end) is not."""
    try:
        open_recording(path).close()
    except (RecordingError, OSError):
        return False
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


def _messages(path: Path) -> int:
    with open(path, "rb") as fh:
        stats = make_reader(fh).get_summary().statistics
    return stats.message_count if stats is not None else 0


def _recovered_from(path: Path) -> bool:
    """True if ``path`` (complete) is a recovery's rewrite (its ``recovery`` metadata)."""
    try:
        with open(path, "rb") as fh:
            return any(m.name == "recovery" for m in make_reader(fh).iter_metadata())
    except Exception:  # noqa: BLE001 - unreadable: not one of ours
        return False


def complete_original(path: str | os.PathLike) -> Path | None:
    """The writer's complete file kept as ``<name>.orig[.N]`` beside a recovered ``path``
    that has fewer messages (the recovery ran while the writer still wrote), else None."""
    path = Path(path)
    origs = sorted(path.parent.glob(path.name + ".orig*"))
    if not origs or not is_complete(path) or not _recovered_from(path):
        return None
    best = [(_messages(o), o) for o in origs if is_complete(o)]
    if not best:
        return None
    n, orig = max(best)
    return orig if n > _messages(path) else None


def best_file(path: str | os.PathLike) -> Path:
    """The file to read for ``path``: itself, or its complete original (:func:`complete_original`)."""
    return complete_original(path) or Path(path)


def recover_file(path: str | os.PathLike) -> Recovery:
    """Rewrite a truncated MCAP as a complete one (see module doc), holding its folder's lock.
    Raises FolderBusy (another process holds it) or :class:`NoSpace`."""
    src = Path(path)
    try:                  # a regular file of bounded size (a link to /dev/zero never ends)
        open_recording(src).close()
    except RecordingError as exc:
        raise RecoveryError(str(exc)) from None
    with ownership.acquire(src.parent, command="lab recover"):
        orig = complete_original(src)
        if orig is not None:
            os.replace(orig, src)        # the complete file back under its name, atomically
            return Recovery(str(src), "restored", str(orig), messages=_messages(src))
        if is_complete(src):
            return Recovery(str(src), "complete")
        _check_space([src])
        kept = _aside(src)
        counts = {"messages": 0, "attachments": 0, "metadata": 0}
        try:
            with atomic_path(src) as tmp:
                with open(tmp, "xb") as out:
                    try:
                        _copy(src, out, counts)
                    except RecordingError as exc:
                        raise RecoveryError(str(exc)) from None
                if not is_complete(tmp):
                    raise RecoveryError(f"{src}: the rewritten file does not read back")
                _keep(src, kept)      # the original stays, under its new name, before the swap
        except OSError as exc:
            if kept.exists():         # the swap did not happen: no second name left behind
                kept.unlink()
            full = disk.no_space(exc)
            if full is None:
                raise
            raise NoSpace(full.errno, f"{src}: {disk.describe(full)} while rewriting it "
                          f"({disk.size(disk.free_bytes(src.parent))} free); the original "
                          "is untouched") from None
        return Recovery(str(src), "recovered", str(kept), **counts)


def _check_space(paths: list[Path]) -> None:
    if not paths:
        return
    need = sum(int(REWRITE_FACTOR * p.stat().st_size) + (1 << 20) for p in paths)
    free = disk.free_bytes(paths[0].parent)
    if free < need:
        raise NoSpace(errno.ENOSPC, f"{paths[0].parent}: not enough free space to recover "
                      f"{len(paths)} file(s): {disk.size(free)} free, the rewrite needs up to "
                      f"{disk.size(need)}; nothing was changed")


def plan_run(run_dir: str | os.PathLike) -> list[Recovery]:
    """What :func:`recover_run` would do, changing nothing (statuses ``would_recover``,
    ``would_restore``, ``complete``, ``not_mcap``; ``messages``: those readable now)."""
    out = []
    for p in sorted(Path(run_dir).glob("*.mcap")):
        try:              # a regular file of bounded size, before anything reads it
            open_recording(p).close()
        except RecordingError as exc:
            out.append(Recovery(str(p), "not_mcap", error=str(exc)))
            continue
        orig = complete_original(p)
        if orig is not None:
            out.append(Recovery(str(p), "would_restore", str(orig), messages=_messages(orig)))
        elif is_complete(p):
            out.append(Recovery(str(p), "complete"))
        else:
            try:
                n = sum(isinstance(r, Message) for r in _iter_records(p, {}))
            except ValueError as exc:
                out.append(Recovery(str(p), "not_mcap", error=str(exc)))
                continue
            out.append(Recovery(str(p), "would_recover", messages=n))
    return out


def recover_run(run_dir: str | os.PathLike) -> list[Recovery]:
    """:func:`recover_file` on every ``*.mcap`` of a run folder (the files `lab report`
    reads), holding the folder's lock throughout; a file that is no MCAP at all is listed as
    ``not_mcap`` and left alone.  The space for every rewrite is checked first."""
    run_dir = Path(run_dir)
    with ownership.acquire(run_dir, command="lab recover"):
        todo = [Path(r.path) for r in plan_run(run_dir) if r.status == "would_recover"]
        _check_space(todo)
        out = []
        for p in sorted(run_dir.glob("*.mcap")):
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
