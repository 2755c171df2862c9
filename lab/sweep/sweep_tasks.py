"""The functions a `lab sweep` runs on its Dask workers, and the row each one returns.

Every task is pure: the same arguments give the same row, so Dask may re-run one whose worker
died.  A worker process builds each distinct planning problem once (:func:`planner`, keyed
on the NLP's structure: robot, block geometry, stages, … but not the run-time parameters μ_s,
mass, target, window, weights) and re-uses it for every point and seed; plans come from the
plan cache (:mod:`lab.planning.plan_cache`) whenever they are there.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import socket
import time
import typing
from dataclasses import asdict, dataclass, fields, replace

from lab.planning import plan_cache, plan_check
from lab.protocol.config import Perturbation
from planners import plan as plan_file
from planners.schema import to_dict

NAN = math.nan


@dataclass
class Row:
    """One row of a sweep's table (NaN / "" where a mode has nothing to say)."""

    row: int
    point: int
    sample: int
    seed: int
    status: str = "ok"              # ok | plan_<status> (not simulated) | error
    message: str = ""
    # the world as simulated
    mu_s: float = NAN
    mass: float = NAN
    offset_x: float = NAN
    offset_y: float = NAN
    yaw_offset: float = NAN
    force_noise: float = NAN
    # the task as planned (grid points)
    displacement: float = NAN
    length: float = NAN
    width: float = NAN
    height: float = NAN
    # the plan
    plan_status: str = ""
    plan_objective: float = NAN
    plan_iterations: int = 0
    plan_solve_s: float = NAN
    plan_warm: bool = False
    plan_miss_m: float = NAN
    # what became of the block
    error_m: float = NAN
    along_error_m: float = NAN      # signed, along the push: < 0 short of the plan
    final_x: float = NAN
    final_y: float = NAN
    final_yaw: float = NAN
    planned_x: float = NAN
    planned_y: float = NAN
    target_x: float = NAN
    target_y: float = NAN
    window: float = NAN
    within_target: bool = False
    at_rest: bool = False
    upright: bool = False
    impulse_plan_Ns: float = NAN
    impulse_sim_Ns: float = NAN
    impulse_ratio: float = NAN
    max_tilt_rad: float = NAN
    saturated_steps: int = 0
    # where and how long
    worker: str = ""
    task_s: float = NAN


def arrow_schema():
    import pyarrow as pa
    kinds = {"int": pa.int64(), "float": pa.float64(), "bool": pa.bool_(), "str": pa.string()}
    hints = typing.get_type_hints(Row)
    return pa.schema([(f.name, kinds[hints[f.name].__name__]) for f in fields(Row)])


# ------------------------------------------------------------------------------ worker cache
_PROBLEMS: dict[str, object] = {}
_MAX_PROBLEMS = 4                     # each holds a compiled NLP and three IPOPT instances

# task fields that enter the NLP only as run-time parameters, the initial guess or the bounds
_RUNTIME_TASK = ("displacement", "window", "terminal_weight", "epsilon_n", "restitution")
_RUNTIME_BLOCK = ("mu_s", "mass")
_RUNTIME_SOLVER = ("schedule", "two_stage", "restarts", "time_budget_s", "noise",
                   "land_tolerance", "seed_offset")


def structure_key(robot_cfg, task_cfg, solver_cfg) -> str:
    task = to_dict(task_cfg)
    for k in _RUNTIME_TASK:
        task.pop(k, None)
    for k in _RUNTIME_BLOCK:
        task["block"].pop(k, None)
    solver = {k: v for k, v in to_dict(solver_cfg).items() if k not in _RUNTIME_SOLVER}
    doc = {"robot": to_dict(robot_cfg), "task": task, "solver": solver}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


_MODELS: dict[str, object] = {}


def robot_model(robot_cfg):
    """This worker's RobotModel of ``robot_cfg`` (pinocchio + CasADi: built once per worker,
    not per row)."""
    from planners.problem import build_robot
    k = json.dumps(to_dict(robot_cfg), sort_keys=True)
    if k not in _MODELS:
        _MODELS[k] = build_robot(robot_cfg)
    return _MODELS[k]


def planner(robot_cfg, task_cfg, solver_cfg, source: str = "<sweep>"):
    """This worker's PlanningProblem for the structure of (robot, task, solver), bound to
    ``task_cfg``'s run-time values: built on first use, a cheap view afterwards."""
    from planners.planning import PlanningProblem

    k = structure_key(robot_cfg, task_cfg, solver_cfg)
    base = _PROBLEMS.pop(k, None)
    if base is None:
        base = PlanningProblem(robot_cfg, task_cfg, solver_cfg, source=source)
        while len(_PROBLEMS) >= _MAX_PROBLEMS:
            _PROBLEMS.pop(next(iter(_PROBLEMS)))
    _PROBLEMS[k] = base                                   # most recently used last
    view = copy.copy(base)
    view.task = copy.copy(base.task)
    view.task.config = view.task_cfg = task_cfg           # parameter values, guess, to_plan
    view.solver_cfg = solver_cfg
    return view


def _where() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


