"""The online problem of one NMPC sampling instant (thesis §5.4, Algorithm 5.1): the window.

What :class:`planners.mpc.MpcController` solves at t_k, built on the planner's transcription:

- :class:`Window`, one NLP solution on its time grid, and :func:`interp_rows` (a window read
  at fractional stages);
- the online transcription (:meth:`WindowProblem._build_window`): the task's own for the full
  horizon with the online solver budget (:func:`budgeted`: no compile), or, for N_mpc < N, its
  own MultipleShooting on the same compiled stage functions;
- the offline plan as a window (:meth:`WindowProblem.reference_stages`: past the plan's end T
  the object keeps its final velocity) and :func:`reaim`, the plan re-aimed from a measured
  object start, from which the short window's tail is read;
- the variable bounds (:meth:`WindowProblem.bounds`): S_1 z_1 = the initial state, the short
  window's final robot state pinned to the plan's at t + T_mpc, the object's final state free
  for a short window and once the task is done;
- the constraint rows each solve drops: those of stage 0 its fixed, measured state alone
  decides (:meth:`WindowProblem.decided_rows`) and the task's terminal rows while a short window
  ends before T (:meth:`WindowProblem.early_end_rows`); :meth:`WindowProblem.violation`, the
  online problem's largest violation;
- the NLP parameter vector (:meth:`WindowProblem._pvec`; :data:`OPEN_WINDOW`, the target
  window of a task that is over), the time grid (receding or shrinking,
  :meth:`WindowProblem.grid`), and :func:`central_columns`, the central differences of a few
  signals of one stage vector.

:class:`WindowProblem` is the part of :class:`planners.mpc.MpcController` that builds these;
the controller (planners.mpc: the per-step policy, the warm-start shift, stage-0 consistency,
the fallbacks) subclasses it.  This module imports planners.backends, planners.ocp and
planners.plan, never planners.mpc.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import Callable

import casadi as ca
import numpy as np

from planners.backends.base import SolverSettings
from planners.backends.nlp import Planner
from planners.ocp import MultipleShooting
from planners.plan import Plan

#: a window this wide [units of the final signals] is "no window": the task is over
OPEN_WINDOW = 1e3


def budgeted(planner: Planner, settings: SolverSettings) -> Planner:
    """The same transcription and compiled stage functions with other solver settings (the
    online iteration cap and contact-mode rounds): a shallow copy whose IPOPT instances are
    rebuilt (no code generation, no compile)."""
    out = copy.copy(planner)
    out.settings = settings
    out._solvers = {}
    return out


def ca_dense(m) -> np.ndarray:
    return np.asarray(ca.DM(m).full(), float)


def central_columns(f: Callable[[np.ndarray], np.ndarray], z: np.ndarray, cols,
                    step: float = 1e-6) -> np.ndarray:
    """∂f/∂z[cols] by central differences (f: a few signals of one stage vector)."""
    out = []
    for i in cols:
        d = np.zeros(len(z))
        d[i] = step
        out.append((np.asarray(f(z + d), float) - np.asarray(f(z - d), float)).ravel()
                   / (2 * step))
    return np.column_stack(out) if out else np.zeros((np.size(f(z)), 0))


def interp_rows(A: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rows of A (n, m) at fractional indices s, linear between rows, clamped at the ends."""
    s = np.clip(np.asarray(s, float), 0.0, A.shape[0] - 1)
    lo = np.floor(s).astype(int)
    hi = np.minimum(lo + 1, A.shape[0] - 1)
    w = (s - lo)[:, None]
    return (1.0 - w) * A[lo] + w * A[hi]


@dataclass
class Window:
    """One NLP solution on its time grid: stage j at t0 + j·h."""

    Z: np.ndarray            # (N, nz) stage vectors
    lam_x: np.ndarray        # (N, nz) bound multipliers
    lam_g: np.ndarray        # (n_g,) constraint multipliers, per-stage rows then terminal rows
    t0: float
    h: float

    @property
    def N(self) -> int:
        return self.Z.shape[0]

    def stage_time(self, j) -> np.ndarray:
        return self.t0 + np.asarray(j, float) * self.h


def reaim(win: Window, layout, nr: int, delta: np.ndarray, free: list[int]) -> None:
    """The offline plan's object trajectory o(t) re-aimed, in place, at its own outcome from a
    start moved by ``delta``: o'(t) = o(t) + (1 − α(t)) δ, α = (o(t) − o(0))·u / D the plan's
    progress along its displacement o(T) − o(0) = D u (over the ``free`` object coordinates),
    so o'(0) = o(0) + δ (the measured start) and o'(T) = o(T) (the plan's outcome, ≈ the task's
    target); q̇' = q̇ − (q̇·u / D) δ.  A linear map of the plan's object states: a free motion
    of the plan (a rolling object, (5.35)) stays one.  The short window's final conditions are
    read from it (:meth:`WindowProblem.bounds`, the tail): shifting the plan's trajectory by δ
    instead would ask for the plan's push from the moved start and land δ off the target.  An
    object the plan does not move is shifted by δ."""
    qs, vs = layout.slice("q").start, layout.slice("v").start
    cols = np.arange(nr, layout.nq)
    o, v = win.Z[:, qs + cols], win.Z[:, vs + cols]
    idx = [c - nr for c in free]
    d = np.zeros(len(cols))
    d[idx] = (o[-1] - o[0])[idx]
    D = float(np.linalg.norm(d))
    if D < 1e-9:
        win.Z[:, qs + cols] += delta
        return
    u = d / D
    alpha = (o - o[0]) @ u / D
    rate = v @ u / D
    win.Z[:, qs + cols] = o + np.outer(1.0 - alpha, delta)
    win.Z[:, vs + cols] = v - np.outer(rate, delta)


