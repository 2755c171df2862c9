"""Receding-horizon contact-implicit NMPC on the planner's compiled NLP (thesis §5.4, Algorithm 5.1).

Offline (CIO_1) a plan is solved with the full homotopy (planners.problem).  Online (CIO_2),
at every sampling instant t_k:

1. the previous solution is *shifted*: primal stage vectors z_j and their multipliers (bound
   multipliers per stage, constraint multipliers per stage's rows) are resampled at
   t_k + j·h, i.e. moved by Δt/h stages — one stage at the thesis's rate Δt = h — and the last
   stage is repeated where the shift runs past the end ("add z_{N+1} = z_N", Algorithm 5.1);
2. the initial boundary condition S_1 z_1 is set from the *measured robot joint states*; the
   object's state is the one the shifted solution predicts (no object or force feedback: the
   push is faster than the controller can react, §5.4), made consistent with the measured
   arm (:meth:`MpcController.consistent`): the tool is never inside it, a measured arm
   pushing into its face moves it at least as fast, and a contact predicted at t_k whose
   gap the measured arm leaves open (φλ = 0, (4.2), with φ_0 fixed) moves to the next stage;
3. the final boundary conditions: before the contact, the task's targets are advanced by one
   step of the predicted final state ("advancing the previous condition with a single step",
   a constant-T receding horizon; an object at rest at the end does not move them); once the
   predicted contact is over, the problem is solved "as if the task were done": the targets are
   the predicted outcome and the window is opened, so only the arm's own cost remains;
4. the NLP is solved once at the fixed online relaxation (no homotopy per step) on the same
   compiled stage library, warm-started primal *and* dual; a solve that fails or misses its
   deadline is discarded and the shifted previous solution kept (Algorithm 5.1, last step).
   A solve stopped by its budget (``max_iter``, or ``branch_rounds`` contact-mode rounds) is
   used when its last iterate meets the online problem to ``accept_constr_viol``: on exp2's
   12-stage window an IPOPT iteration costs ≈ 4 ms, so a real-time budget is a few iterations
   (bench/RESULTS.md, issue 11).

Options: the shrinking horizon (the end time stays at the task's T: h shrinks, the stage count
and compiled structure stay, §7), and a shorter NMPC horizon N_mpc < N (its own
MultipleShooting on the same task and stage functions; its final robot state is pinned to the
offline plan's at t_k + T_mpc, and the task's terminal cost pulls the object's outcome signals
to the offline plan's at that time — a tail from the full-horizon solution; the task's
terminal constraints, which are about T, are dropped while the window ends before T).  The short
window's tail is the plan *re-aimed* from the object's measured start (:func:`reaim`: it starts
there and ends at the plan's outcome), so a displaced object is asked for the push that lands
it, not for the plan's push from the moved start; and the stages the shift brings into the
window — new ones and the previous window's last one, whose λ and τ were terminal conditions —
take the plan's inputs, so the plan's strike is in the warm start from the moment it enters
the window (bench/RESULTS.md, issue 11: a displaced object 3/20 → 20/20 on 12 stages); past
the plan's end the object keeps its final velocity (:meth:`MpcController.reference_stages`).

The solve function is pluggable (:data:`SolveFn`): IPOPT contact-mode re-solves
(planners.strategy.branch.branch_solve) by default, IPOPT primal-dual warm starts, or any faster method
with the same signature (planners.backends.sqp's real-time iteration when it lands).

This module is the controller: the solve functions (:data:`SOLVERS`), the warm-start
:func:`shift`, :class:`MpcController` (the per-step policy :meth:`MpcController.step`, stage-0
consistency with the measured arm, the fallbacks) and the readers of its answer
(:func:`sample`, :func:`stage_at`).  The online problem each step solves — its transcription,
the plan as a window and its re-aimed tail, the bounds, the dropped rows — is built by
planners.mpc_window (:class:`planners.mpc_window.WindowProblem`, which the controller
subclasses; :class:`Window`, :func:`reaim` and :func:`plan_parameters` are imported from it).
This module imports planners.backends, planners.strategy, planners.mpc_window and planners.plan (planners.modes for
the real-time iteration); none of them imports it.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from planners.backends.base import SolveResult
from planners.backends.nlp import Planner
from planners.strategy.branch import branch_solve
from planners.mpc_window import (OPEN_WINDOW, Window, WindowProblem, central_columns,
                                 interp_rows, plan_parameters, reaim)
from planners.plan import CONTACT_THRESHOLD, Plan

#: (planner, x0, p, lbx, ubx, lam_x0, lam_g0, free_rows) -> SolveResult; ``free_rows``: the
#: constraint rows to drop (those of stage 0 its fixed, measured state alone decides)
SolveFn = Callable[..., SolveResult]


def ipopt_branch(planner: Planner, x0, p, lbx, ubx, lam_x0, lam_g0, free_rows=None
                 ) -> SolveResult:
    """IPOPT on the contact-mode branch NLP of the warm start (planners.modes)."""
    return branch_solve(planner, x0, p, lbx, ubx, lam_x0, lam_g0, free_rows=free_rows)


def ipopt_warm(planner: Planner, x0, p, lbx, ubx, lam_x0, lam_g0, free_rows=None,
               relax: float = 1e-7) -> SolveResult:
    """IPOPT primal-dual warm start on the relaxed MPCC at the fixed online ε."""
    lbg, ubg = planner.ocp.constraint_bounds(relax)
    if free_rows is not None:
        lbg[free_rows], ubg[free_rows] = -np.inf, np.inf
    return planner.solve(x0, p, lbx, ubx, relax, lam_x0, lam_g0, warm=True, start="warm",
                         lbg=lbg, ubg=ubg)


def sqp_rti(planner: Planner, x0, p, lbx, ubx, lam_x0, lam_g0, free_rows=None,
            hessian: str = "exact") -> SolveResult:
    """Real-time iteration: one QP step (planners.backends.sqp, HPIPM, per-stage convexified exact
    Hessian, or the cost's alone with ``hessian="gauss-newton"``) on the contact-mode branch
    NLP of the warm start — the shifted solution is improved once per sampling instant
    instead of solved to convergence."""
    from planners import modes as M
    ocp, prs, sqp = planner.ocp, planner.pairs, planner.sqp(hessian)
    x0 = np.asarray(x0, float)
    g0 = ocp.constraint_values(x0, p)
    zero = M.modes_at(prs, x0, g0)
    lx, lg = M.branch_multipliers(prs, zero, x0, g0, lam_x0, lam_g0)
    lbg0, ubg0 = ocp.constraint_bounds(0.0)
    blx, bux, blg, bug = M.branch_bounds(prs, zero, lbx, ubx, lbg0, ubg0)
    if free_rows is not None:
        blg[free_rows], bug[free_rows] = -np.inf, np.inf
    return sqp.solve(x0, p, blx, bux, blg, bug, lx, lg, real_time=True)


def sqp_rti_gn(planner: Planner, x0, p, lbx, ubx, lam_x0, lam_g0, free_rows=None
               ) -> SolveResult:
    """:func:`sqp_rti` with the Gauss–Newton (cost-only) Hessian: no second derivatives of
    the dynamics and contact constraints per step."""
    return sqp_rti(planner, x0, p, lbx, ubx, lam_x0, lam_g0, free_rows, "gauss-newton")


SOLVERS: dict[str, SolveFn] = {"ipopt_branch": ipopt_branch, "ipopt_warm": ipopt_warm,
                               "sqp_rti": sqp_rti, "sqp_rti_gn": sqp_rti_gn}

#: statuses of a solve stopped by a budget (IPOPT's iteration cap, the branch re-solve's
#: mode-switch rounds), not by a failure: its last iterate may still be usable
#: (MpcSettings.accept_constr_viol)
BUDGET_STOPS = ("Maximum_Iterations_Exceeded", "mode_switches_exhausted")


# ------------------------------------------------------------------------------ shifting
def shift(win: Window, t0: float, h: float, N: int, ngs: int, ngt: int) -> Window:
    """``win`` resampled on the grid t0 + j·h, j < N (the shifted warm start).

    Stage j of the new grid takes the old solution at fractional stage (t0 + j·h − t0_old)/h_old:
    with t0 = t0_old + h_old and the same h this is exactly z_j ← z_{j+1}, the last stage
    repeated.  Constraint multipliers move by stage the same way (``ngs`` rows
    per interval; the ``ngt`` terminal rows are the terminal stage's and stay).
    """
    s = (t0 + np.arange(N) * h - win.t0) / win.h
    Z = interp_rows(win.Z, s)
    lx = interp_rows(win.lam_x, s)
    M_old = win.N - 1
    per_stage = win.lam_g[:ngs * M_old].reshape(M_old, ngs)
    sb = np.minimum(s[:-1], M_old - 1)
    lg_stage = interp_rows(per_stage, sb).ravel() if M_old > 0 else np.zeros(0)
    lg = np.concatenate([lg_stage, win.lam_g[ngs * M_old:ngs * M_old + ngt]])
    return Window(Z, lx, lg, t0, h)


# ------------------------------------------------------------------------------ settings
@dataclass(frozen=True)
class MpcSettings:
    """The online problem CIO_2 (Algorithm 5.1)."""

    horizon_stages: int | None = None      # None: the task's N (receding with T constant)
    shrinking: bool = False                # end time fixed at the task's T (h shrinks)
    max_iter: int = 50                     # iteration budget per solve
    #: contact-mode rounds of an ipopt_branch solve (None: the planner's, SolverSettings);
    #: 1: no mode-switch re-solve online
    branch_rounds: int | None = None
    #: a solve stopped by its budget (BUDGET_STOPS) is used when its last iterate violates
    #: no row of the online problem (complementarity products at ε = 0, the dropped rows
    #: aside) and no bound by more than this [SI units of each row]; 0: never
    accept_constr_viol: float = 0.0
    budget_s: float = 0.0385               # deadline per solve [s] (≈ one stage, h)
    solver: str = "ipopt_branch"           # SOLVERS key
    min_shrink_h: float = 0.004            # shrinking: stop re-solving below this h [s]


@dataclass
class StepResult:
    """One sampling instant: what was solved and what the loop applies."""

    t: float
    window: Window               # the solution in force from t + latency (new, or the shift)
    accepted: bool
    status: str
    iterations: int
    solve_time_s: float          # measured wall time of the solve
    deadline_miss: bool
    fallback: bool               # solver failed (not converged): the shift is used
    contact_stage: int           # first predicted contact stage of ``window`` (−1: none)
    task_done: bool
    target: np.ndarray
    last_iterate: bool = False   # a budget stop's last iterate, used (accept_constr_viol)


@dataclass
class MpcController(WindowProblem):
    """Algorithm 5.1's online part on a planning problem (planners.problem.PlanningProblem).

    ``plan`` is the offline solution CIO_1 (with its multipliers); ``solve_fn`` any
    :data:`SolveFn` (default from ``settings.solver``).
    """

    problem: object
    plan: Plan
    settings: MpcSettings = field(default_factory=MpcSettings)
    solve_fn: SolveFn | None = None
    overrides: dict = field(default_factory=dict)   # NLP parameter overrides (e.g. μ_s)

    def __post_init__(self):
        st = self.settings
        self._build_window()
        self.solve_fn = self.solve_fn or SOLVERS[st.solver]
        self.values = plan_parameters(self.task, self.plan)
        self.values.update(self.overrides)
        goal = self.task.goal
        self.target0 = np.array([self.values[n] for n in goal.target_params])
        self.target = self.target0.copy()
        self.reference = self._plan_window()
        self.window = shift(self.reference, 0.0, self.h_task, self.N, self.ngs, self.ngt)
        self.task_done = False
        self.contact_started = False
        self.history: list[StepResult] = []

    # -- the controller's target and prediction ----------------------------------------------
    def parameters(self, h: float) -> np.ndarray:
        """The NLP parameter vector the controller solves with at step ``h`` (its target, and
        what :meth:`set_object_pose` re-aimed)."""
        return self._pvec(self.target, h)

    def predicted_outcome(self, win: Window, stage: int) -> np.ndarray:
        """The goal's signals (the object's outcome coordinates) at one stage of a window."""
        return self._final_signals(win.Z[stage], self._pvec(self.target, win.h))

    def contact_stages(self, Z: np.ndarray) -> np.ndarray:
        lam = Z[:, self.L.slice("lam").start + self.L.force_names.index(self.task.force_name)]
        return np.flatnonzero(lam > CONTACT_THRESHOLD)

    def set_object_pose(self, pose) -> None:
        """Measured outcome signals of the object at rest (e.g. at the start, before the
        motion): move the predicted object coordinates so that they match, by Gauss–Newton
        on the task's signals, over the coordinates the bounds leave free (a coordinate the
        bounds pin over the horizon, e.g. a yaw, keeps its value).  Applied to every stage of
        the current guess; the reference is re-aimed from there (:func:`reaim`).  A task with
        ``aim_from_start`` (e.g. a push direction θ, from the measured start at the target) gets
        its parameters re-aimed first."""
        L, nr = self.L, self.task.nr
        qs = L.slice("q").start
        free = self.free_object_coordinates()
        if not free:
            return
        aim = getattr(self.task, "aim_from_start", None)
        if aim is not None:       # a task whose push direction is a parameter aims it anew
            self.values.update(aim(self.values, pose, [self.window.Z, self.reference.Z]))
        p = self._pvec(self.target, self.h_task)
        z = self.window.Z[0].copy()
        pose = np.asarray(pose, float)[:len(self.task.goal.final_signals)]
        for _ in range(5):
            r = pose - self._final_signals(z, p)
            if np.max(np.abs(r)) < 1e-9:
                break
            J = central_columns(lambda zz: self._final_signals(zz, p), z, [qs + i for i in free])
            z[[qs + i for i in free]] += np.linalg.lstsq(J, r, rcond=None)[0]
        delta = z[qs + nr:qs + L.nq] - self.window.Z[0, qs + nr:qs + L.nq]
        self.window.Z[:, qs + nr:qs + L.nq] += delta
        reaim(self.reference, L, nr, delta, free)

    # -- stage-0 consistency ---------------------------------------------------------------
    def consistent(self, Z: np.ndarray, p: np.ndarray) -> None:
        """The guess's first stages (``Z``, in place) made consistent with the *measured* arm
        at stage 0, over the free object coordinates of the prediction (no object feedback:
        where the arm is says where the object is at least):

        - no gap is negative: the tool cannot be inside the object (Gauss–Newton on the
          violated gaps over the object's position);
        - every gap open: no contact force at stage 0 (the mode of a stage with a fixed state
          follows its gap), and a force predicted there, which the arm has not reached yet
          (it lags the prediction), moves to stage 1 instead of being lost;
        - a touching gap that closes with no force at stage 0: the object moves at least as
          fast as the tool along it (:meth:`_moving_with_the_tool`)."""
        L, gaps = self.L, tuple(self.task.gap_signals)
        if not gaps:
            return
        lam = L.slice("lam")
        z = self._outside(Z[0], p, gaps)
        phi = self._signals(z, p, gaps)
        if np.all(phi > 1e-6):
            lost = np.maximum(z[lam], 0.0)
            z[lam] = 0.0
            if self.N > 1 and np.any(lost > CONTACT_THRESHOLD):
                Z[1, lam] += lost
        elif np.all(z[lam] <= CONTACT_THRESHOLD):
            z = self._moving_with_the_tool(z, p, gaps, phi <= 1e-6)
        Z[0] = z

    def _outside(self, z: np.ndarray, p: np.ndarray, gaps) -> np.ndarray:
        """``z`` with the object moved by Gauss–Newton over its free coordinates so that no
        gap is negative."""
        L = self.L
        qs = L.slice("q").start
        free = [qs + i for i in self.free_object_coordinates()]
        z = np.array(z, float)
        for _ in range(5):
            phi = self._signals(z, p, gaps)
            bad = phi < 0.0
            if not bad.any() or not free:
                break
            J = central_columns(lambda zz: self._signals(zz, p, gaps), z, free)[bad]
            z[free] += np.linalg.lstsq(J, -phi[bad], rcond=None)[0]
        return z

    def _closing_speeds(self, z: np.ndarray, p: np.ndarray, gaps) -> np.ndarray:
        """dφ/dt = ∇_q φ · q̇ of each gap at z (a central difference along q̇; 0 where the
        layout's velocities are not the coordinates' rates)."""
        L = self.L
        if L.nq != L.nv:
            return np.zeros(len(gaps))
        qs, vs = L.slice("q").start, L.slice("v").start
        d = np.zeros(L.nz)
        d[qs:qs + L.nq] = 1e-6 * z[vs:vs + L.nv]
        return (self._signals(z + d, p, gaps) - self._signals(z - d, p, gaps)) / 2e-6

    def _moving_with_the_tool(self, z: np.ndarray, p: np.ndarray, gaps, touching) -> np.ndarray:
        """Stage 0 with the predicted object's velocity moved, if needed, so that no touching
        gap closes (dφ/dt ≥ 0) against the measured arm when no force is predicted over the
        first interval: the arm at the face and moving into it says the object moves at least
        that fast — it was pushed harder than predicted.  Without it the window starts in a
        collision that only an impulse at stage 0 could resolve, which its mode holds at zero:
        an infeasible branch NLP (bench/RESULTS.md, issue 11).  One least-squares step over the
        free object velocities (dφ/dt is linear in them)."""
        L = self.L
        vs = L.slice("v").start
        free = [vs + i for i in self.free_object_coordinates()]
        rate = self._closing_speeds(z, p, gaps)
        bad = touching & (rate < 0.0)
        if not bad.any() or not free:
            return z
        # dφ/dt is linear in the velocities: a unit step differentiates it exactly
        J = central_columns(lambda zz: self._closing_speeds(zz, p, gaps), z, free, 1.0)[bad]
        z = np.array(z, float)
        z[free] += np.linalg.lstsq(J, -rate[bad], rcond=None)[0]
        return z

    # -- one sampling instant ----------------------------------------------------------------
    def step(self, t: float, q_meas, v_meas, latency: Callable[[float], float] | None = None
             ) -> StepResult:
        """Algorithm 5.1 at time t with the measured robot joint states.  ``latency`` maps the
        measured solve time to the time its answer is available (default: as measured); the
        answer is discarded when that exceeds ``settings.budget_s``."""
        st, L, nr = self.settings, self.L, self.task.nr
        t0, h = self.grid(t)
        prev = self.window
        guess = shift(prev, t0, h, self.N, self.ngs, self.ngt)
        if self.short:        # stages past the previous window come from the offline plan
            s_ref = (t0 + np.arange(self.N) * h) / self.h_task
            new = t0 + np.arange(self.N) * h > prev.stage_time(prev.N - 1) + 1e-9
            if new.any():
                guess.Z[new] = self.reference_stages(t0 + np.flatnonzero(new) * h)
                guess.lam_x[new] = interp_rows(self.reference.lam_x, s_ref[new])
            # the previous window's last stage held its terminal conditions (λ = 0, holding
            # torque), not the plan's inputs: inside the new window they come from the plan,
            # or a contact entering the window at its end would be lost to the shift
            last = np.flatnonzero(np.abs(t0 + np.arange(self.N) * h
                                         - prev.stage_time(prev.N - 1)) < 0.5 * h)
            if last.size:
                u = np.r_[L.slice("v").stop:L.nz]
                ref = self.reference_stages(t0 + last * h)
                guess.Z[np.ix_(last, u)] = ref[:, u]
                guess.lam_x[np.ix_(last, u)] = interp_rows(self.reference.lam_x,
                                                           s_ref[last])[:, u]
        # contact bookkeeping on the prediction (no force feedback)
        ahead = self.contact_stages(guess.Z)
        if not self.contact_started and self.contact_stages(prev.Z).size and (
                prev.stage_time(self.contact_stages(prev.Z)[0]) <= t + 1e-9):
            self.contact_started = True
        if self.contact_started and ahead.size == 0:
            self.task_done = True
        # initial state: measured robot, predicted object
        x_init = L.state(guess.Z[0]).copy()
        x_init[:nr] = q_meas
        x_init[L.nq:L.nq + nr] = v_meas
        guess.Z[0, L.slice("q").start:L.slice("v").stop] = x_init
        self.consistent(guess.Z, self._pvec(self.target, h))
        x_init = L.state(guess.Z[0]).copy()
        # final conditions
        p_prev = self._pvec(self.target, prev.h)
        if self.task_done:
            target = self._final_signals(guess.Z[-1], self._pvec(self.target, h))
            window = OPEN_WINDOW
        elif self.short:     # the tail from the offline plan: its outcome signals at t + T_mpc
            ref = self.reference_stages([t + (self.N - 1) * h])[0]
            target = self._final_signals(ref, self._pvec(self.target, h))
            window = OPEN_WINDOW
        else:
            if not st.shrinking and t > 0:         # one-stage update (constant-T receding)
                z_end = prev.Z[-1]
                z_next = np.array(z_end)
                z_next[L.slice("q").start:L.slice("v").stop] = np.asarray(
                    self.ocp.next_fn(z_end, p_prev), float).ravel()
                steps = (t0 - prev.t0) / prev.h
                self.target = self.target + steps * (self._final_signals(z_next, p_prev)
                                                     - self._final_signals(z_end, p_prev))
            target, window = self.target, None
        p = self._pvec(target, h, window)
        lbx, ubx = self.bounds(x_init, t, h)
        x0 = np.clip(guess.Z.ravel(), lbx, ubx)
        used_last = False
        if st.shrinking and h < st.min_shrink_h:
            res, wall = None, 0.0
        else:
            w0 = time.perf_counter()
            free = np.r_[self.decided_rows(x0[:L.nz], p), self.early_end_rows(t0, h)]
            res = self.solve_fn(self.planner, x0, p, lbx, ubx, guess.lam_x.ravel(), guess.lam_g,
                                free_rows=free)
            if (not res.success and st.accept_constr_viol > 0
                    and res.return_status in BUDGET_STOPS
                    and self.violation(res.x, p, lbx, ubx, free) <= st.accept_constr_viol):
                res, used_last = replace(res, success=True), True
            wall = time.perf_counter() - w0
        lat = wall if latency is None else latency(wall)
        miss = res is not None and lat > st.budget_s
        ok = res is not None and res.success and not miss
        if ok:
            new = Window(self.ocp.stages(res.x), self.ocp.stages(res.lam_x), res.lam_g, t0, h)
        else:
            new = guess
        self.window = new
        cs = self.contact_stages(new.Z)
        out = StepResult(t=t, window=new, accepted=ok,
                         status=res.return_status if res is not None else "not_solved",
                         iterations=res.iterations if res is not None else 0,
                         solve_time_s=wall, deadline_miss=miss,
                         fallback=res is not None and not res.success,
                         last_iterate=used_last,
                         contact_stage=int(cs[0]) if cs.size else -1,
                         task_done=self.task_done, target=np.asarray(target, float).copy())
        self.history.append(out)
        return out


def stage_at(win: Window, t: float, lead: float = 0.0) -> int:
    """The stage whose τ (and λ) a window holds at time t, zero-order held (4.14), read
    ``lead`` ahead."""
    return int(min(max(math.floor((t + lead - win.t0) / win.h + 1e-9), 0), win.N - 1))


def sample(win: Window, t: float, layout, nr: int, lead: float = 0.0
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(τ, q, q̇) of the robot from a window at time t: τ zero-order held per stage (4.14),
    q and q̇ interpolated linearly (4.15); q̇ and τ read ``lead`` ahead (the plan's
    semi-implicit Euler staggering, lab.control.controller)."""
    s_q = (t - win.t0) / win.h
    s_a = (t + lead - win.t0) / win.h
    tau = win.Z[stage_at(win, t, lead), layout.slice("tau")]
    q = interp_rows(win.Z[:, layout.slice("q")][:, :nr], [s_q])[0]
    v = interp_rows(win.Z[:, layout.slice("v")][:, :nr], [s_a])[0]
    return tau.copy(), q, v