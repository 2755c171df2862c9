"""The plan file: what the optimiser hands to rigs, reports and later re-solves.

A plan is one JSON file a person can open (``*.plan.json``): stage arrays (t, τ, q, q̇, λ,
F_f, φ, ψ, ...), solver statistics, residuals, the contact schedule, and where it came from.
:func:`load` validates it; :func:`reference` samples it for a tracking controller (ZOH on τ,
linear interpolation on states, 4.14–4.15); :func:`time_scaled` applies dynamic scaling (6.6).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Callable

import numpy as np

from planners.textfile import read_text

FORMAT = "cio-plan/1"
#: a stage counts as "in contact" when λ exceeds this [N]
CONTACT_THRESHOLD = 1e-3
#: slack on the window's edge [m]: a plan solved to land exactly on the edge counts as inside
WINDOW_TOL = 1e-9


def within_target(position, target, window: float) -> bool:
    """The task's success criterion, the one definition (plans, `lab sim`, `lab run`, the
    report): the block centre (x, y) inside target ± window on both axes."""
    if target is None or len(target) == 0:
        return False
    return bool(np.all(np.abs(np.asarray(position, float)[:2] - np.asarray(target, float))
                       <= window + WINDOW_TOL))


class PlanError(ValueError):
    """A plan file is missing, malformed or not usable."""

    def __init__(self, source: str, field: str, message: str):
        self.source, self.field = source, field
        super().__init__(f"{source}: field '{field}': {message}")


def package_version() -> str:
    try:
        return metadata.version("cio-lab")
    except metadata.PackageNotFoundError:
        return "0+unknown"


@dataclass
class Plan:
    """Stage-wise optimal trajectories (N stages, robot with nr joints, object with no coordinates)."""

    t: np.ndarray            # (N,) stage times [s]
    tau: np.ndarray          # (N, nr) joint torques [N·m], held over each interval
    q: np.ndarray            # (N, nr) joint positions [rad]
    v: np.ndarray            # (N, nr) joint velocities [rad/s]
    q_obj: np.ndarray        # (N, no) object coordinates (block: face point x, y [m], yaw [rad])
    v_obj: np.ndarray        # (N, no)
    lam: np.ndarray          # (N,) normal contact force λ [N]
    friction: np.ndarray     # (N,) table friction force F_f [N]
    phi: np.ndarray          # (N,) gap φ [m]
    psi: np.ndarray          # (N,) lateral offset ψ [m]
    joint_names: tuple[str, ...]
    object_coordinates: tuple[str, ...]
    status: str = "unsolved"                      # "solved" or the failure
    signals: dict[str, np.ndarray] = field(default_factory=dict)   # tool_x, block_x, gamma, ...
    solver: dict = field(default_factory=dict)    # status, iterations, times, objective, history
    residuals: dict = field(default_factory=dict)
    task: dict = field(default_factory=dict)      # task config as solved (plain data)
    source: dict = field(default_factory=dict)    # protocol path/name, seed, robot
    target: tuple[float, ...] = ()
    window: float = 0.0
    time_scale: float = 1.0
    version: str = field(default_factory=package_version)
    #: IPOPT multipliers of the final solve (lam_x, lam_g), for warm re-solves of the same NLP
    warm_start: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def usable(self) -> bool:
        """Only a solved plan may move a robot."""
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
    def contact_stages(self) -> list[int]:
        return [int(k) for k in np.flatnonzero(self.lam > CONTACT_THRESHOLD)]

    @property
    def final_object_position(self) -> np.ndarray:
        return np.array([self.signals["block_x"][-1], self.signals["block_y"][-1]])

    @property
    def within_target(self) -> bool:
        return within_target(self.final_object_position, self.target, self.window)

    def impulse(self) -> float:
        """∫λ dt of the plan: λ_k held over each interval (ZOH) [N·s]."""
        return float(np.sum(self.lam[:-1]) * self.h)

    def summary(self) -> dict:
        """The fields `lab plan --json` prints."""
        return {
            "status": self.status,
            "iterations": self.solver.get("iterations"),
            "build_time_s": self.solver.get("build_time_s"),
            "solve_time_s": self.solver.get("solve_time_s"),
            "objective": self.solver.get("objective"),
            "residuals": {k: self.residuals.get(k) for k in
                          ("dynamics", "complementarity", "restitution", "friction", "min_gap")},
            "final_object_position": self.final_object_position.tolist(),
            "target": list(self.target),
            "within_target": self.within_target,
            "contact_stages": self.contact_stages,
            "impulse_Ns": self.impulse(),
        }


_ARRAYS = ("t", "tau", "q", "v", "q_obj", "v_obj", "lam", "friction", "phi", "psi")


def dumps(plan: Plan) -> str:
    """The plan file's text (what :func:`save` writes, what :func:`loads` reads)."""
    doc = {
        "format": FORMAT, "version": plan.version, "status": plan.status,
        "usable": plan.usable, "summary": plain(plan.summary()),
        "joint_names": list(plan.joint_names), "object_coordinates": list(plan.object_coordinates),
        "target": list(plan.target), "window": plan.window, "time_scale": plan.time_scale,
        "solver": plain(plan.solver), "residuals": plain(plan.residuals),
        "task": plain(plan.task), "source": plain(plan.source),
        "arrays": {name: np.asarray(getattr(plan, name)).tolist() for name in _ARRAYS},
        "signals": {k: np.asarray(v).tolist() for k, v in plan.signals.items()},
        "warm_start": {k: np.asarray(v).tolist() for k, v in plan.warm_start.items()},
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


def _number(doc: dict, name: str, src: str, default: float, lo: float, positive: bool = False):
    x = doc.get(name, default)
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) \
            or x < lo or (positive and x <= 0):
        raise PlanError(src, name, f"expected a finite number {'> 0' if positive else f'≥ {lo}'}"
                        f", got {x!r}")
    return float(x)


