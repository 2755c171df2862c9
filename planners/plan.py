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
        "usable": plan.usable, "summary": _plain(plan.summary()),
        "joint_names": list(plan.joint_names), "object_coordinates": list(plan.object_coordinates),
        "target": list(plan.target), "window": plan.window, "time_scale": plan.time_scale,
        "solver": _plain(plan.solver), "residuals": _plain(plan.residuals),
        "task": _plain(plan.task), "source": _plain(plan.source),
        "arrays": {name: np.asarray(getattr(plan, name)).tolist() for name in _ARRAYS},
        "signals": {k: np.asarray(v).tolist() for k, v in plan.signals.items()},
        "warm_start": {k: np.asarray(v).tolist() for k, v in plan.warm_start.items()},
    }
    return json.dumps(doc, indent=1, allow_nan=True)


def save(plan: Plan, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(dumps(plan))
    tmp.replace(path)                      # never leave a half-written plan behind
    return path


def load(path: str | Path, require_usable: bool = False) -> Plan:
    """Read and validate a plan file; ``require_usable`` refuses anything not solved."""
    path = Path(path)
    if not path.is_file():
        raise PlanError(str(path), "<file>", "no such plan file")
    try:
        text = path.read_text()
    except OSError as exc:
        raise PlanError(str(path), "<file>", f"cannot be read: {exc}") from None
    return loads(text, str(path), require_usable)


def loads(text: str | bytes, src: str = "<plan>", require_usable: bool = False) -> Plan:
    """Parse and validate plan-file text; ``src`` names it in errors."""
    try:
        doc = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlanError(src, "<file>", f"not a readable JSON plan: {exc}") from None
    if not isinstance(doc, dict):
        raise PlanError(src, "<file>", "not a JSON plan object")
    if doc.get("format") != FORMAT:
        raise PlanError(src, "format", f"expected {FORMAT!r}, got {doc.get('format')!r}")
    arrays = doc.get("arrays")
    if not isinstance(arrays, dict):
        raise PlanError(src, "arrays", "missing")
    data = {}
    for name in _ARRAYS:
        if name not in arrays:
            raise PlanError(src, f"arrays.{name}", "missing")
        a = np.asarray(arrays[name], float)
        if not np.all(np.isfinite(a)):
            raise PlanError(src, f"arrays.{name}", "contains NaN or infinite values")
        data[name] = a
    N = len(data["t"])
    if N < 2 or np.any(np.diff(data["t"]) <= 0):
        raise PlanError(src, "arrays.t", "needs at least 2 strictly increasing stage times")
    nr = len(doc.get("joint_names", []))
    for name in ("tau", "q", "v"):
        if data[name].shape != (N, nr):
            raise PlanError(src, f"arrays.{name}",
                            f"shape {data[name].shape}, expected ({N}, {nr}) for joints "
                            f"{doc.get('joint_names')}")
    no = len(doc.get("object_coordinates", []))
    for name in ("q_obj", "v_obj"):
        if data[name].shape != (N, no):
            raise PlanError(src, f"arrays.{name}", f"shape {data[name].shape}, expected ({N}, {no})")
    for name in ("lam", "friction", "phi", "psi"):
        if data[name].shape != (N,):
            raise PlanError(src, f"arrays.{name}", f"shape {data[name].shape}, expected ({N},)")
    plan = Plan(**data, joint_names=tuple(doc["joint_names"]),
                object_coordinates=tuple(doc["object_coordinates"]),
                status=str(doc.get("status", "unsolved")),
                signals={k: np.asarray(v, float) for k, v in doc.get("signals", {}).items()},
                solver=doc.get("solver", {}), residuals=doc.get("residuals", {}),
                task=doc.get("task", {}), source=doc.get("source", {}),
                target=tuple(doc.get("target", ())), window=float(doc.get("window", 0.0)),
                time_scale=float(doc.get("time_scale", 1.0)),
                version=str(doc.get("version", "0+unknown")),
                warm_start={k: np.asarray(v, float) for k, v in doc.get("warm_start", {}).items()})
    if require_usable and not plan.usable:
        raise PlanError(src, "status", f"plan is {plan.status!r}, not 'solved': it must not be run")
    return plan


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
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
