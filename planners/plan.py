"""The plan file: what the optimiser hands to rigs, reports and later re-solves.

A plan is one JSON file a person can open (``*.plan.json``, format cio-plan/2): the robot's and
the object's stage arrays (t, τ, q, q̇, q_o, q̇_o), the task's force and extra arrays by the
names its layout gives them (planners.ocp.Layout), its named signals (gaps, tool position,
object position, ...), which signals are the outcome (``final_signals``) and which are gaps,
solver statistics, residuals, the contact schedule, and where it came from.  :func:`load`
validates it (cio-plan/1 files are read through planners.plan_legacy; a key given twice
anywhere is refused) and planners.verify checks it against the problem it is used with;
:func:`reference` samples it for a tracking controller (ZOH on τ, linear interpolation on
states, 4.14–4.15); :func:`time_scaled` applies dynamic scaling (6.6).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from importlib import metadata
from pathlib import Path
from typing import Callable

import numpy as np

from planners import plan_legacy
from planners.schema import error_text
from planners.textfile import read_text

FORMAT = "cio-plan/2"
#: formats :func:`loads` reads
READABLE = (FORMAT, plan_legacy.FORMAT)
#: a stage counts as "in contact" when the contact force exceeds this [N]
CONTACT_THRESHOLD = 1e-3
#: slack on the window's edge (units of the final signals): a plan solved to land exactly on the
#: edge counts as inside
WINDOW_TOL = 1e-9
#: a plan's first stage time is 0 within this [s]
T0_TOL = 1e-9


def within_target(position, target, window: float) -> bool:
    """The task's success criterion, the one definition (plans, `lab sim`, `lab run`, the
    report): every component of the outcome (the final signals) inside target ± window."""
    if target is None or len(target) == 0:
        return False
    target = np.asarray(target, float)
    position = np.asarray(position, float)[:len(target)]
    return bool(position.shape == target.shape
                and np.all(np.abs(position - target) <= window + WINDOW_TOL))


class PlanError(ValueError):
    """A plan file is missing, malformed or not usable."""

    def __init__(self, source: str, field: str, message: str):
        self.source, self.field = source, field
        super().__init__(error_text(source, field, message))     # at most 1 kB


def package_version() -> str:
    try:
        return metadata.version("cio-lab")
    except metadata.PackageNotFoundError:
        return "0+unknown"


#: the check of a plan made before checks existed, or with the check skipped
UNCHECKED = {"passed": None, "skipped": True, "why": "not checked"}
#: the status of a plan whose NLP solved but which did not reproduce in the task's check
NOT_REPRODUCED = "not_reproduced"

#: the stage arrays every plan has, in the file's "arrays" beside the task's own
CORE_ARRAYS = ("t", "tau", "q", "v", "q_obj", "v_obj")


@dataclass(init=False)
class Plan(plan_legacy.LegacyFields):
    """Stage-wise optimal trajectories (N stages, robot with nr joints, object with no coordinates).

    ``arrays`` holds the task's force and extra arrays (N,) by name (planners.ocp.Layout
    ``force_names`` + ``extra_names``); ``force_name`` is the one that is the tool–object normal
    force.  Plans may still be built with the cio-plan/1 keyword fields (planners.plan_legacy).
    """

    t: np.ndarray            # (N,) stage times [s]
    tau: np.ndarray          # (N, nr) joint torques [N·m], held over each interval
    q: np.ndarray            # (N, nr) joint positions [rad]
    v: np.ndarray            # (N, nr) joint velocities [rad/s]
    q_obj: np.ndarray        # (N, no) object coordinates (task.object_coordinates)
    v_obj: np.ndarray        # (N, no)
    joint_names: tuple[str, ...]
    object_coordinates: tuple[str, ...]
    arrays: dict[str, np.ndarray]          # force / extra name → (N,)
    status: str                             # "solved" or the failure
    signals: dict[str, np.ndarray]          # name → (N,): gaps, tool_x, object position, ...
    solver: dict                            # status, iterations, times, objective, history
    residuals: dict
    task: dict                              # task config as solved (plain data)
    source: dict                            # protocol path/name, seed, robot
    target: tuple[float, ...]
    window: float
    time_scale: float
    version: str
    #: IPOPT multipliers of the final solve (lam_x, lam_g), for warm re-solves of the same NLP
    warm_start: dict[str, np.ndarray]
    final_signals: tuple[str, ...]          # the outcome: these signals at the last stage
    force_name: str                         # arrays[force_name] is λ (contact, impulse)
    gap_signals: tuple[str, ...]            # signals that stay ≥ 0
    #: the task's own physics check of the plan, run by the planner (lab.planning.plan_check):
    #: ``passed`` True / False, or None when it was skipped (``lab plan --no-check``) or the
    #: plan predates it; ``start``: which start of the planner the plan came from; the
    #: check's numbers beside them
    check: dict

    def __init__(self, t, tau, q, v, q_obj, v_obj, joint_names, object_coordinates,
                 arrays=None, status="unsolved", signals=None, solver=None, residuals=None,
                 task=None, source=None, target=(), window=0.0, time_scale=1.0, version=None,
                 warm_start=None, final_signals=(), force_name="lam", gap_signals=(),
                 check=None, **old_fields):
        arrays, signals, final_signals, gap_signals = plan_legacy.stage_arrays(
            old_fields, arrays or {}, signals or {}, final_signals, gap_signals)
        self.t, self.tau, self.q, self.v, self.q_obj, self.v_obj = t, tau, q, v, q_obj, v_obj
        self.joint_names, self.object_coordinates = tuple(joint_names), tuple(object_coordinates)
        self.arrays, self.status, self.signals = arrays, status, signals
        self.solver, self.residuals = solver or {}, residuals or {}
        self.task, self.source = task or {}, source or {}
        self.target, self.window, self.time_scale = tuple(target), window, time_scale
        self.version = version or package_version()
        self.warm_start = warm_start or {}
        self.final_signals, self.force_name = tuple(final_signals), force_name
        self.gap_signals = tuple(gap_signals)
        self.check = check if check is not None else dict(UNCHECKED)

    @property
    def reproduced(self) -> bool:
        """The task's physics check ran on this plan and the plan reproduced in it."""
        return self.check.get("passed") is True

    @property
    def converged(self) -> bool:
        """The NLP solved inside the window (whether or not the plan then reproduced)."""
        return self.status in ("solved", NOT_REPRODUCED)

    @property
    def usable(self) -> bool:
        """Only a solved plan may move a robot (solved: converged, and reproduced when it
        was checked)."""
        return self.status == "solved"

    @property
    def N(self) -> int:
        return len(self.t)

    @property
    def h(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def horizon(self) -> float:
        return float(self.t[-1])

    @property
    def lam(self) -> np.ndarray:
        """(N,) the tool–object normal contact force λ [N] (zeros if the plan stores none)."""
        a = self.arrays.get(self.force_name)
        return np.zeros(self.N) if a is None else a

    @property
    def phi(self) -> np.ndarray:
        """(N,) the gap φ [m] (signal "phi"; zeros when absent)."""
        return self.signals.get("phi", np.zeros(self.N))

    @property
    def psi(self) -> np.ndarray:
        """(N,) the lateral offset ψ [m] (signal "psi"; zeros when absent)."""
        return self.signals.get("psi", np.zeros(self.N))

    @property
    def contact_stages(self) -> list[int]:
        return [int(k) for k in np.flatnonzero(self.lam > CONTACT_THRESHOLD)]

    @property
    def final_object_position(self) -> np.ndarray:
        """The outcome: the final signals' values at the last stage."""
        return np.array([self.signals[n][-1] for n in self.final_signals], float)

    @property
    def within_target(self) -> bool:
        return within_target(self.final_object_position, self.target, self.window)

    def impulse(self) -> float:
        """∫λ dt of the plan: λ_k held over each interval (ZOH) [N·s]."""
        return float(np.sum(self.lam[:-1]) * self.h)

    def summary(self) -> dict:
        """The fields `lab plan --json` prints (residuals: every group the plan reports)."""
        return {
            "status": self.status,
            "iterations": self.solver.get("iterations"),
            "build_time_s": self.solver.get("build_time_s"),
            "solve_time_s": self.solver.get("solve_time_s"),
            "objective": self.solver.get("objective"),
            "residuals": dict(self.residuals),
            "final_object_position": self.final_object_position.tolist(),
            "target": list(self.target),
            "within_target": self.within_target,
            "contact_stages": self.contact_stages,
            "impulse_Ns": self.impulse(),
            "check": plain(self.check),
        }


def dumps(plan: Plan) -> str:
    """The plan file's text (what :func:`save` writes, what :func:`loads` reads)."""
    doc = {
        "format": FORMAT, "version": plan.version, "status": plan.status,
        "usable": plan.usable, "summary": plain(plan.summary()),
        "joint_names": list(plan.joint_names), "object_coordinates": list(plan.object_coordinates),
        "final_signals": list(plan.final_signals), "force_name": plan.force_name,
        "gap_signals": list(plan.gap_signals),
        "target": list(plan.target), "window": plan.window, "time_scale": plan.time_scale,
        "solver": plain(plan.solver), "residuals": plain(plan.residuals),
        "task": plain(plan.task), "source": plain(plan.source),
        "arrays": {**{name: np.asarray(getattr(plan, name)).tolist() for name in CORE_ARRAYS},
                   **{k: np.asarray(v).tolist() for k, v in plan.arrays.items()}},
        "signals": {k: np.asarray(v).tolist() for k, v in plan.signals.items()},
        "warm_start": {k: np.asarray(v).tolist() for k, v in plan.warm_start.items()},
        "check": plain(plan.check),
    }
    return json.dumps(doc, indent=1, allow_nan=True)


def save(plan: Plan, path: str | Path) -> Path:
    from planners.atomic import write_atomic
    return write_atomic(path, dumps(plan))  # never a half-written plan, never a shared temp name


#: a plan file of 400 stages with its multipliers is a few MB
MAX_PLAN_BYTES = 64 << 20


def load(path: str | Path, require_usable: bool = False) -> Plan:
    """Read and validate a plan file; ``require_usable`` refuses anything not solved."""
    text = read_text(path, "plan", MAX_PLAN_BYTES, error=PlanError)
    return loads(text, str(path), require_usable)


def _array(value, src: str, where: str, shape: tuple) -> np.ndarray:
    """A finite float array of ``shape`` (None: any length) from JSON lists of numbers."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError):
        raise PlanError(src, where, "expected a rectangular array of numbers (rows of equal "
                        "length)") from None
    if a.size and a.dtype.kind not in "iuf":
        raise PlanError(src, where, "expected numbers only")
    a = a.astype(float)
    if a.ndim != len(shape) or any(n is not None and m != n for m, n in zip(a.shape, shape)):
        want = "(" + ", ".join("any" if n is None else str(n) for n in shape) + ")"
        raise PlanError(src, where, f"shape {a.shape}, expected {want}")
    if not np.all(np.isfinite(a)):
        raise PlanError(src, where, "contains NaN or infinite values")
    return a


def _field(doc: dict, name: str, kind: type, src: str, default=None):
    value = doc.get(name, default)
    if not isinstance(value, kind):
        what = {dict: "a JSON object", list: "a JSON list", str: "text"}.get(kind, kind.__name__)
        raise PlanError(src, name, "missing" if name not in doc else f"expected {what}")
    return value


def _names(doc: dict, name: str, src: str, empty: bool = False) -> list[str]:
    """A list of distinct non-empty names (``empty``: may be empty)."""
    value = _field(doc, name, list, src)
    if (not value and not empty) or not all(isinstance(n, str) and n for n in value) \
            or len(set(value)) != len(value):
        raise PlanError(src, name, f"expected a{'' if empty else ' non-empty'} list of "
                        "distinct names")
    return value


def _number(doc: dict, name: str, src: str, default: float, lo: float, positive: bool = False):
    x = doc.get(name, default)
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) \
            or x < lo or (positive and x <= 0):
        raise PlanError(src, name, f"expected a finite number {'> 0' if positive else f'≥ {lo}'}"
                        f", got {x!r}")
    return float(x)


class _Repeated(dict):
    """A JSON object in which some key was given more than once (``counts``: how often)."""

    counts: dict[str, int]


def _parse_json(text: str | bytes, src: str):
    """JSON text to plain data, refusing a key given twice in any object (json keeps the last
    value silently: a "status" of "failed" then "solved" would read as solved)."""
    repeated: list[_Repeated] = []

    def pairs_hook(pairs):
        obj = dict(pairs)
        if len(obj) == len(pairs):
            return obj
        obj = _Repeated(obj)
        obj.counts = {}
        for key, _ in pairs:
            obj.counts[key] = obj.counts.get(key, 0) + 1
        repeated.append(obj)
        return obj

    try:
        doc = json.loads(text, object_pairs_hook=pairs_hook)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlanError(src, "<file>", f"not a readable JSON plan: {exc}") from None
    except RecursionError:
        raise PlanError(src, "<file>", "nested too deeply to be a plan") from None
    if repeated:
        path, obj = _first_repeated(doc)
        key, n = next((k, n) for k, n in obj.counts.items() if n > 1)
        where = f"{path}.{key}" if path else key
        raise PlanError(src, where[:200], f"duplicate key, given "
                        f"{'twice' if n == 2 else f'{n} times'}: each key may appear once "
                        "(which one would count is anyone's guess)")
    return doc


def _first_repeated(doc) -> tuple[str, _Repeated]:
    """The field path of the first object (in document order) with a repeated key."""
    stack = [("", doc)]
    while stack:
        path, x = stack.pop()
        if isinstance(x, _Repeated):
            return path, x
        if isinstance(x, dict):
            items = [(f"{path}.{k}" if path else str(k), v) for k, v in x.items()]
        elif isinstance(x, list):
            items = [(f"{path}[{i}]", v) for i, v in enumerate(x)]
        else:
            continue
        stack.extend(reversed([(p, v) for p, v in items if isinstance(v, (dict, list))]))
    raise AssertionError("a repeated key was recorded but is not in the document")


def loads(text: str | bytes, src: str = "<plan>", require_usable: bool = False) -> Plan:
    """Parse and validate plan-file text; ``src`` names it in errors."""
    doc = _parse_json(text, src)
    if not isinstance(doc, dict):
        raise PlanError(src, "<file>", "not a JSON plan object")
    if doc.get("format") not in READABLE:
        raise PlanError(src, "format", f"expected one of {list(READABLE)}, got "
                        f"{str(doc.get('format'))[:80]!r}")
    if doc["format"] == plan_legacy.FORMAT:
        doc = plan_legacy.upgrade(doc, src, PlanError)
    names = {}
    for key in ("joint_names", "object_coordinates", "final_signals"):
        names[key] = _names(doc, key, src)
    names["gap_signals"] = _names(doc, "gap_signals", src, empty=True)
    force_name = _field(doc, "force_name", str, src)
    nr, no = len(names["joint_names"]), len(names["object_coordinates"])
    arrays = _field(doc, "arrays", dict, src)
    for name in CORE_ARRAYS + (force_name,):
        if name not in arrays:
            raise PlanError(src, f"arrays.{name}", "missing")
    t = _array(arrays["t"], src, "arrays.t", (None,))
    N = len(t)
    if N < 2 or np.any(np.diff(t) <= 0):
        raise PlanError(src, "arrays.t", "needs at least 2 strictly increasing stage times")
    if abs(t[0]) > T0_TOL:
        raise PlanError(src, "arrays.t", f"starts at {t[0]:g} s; allowed: stage times from 0 "
                        "(the plan's start is t = 0)")
    # τ has one column per actuated joint: as many as q for an arm, fewer for a robot with
    # unactuated coordinates (a free-floating body)
    shapes = {"tau": (N, None), "q": (N, nr), "v": (N, nr), "q_obj": (N, no), "v_obj": (N, no)}
    data = {str(name): t if name == "t" else _array(value, src, f"arrays.{name}",
                                                    shapes.get(name, (N,)))
            for name, value in arrays.items()}
    if not 1 <= data["tau"].shape[1] <= max(nr, 1):
        raise PlanError(src, "arrays.tau", f"{data['tau'].shape[1]} columns, expected 1 to {nr} "
                        "(one per actuated joint)")
    signals = {str(k): _array(v, src, f"signals.{k}", (N,))
               for k, v in _field(doc, "signals", dict, src).items()}
    for name in names["final_signals"] + names["gap_signals"]:
        if name not in signals:
            raise PlanError(src, f"signals.{name}", "missing")
    target = _field(doc, "target", list, src, default=[])
    target = tuple(_array(target, src, "target", (len(target),))) if target else ()
    if target and len(target) != len(names["final_signals"]):
        raise PlanError(src, "target", f"{len(target)} values for the "
                        f"{len(names['final_signals'])} final signals {names['final_signals']}")
    task = _field(doc, "task", dict, src, default={})
    substeps = task.get("substeps")
    if substeps is not None and (isinstance(substeps, bool) or not isinstance(substeps, int)
                                 or substeps < 1):
        raise PlanError(src, "task.substeps", f"expected a whole number ≥ 1, got {substeps!r}")
    warm = _field(doc, "warm_start", dict, src, default={})
    plan = Plan(**{n: data.pop(n) for n in CORE_ARRAYS}, arrays=data,
                joint_names=tuple(names["joint_names"]),
                object_coordinates=tuple(names["object_coordinates"]),
                final_signals=tuple(names["final_signals"]), force_name=force_name,
                gap_signals=tuple(names["gap_signals"]),
                status=_field(doc, "status", str, src, default="unsolved"), signals=signals,
                solver=_field(doc, "solver", dict, src, default={}),
                residuals=_field(doc, "residuals", dict, src, default={}),
                task=task, source=_field(doc, "source", dict, src, default={}),
                target=target, window=_number(doc, "window", src, 0.0, 0.0),
                time_scale=_number(doc, "time_scale", src, 1.0, 0.0, positive=True),
                version=_field(doc, "version", str, src, default="0+unknown"),
                warm_start={str(k): _array(v, src, f"warm_start.{k}", (None,))
                            for k, v in warm.items()},
                check=_check_field(doc, src))
    if require_usable and not plan.usable:
        raise PlanError(src, "status", f"plan is {plan.status!r}, not 'solved': it must not be run")
    return plan


def _check_field(doc: dict, src: str) -> dict:
    """The plan's check record; ``passed`` must be true, false or null (a file without one
    is unchecked)."""
    check = _field(doc, "check", dict, src, default=dict(UNCHECKED))
    passed = check.get("passed", "missing")
    if not (passed is None or isinstance(passed, bool)):
        raise PlanError(src, "check.passed", "expected true, false or null")
    return check


def plain(x):
    """JSON-ready plain data: numpy values and arrays as Python ones, every non-finite float as
    None (JSON has no NaN; ``json.dumps(plain(x), allow_nan=False)`` always works)."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return plain(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ---------------------------------------------------------------------------- sampling
