"""Keeping stdout for the one JSON object a command prints."""
from __future__ import annotations

import os
import sys


class stdout_to_stderr:
    """Send file descriptor 1 to stderr for a while, so that stdout carries only our JSON
    (pybullet's C code prints to fd 1)."""

    def __enter__(self):
        sys.stdout.flush()
        self._saved = os.dup(1)
        os.dup2(2, 1)

    def __exit__(self, *exc):
        sys.stdout.flush()
        os.dup2(self._saved, 1)
        os.close(self._saved)
