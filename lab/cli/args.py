"""What the commands of `lab` share: the exit codes, stderr messages, the planning progress bar,
output paths named on the command line, the one JSON object for stdout and the argparse types
of the flags."""
from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import stat
import sys
from pathlib import Path

from planners.schema import MAX_SEED, ConfigError
from planners.textfile import file_kind

#: exit codes (README): 0 done; 1 not achieved (also `lab run` stopped by a full disk); 2 bad
#: input, nothing ran (also `lab report` / `lab recover` refusing a folder another process
#: holds, or short of space); 3 crashed (a bug: drives stopped, summary.json says crashed);
#: 130 e-stop; 128 + N stopped by signal N
EXIT_FAILED, EXIT_BAD_INPUT, EXIT_CRASHED, EXIT_ESTOP = 1, 2, 3, 130


def _eprint(*args) -> None:
    print(*args, file=sys.stderr, flush=True)


class _Progress:
    """One tqdm bar over the homotopy rungs of every attempt (stderr, never stdout)."""

    def __init__(self, total: int, quiet: bool):
        from tqdm import tqdm
        self.bar = tqdm(total=total, desc="planning", unit="solve", file=sys.stderr,
                        disable=quiet, leave=False)

    def __call__(self, step: dict) -> None:
        where = (f"contact mode {step['branch']}" if "branch" in step   # warm re-solve
                 else f"ε={step['relax']:.0e}")
        self.bar.set_postfix_str(f"{where} {step['status']} {step['iterations']} it")
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _refuse(command: str, flag: str, path: Path, what: str):
    raise ConfigError(f"lab {command}", flag, f"{path} {what}")


def _existing_kind(path: Path) -> str | None:
    """None if ``path`` (followed through links) is a regular file or does not exist (and is
    no link to nothing); else what it is, in words."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "is a link to nothing" if os.path.islink(path) else None
    except OSError as exc:
        return f"cannot be inspected ({exc.strerror or exc})"
    return None if stat.S_ISREG(mode) else f"is {file_kind(mode)}"


def _folders_above(path: Path, command: str, flag: str) -> None:
    """Every existing folder above ``path`` is a folder (not a file, a device, ...)."""
    for p in path.parents:
        if p.exists() and not p.is_dir():
            _refuse(command, flag, path, f"cannot be written: {p} is not a folder")


def _out_path(path: Path, command: str, flag: str) -> Path:
    """An output file named on the command line: a regular file (or a link to one) that will
    be replaced, or a path that does not exist yet, in folders.  A directory, a device
    (/dev/null), a FIFO, a socket or a link to one is refused — before anything runs — and
    stays what it is."""
    path = Path(path)
    kind = _existing_kind(path)
    if kind is not None:
        _refuse(command, flag, path, f"cannot be written: it {kind}; expected a regular file "
                "or a new path")
    _folders_above(path, command, flag)
    return path


#: entries of an output folder looked at, sub-folders included (a command's output folder holds
#: a few dozen; a sweep's parts folder a few hundred)
MAX_FOLDER_ENTRIES = 10_000


def _out_dir(path: Path, command: str, flag: str, depth: int = 2) -> Path:
    """An output folder: a folder (or a link to one) whose files — ``depth`` levels down — are
    regular files (a FIFO or a device there would take the command's output), or a path that
    does not exist yet, in folders."""
    path = Path(path)
    if not path.exists() and not os.path.islink(path):
        _folders_above(path, command, flag)
        return path
    if not path.is_dir():
        kind = _existing_kind(path) or "is a regular file"
        _refuse(command, flag, path, f"cannot be an output folder: it {kind}")
    todo, seen = [(path, depth)], 0
    while todo:
        folder, levels = todo.pop()
        try:
            with os.scandir(folder) as it:
                entries = list(itertools.islice(it, MAX_FOLDER_ENTRIES + 1 - seen))
        except OSError as exc:
            _refuse(command, flag, folder, f"cannot be listed: {exc.strerror or exc}")
        seen += len(entries)
        if seen > MAX_FOLDER_ENTRIES:
            _refuse(command, flag, path, f"holds more than {MAX_FOLDER_ENTRIES} entries: not an "
                    "output folder of lab")
        for entry in entries:
            sub = Path(entry.path)
            if sub.is_dir():
                if levels > 1:
                    todo.append((sub, levels - 1))
                continue
            kind = _existing_kind(sub)
            if kind is not None:
                _refuse(command, flag, path, f"holds {sub.relative_to(path)}, which {kind}: "
                        "the files of an output folder must be regular files")
    return path


def _json(doc) -> str:
    """One JSON object for stdout: NaN and infinities as null (bare NaN is not JSON)."""
    from planners.plan import plain
    return json.dumps(plain(doc), allow_nan=False)


def _clip(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[:n - 1] + "…"


def whole_number(lo: int, hi=None, why: str = ""):
    """argparse type of a whole-number flag in ``lo`` … ``hi`` (None: no upper bound here,
    the command checks it; a function: evaluated when the flag is parsed, e.g. from the number
    of cores); ``why``: the bound's reason."""
    def parse(text: str) -> int:
        top = hi() if callable(hi) else hi
        allowed = (f"expected a whole number ≥ {lo}" if top is None else
                   f"expected a whole number from {lo} to {top}") + (f" ({why})" if why else "")
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{_clip(text)!r}: {allowed}") from None
        if value < lo or (top is not None and value > top):
            raise argparse.ArgumentTypeError(f"{_clip(text)}: {allowed}")
        return value
    return parse


#: argparse type of every --seed: a whole number 0 … 2³²−1 (numpy takes no negative seed)
_seed = whole_number(0, MAX_SEED, "a 32-bit seed")


def max_workers() -> int:
    """Most LocalCluster workers: 4 per core.  Each is a process (a Python interpreter with
    pybullet and its compiled NLPs, 0.3–1 GB): more only wait for a core and fill memory
    (100 000 of them never finish starting)."""
    return 4 * (os.cpu_count() or 1)


def _predict_rows(text: str) -> int:
    """argparse type of `lab run --predict`: 0 … the most rows of a predict sweep."""
    from lab.sweep.sweep_spec import MAX_ROWS, ROW_BYTES
    return whole_number(0, MAX_ROWS["predict"], f"~{ROW_BYTES // 1000} kB of sweep state per "
                        "row")(text)


def _milliseconds(text: str) -> float:
    """argparse type of a duration in ms: a finite number ≥ 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{_clip(text)!r}: expected a finite number of ms ≥ 0")
    return value