# ------------------------------------------------------------------------------ tasks
def obtain_plan(proto, task_cfg, seed: int, key: str, cached_text: str | None = None,
                warm=None, solver_cfg=None):
    """The plan of (protocol robot, ``task_cfg``, solver, seed[, warm start]): the text the
    client found in its cache (verified there), this machine's cache (verified here:
    lab.planning.plan_check.gate), or solved here (and cached if usable) — from ``warm``, the
    neighbour's plan, if it passes the gate as a warm start (plan_check.GRID_WARM), cold
    otherwise."""
    if cached_text is not None:
        return plan_file.loads(cached_text, f"plan cache {key}")
    model = robot_model(proto.robot)
    plan = plan_cache.load(proto.name, key, check=plan_check.gate(proto, task_cfg, model=model))
    if plan is not None:
        return plan
    solver_cfg = solver_cfg or proto.solver
    problem = planner(proto.robot, task_cfg, solver_cfg, str(proto.path))
    plan = plan_check.plan(problem, proto, seed=seed, task_cfg=task_cfg,
                           warm=_warm_start(proto, task_cfg, problem, warm),
                           robot_model=model)
    plan.source["protocol_name"] = proto.name
    plan.source["cache_key"] = key
    if plan.usable:
        plan_file.save(plan, plan_cache.path(proto.name, key))
    return plan


def _warm_start(proto, task_cfg, problem, warm):
    """``warm`` if it is a usable plan that passes the gate as a warm start of ``problem``
    (its grid fields may differ: plan_check.GRID_WARM), else None (a cold start)."""
    if warm is None or not warm.usable:
        return None
    try:
        return plan_check.accept(warm, proto, task_cfg=task_cfg, problem=problem,
                                 source="the neighbour's plan", warm=True,
                                 allow=plan_check.GRID_WARM)
    except plan_file.PlanError:
        return None


def simulate_row(proto, task_cfg, plan, row: Row, perturbation: Perturbation) -> Row:
    """Track ``plan`` in the world ``perturbation`` describes and fill ``row`` (a plan that
    is not solved is never run: its row says so)."""
    t0 = time.perf_counter()
    row = replace(row, **_plan_fields(plan), **_world_fields(perturbation), worker=_where())
    if not plan.usable:
        return replace(row, status=f"plan_{plan.status}", task_s=time.perf_counter() - t0)
    try:
        from lab.sim import sim as S
        from lab.sim.reality import of_protocol
        out = S.simulate(plan, proto.robot, task_cfg, proto.controller, proto.sim,
                         seed=row.seed, source=f"sweep row {row.row}", perturbation=perturbation,
                         robot_model=robot_model(proto.robot),
                         reality=of_protocol(proto))      # sim.reality (issue 25)
        row = replace(row, **_outcome_fields(out, task_cfg))
    except Exception as exc:                               # a row, not a lost task
        row = replace(row, status="error", message=f"{type(exc).__name__}: {exc}"[:500])
    return replace(row, task_s=time.perf_counter() - t0)


def multistart_row(proto, task_cfg, row: Row, perturbation: Perturbation):
    """One cold attempt from seed ``row.seed`` (solver.restarts = 1), simulated if solved.
    Returns (row, plan if usable else None): the client keeps the best plan."""
    t0 = time.perf_counter()
    try:
        solver = replace(proto.solver, restarts=1)
        problem = planner(proto.robot, task_cfg, solver, str(proto.path))
        plan = plan_check.plan(problem, proto, seed=row.seed, task_cfg=task_cfg,
                               robot_model=robot_model(proto.robot))
        plan.source["protocol_name"] = proto.name
    except Exception as exc:
        return replace(row, status="error", message=f"{type(exc).__name__}: {exc}"[:500],
                       worker=_where(), task_s=time.perf_counter() - t0), None
    out = simulate_row(proto, task_cfg, plan, row, perturbation)
    return replace(out, task_s=time.perf_counter() - t0), (plan if plan.usable else None)


# ------------------------------------------------------------------------------ row pieces
def _plan_fields(plan) -> dict:
    s = plan.solver
    attempts = s.get("attempts") or [{}]
    return {"plan_status": plan.status, "plan_objective": float(s.get("objective", NAN)),
            "plan_iterations": int(s.get("iterations") or 0),
            "plan_solve_s": float(s.get("solve_time_s") or NAN),
            "plan_warm": bool(s.get("warm_start", False)),
            "plan_miss_m": float(attempts[-1].get("miss_m", NAN))}


def _world_fields(p: Perturbation) -> dict:
    return {"mu_s": p.mu_s, "mass": p.mass, "offset_x": p.offset[0], "offset_y": p.offset[1],
            "yaw_offset": p.yaw_offset, "force_noise": p.force_noise}


def _outcome_fields(out, task_cfg) -> dict:
    import numpy as np

    from planners.objects.block import push_normal
    final, planned = out.final_object_pose, out.planned_final_object_position
    along = float((final[:2] - planned) @ push_normal(task_cfg.block.yaw)[:2])
    return {"error_m": out.error_m, "along_error_m": along, "final_x": float(final[0]),
            "final_y": float(final[1]), "final_yaw": float(final[2]),
            "planned_x": float(planned[0]), "planned_y": float(planned[1]),
            "target_x": float(out.target[0]), "target_y": float(out.target[1]),
            "window": float(out.window), "within_target": out.within_target,
            "at_rest": out.at_rest, "upright": out.upright,
            "impulse_plan_Ns": out.impulse_plan_Ns, "impulse_sim_Ns": out.impulse_sim_Ns,
            "impulse_ratio": float(out.impulse_ratio), "max_tilt_rad": out.max_tilt_rad,
            "saturated_steps": int(out.saturated_steps),
            "status": "ok" if np.isfinite(out.error_m) else "error"}


def row_dict(row: Row) -> dict:
    return asdict(row)