def loads(text: str | bytes, src: str = "<plan>", require_usable: bool = False) -> Plan:
    """Parse and validate plan-file text; ``src`` names it in errors."""
    try:
        doc = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlanError(src, "<file>", f"not a readable JSON plan: {exc}") from None
    except RecursionError:
        raise PlanError(src, "<file>", "nested too deeply to be a plan") from None
    if not isinstance(doc, dict):
        raise PlanError(src, "<file>", "not a JSON plan object")
    if doc.get("format") != FORMAT:
        raise PlanError(src, "format", f"expected {FORMAT!r}, got {str(doc.get('format'))[:80]!r}")
    names = {}
    for key in ("joint_names", "object_coordinates"):
        names[key] = _field(doc, key, list, src)
        if not names[key] or not all(isinstance(n, str) and n for n in names[key]):
            raise PlanError(src, key, "expected a non-empty list of names")
    nr, no = len(names["joint_names"]), len(names["object_coordinates"])
    arrays = _field(doc, "arrays", dict, src)
    for name in _ARRAYS:
        if name not in arrays:
            raise PlanError(src, f"arrays.{name}", "missing")
    t = _array(arrays["t"], src, "arrays.t", (None,))
    N = len(t)
    if N < 2 or np.any(np.diff(t) <= 0):
        raise PlanError(src, "arrays.t", "needs at least 2 strictly increasing stage times")
    shapes = {"tau": (N, nr), "q": (N, nr), "v": (N, nr), "q_obj": (N, no), "v_obj": (N, no)}
    data = {name: t if name == "t" else _array(arrays[name], src, f"arrays.{name}",
                                                   shapes.get(name, (N,))) for name in _ARRAYS}
    signals = {str(k): _array(v, src, f"signals.{k}", (N,))
               for k, v in _field(doc, "signals", dict, src).items()}
    for name in ("block_x", "block_y"):            # the final object position
        if name not in signals:
            raise PlanError(src, f"signals.{name}", "missing")
    target = _field(doc, "target", list, src, default=[])
    target = tuple(_array(target, src, "target", (len(target),))) if target else ()
    task = _field(doc, "task", dict, src, default={})
    substeps = task.get("substeps")
    if substeps is not None and (isinstance(substeps, bool) or not isinstance(substeps, int)
                                 or substeps < 1):
        raise PlanError(src, "task.substeps", f"expected a whole number ≥ 1, got {substeps!r}")
    warm = _field(doc, "warm_start", dict, src, default={})
    plan = Plan(**data, joint_names=tuple(names["joint_names"]),
                object_coordinates=tuple(names["object_coordinates"]),
                status=_field(doc, "status", str, src, default="unsolved"), signals=signals,
                solver=_field(doc, "solver", dict, src, default={}),
                residuals=_field(doc, "residuals", dict, src, default={}),
                task=task, source=_field(doc, "source", dict, src, default={}),
                target=target, window=_number(doc, "window", src, 0.0, 0.0),
                time_scale=_number(doc, "time_scale", src, 1.0, 0.0, positive=True),
                version=_field(doc, "version", str, src, default="0+unknown"),
                warm_start={str(k): _array(v, src, f"warm_start.{k}", (None,))
                            for k, v in warm.items()})
    if require_usable and not plan.usable:
        raise PlanError(src, "status", f"plan is {plan.status!r}, not 'solved': it must not be run")
    return plan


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

    Applied stage by stage (the τ sequence stays a ZOH sequence); contact and friction forces,
    being inertial, scale by 1/k² as the non-gravity part of τ does.  k = 1 returns a copy.
    """
    if not k > 0:
        raise ValueError(f"time-scaling factor must be positive, got {k}")
    g = np.array([np.asarray(gravity(q), float) for q in plan.q])
    return replace(
        plan, t=plan.t * k, v=plan.v / k, v_obj=plan.v_obj / k,
        tau=g + (plan.tau - g) / k ** 2, lam=plan.lam / k ** 2, friction=plan.friction / k ** 2,
        signals={n: (s / k if n == "gamma" else s.copy()) for n, s in plan.signals.items()},
        time_scale=plan.time_scale * k, warm_start={})