def plan_parameters(task, plan: Plan) -> dict:
    """The task's parameter values ``plan`` was solved with (its own overrides applied)."""
    return task.parameter_values(**plan.task.get("parameters", {}))


class WindowProblem:
    """The online problem's construction, mixed into :class:`planners.mpc.MpcController`.

    Reads the controller's fields ``problem`` (planners.problem.PlanningProblem), ``plan``,
    ``settings`` (planners.mpc.MpcSettings: ``horizon_stages``, ``shrinking``, ``max_iter``,
    ``branch_rounds``), and its state ``values`` (the NLP parameter values), ``reference`` (the
    offline plan as a :class:`Window`) and ``task_done``.  :meth:`_build_window` sets ``task``,
    ``L``, ``h_task``, ``T_task``, ``N``, ``short``, ``planner``, ``ocp``, ``ngs``, ``ngt``,
    ``lbg0``, ``ubg0``.
    """

    def _build_window(self) -> None:
        """The online transcription and planner (the online iteration budget; for a short
        horizon its own MultipleShooting on the same compiled stage functions)."""
        pr, st = self.problem, self.settings
        self.task = pr.task
        self.L = self.task.layout
        self.h_task = float(self.plan.h)
        self.T_task = float(self.plan.horizon)
        N = st.horizon_stages or pr.ocp.N
        if N > pr.ocp.N or N < 3:
            raise ValueError(f"horizon_stages {N}: between 3 and the task's N = {pr.ocp.N}")
        self.short = N < pr.ocp.N
        if self.short and st.shrinking:
            raise ValueError("a shrinking horizon runs on the full horizon's stages")
        offline = pr.planner.settings
        online = replace(offline, max_iter=int(st.max_iter),
                         branch_rounds=int(st.branch_rounds or offline.branch_rounds))
        if self.short:        # its own transcription; the same stage functions (compiled C)
            ocp = MultipleShooting(self.task, N, (N - 1) * self.h_task, pr.ocp.substeps)
            self.planner = Planner(ocp, online, log=lambda *_: None, stages_of=pr.planner)
        else:
            self.planner = budgeted(pr.planner, online)
        self.ocp = self.planner.ocp
        self.N = N
        self.ngs, self.ngt = len(self.ocp.stage_rows.names), len(self.ocp.terminal_rows.names)
        self.lbg0, self.ubg0 = self.ocp.constraint_bounds(0.0)

    # -- the offline plan as a window --------------------------------------------------------
    def _plan_window(self) -> Window:
        pr = self.problem
        Z = pr.stages_from_plan(self.plan)
        lx, lg = self.plan.warm_start.get("lam_x"), self.plan.warm_start.get("lam_g")
        n_full = pr.ocp.N
        lx = np.zeros_like(Z) if lx is None else np.asarray(lx, float).reshape(n_full, -1)
        lg = np.zeros(pr.ocp.n_constraints) if lg is None else np.asarray(lg, float)
        return Window(Z, lx, lg, 0.0, self.h_task)

    def reference_stages(self, times) -> np.ndarray:
        """The offline plan's stage vectors at ``times`` (linear between stages); past its end
        T the arm stays at its final state (at rest) and the object moves on with its final
        velocity — a short window reaching past T asks for the object where the plan's would
        be then, not for the plan's T position later (which stopped a rolling object short by
        v·(t_end − T))."""
        times = np.asarray(times, float)
        Z = interp_rows(self.reference.Z, times / self.h_task)
        over = np.maximum(times - self.T_task, 0.0)
        if np.any(over > 0):
            L, nr = self.L, self.task.nr
            qs, vs = L.slice("q").start, L.slice("v").start
            v_end = self.reference.Z[-1, vs + nr:vs + L.nv]
            Z[:, qs + nr:qs + L.nq] += np.outer(over, v_end)
        return Z

    # -- signals and parameters --------------------------------------------------------------
    def _final_signals(self, z: np.ndarray, p: np.ndarray) -> np.ndarray:
        sig = np.asarray(self.ocp.signal_fn(z, p), float).ravel()
        names = self.ocp.signal_names
        return sig[[names.index(n) for n in self.task.goal.final_signals]]

    def _pvec(self, target, h: float, window: float | None = None) -> np.ndarray:
        vals = dict(self.values)
        vals.update(zip(self.task.goal.target_params, np.asarray(target, float).tolist()))
        vals["h"] = h
        if window is not None:
            vals[self.task.goal.window_param] = window
        return self.task.params.vector(vals)

    def free_object_coordinates(self) -> list[int]:
        """Object coordinates (indices into q) the bounds leave free inside the horizon."""
        L, nr = self.L, self.task.nr
        qs = L.slice("q").start
        lb, ub = self.task.variable_bounds(self.N)
        return [i for i in range(nr, L.nq) if ub[1, qs + i] > lb[1, qs + i]]

    def _signals(self, z, p, names) -> np.ndarray:
        sig = np.asarray(self.ocp.signal_fn(z, p), float).ravel()
        return sig[[self.ocp.signal_names.index(n) for n in names]]

    # -- what each solve drops ---------------------------------------------------------------
    def decided_rows(self, z0: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Rows of stage 0 to drop: its state is fixed at the measurement, so a constraint it
        alone decides (no dependence on τ_0, λ_0, the extras) and that it violates cannot be
        met, and the two-sided products λ·γ whose γ the state alone decides (no tangential
        tool velocity in contact (6.5), no rotation: a measured velocity is never exactly the
        planned one) would forbid any contact force over the first interval.  Products whose
        γ the inputs move (the impact law (4.19) on the next state) stay: without them λ_0
        would be a free impulse.  Never the dynamics defect."""
        rows, L = self.ocp.stage_rows, self.L
        g = np.asarray(self.planner.funcs["sg"](z0, z0, p), float).ravel()
        J = np.asarray(ca_dense(self.planner.funcs["sjac"](z0, p)), float)
        u = np.r_[0:L.slice("q").start, L.slice("v").stop:L.nz]
        # a two-sided product λ·γ is decided by the state when γ is: its derivative in the
        # inputs other than λ vanishes (evaluated with λ = 1, so that λ·∂γ shows)
        z1 = np.array(z0, float)
        z1[L.slice("lam")] = 1.0
        J1 = np.asarray(ca_dense(self.planner.funcs["sjac"](z1, p)), float)
        u_not_lam = np.setdiff1d(u, np.arange(L.nz)[L.slice("lam")])
        lo, hi = np.array(rows.lb, float), np.array(rows.ub, float)
        out = []
        for j, kind in enumerate(rows.kind):
            if kind == "two_sided":
                if not np.any(J1[j, u_not_lam]):
                    out.append(j)
            elif kind == "plain" and not np.any(J[j, u]) and (g[j] < lo[j] - 1e-9
                                                                or g[j] > hi[j] + 1e-9):
                out.append(j)
        return np.array(out, int)

    def early_end_rows(self, t0: float, h: float) -> np.ndarray:
        """Rows to drop at the window's end: the task's terminal conditions (e.g. the object at
        rest in its window, the arm holding still) are about T, so a short window that ends
        before T — mid-motion, its end pinned to the plan instead — does not hold them."""
        if self.short and t0 + (self.N - 1) * h < self.T_task - 1e-9:
            return (self.N - 1) * self.ngs + np.arange(self.ngt)
        return np.zeros(0, int)

    def violation(self, x, p, lbx, ubx, free_rows=()) -> float:
        """Largest violation by ``x`` of the online problem: its rows with every
        complementarity product at ε = 0 ((4.2): exactly zero), the dropped ``free_rows``
        aside, and its bounds [SI units of each row]."""
        g = np.asarray(self.ocp.constraint_values(x, p), float)
        over = np.maximum(self.lbg0 - g, g - self.ubg0)
        over[np.asarray(free_rows, int)] = 0.0
        x = np.asarray(x, float)
        return float(max(np.max(over, initial=0.0),
                         np.max(np.maximum(lbx - x, x - ubx), initial=0.0)))

    # -- grid and bounds ---------------------------------------------------------------------
    def grid(self, t: float) -> tuple[float, float]:
        """(t0, h) of the online problem at t: receding (h constant) or shrinking."""
        if not self.settings.shrinking:
            return t, self.h_task
        return t, max((self.T_task - t) / (self.N - 1), 1e-6)

    def bounds(self, x_init: np.ndarray, t: float, h: float):
        """Variable bounds at t: the task's, with S_1 z_1 = x_init; for the short horizon
        the final robot state pinned to the offline plan's at t + T_mpc; the object's final
        state free for the short horizon and once the task is done."""
        lb, ub = self.task.variable_bounds(self.N, x_init)
        L, nr = self.L, self.task.nr
        ref = self.reference_stages([t + (self.N - 1) * h])[0]
        for part in ("q", "v"):
            sl = L.slice(part)
            if self.short:
                robot = slice(sl.start, sl.start + nr)
                lb[-1, robot] = ub[-1, robot] = ref[robot]
            if self.short or self.task_done:   # the object's end no longer matters (or is
                obj = slice(sl.start + nr, sl.stop)     # beyond the window): as inside
                lb[-1, obj], ub[-1, obj] = lb[1, obj], ub[1, obj]
        return lb.ravel(), ub.ravel()