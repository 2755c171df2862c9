"""What the commands of `lab` share: the exit codes, stderr messages, the planning progress bar,
output paths named on the command line, the one JSON object for stdout and the argparse types
of the flags."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from planners.schema import ConfigError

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


def _out_path(path: Path, command: str, flag: str) -> Path:
    """An output file named on the command line: not a folder, not under a file."""
    if path.is_dir() or any(p.exists() and not p.is_dir() for p in path.parents):
        raise ConfigError(f"lab {command}", flag, f"{path} cannot be written: expected a file "
                          "path whose folders are folders")
    return path


def _json(doc) -> str:
    """One JSON object for stdout: NaN and infinities as null (bare NaN is not JSON)."""
    from planners.plan import plain
    return json.dumps(plain(doc), allow_nan=False)


def _seed(text: str) -> int:
    """argparse type of every --seed: a whole number ≥ 0 (numpy's generators take no other)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number ≥ 0") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value}: expected a whole number ≥ 0")
    return value


def _milliseconds(text: str) -> float:
    """argparse type of a duration in ms: a finite number ≥ 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number of ms ≥ 0")
    return value
