"""Reading the files a person hands us: UTF-8 text of bounded size, and YAML that cannot bomb.

Protocols, calibrations and plans come from people and other programs.  Whatever is wrong
with such a file — binary, too large, duplicate keys, an alias bomb, nesting without end —
becomes one error naming the file, the field and what is allowed, raised before anything is
built (never a UnicodeDecodeError or a RecursionError from deep inside).
"""
from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any, BinaryIO, Callable

import yaml

from planners.schema import ConfigError

#: protocol and calibration files are a few kB; anything this large is not one
MAX_CONFIG_BYTES = 1 << 20
#: YAML values after alias expansion (an exp*.yaml has about 200)
MAX_YAML_VALUES = 100_000
#: nesting of [ ] and { } (PyYAML's scanner takes quadratic time on deep flow nesting)
MAX_FLOW_DEPTH = 64

ErrorType = Callable[[str, str, str], Exception]


def file_kind(mode: int) -> str:
    """What a ``st_mode`` is, in words (for the messages about files that are not files)."""
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISREG, "a regular file")):
        if test(mode):
            return name
    return "not a regular file"


def open_regular(path: str | Path, kind: str, max_bytes: int,
                 error: ErrorType = ConfigError) -> BinaryIO:
    """``path`` opened for binary reading: it must be a regular file (a link to one will do) of
    at most ``max_bytes``.  A directory, a device (/dev/zero streams without end), a FIFO (an
    open blocks until a writer comes) or a socket is refused before it is opened; the file
    opened is checked again (fstat), so a file swapped in between is refused too."""
    src = str(path)

    def check(st: os.stat_result) -> None:
        if not stat.S_ISREG(st.st_mode):
            raise error(src, "<file>", f"{file_kind(st.st_mode)}, not a regular file ({kind} "
                        "files are)")
        if st.st_size > max_bytes:
            raise error(src, "<file>", f"{st.st_size} bytes, larger than the {max_bytes} "
                        f"bytes allowed for {kind} files")
    try:
        check(os.stat(path))
        # O_NONBLOCK: a FIFO swapped in after the stat cannot block the open (fstat refuses it)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0)
                     | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(src, "<file>", f"no such {kind} file") from None
    except OSError as exc:
        raise error(src, "<file>", f"cannot be read: {exc.strerror or exc}") from None
    try:
        check(os.fstat(fd))
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: str | Path, kind: str, max_bytes: int = MAX_CONFIG_BYTES,
               error: ErrorType = ConfigError) -> bytes:
    """The whole content of a regular file of at most ``max_bytes`` (:func:`open_regular`)."""
    with open_regular(path, kind, max_bytes, error) as fh:
        try:
            data = fh.read(max_bytes + 1)     # the file may have grown since its fstat
        except OSError as exc:
            raise error(str(path), "<file>", f"cannot be read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise error(str(path), "<file>", f"larger than the {max_bytes} bytes allowed for {kind} "
                    "files")
    return data


def read_text(path: str | Path, kind: str, max_bytes: int = MAX_CONFIG_BYTES,
              error: ErrorType = ConfigError) -> str:
    """The file's text: it must exist, be a regular file of at most ``max_bytes`` and be UTF-8."""
    data = read_bytes(path, kind, max_bytes, error)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(str(path), "<file>", f"not UTF-8 text (byte {exc.start}): a {kind} file is "
                    "a text file") from None


class _Loader(yaml.SafeLoader):
    """SafeLoader; documents are checked as node graphs before any value is constructed."""


def _key_text(node) -> str:
    return str(node.value) if isinstance(node, yaml.ScalarNode) else f"<{node.tag}>"


def _check_nodes(root, src: str) -> None:
    """Duplicate keys, recursive aliases and the size after alias expansion, with field paths."""
    sizes: dict[int, int] = {}
    busy: set[int] = set()

    def size(node, path: str) -> int:
        key = id(node)
        if key in sizes:                       # an alias of a node already counted
            return sizes[key]
        if key in busy:
            raise ConfigError(src, path or "<top>", "a recursive YAML alias")
        busy.add(key)
        n = 1
        if isinstance(node, yaml.SequenceNode):
            for i, child in enumerate(node.value):
                n += size(child, f"{path}[{i}]")
        elif isinstance(node, yaml.MappingNode):
            seen = set()
            for k, v in node.value:
                name = _key_text(k)
                where = f"{path}.{name}" if path else name
                if isinstance(k, yaml.ScalarNode) and k.tag != "tag:yaml.org,2002:merge":
                    if name in seen:
                        raise ConfigError(src, where, f"duplicate key (again on line "
                                          f"{k.start_mark.line + 1}): each key may appear once")
                    seen.add(name)
                n += size(k, where) + size(v, where)
        busy.discard(key)
        sizes[key] = n
        if n > MAX_YAML_VALUES:
            raise ConfigError(src, path or "<top>", f"expands to more than {MAX_YAML_VALUES} "
                              "values (YAML aliases): refused")
        return n

    size(root, "")


def parse_yaml(text: str, src: str) -> Any:
    """YAML text to plain data (None for an empty document), refusing what _check_nodes finds."""
    depth = 0
    for ch in text:                   # brackets in strings only make this stricter, never laxer
        if ch in "[{":
            depth += 1
            if depth > MAX_FLOW_DEPTH:
                raise ConfigError(src, "<file>", f"nested deeper than {MAX_FLOW_DEPTH} levels: "
                                  "not a configuration file")
        elif ch in "]}":
            depth -= 1
    try:
        loader = _Loader(text)        # its reader refuses control characters (a binary file)
    except yaml.YAMLError as exc:
        raise ConfigError(src, "<file>", f"not valid YAML: {exc}") from None
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_nodes(node, src)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise ConfigError(src, "<file>", f"not valid YAML: {exc}") from None
    except ConfigError:
        raise
    except (ValueError, OverflowError) as exc:   # e.g. a number of 5000 digits (int() refuses)
        raise ConfigError(src, "<file>", f"a value cannot be read: {exc}") from None
    except RecursionError:
        raise ConfigError(src, "<file>", "nested too deeply to be a configuration file") from None
    finally:
        loader.dispose()


def load_yaml(path: str | Path, kind: str) -> Any:
    """A YAML configuration file (protocol, calibration) as plain data."""
    return parse_yaml(read_text(path, kind), str(path))
