"""lab/ reaches each task's object, forward simulation and figures through one registry
(lab.sim.objects.LAB_TASKS) keyed by task type: every planner task has a lab side, and the generic
lab modules name no task type (issue 10)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from lab.sim.objects import LAB_TASKS, lab_task, object_spec, resolve
from planners.schema import ConfigError
from planners.tasks import TASK_CONFIGS

ROOT = Path(__file__).resolve().parents[1]
GENERIC = ("lab/sim/world.py", "lab/sim/sim.py", "lab/sim/sim_report.py",
           "lab/report/task_figures.py", "lab/sim/objects/base.py", "lab/control/tracking.py",
           *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "lab" / "cli").glob("*.py")))
#            (the registry itself, lab/sim/objects/__init__.py, names them)


def test_every_task_has_a_lab_side_that_resolves():
    assert set(LAB_TASKS) == set(TASK_CONFIGS)
    for kind, entry in LAB_TASKS.items():
        assert entry.sim_object or entry.forward_sim, kind     # checked one way or the other
        for ref in (entry.sim_object, entry.forward_sim, entry.frames):
            if ref:
                assert callable(resolve(ref)), (kind, ref)


def test_generic_lab_modules_name_no_task_type():
    names = "|".join(sorted(set(TASK_CONFIGS) | set(LAB_TASKS)))
    pattern = re.compile(rf"\b({names})\b")
    for rel in GENERIC:
        hits = [m.group(0) for m in pattern.finditer((ROOT / rel).read_text())]
        assert not hits, f"{rel} names task types {sorted(set(hits))}"


def test_unknown_or_planar_task_gives_a_config_error_naming_the_field():
    with pytest.raises(ConfigError, match="task.type"):
        lab_task("no_such_task", "p.yaml")
    planar = [k for k, e in LAB_TASKS.items() if e.sim_object is None]
    for kind in planar:
        with pytest.raises(ConfigError, match="own forward simulation"):
            object_spec(kind, "p.yaml")
