"""The planner core is task-generic (issue 10): the generic modules name no task, cio-plan/1
files of the block push still load, cio-plan/2 round-trips, and the residual groups declared by
push_block give exactly what solve.py computed from its hard-wired names before."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from planners import plan as plan_file

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
GENERIC = ("ocp.py", "solve.py", "problem.py", "modes.py", "plan.py")
#: words only a task module may use (task names, objects, task-specific constraints/parameters)
TASK_WORDS = ("push_block", "block", "ball", "door", "finger", "ellipse", "leg", "restitution",
              "friction", "breakaway", "gap_force", "target_x", "block_x")


def task_words(text: str) -> set[str]:
    """Task words in ``text`` as whole identifiers or words, also as parts of snake_case
    identifiers (``per_block`` contains "block"), case-insensitive; comments and docstrings
    included."""
    found = set()
    for token in re.findall(r"[A-Za-z0-9_]+", text.lower()):
        for word in {token, *token.split("_")}:
            if word in TASK_WORDS:
                found.add(word)
    return found


def test_word_finder_finds_task_words():
    assert task_words("x = plan.signals['block_x']  # the Block") == {"block_x", "block"}
    assert task_words("per_block, Restitution-law, legacy, blocks, balls") == {
        "block", "restitution"}


@pytest.mark.parametrize("name", GENERIC)
def test_generic_module_names_no_task(name):
    text = (ROOT / "planners" / name).read_text(encoding="utf-8")
    assert task_words(text) == set(), f"planners/{name} names {sorted(task_words(text))}"
