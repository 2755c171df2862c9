"""The transcribed NLP with its compiled stage functions and its solver back ends: build once,
solve many times.

:class:`Planner` holds the multiple-shooting NLP (planners.ocp) assembled from the per-stage
derivatives (planners.compiled) and the back ends built on it — IPOPT in three start kinds,
fatrop, the SQP — each behind the one ``solve`` interface of planners.backends.base.  It knows
nothing of how solves are strung together (homotopy, contact-mode rounds, restarts: that is
planners.strategy and planners.planning).  Initial state, target, the task's physical
parameters, its staged switch, the relaxation ε and the contact mode are all run-time data
(parameters and bounds), so one instance serves every solve of a task structure.
"""
from __future__ import annotations

import sys
import time

from planners import modes as M
from planners.backends.base import SolveResult, SolverSettings
from planners.backends.nlpsol import NlpsolBackend, fatrop_options, ipopt_options
from planners.compiled import compiled, enabled as compiled_enabled, stage_functions
from planners.ocp import MultipleShooting


class Planner:
    """A transcribed task with its back ends.

    Two IPOPT instances share the compiled derivatives: a cold one (default barrier start)
    and a warm one that starts from given primal and dual values with a small barrier
    parameter, which is what homotopy steps and re-solves need; a third ("branch") solves the
    contact-mode NLPs.
    """

    def __init__(self, ocp: MultipleShooting, settings: SolverSettings = SolverSettings(),
                 log=None, stages_of: "Planner | None" = None):
        """``stages_of``: a planner of the same task and sub-steps (another N or T) whose
        stage functions are reused — they do not depend on N or T (h is a parameter) — so
        neither the SX derivatives nor the C code are generated again."""
        self.ocp, self.settings = ocp, settings
        self._solvers: dict = {}
        t0 = time.perf_counter()
        if stages_of is not None:
            if stages_of.ocp.task is not ocp.task or stages_of.ocp.substeps != ocp.substeps:
                raise ValueError("stages_of: another task or sub-step count")
            self.plain, self.funcs = stages_of.plain, stages_of.funcs
            self.library, self.cached_structure = stages_of.library, True
        else:
            self.plain = stage_functions(ocp.stage_fn, ocp.terminal_fn)
            log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
            lib = (compiled(self.plain, log=log) if settings.compile and compiled_enabled()
                   else None)
            self.funcs = lib.functions if lib else self.plain
            self.library = lib.path if lib else None
            self.cached_structure = bool(lib) and not lib.compiled_now
        self._nlp = ocp.nlp(self.funcs, self.plain)     # shared by every back end
        self.build_time_s = time.perf_counter() - t0
        self.pairs = M.pairs(ocp)
        for start in ("cold", "warm", "branch"):    # eagerly: build time is reported apart
            self._ipopt(settings.hessian, start)
        if settings.method == "fatrop":
            self._fatrop(settings.hessian)
        if settings.method == "sqp":
            self.sqp(settings.hessian)

    def _built(self, key, make):
        if key not in self._solvers:
            t0 = time.perf_counter()
            self._solvers[key] = make()
            self.build_time_s += time.perf_counter() - t0
        return self._solvers[key]

    def sqp(self, hessian: str = "exact"):
        """The structure-exploiting SQP (planners.backends.sqp, HPIPM QPs) on the same NLP
        and compiled stage functions; IPOPT's "limited-memory" maps to the SQP's Gauss–Newton
        Hessian."""
        from planners.backends.sqp import SQP, SQPOptions
        mode = "exact" if hessian == "exact" else "gauss-newton"
        s = self.settings
        return self._built((mode, "sqp"), lambda: SQP(self, mode, "hpipm", SQPOptions(
            tol=s.branch_tol, constr_viol_tol=s.branch_constr_viol_tol,
            max_iter=min(s.max_iter, 100))))

    def _fatrop(self, hessian: str = "exact", structure: str = "manual") -> NlpsolBackend:
        def make():
            nlp, derivs = self._nlp
            cache = MultipleShooting.fatrop_functions(nlp, derivs, self.ocp.n_constraints)
            declared = ({"structure_detection": "manual", **self.ocp.stage_structure()}
                        if structure == "manual" else
                        {"structure_detection": "auto", "equality": self.ocp.stage_equality()})
            return NlpsolBackend("cio_fatrop", "fatrop", nlp,
                                 fatrop_options(self.settings, hessian, cache, declared))
        return self._built((hessian, "fatrop-" + structure), make)

    def fatrop(self, hessian: str = "exact", structure: str = "manual"):
        """fatrop on the same NLP and compiled stage functions, with the OCP structure declared
        from the transcription (``structure="auto"``: detected by CasADi from the Jacobian);
        the CasADi function."""
        return self._fatrop(hessian, structure).function

    def _ipopt(self, hessian: str, start: str) -> NlpsolBackend:
        def make():
            nlp, derivs = self._nlp
            return NlpsolBackend("cio", "ipopt", nlp,
                                 ipopt_options(self.settings, hessian, start, derivs))
        return self._built((hessian, start), make)

    def solver(self, hessian: str, start: str):
        """IPOPT for one Hessian mode and start (planners.backends.nlpsol.STARTS); the CasADi
        function."""
        return self._ipopt(hessian, start).function

    def solve(self, x0, p, lbx, ubx, relax: float, lam_x0=None, lam_g0=None,
              hessian: str | None = None, warm: bool = False, lbg=None, ubg=None,
              start: str | None = None, method: str | None = None) -> SolveResult:
        """One solve at relaxation ε = ``relax`` (or with explicit ``lbg``/``ubg``); branch
        NLPs (``start="branch"``) go to ``method`` (default: the settings')."""
        warm = warm and lam_x0 is not None
        hessian = hessian or self.settings.hessian
        if lbg is None:
            lbg, ubg = self.ocp.constraint_bounds(relax)
        method = method or self.settings.method
        if start == "branch" and method == "sqp":
            backend = self.sqp(hessian)
        elif start == "branch" and method == "fatrop":
            backend = self._fatrop(hessian)
        else:
            backend = self._ipopt(hessian, start or ("warm" if warm else "cold"))
        lam = (lam_x0, lam_g0) if warm else (None, None)
        if isinstance(backend, NlpsolBackend):       # records ε in its history
            return backend.solve(x0, p, lbx, ubx, lbg, ubg, *lam, relax=relax)
        return backend.solve(x0, p, lbx, ubx, lbg, ubg, *lam)
