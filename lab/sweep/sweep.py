"""`lab sweep`: many plan + simulate runs of one protocol on Dask distributed.

:func:`prepare` fixes everything a sweep computes (:mod:`lab.sweep.sweep_spec`) and checks it
before any folder or cluster exists.  :func:`run` finds or makes the sweep's folder
``data/sweeps/<UTC>-<protocol>-<mode>/`` (the same definition always finds the same folder, so
a re-run resumes), connects to a scheduler (a LocalCluster of one single-threaded worker
process per core by default) and submits the rows that are not in the table yet.  Rows stream
into Parquet part files as they finish (written atomically, so a stop loses only rows in
flight) and are compacted into ``results.parquet`` at the end; a worker that dies mid-task is
replaced and its task re-run by Dask; rows are keyed by their id, so none is written twice.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
import yaml
from distributed.diagnostics.plugin import WorkerPlugin

from lab.planning import plan_cache, plan_check
from lab.sweep import sweep_spec as SP
from lab.sweep import sweep_tasks as T
from lab.sweep.sweep_table import (BEST_PLAN, DEFINITION, RESULTS, SESSIONS, Session, Table,
                                   is_sweep_dir, summarize)
from planners import plan as plan_file
from planners.constants import REPO
from planners.schema import ConfigError, to_dict

SWEEPS_DIR = REPO / "data" / "sweeps"


# ------------------------------------------------------------------------------ definition
@dataclass
class Sweep:
    proto: object
    spec: SP.SweepSpec
    task_cfg: object                      # the task as planned (calibration applied)
    spreads: object                       # lab.protocol.config.Randomization of the execute step
    plan_seed: int
    plan_key: str                         # predict: the fixed plan; grid: the root point's
    plan_text: str | None                 # the fixed plan's text when known here
    definition: dict

    @property
    def hash(self) -> str:
        return self.definition["hash"]

    @property
    def name(self) -> str:
        return f"{self.proto.name}-{self.spec.mode}"


def planned_task(proto):
    """The task as `lab run` plans it: with the friction step, μ_s and the block mass from
    the calibration file (a missing file is bad input: run `lab friction-id` first)."""
    if "friction" not in [s.name for s in proto.steps]:
        return proto.task
    from lab.planning import preflight
    return preflight.calibrated_task(proto)[1]       # checked against the task's ranges


def plan_seed(proto) -> int:
    step = next((s.config for s in proto.steps if s.name == "plan"), None)
    return step.seed if step is not None else 0


def prediction_key(proto, task_cfg, spreads, plan_key: str) -> str:
    """What a predicted distribution depends on: a run with the same key can use it."""
    return SP.definition_hash({"plan": plan_key, "robot": to_dict(proto.robot),
                               "task": to_dict(task_cfg), "controller": to_dict(proto.controller),
                               "sim": to_dict(proto.sim), "spreads": to_dict(spreads)})


def prepare(proto, spec: SP.SweepSpec, plan_path: str | None = None, plan=None,
            plan_key: str | None = None, no_check: bool = False) -> Sweep:
    """Check and fix the sweep (raises ConfigError / PlanError: exit 2, nothing created; a
    plan whose physics check did not pass: PlanNotReproduced, exit 1, unless ``no_check``).
    A fixed plan (a file, or the run's) passes the one gate (lab.planning.plan_check.accept)
    against the task as planned; so does a cached one; plans the sweep solves itself are
    always checked (lab.sweep.sweep_tasks.obtain_plan)."""
    task = planned_task(proto)
    spreads = SP.execute_spreads(proto)
    seed = plan_seed(proto)
    text = None
    if plan_path is not None or plan is not None:
        if spec.mode != "predict":
            raise ConfigError("--plan", "plan", "a fixed plan is for --mode predict only")
        plan = plan_check.accept(plan if plan is not None else plan_path, proto, task_cfg=task,
                                 source=str(plan_path or "the run's plan"), no_check=no_check)
        text = plan_file.dumps(plan)
        if plan_key is None:                      # a plan file: known by its content
            plan_key = "file-" + SP.definition_hash({"plan": text})
    else:
        plan_key = plan_cache.key(proto.robot, task, proto.solver, seed)
        cached = plan_cache.load(proto.name, plan_key, check=plan_check.gate(proto, task))
        text = plan_file.dumps(cached) if cached is not None else None
    definition = {"protocol": proto.name, "sweep": spec.to_dict(), "plan_key": plan_key,
                  "plan_seed": seed, "task_as_planned": to_dict(task),
                  "spreads": to_dict(spreads),
                  "prediction_key": prediction_key(proto, task, spreads, plan_key),
                  "protocol_doc": proto.to_dict()}
    definition["hash"] = SP.definition_hash(definition)
    return Sweep(proto, spec, task, spreads, seed, plan_key, text, definition)


# ------------------------------------------------------------------------------ the folder
def find_folder(sweeps_dir: Path, predicate: Callable[[dict], bool]) -> Path | None:
    """The newest sweep folder whose definition satisfies ``predicate``."""
    if not sweeps_dir.is_dir():
        return None
    for d in sorted(sweeps_dir.iterdir(), reverse=True):
        f = d / DEFINITION
        if f.is_file():
            with contextlib.suppress(ValueError):
                if predicate(json.loads(f.read_text())):
                    return d
    return None


def existing_folder(sweep: Sweep, sweeps_dir: Path, resume: str | None = None) -> Path | None:
    """The folder of this sweep if there is one (``resume``: it must be this sweep's)."""
    if resume is not None:
        d = Path(resume)
        if not is_sweep_dir(d):
            raise ConfigError(str(d), "--resume", f"not a sweep folder (no {DEFINITION})")
        old = json.loads((d / DEFINITION).read_text())
        if old.get("hash") != sweep.hash:
            raise ConfigError(str(d), "--resume", "that folder holds another sweep definition "
                              f"({old.get('sweep')}); run without --resume for a new one")
        return d
    return find_folder(sweeps_dir, lambda doc: doc.get("hash") == sweep.hash)


def new_folder(sweep: Sweep, sweeps_dir: Path) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    d = sweeps_dir / f"{stamp}-{sweep.name}"
    d.mkdir(parents=True)
    (d / "protocol.yaml").write_text(yaml.safe_dump(sweep.proto.to_dict(), sort_keys=False,
                                                    allow_unicode=True))
    (d / "sweep.yaml").write_text(yaml.safe_dump(sweep.spec.to_dict(), sort_keys=False))
    (d / DEFINITION).write_text(json.dumps(sweep.definition, indent=1))
    return d


# ------------------------------------------------------------------------------ the cluster
class QuietStdout(WorkerPlugin):
    """C libraries (pybullet) print to fd 1, and a local worker's fd 1 is the client's
    stdout, which carries only the JSON: send it to stderr."""

    name = "lab-sweep-quiet-stdout"

    def setup(self, worker):
        os.dup2(2, 1)


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None, timeout_s: float = 60.0):
    """A Dask client: to ``scheduler`` (waiting for one worker), or to a new LocalCluster of
    ``workers`` single-threaded worker processes (default one per core) on 127.0.0.1."""
    from distributed import Client, LocalCluster

    plugin = QuietStdout()
    if scheduler is not None:
        try:
            connect_s = min(timeout_s, 10.0)                      # unreachable: fail fast
            client = Client(scheduler, timeout=connect_s)
            client.wait_for_workers(1, timeout=timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ConfigError("--scheduler", "scheduler", f"no scheduler with a worker at "
                              f"{scheduler} (connect {connect_s:g} s, a worker within "
                              f"{timeout_s:g} s): {exc}") from None
        with client:
            client.register_plugin(plugin, name=QuietStdout.name)
            yield client
        return
    n = workers or os.cpu_count() or 1
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, \
            Client(cluster) as client:
        client.register_plugin(plugin, name=QuietStdout.name)
        yield client


def worker_count(client) -> int:
    return len(client.scheduler_info(n_workers=-1)["workers"])


# ------------------------------------------------------------------------------ submitting
def _row(sweep: Sweep, r: int, point: dict) -> T.Row:
    spec = sweep.spec
    seed = r if spec.mode == "multistart" else spec.row_seed(r)
    base = {k: point[k] for k in ("displacement", "length", "width", "height") if k in point}
    return T.Row(row=r, point=r // spec.samples, sample=r % spec.samples, seed=seed, **base)


def _perturbation(sweep: Sweep, r: int, task_cfg, point: dict):
    mu = sweep.proto.sim.block_mu(task_cfg.block.mu_s)
    return sweep.spec.perturbation(r, sweep.spreads, mu, task_cfg.block.mass, point)


def _grid_tree(spec: SP.SweepSpec, nominal: dict[str, float]) -> dict[int, int | None]:
    """Parent of each grid point for warm starts: breadth-first from the point nearest the
    protocol's own values, each point from a neighbour one step away."""
    stepped = spec.stepped
    shape = [v.steps for v in stepped]
    index = list(np.ndindex(*shape)) if shape else [()]
    scale = [max(v.hi - v.lo, 1e-12) for v in stepped]

    def dist(ix):
        return sum(((v.values()[i] - nominal[v.field]) / s) ** 2
                   for v, i, s in zip(stepped, ix, scale))
    root = min(range(len(index)), key=lambda p: dist(index[p]))
    where = {ix: p for p, ix in enumerate(index)}
    parent: dict[int, int | None] = {root: None}
    queue = [root]
    while queue:
        p = queue.pop(0)
        for d in range(len(shape)):
            for step in (-1, 1):
                ix = list(index[p])
                ix[d] += step
                q = where.get(tuple(ix))
                if q is not None and q not in parent:
                    parent[q] = p
                    queue.append(q)
    return parent


def _submit(client, sweep: Sweep, todo: list[int]):
    """Futures of the missing rows (and of the plans they need)."""
    spec, proto, h = sweep.spec, sweep.proto, sweep.hash
    points = spec.points()
    futures = []
    if spec.mode == "multistart":
        for r in todo:
            futures.append(client.submit(T.multistart_row, proto, sweep.task_cfg,
                                         _row(sweep, r, {}),
                                         _perturbation(sweep, r, sweep.task_cfg, {}),
                                         key=f"sweep-{h}-row-{r}"))
        return futures
    tasks = [SP.point_task(sweep.task_cfg, p) if spec.mode == "grid" else sweep.task_cfg
             for p in points]
    if spec.mode == "grid":
        nominal = {"displacement": sweep.task_cfg.displacement,
                   "mu_s": sweep.task_cfg.block.mu_s, "mass": sweep.task_cfg.block.mass,
                   **dict(zip(("length", "width", "height"), sweep.task_cfg.block.size))}
        parent = _grid_tree(spec, nominal)
    else:
        parent = {0: None}
    keys: dict[int, str] = {}

    def key_of(p: int) -> str:
        if p not in keys:
            if parent[p] is None:
                keys[p] = (sweep.plan_key if tasks[p] == sweep.task_cfg else
                           plan_cache.key(proto.robot, tasks[p], proto.solver, sweep.plan_seed))
            else:
                keys[p] = plan_cache.key(proto.robot, tasks[p], proto.solver, sweep.plan_seed,
                                         warm_from=key_of(parent[p]))
        return keys[p]
    plans: dict[int, object] = {}

    def plan_future(p: int):
        if p not in plans:
            warm = plan_future(parent[p]) if parent[p] is not None else None
            text = sweep.plan_text if key_of(p) == sweep.plan_key else None
            if text is None:
                cached = plan_cache.load(proto.name, key_of(p),
                                         check=plan_check.gate(proto, tasks[p]))
                text = plan_file.dumps(cached) if cached is not None else None
            plans[p] = client.submit(T.obtain_plan, proto, tasks[p], sweep.plan_seed,
                                     key_of(p), text, None if text else warm,
                                     key=f"sweep-{h}-plan-{p}")
        return plans[p]
    for r in todo:
        p = r // spec.samples
        futures.append(client.submit(T.simulate_row, proto, tasks[p], plan_future(p),
                                     _row(sweep, r, points[p]),
                                     _perturbation(sweep, r, tasks[p], points[p]),
                                     key=f"sweep-{h}-row-{r}"))
    return futures


# ------------------------------------------------------------------------------ running
def run(sweep: Sweep, *, sweeps_dir: Path | None = None, resume: str | None = None,
        scheduler: str | None = None, workers: int | None = None, client=None,
        quiet: bool = False, on_row: Callable[[object, T.Row], None] | None = None,
        flush_every: int | None = None) -> Session:
    """Compute the rows of ``sweep`` that its folder does not hold yet; see module doc.
    ``client``: an existing Dask client (tests, benchmarks); ``on_row(client, row)`` is
    called as each row arrives."""
    from distributed import as_completed
    from tqdm import tqdm

    sweeps_dir = sweeps_dir or SWEEPS_DIR
    folder = existing_folder(sweep, sweeps_dir, resume)
    done = Table(folder).done() if folder is not None else set()
    todo = [r for r in range(sweep.spec.rows) if r not in done]
    t0 = time.perf_counter()
    computed = lost = 0
    n_workers = 0
    if todo:
        with (contextlib.nullcontext(client) if client is not None
              else connect(scheduler, workers)) as c:
            n_workers = worker_count(c)
            folder = folder or new_folder(sweep, sweeps_dir)     # only once a cluster is up
            table = Table(folder)
            best = _best_objective(folder)
            bar = tqdm(total=sweep.spec.rows, initial=len(done), desc=f"sweep {sweep.name}",
                       unit="row", file=sys.stderr, disable=quiet)
            flush_n = flush_every or max(1, min(50, len(todo) // 20))
            buffer: list[T.Row] = []
            last_flush = t_submit = time.monotonic()
            try:
                for fut in as_completed(_submit(c, sweep, todo)):
                    if fut.status != "finished":           # Dask gave up (KilledWorker, …)
                        lost += 1
                        bar.set_postfix_str(f"{lost} lost")
                        continue
                    result = fut.result()
                    fut.release()
                    if sweep.spec.mode == "multistart":
                        result, plan = result
                        if plan is not None and result.plan_objective < best:
                            best = result.plan_objective
                            plan_file.save(plan, folder / BEST_PLAN)
                    buffer.append(result)
                    computed += 1
                    bar.update(1)
                    if on_row is not None:
                        on_row(c, result)
                    if len(buffer) >= flush_n or time.monotonic() - last_flush > 5.0:
                        table.append(buffer)
                        buffer, last_flush = [], time.monotonic()
            finally:
                table.append(buffer)
                bar.close()
                compute_s = time.monotonic() - t_submit
    folder = folder or new_folder(sweep, sweeps_dir)             # a sweep of no rows
    Table(folder).compact()
    wall = time.perf_counter() - t0
    if not (computed or lost):                 # nothing to do: the folder was complete
        return Session(folder, n_workers, computed, lost, wall)
    with open(folder / SESSIONS, "a") as f:
        f.write(json.dumps({"utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                            "scheduler": scheduler or ("client" if client else "local"),
                            "workers": n_workers, "rows_computed": computed, "lost": lost,
                            "wall_s": wall, "compute_s": compute_s}) + "\n")
    return Session(folder, n_workers, computed, lost, wall)


def _best_objective(folder: Path) -> float:
    p = folder / BEST_PLAN
    if not p.is_file():
        return float("inf")
    return float(plan_file.load(p).solver.get("objective", float("inf")))


# ------------------------------------------------------------------------------ for `lab run`
def prediction_for_run(proto, task_cfg, plan, plan_key: str, samples: int = 0, *,
                       quiet: bool = False, sweeps_dir: Path | None = None) -> dict | None:
    """The predicted distribution of a run's execute step: a predict sweep of ``samples``
    rows of this protocol and plan (resumed if it exists), or with ``samples`` = 0 the
    newest complete one found in data/sweeps; None if there is none."""
    sweeps_dir = sweeps_dir or SWEEPS_DIR
    spreads = SP.execute_spreads(proto)
    if samples > 0:
        sweep = prepare(proto, SP.SweepSpec("predict", samples, seed=proto.seed), plan=plan,
                        plan_key=plan_key)
        folder = run(sweep, sweeps_dir=sweeps_dir, quiet=quiet).folder
    else:
        want = prediction_key(proto, task_cfg, spreads, plan_key)
        folder = find_folder(sweeps_dir, lambda d: d.get("prediction_key") == want
                             and d["sweep"]["mode"] == "predict" and not d["sweep"]["vary"])
        if folder is None or not (folder / RESULTS).is_file():
            return None
    s = summarize(folder)
    return {"sweep_dir": s["sweep_dir"], "table": s["table"], "samples": s["samples"],
            "done": s["done"], "error_m": s["error_m"], "along_error_m": s["along_error_m"],
            "p_inside_window": s["p_inside_window"],
            "band_m": [s["error_m"]["p5"], s["error_m"]["p95"]]}
