"""The solved-plan cache, ``data/plans/cache/<protocol>-<key>.plan.json``.

The key hashes the robot, the task as planned (after calibration), the solver settings, the
seed, the planner's own source and the package version, so a changed formulation never reuses
a plan.  `lab run`'s plan step, `lab mpc` and `lab sweep` share it: a sweep reuses the plan a
run made and the other way round.  A cached plan is verified before it is reused (the
caller's ``check``, lab.planning.plan_check.gate); one that fails is planned again.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Callable

from planners import plan as plan_file
from planners.constants import REPO
from planners.schema import to_dict

CACHE_DIR = REPO / "data" / "plans" / "cache"


def key(robot_cfg, task_cfg, solver_cfg, seed: int, **extra) -> str:
    """``extra``: what else the plan depends on (e.g. the plan a warm start came from)."""
    code = hashlib.sha256(b"".join(p.read_bytes() for p in
                                   sorted((REPO / "planners").rglob("*.py")))).hexdigest()
    doc = {"robot": to_dict(robot_cfg), "task": to_dict(task_cfg),
           "solver": to_dict(solver_cfg), "seed": seed, "planner_code": code,
           "version": plan_file.package_version(), **extra}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def path(name: str, plan_key: str, cache_dir: Path | None = None) -> Path:
    return (cache_dir or CACHE_DIR) / f"{name}-{plan_key}.plan.json"


def load(name: str, plan_key: str, cache_dir: Path | None = None, *,
         check: Callable[["plan_file.Plan", str], object]):
    """The cached usable plan that passed its physics check and ``check(plan, source)``, or
    None.  ``check`` is the caller's gate (lab.planning.plan_check.gate: the plan verified
    against the task as planned, its residuals recomputed): a cached file is data someone may
    have edited, and a plan that fails is planned again, not used."""
    p = path(name, plan_key, cache_dir)
    if not p.is_file():
        return None
    try:
        plan = plan_file.load(p, require_usable=True)
        if not plan.reproduced:
            return None
        check(plan, str(p))
    except plan_file.PlanError:
        return None
    return plan


def solved(name: str, plan_key: str, new_plan: Callable[[], "plan_file.Plan"], *,
           check: Callable[["plan_file.Plan", str], object], use_cache: bool = True,
           cache_dir: Path | None = None) -> tuple["plan_file.Plan", bool]:
    """(plan, from_cache): the cached usable plan of ``plan_key`` — if ``check(plan, source)``
    (the caller's gate, raising PlanError when the plan does not fit: :func:`load`) accepts it
    — or ``new_plan()``, which is cached when usable and reproduced (a plan made without the
    check is never cached).  ``new_plan`` runs only on a miss (it may build the NLP)."""
    cached = path(name, plan_key, cache_dir)
    if use_cache:
        plan = load(name, plan_key, cache_dir, check=check)
        if plan is not None:
            return plan, True
    plan = new_plan()
    plan.source["protocol_name"] = name
    if plan.usable and plan.reproduced:
        plan_file.save(plan, cached)
    return plan, False