@dataclass(frozen=True)
class Reference:
    tau: np.ndarray     # feed-forward torque
    q: np.ndarray       # reference position
    v: np.ndarray       # reference velocity


def reference(plan: Plan, t: float) -> Reference:
    """Controller references at time t: τ by zero-order hold (4.14), q and q̇ linearly
    interpolated between stages (4.15).  After the horizon: the last stage, held."""
    if t >= plan.t[-1]:
        return Reference(plan.tau[-1].copy(), plan.q[-1].copy(), plan.v[-1].copy())
    t = max(t, float(plan.t[0]))
    k = int(np.searchsorted(plan.t, t, side="right") - 1)
    k = min(max(k, 0), plan.N - 2)
    s = (t - plan.t[k]) / (plan.t[k + 1] - plan.t[k])
    return Reference(plan.tau[k].copy(), plan.q[k] + s * (plan.q[k + 1] - plan.q[k]),
                     plan.v[k] + s * (plan.v[k + 1] - plan.v[k]))


def time_scaled(plan: Plan, k: float, gravity: Callable[[np.ndarray], np.ndarray]) -> Plan:
    """Dynamic time scaling (6.6): θ = k t, q̂(θ) = q(t), q̂' = q̇/k, τ̂ = g(q) + (τ − g(q))/k².

    Applied stage by stage (the τ sequence stays a ZOH sequence); the task's force and extra
    arrays (contact and tangential forces), being inertial, scale by 1/k² as the non-gravity
    part of τ does; the signal "gamma" (the gap rate) by 1/k.  k = 1 returns a copy.
    """
    if not k > 0:
        raise ValueError(f"time-scaling factor must be positive, got {k}")
    g = np.array([np.asarray(gravity(q), float) for q in plan.q])
    return replace(
        plan, t=plan.t * k, v=plan.v / k, v_obj=plan.v_obj / k,
        tau=g + (plan.tau - g) / k ** 2, arrays={n: a / k ** 2 for n, a in plan.arrays.items()},
        signals={n: (s / k if n == "gamma" else s.copy()) for n, s in plan.signals.items()},
        time_scale=plan.time_scale * k, warm_start={})
