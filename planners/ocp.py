"""Multiple-shooting transcription of a contact-implicit task into one NLP (thesis 4.12).

A task describes one stage symbolically (dynamics, constraints, cost); this module
turns it into

    min  Σ_k h·L(z_k, p) + m(z_N, p)          (h = T/(N−1) is the parameter "h")
    s.t. x_{k+1} = c(z_k, p)                   k = 1 … N-1   (semi-implicit Euler, 5.16)
         h_lo ≤ h(z_k, c(z_k, p), p) ≤ h_hi   (every constraint depends on one stage only)
         z_lo ≤ z_k ≤ z_hi

with z_k = [q, q̇, τ, λ, e] (q = [q_r; q_o], e = task-specific extras such as slacks): the state
x_k = [q, q̇] first, then the stage's inputs u_k, and per stage the dynamics defect first, then
the stage's own constraints — the stage-wise order structure-exploiting solvers (fatrop) need.
The stage function is built once in SX and *mapped* over the stages, so the NLP's
evaluation cost grows with one small compiled-in function, not N expanded copies.

Complementarity products (gap × force (4.2), impact law (4.19), ...) are declared as such and relaxed
to |product| ≤ ε (or product ≤ ε when both factors are signed); ε is chosen per solve through
the constraint bounds, so a relaxation homotopy never rebuilds the solver.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence

import casadi as ca
import numpy as np

INF = np.inf


# ---------------------------------------------------------------------------- constraints
@dataclass(frozen=True)
class Constraint:
    """One (vector) constraint lb ≤ expr ≤ ub, or a complementarity product to relax."""

    name: str
    expr: ca.SX
    lb: float = 0.0
    ub: float = 0.0
    #: None for a plain constraint; "one_sided" for a product of two non-negative factors
    #: (relaxed to expr ≤ ε); "two_sided" for a product with a free factor (|expr| ≤ ε).
    complementarity: str | None = None
    #: the product's non-negative factors, by name: a stage-vector part ("lam", "extra") or a
    #: constraint "name ≥ 0" of the same stage.  Two for one-sided products; one for two-sided
    #: ones (the product vanishes with it).  planners.modes fixes them to pick a branch.
    factors: tuple[str, ...] = ()


def eq(name: str, expr) -> Constraint:
    return Constraint(name, expr, 0.0, 0.0)


def bounded(name: str, expr, lb: float = -INF, ub: float = INF) -> Constraint:
    return Constraint(name, expr, lb, ub)


def complementarity(name: str, product, factors: tuple[str, ...],
                    two_sided: bool = False) -> Constraint:
    """0 ≤ a ⟂ b ≥ 0 written as the product a·b (``factors=(a, b)``), or λ·γ = 0 with
    λ ≥ 0 and γ free (``factors=(λ,)``, ``two_sided=True``)."""
    if len(factors) != (1 if two_sided else 2):
        raise ValueError(f"complementarity '{name}': a {'two' if two_sided else 'one'}-sided "
                         f"product names {'one factor' if two_sided else 'two factors'}, "
                         f"got {factors}")
    return Constraint(name, product, -INF if not two_sided else 0.0, 0.0,
                      "two_sided" if two_sided else "one_sided", tuple(factors))


# ---------------------------------------------------------------------------- stage layout
@dataclass(frozen=True)
class Layout:
    """Where each part of a stage vector z_k lives, and the name of every force and extra.

    ``force_names`` (length nc) names each entry of λ, ``extra_names`` (length ne) each extra;
    the plan file stores each entry under its name.  Default force names: ("lam",) for one
    contact, ("lam_0", "lam_1", ...) for more; default extra names "extra_0", ...
    """

    nu: int
    nq: int
    nv: int
    nc: int
    ne: int = 0
    extra_names: tuple[str, ...] = ()
    force_names: tuple[str, ...] = ()

    def __post_init__(self):
        if not self.force_names:
            object.__setattr__(self, "force_names", ("lam",) if self.nc == 1 else
                               tuple(f"lam_{i}" for i in range(self.nc)))
        if not self.extra_names and self.ne:
            object.__setattr__(self, "extra_names", tuple(f"extra_{i}" for i in range(self.ne)))
        for what, names, n in (("force_names", self.force_names, self.nc),
                               ("extra_names", self.extra_names, self.ne)):
            if len(names) != n:
                raise ValueError(f"Layout.{what} has {len(names)} names for {n} entries")
        reserved = {"t", "tau", "q", "v", "q_obj", "v_obj"}
        names = self.force_names + self.extra_names
        if len(set(names)) != len(names) or reserved & set(names):
            raise ValueError(f"Layout names {names} must be distinct and none of {sorted(reserved)}")

    @property
    def array_names(self) -> tuple[str, ...]:
        """Plan-file array names of λ's entries, then the extras' (stage-vector order)."""
        return self.force_names + self.extra_names

    @property
    def blocks(self) -> tuple[tuple[str, int], ...]:
        return (("q", self.nq), ("v", self.nv), ("tau", self.nu), ("lam", self.nc),
                ("extra", self.ne))

    @property
    def nz(self) -> int:
        return sum(n for _, n in self.blocks)

    @property
    def nx(self) -> int:
        return self.nq + self.nv

    def slice(self, name: str) -> slice:
        start = 0
        for part, n in self.blocks:
            if part == name:
                return slice(start, start + n)
            start += n
        raise KeyError(name)

    def split(self, z) -> "Stage":
        return Stage(**{name: z[self.slice(name)] for name, _ in self.blocks})

    def state(self, z):
        return z[self.slice("q").start:self.slice("v").stop]


@dataclass
class Stage:
    """Symbolic (or numeric) view of one stage: torques, positions, velocities, forces, extras."""

    tau: object
    q: object
    v: object
    lam: object
    extra: object


@dataclass(frozen=True)
class ParamSet:
    """Named run-time parameters of the NLP (changing them never rebuilds the solver)."""

    names: tuple[str, ...]

    def symbols(self) -> ca.SX:
        return ca.SX.sym("p", len(self.names))

    def index(self, name: str) -> int:
        return self.names.index(name)

    def vector(self, values: dict[str, float]) -> np.ndarray:
        missing = [n for n in self.names if n not in values]
        if missing:
            raise KeyError(f"missing NLP parameters: {missing}")
        return np.array([float(values[n]) for n in self.names])


@dataclass(frozen=True)
class Goal:
    """A task's outcome and its success box.

    ``final_signals``: signal names whose values at the last stage are the outcome (the object's
    final position, an angle, ...); ``target_params``: the parameters holding the target, one
    per final signal (``PlanningProblem.plan(target=...)`` sets them); ``window_param``: the
    parameter holding the half-width w of the success box |final − target| ≤ w (every component).
    """

    final_signals: tuple[str, ...]
    target_params: tuple[str, ...]
    window_param: str

    def __post_init__(self):
        if not self.final_signals or len(self.final_signals) != len(self.target_params):
            raise ValueError(f"Goal: {len(self.final_signals)} final signals for "
                             f"{len(self.target_params)} target parameters")


class Task(Protocol):
    """What the generic core (transcription, solvers, planning problem, plan file) reads from a
    task; the modules of planners/tasks/ are worked examples.

    Symbolic members (the transcription, thesis 4.12): ``layout``, ``params`` (must name "h",
    the interval length T/(N−1): the horizon is run-time data too), ``acceleration``,
    ``point_constraints``, ``interval_constraints``, ``terminal_constraints``, ``stage_cost``,
    ``terminal_cost`` and ``signals`` (name → SX scalar: every quantity reports need).

    Declarations read by planners.problem / planners.problem / planners.plan:

    - ``nr``: number of robot coordinates at the front of q (the rest are the object's);
    - ``joint_names`` (nr names), ``object_coordinates`` (nq − nr names);
    - ``goal``: a :class:`Goal`;
    - ``residual_groups``: plan residual name → the constraint names it reports (max
      violation over them); the core adds "dynamics", "bounds", "min_gap" (min over
      ``gap_signals``) and "other" (every constraint in no group);
    - ``gap_signals``: signals that must stay ≥ 0;
    - ``staged_switch``: a 0/1 parameter solved off first, then on (§6.1), whose residual group
      of the same name is measured with it on and required only when on; or None;
    - ``force_name``: the entry of ``layout.force_names`` that is the tool–object normal force
      (contact stages, impulse);
    - ``links_too_close(Z)``: {link: distance} of links nearer the object than allowed ({} if
      nothing to check), for the stage values Z (N, nz);
    - ``parameter_values(**overrides)``: every parameter's value, ``initial_state()`` (nx,),
      ``variable_bounds(N, x_init=None)`` → (lb, ub) each (N, nz),
      ``initial_guess(N, horizon, rng, noise, x_init=None)`` → (N, nz).
    """

    layout: Layout
    params: ParamSet
    nr: int
    joint_names: tuple[str, ...]
    object_coordinates: tuple[str, ...]
    goal: Goal
    residual_groups: dict[str, tuple[str, ...]]
    gap_signals: tuple[str, ...]
    staged_switch: str | None
    force_name: str

    def acceleration(self, s: Stage, p) -> ca.SX: ...
    def point_constraints(self, s: Stage, p) -> list[Constraint]: ...
    def interval_constraints(self, s: Stage, nxt: Stage, p) -> list[Constraint]: ...
    def terminal_constraints(self, s: Stage, p) -> list[Constraint]: ...
    def stage_cost(self, s: Stage, p) -> ca.SX: ...
    def terminal_cost(self, s: Stage, p) -> ca.SX: ...
    def signals(self, s: Stage, p) -> dict[str, ca.SX]: ...
    def links_too_close(self, Z: np.ndarray) -> dict[str, float]: ...
    def parameter_values(self, **overrides) -> dict[str, float]: ...
    def initial_state(self) -> np.ndarray: ...
    def variable_bounds(self, N: int, x_init: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]: ...
    def initial_guess(self, N: int, horizon: float, rng: np.random.Generator | None = None,
                      noise: float = 1.0, x_init: np.ndarray | None = None) -> np.ndarray: ...


# ---------------------------------------------------------------------------- transcription
@dataclass
class _ConstraintRows:
    names: list[str] = field(default_factory=list)
    lb: list[float] = field(default_factory=list)
    ub: list[float] = field(default_factory=list)
    kind: list[str] = field(default_factory=list)   # "dynamics", "plain", "one_sided", "two_sided"
    factors: list[tuple[str, ...]] = field(default_factory=list)

    def add(self, c: Constraint, n: int) -> None:
        self.names += [c.name] * n
        self.lb += [c.lb] * n
        self.ub += [c.ub] * n
        self.kind += [c.complementarity or "plain"] * n
        self.factors += [c.factors] * n

    def rows_of(self, name: str) -> list[int]:
        return [i for i, n in enumerate(self.names) if n == name]


class MultipleShooting:
    """The NLP of a task over N stages and horizon T, with `substeps` Euler steps per interval."""

    def __init__(self, task: Task, stages: int = 40, horizon: float = 1.5, substeps: int = 2):
        if stages < 2 or substeps < 1 or horizon <= 0:
            raise ValueError("need stages ≥ 2, substeps ≥ 1 and a positive horizon")
        self.task, self.N, self.T, self.substeps = task, stages, horizon, substeps
        self.h = horizon / (stages - 1)          # thesis §5.2: h = T / (N − 1)
        L = self.layout = task.layout
        z, zn, p = ca.SX.sym("z", L.nz), ca.SX.sym("zn", L.nz), task.params.symbols()
        s = L.split(z)
        self._h = p[task.params.index("h")]
        nxt = self.transition(s, p)

        rows, exprs = _ConstraintRows(), []
        defect = ca.vertcat(L.split(zn).q - nxt.q, L.split(zn).v - nxt.v)
        rows.add(Constraint("dynamics", defect), L.nx)
        rows.kind[-L.nx:] = ["dynamics"] * L.nx
        exprs.append(defect)
        for c in task.point_constraints(s, p) + task.interval_constraints(s, nxt, p):
            e = ca.vec(c.expr)
            rows.add(c, e.numel())
            exprs.append(e)
        self.stage_rows = rows
        cost = self._h * task.stage_cost(s, p)
        self.stage_fn = ca.Function("stage", [z, zn, p], [ca.vertcat(*exprs), cost],
                                    ["z", "z_next", "p"], ["g", "l"])

        trows, texprs = _ConstraintRows(), []
        for c in task.point_constraints(s, p) + task.terminal_constraints(s, p):
            e = ca.vec(c.expr)
            trows.add(c, e.numel())
            texprs.append(e)
        self.terminal_rows = trows
        tcost = self._h * task.stage_cost(s, p) + task.terminal_cost(s, p)
        self.terminal_fn = ca.Function("terminal", [z, p], [ca.vertcat(*texprs), tcost],
                                       ["z", "p"], ["g", "l"])
        sig = task.signals(s, p)
        self.signal_names = tuple(sig)
        self.signal_fn = ca.Function("signals", [z, p], [ca.vertcat(*sig.values())])
        self.next_fn = ca.Function("next", [z, p], [ca.vertcat(nxt.q, nxt.v)])
        self._g_all: ca.Function | None = None     # constraint_values, built on first use

    # (5.16) with ZOH on τ, λ and the extras over the interval, split into sub-steps.
    def transition(self, s: Stage, p) -> Stage:
        hs = self._h / self.substeps
        q, v = s.q, s.v
        for _ in range(self.substeps):
            a = self.task.acceleration(Stage(s.tau, q, v, s.lam, s.extra), p)
            v = v + hs * a
            q = q + hs * v
        return Stage(s.tau, q, v, s.lam, s.extra)

    # -- sizes ----------------------------------------------------------------------------
    @property
    def n_vars(self) -> int:
        return self.layout.nz * self.N

    @property
    def n_constraints(self) -> int:
        return len(self.stage_rows.names) * (self.N - 1) + len(self.terminal_rows.names)

    def count(self) -> dict[str, int]:
        """Variables, equalities and inequalities at a given relaxation (ε > 0 → inequalities)."""
        kinds = self.stage_rows.kind * (self.N - 1) + self.terminal_rows.kind
        lb = self.stage_rows.lb * (self.N - 1) + self.terminal_rows.lb
        ub = self.stage_rows.ub * (self.N - 1) + self.terminal_rows.ub
        n_eq = sum(1 for k, lo, hi in zip(kinds, lb, ub) if k in ("dynamics", "plain") and lo == hi)
        return {"variables": self.n_vars, "equalities": n_eq,
                "inequalities": len(kinds) - n_eq, "complementarity": sum(
                    1 for k in kinds if k in ("one_sided", "two_sided"))}

    # -- the NLP ---------------------------------------------------------------------------
    def nlp(self, funcs: dict[str, ca.Function], plain: dict[str, ca.Function]
            ) -> tuple[dict, dict]:
        """The NLP and its exact derivatives, assembled from mapped per-stage functions.

        ``funcs`` are planners.compiled.stage_functions (compiled or not), ``plain`` the same
        as SX functions: CasADi needs f and g in a differentiable form for its own bookkeeping
        of multipliers, while IPOPT's calls go to ``funcs``.  Returns the NLP
        dict for ``nlpsol`` and the options ``grad_f``, ``jac_g``, ``hess_lag`` that hand IPOPT
        the stage-structured (sparse) Jacobian and Hessian.
        """
        L, N, nz = self.layout, self.N, self.layout.nz
        npar, ngs = len(self.task.params.names), len(self.stage_rows.names)
        ngt = len(self.terminal_rows.names)
        x, P = ca.MX.sym("x", nz * N), ca.MX.sym("p", npar)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ngs * (N - 1) + ngt)
        Z = ca.reshape(x, nz, N)
        Zk, Zn, zT = Z[:, :N - 1], Z[:, 1:], Z[:, N - 1]
        Pk = ca.repmat(P, 1, N - 1)
        M = N - 1

        def fg(fn):
            return (ca.sum2(fn["sl"].map(M)(Zk, Pk)) + fn["tl"](zT, P),
                    ca.vertcat(ca.vec(fn["sg"].map(M)(Zk, Zn, Pk)), fn["tg"](zT, P)))
        f, g = fg(funcs)
        f_plain, g_plain = fg(plain)
        grad = ca.vertcat(ca.vec(funcs["sgl"].map(M)(Zk, Pk)), funcs["tgl"](zT, P))

        # Jacobian: diagonal by stage in z_k, plus the constant +I of x_{k+1} in each defect.
        Jk = ca.diagcat(*ca.horzsplit(funcs["sjac"].map(M)(Zk, Pk), nz))
        xs = L.slice("q").start
        rows = [k * ngs + i for k in range(M) for i in range(L.nx)]
        cols = [(k + 1) * nz + xs + i for k in range(M) for i in range(L.nx)]
        upper = ca.DM(ca.Sparsity.triplet(ngs * M, nz * N, rows, cols), 1.0)
        J = ca.vertcat(ca.horzcat(Jk, ca.MX(ngs * M, nz)) + upper,
                       ca.horzcat(ca.MX(ngt, nz * M), funcs["tjac"](zT, P)))
        # Hessian of the Lagrangian: diagonal by stage (each stage is nonlinear in z_k only).
        MU = ca.reshape(lam_g[:ngs * M], ngs, M)
        H = ca.diagcat(*ca.horzsplit(funcs["sh"].map(M)(Zk, Pk, ca.repmat(lam_f, 1, M), MU), nz),
                       funcs["th"](zT, P, lam_f, lam_g[ngs * M:]))
        opts = {
            "grad_f": ca.Function("nlp_grad_f", [x, P], [f, grad], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("nlp_jac_g", [x, P], [g, J], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("nlp_hess_l", [x, P, lam_f, lam_g], [H],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
        }
        return {"x": x, "p": P, "f": f_plain, "g": g_plain}, opts

    def stage_structure(self) -> dict[str, object]:
        """The OCP structure a stage-wise solver (fatrop) sees: N intervals, and per stage
        states x_k = [q, q̇], inputs u_k (everything else of z_k) and constraints besides the
        dynamics defect (which comes first in every stage's rows)."""
        L, ngs = self.layout, len(self.stage_rows.names)
        return {"N": self.N - 1, "nx": [L.nx] * self.N, "nu": [L.nz - L.nx] * self.N,
                "ng": [ngs - L.nx] * (self.N - 1) + [len(self.terminal_rows.names)]}

    def stage_equality(self) -> list[bool]:
        """Per constraint row: is it a dynamics (gap-closing) equality (for structure detection)."""
        return ([k == "dynamics" for k in self.stage_rows.kind] * (self.N - 1)
                + [False] * len(self.terminal_rows.names))

    @staticmethod
    def fatrop_functions(nlp: dict, derivs: dict, n_g: int) -> dict[str, ca.Function]:
        """fatrop's oracle functions from the same assembled derivatives IPOPT calls: ∇f; g and
        its Jacobian; ∇ₓ of the Lagrangian and its full (not triangular) Hessian."""
        x, p = nlp["x"], nlp["p"]
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n_g)
        _, grad = derivs["grad_f"](x, p)
        g, J = derivs["jac_g"](x, p)
        Hu = derivs["hess_lag"](x, p, lam_f, lam_g)
        H = Hu + Hu.T - ca.diag(ca.diag(Hu))
        return {
            "nlp_grad_f": ca.Function("nlp_grad_f", [x, p], [grad], ["x", "p"], ["grad_f_x"]),
            "nlp_jac_g": ca.Function("nlp_jac_g", [x, p], [g, J], ["x", "p"], ["g", "jac_g_x"]),
            "nlp_hess_l": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g],
                                      [lam_f * grad + ca.mtimes(J.T, lam_g), H],
                                      ["x", "p", "lam_f", "lam_g"],
                                      ["grad_gamma_x", "hess_gamma_x_x"]),
        }

    def constraint_bounds(self, relax: float) -> tuple[np.ndarray, np.ndarray]:
        """lbg, ubg with every complementarity product relaxed to ε = ``relax``."""
        def one(rows: _ConstraintRows):
            lb, ub = np.array(rows.lb, float), np.array(rows.ub, float)
            kind = np.array(rows.kind)
            ub[kind == "one_sided"] = relax
            ub[kind == "two_sided"] = relax
            lb[kind == "two_sided"] = -relax
            return lb, ub
        slb, sub = one(self.stage_rows)
        tlb, tub = one(self.terminal_rows)
        return (np.concatenate([np.tile(slb, self.N - 1), tlb]),
                np.concatenate([np.tile(sub, self.N - 1), tub]))

    # -- numeric helpers on a solution --------------------------------------------------------
    def stages(self, x: np.ndarray) -> np.ndarray:
        """Decision vector → array (N, nz) of stage vectors."""
        return np.asarray(x, float).reshape(self.N, self.layout.nz)

    def constraint_values(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """g(x, p), in the NLP's row order: one call of the stage function mapped over the
        intervals (a Python loop of N calls cost ≈ 1 ms per real-time NMPC step)."""
        if self._g_all is None:
            nz, M = self.layout.nz, self.N - 1
            X, P = ca.MX.sym("x", nz * self.N), ca.MX.sym("p", self.stage_fn.size1_in(2))
            Z = ca.reshape(X, nz, self.N)
            g_stages = self.stage_fn.map(M)(Z[:, :M], Z[:, 1:], ca.repmat(P, 1, M))[0]
            self._g_all = ca.Function("g_all", [X, P], [ca.vertcat(
                ca.vec(g_stages), self.terminal_fn(Z[:, M], P)[0])])
        return np.asarray(self._g_all(np.asarray(x, float).ravel(), p), float).ravel()

    def evaluate(self, x: np.ndarray, p: np.ndarray) -> dict[str, np.ndarray]:
        """Per-constraint-name maximum violation of the *unrelaxed* problem at x."""
        g = self.constraint_values(x, p)
        worst: dict[str, float] = {}
        rows = [(self.stage_rows, k * len(self.stage_rows.names)) for k in range(self.N - 1)]
        rows.append((self.terminal_rows, (self.N - 1) * len(self.stage_rows.names)))
        for r, offset in rows:
            for i, (name, lo, hi, kind) in enumerate(zip(r.names, r.lb, r.ub, r.kind)):
                val = g[offset + i]
                if kind in ("one_sided", "two_sided"):
                    viol = abs(val) if kind == "two_sided" else max(val, 0.0)
                else:
                    viol = max(lo - val, val - hi, 0.0)
                worst[name] = max(worst.get(name, 0.0), viol)
        return worst

    def signals(self, x: np.ndarray, p: np.ndarray) -> dict[str, np.ndarray]:
        Zs = self.stages(x)
        vals = np.array([np.asarray(self.signal_fn(z, p), float).ravel() for z in Zs])
        return {name: vals[:, i] for i, name in enumerate(self.signal_names)}

    def objective(self, x: np.ndarray, p: np.ndarray) -> float:
        Zs = self.stages(x)
        total = sum(float(self.stage_fn(Zs[k], Zs[k + 1], p)[1]) for k in range(self.N - 1))
        return total + float(self.terminal_fn(Zs[-1], p)[1])

    def rollout(self, z0: np.ndarray, controls: np.ndarray, p: np.ndarray) -> np.ndarray:
        """States obtained by applying the stage inputs of ``controls`` (N, nz) from z0's state."""
        L = self.layout
        Zs = np.array(controls, float)
        Zs[0, L.slice("q").start:L.slice("v").stop] = L.state(z0)
        for k in range(self.N - 1):
            Zs[k + 1, L.slice("q").start:L.slice("v").stop] = np.asarray(
                self.next_fn(Zs[k], p), float).ravel()
        return Zs


def stack_bounds(layout: Layout, N: int, per_part: dict[str, tuple[Sequence[float], Sequence[float]]]):
    """(N, nz) lower/upper bound arrays from per-part bounds shared by every stage."""
    lb = np.full((N, layout.nz), -INF)
    ub = np.full((N, layout.nz), INF)
    for name, (lo, hi) in per_part.items():
        sl = layout.slice(name)
        lb[:, sl] = np.broadcast_to(np.asarray(lo, float), (N, sl.stop - sl.start))
        ub[:, sl] = np.broadcast_to(np.asarray(hi, float), (N, sl.stop - sl.start))
    return lb, ub
