"""A structure-exploiting SQP for the smooth contact-mode branch NLPs (planners.modes).

The real-time-iteration idea of thesis §5.4 (Diehl et al.: one SQP step per sample, warm from
the last solution) and the fast warm re-solves of issue 9 need the same machinery: at an
iterate (x, λ) build the QP

    min_d  ½ dᵀ H d + ∇f(x)ᵀ d
    s.t.   lbg − g(x) ≤ J(x) d ≤ ubg − g(x),    lbx − x ≤ d ≤ ubx − x

of the multiple-shooting NLP (planners.ocp, thesis 4.12) and hand it to a QP solver that
exploits its optimal-control structure.  The stage layout makes this direct: z_k = [x_k, u_k],
per stage the dynamics defect x_{k+1} − c(z_k) first (the "gap" rows, +I on x_{k+1}), then the
stage's own rows on z_k; the Lagrangian Hessian is diagonal by stage.  That is exactly the OCP QP
form of HPIPM (CasADi's ``hpipm`` conic: variables [x0 u0 x1 u1 …], rows [gap0 lincon0 gap1 …
lincon_N], the gap's x_{k+1} coefficients a diagonal), so the QP is solved by a Riccati-based interior
point in O(N) — no sparse LDLᵀ of the whole KKT system as in IPOPT + MUMPS.

f, g, ∇f, the Jacobian blocks and the stage Hessians come from the compiled per-stage functions
(planners.compiled), mapped over the stages as MultipleShooting.nlp does, in one call per
iteration; the QP matrices keep one fixed sparsity.  Every CasADi call (evaluation, QP) runs on
numpy nonzero vectors in place (``Function.buffer``): building DMs from numpy and back costs
about 0.1 µs per number, which was half of a real-time step.

Hessians (``hessian=``):

- ``"exact"``: the stage-diagonal Lagrangian Hessian, each stage's matrix made positive definite
  by eigenvalue clipping (eigenvalues below ``reg`` set to ``reg``);
- ``"gauss-newton"``: the cost's Hessian only (the cost is quadratic in τ and q̇ plus the
  terminal term), convexified the same way; evaluated from SX functions of the cost alone, so
  an iteration skips the second derivatives of the dynamics and contact constraints.

Globalisation: a filter line search on (ℓ1 constraint violation, cost) (Fletcher–Leyffer, in
the form of Wächter & Biegler); an ℓ1 merit function needs a penalty above the largest
multiplier, and the branch NLPs' kept products λ·γ = 0 with small λ have multipliers of 1e5 and
more, which freezes a merit line search.  ``real_time=True`` takes exactly one full QP step
and evaluates only f and g after it (the next sampling instant linearises anew).
Multipliers follow CasADi's sign convention (∇f + Jᵀλ_g + λ_x = 0, λ > 0 on an active upper
bound), so planners.modes.switches and the plan's warm start read them as IPOPT's.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planners.backends.base import SolveResult
from planners.backends.sqp_eval import (Buffered, RowMax, complementarity, evaluators,
                                       hpipm_structure)

#: QP solvers tried with the declared OCP structure (hpipm) or as plain sparse QPs
QP_SOLVERS = ("hpipm", "osqp", "qrqp", "daqp", "qpoases", "fatrop")
HESSIANS = ("exact", "gauss-newton")


@dataclass(frozen=True)
class SQPOptions:
    """Tolerances of one SQP solve (the same bars as IPOPT's branch solves: planners.backends.base.SolverSettings)."""

    tol: float = 1e-6              # stationarity ‖∇f + Jᵀλ_g + λ_x‖∞ (scaled as IPOPT's s_d)
    constr_viol_tol: float = 1e-7  # constraint and bound violation (SI units of each row; as
    #                                SolverSettings.branch_constr_viol_tol)
    max_iter: int = 50
    reg: float = 1e-6              # smallest eigenvalue of every Hessian matrix
    rho: float = 0.0               # augmented-Lagrangian weight of the stage equality rows
    convexify: str = "clip"        # per stage matrix: "clip" eigenvalues at reg, "mirror" |λ|,
    #                                "none" (H + reg·I: the QP solver must cope)
    armijo: float = 1e-4
    backtrack: float = 0.5
    min_step: float = 1e-6        # smallest line-search step before giving up
    qp_options: tuple = ()        # extra options of the QP plugin, as (key, value) pairs


class SQP:
    """SQP on a Planner's NLP (its transcription and compiled stage functions).

    ``SQP(planner, hessian="exact", qp="hpipm").solve(x0, p, lbx, ubx, lbg, ubg,
    lam_x0, lam_g0, max_iter=None, real_time=False)`` → planners.backends.base.SolveResult, with
    ``history[-1]`` holding the time split {"eval_s", "qp_s"} and per-iteration records.
    """

    def __init__(self, planner, hessian: str = "exact", qp: str = "hpipm",
                 options: SQPOptions = SQPOptions()):
        if hessian not in HESSIANS:
            raise ValueError(f"SQP hessian must be one of {HESSIANS}, got '{hessian}'")
        if qp not in QP_SOLVERS:
            raise ValueError(f"SQP qp must be one of {QP_SOLVERS}, got '{qp}'")
        if not ca.has_conic(qp):
            raise ValueError(f"this casadi ({ca.__version__}) has no conic plugin '{qp}'")
        t0 = time.perf_counter()
        self.planner, self.ocp, self.hessian, self.qp_name = planner, planner.ocp, hessian, qp
        self.options = options
        ocp, funcs = planner.ocp, planner.funcs
        self.N, self.nz = ocp.N, ocp.layout.nz
        self.n_x, self.n_g = ocp.n_vars, ocp.n_constraints
        self._eval, self._fg_fn = evaluators(ocp, funcs, planner._nlp[1],
                                              planner.plain if hessian != "exact" else None)
        self._eval_buf, self._fg_buf = Buffered(self._eval), Buffered(self._fg_fn)
        self.jac_sparsity = self._eval.sparsity_out(3)
        self._jac_rc = tuple(np.asarray(a) for a in self.jac_sparsity.get_triplet())
        rr, cc = self._jac_rc
        ngs, nx = len(ocp.stage_rows.names), ocp.layout.nx
        stage = np.minimum(rr // ngs, ocp.N - 1)
        self._own = cc // self.nz == stage           # not the +I of x_{k+1} in a defect
        self._local_col = cc - stage * self.nz
        self._row_max = RowMax(rr, self.n_g)
        # determined_states: the own-stage entries of every dynamics row (k, i), i < nx, and
        # the state x_{k+1,i} its defect closes
        loc = rr - stage * ngs
        dyn = (rr < (ocp.N - 1) * ngs) & (loc < nx) & self._own
        self._det_nz, self._det_col = np.flatnonzero(dyn), cc[dyn]
        self._det_max = RowMax((stage * nx + loc)[dyn], (ocp.N - 1) * nx)
        self._det_var = ((np.arange(ocp.N - 1)[:, None] + 1) * self.nz
                         + np.arange(nx)[None, :]).ravel()
        per = [list(range(k * ngs + ocp.layout.nx, (k + 1) * ngs)) for k in range(ocp.N - 1)]
        per.append(list(range((ocp.N - 1) * ngs, ocp.n_constraints)))
        width = max(len(r) for r in per)
        self._stage_rows = np.array([r + [r[0]] * (width - len(r)) for r in per]).ravel()
        self._stage_pad = np.array([[1.0] * len(r) + [0.0] * (width - len(r)) for r in per])
        self._dynamics_row = np.array(
            [k == "dynamics" for k in ocp.stage_rows.kind] * (ocp.N - 1)
            + [False] * len(ocp.terminal_rows.names))
        self.hess_sparsity = ca.diagcat(*[ca.Sparsity.dense(self.nz, self.nz)] * self.N)
        self.structure = hpipm_structure(ocp)
        self.qp = self._qp_solver(qp, dict(options.qp_options))
        self._qp_buf = Buffered(self.qp, fresh=True)
        self.build_time_s = time.perf_counter() - t0

    # -- the QP solver ---------------------------------------------------------------------
    def _qp_solver(self, name: str, extra: dict) -> ca.Function:
        spec = {"h": self.hess_sparsity, "a": self.jac_sparsity}
        opts: dict = {"error_on_fail": False, "print_time": False}
        if name == "hpipm":
            opts.update(self.structure)
            opts["inf"] = 1e4            # |d| and |J d| ≤ 1e4 stand for "unbounded": far better
            #                              conditioned in HPIPM than 1e8–1e10
            opts["hpipm"] = {"mode": "robust", "iter_max": 50, "res_g_max": 1e-8,
                             "res_b_max": 1e-8, "res_d_max": 1e-8, "res_m_max": 1e-8,
                             **extra}
        elif name == "osqp":
            opts["osqp"] = {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10,
                            "max_iter": 20000, "polish": True, **extra}
        elif name == "qrqp":
            opts.update({"print_iter": False, "print_header": False, "max_iter": 1000, **extra})
        elif name == "qpoases":
            opts.update({"printLevel": "none", "sparse": True, **extra})
        elif name == "fatrop":
            opts.update({"structure_detection": "manual", **self.structure,
                         "fatrop": {"print_level": 0, **extra}})
        else:
            opts.update(extra)
        return ca.conic("cio_sqp_qp", name, spec, opts)

    # -- one iteration's pieces ------------------------------------------------------------
    def hessian_blocks(self, B: np.ndarray) -> np.ndarray:
        """(N, nz, nz) symmetric stage blocks with every eigenvalue at least ``reg``: the QP is
        strictly convex and HPIPM's Riccati recursion well posed."""
        idx = np.arange(self.nz)
        B = B.copy()
        w, V = np.linalg.eigh(B)
        conv = self.options.convexify
        if conv == "none":
            B[:, idx, idx] += self.options.reg
            return B
        w = np.maximum(np.abs(w) if conv == "mirror" else w, self.options.reg)
        return np.einsum("kij,kj,klj->kil", V, w, V)

    @staticmethod
    def _hess_nz(blocks: np.ndarray) -> np.ndarray:
        """Nonzeros of the stage-diagonal H in the QP's fixed sparsity (column-major)."""
        # column c = k·nz + j of H holds rows k·nz … k·nz+nz−1: stage k's column j
        return np.transpose(blocks, (0, 2, 1)).ravel()

    def jacobian(self, jv: np.ndarray) -> ca.DM:
        """J as a sparse DM from its nonzeros (as _evaluate returns them)."""
        return ca.DM(self.jac_sparsity, np.asarray(jv, float))

    def determined_states(self, jv: np.ndarray, fixed: np.ndarray, tol: float = 1e-12
                          ) -> np.ndarray:
        """Fixed states whose bound the QP must not see: x_{k+1,i} held by lbx = ubx while its
        dynamics row depends (numerically, at this linearisation) on held variables of stage
        k only, so the defect already pins it.  Both kept, the QP's equality
        constraints are linearly dependent (no LICQ) and HPIPM stalls — e.g. a coordinate of
        the object that never moves, fixed at every stage.  The NLP keeps the bound: after each
        step the variable is set back to it.  ``jv``: the Jacobian's nonzeros."""
        v = np.abs(np.asarray(jv, float)[self._det_nz])
        big = self._det_max(v)
        loose = self._det_max(np.where(fixed[self._det_col], 0.0, v))
        det = fixed[self._det_var] & (loose <= tol * np.maximum(1.0, big))
        out = np.zeros(self.n_x, bool)
        out[self._det_var[det]] = True
        return out

    @staticmethod
    def violation(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return np.maximum(0.0, np.maximum(lo - v, v - hi))

    # -- the solve -------------------------------------------------------------------------
    def solve(self, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None,
              max_iter: int | None = None, real_time: bool = False):
        """SQP from (x0, λ0) on min f s.t. lbg ≤ g ≤ ubg, lbx ≤ x ≤ ubx at parameters p.

        ``real_time``: one QP step taken in full (thesis §5.4's real-time iteration); else
        iterate with the filter line search to ``tol``/``constr_viol_tol`` or ``max_iter``.
        """
        o = self.options
        max_iter = 1 if real_time else (o.max_iter if max_iter is None else max_iter)
        x = np.array(x0, float).ravel()
        p = np.asarray(p, float).ravel()
        lbx, ubx, lbg, ubg = (np.asarray(a, float).ravel() for a in (lbx, ubx, lbg, ubg))
        lam_x = np.zeros(self.n_x) if lam_x0 is None else np.array(lam_x0, float).ravel()
        lam_g = np.zeros(self.n_g) if lam_g0 is None else np.array(lam_g0, float).ravel()
        clock = {"eval_s": 0.0, "qp_s": 0.0}
        t_start = time.perf_counter()
        iters, status, success = 0, "max_iter", False
        records: list[dict] = []
        f, g, grad, J, H = self._timed("eval_s", clock, self._evaluate, x, p, lam_g)
        # fixed states the dynamics already pin: no QP bound (see determined_states)
        pinned = self.determined_states(J, lbx == ubx)
        qlbx, qubx = np.where(pinned, -np.inf, lbx), np.where(pinned, np.inf, ubx)
        theta = self.theta(g, lbg, ubg)
        filt: list[tuple[float, float]] = []
        theta_max = 1e4 * max(1.0, theta)
        while True:
            kkt = self._kkt(x, g, grad, J, lam_x, lam_g, lbx, ubx, lbg, ubg)
            records.append({"iter": iters, "f": f, **kkt})
            if not real_time and kkt["primal"] <= o.constr_viol_tol and kkt["dual"] <= o.tol \
                    and kkt["comp"] <= o.tol:
                status, success = "Solve_Succeeded", True
                break
            if iters >= max_iter:
                break
            qp = self._timed("qp_s", clock, self._qp_step, x, g, grad, J, H, qlbx, qubx, lbg, ubg)
            if qp is None:
                status = "qp_failed"
                break
            d, qlx, qlg = qp
            iters += 1
            alpha = 1.0
            if real_time:
                x_new = x + d
            else:
                slope = float(grad @ d)
                t = time.perf_counter()
                while True:
                    x_new = x + alpha * d
                    f_t, g_t = self._fg(x_new, p)
                    th_t = self.theta(g_t, lbg, ubg)
                    if self._acceptable(f, theta, f_t, th_t, alpha, slope, filt, theta_max):
                        break
                    alpha *= o.backtrack
                    if alpha < o.min_step:
                        break
                clock["eval_s"] += time.perf_counter() - t
                if alpha < o.min_step:
                    status = "line_search_failed"
                    break
            x = np.where(pinned, np.clip(x_new, lbx, ubx), x_new)
            lam_x = lam_x + alpha * (qlx - lam_x)
            lam_g = lam_g + alpha * (qlg - lam_g)
            records[-1].update(alpha=alpha, step=float(np.max(np.abs(d), initial=0.0)),
                               **self.last_qp)
            if real_time:
                # the step's outcome: f and g only (the next sampling instant linearises
                # anew, at a shifted point; ∇f, J and the Hessian here would be unused)
                f, g = self._timed("eval_s", clock, self._fg, x, p)
                records.append({"iter": iters, "f": f, "primal": max(
                    float(np.max(self.violation(g, lbg, ubg), initial=0.0)),
                    float(np.max(self.violation(x, lbx, ubx), initial=0.0)))})
                status, success = "real_time_step", True
                break
            f, g, grad, J, H = self._timed("eval_s", clock, self._evaluate, x, p, lam_g)
            theta = self.theta(g, lbg, ubg)
        dt = time.perf_counter() - t_start
        return SolveResult(
            x=x, lam_x=lam_x, lam_g=lam_g, success=success, return_status=status,
            iterations=iters, solve_time_s=dt, objective=float(f),
            history=[{"relax": 0.0, "status": status, "iterations": iters, "time_s": dt,
                      **clock, "sqp": records}])

    @staticmethod
    def _timed(key, clock, fn, *args):
        t = time.perf_counter()
        out = fn(*args)
        clock[key] += time.perf_counter() - t
        return out

    def _qp_step(self, x, g, grad, J, H, qlbx, qubx, lbg, ubg):
        """The QP's step d and its multipliers (NLP scale), or None if the QP failed.

        Every row but the dynamics defects is scaled to unit largest coefficient (a product
        λ·γ kept at 0 with λ small has a gradient of 1e-5 or less: unscaled, HPIPM's absolute
        residual tests ignore it and its multiplier runs off); rows without any coefficient
        are left out of the QP (they constrain nothing to first order)."""
        rows = self._jac_rc[0]
        nzv = np.asarray(J, float)
        big = self._row_max(np.abs(nzv))
        scale = np.where(self._dynamics_row, 1.0, 1.0 / np.maximum(big, 1e-300))
        empty = ~self._dynamics_row & (big <= 1e-14)
        scale[empty] = 1.0
        lba = np.where(empty, -np.inf, (lbg - g) * scale)
        uba = np.where(empty, np.inf, (ubg - g) * scale)
        snz = nzv * scale[rows]
        H, gq = self._augmented(H, grad, snz, lba, uba, empty)
        self.last_H = H = self.hessian_blocks(H)
        sol = self._qp_buf(h=self._hess_nz(H), g=gq, a=snz, lba=lba, uba=uba,
                           lbx=qlbx - x, ubx=qubx - x, x0=0.0, lam_x0=0.0, lam_a0=0.0)
        st = self._qp_buf.stats()
        d = sol["x"]
        ok = bool(st["success"]) or (self.qp_name == "hpipm" and st.get("return_status") == 1)
        self.last_qp = {"qp_status": st.get("return_status"), "qp_iter": st.get("iter_count")}
        if not (ok and np.all(np.isfinite(d))):
            return None
        lam_a = sol["lam_a"] * scale
        lam_a[empty] = 0.0
        return d, sol["lam_x"], lam_a

    def _augmented(self, H, grad, snz, lba, uba, empty):
        """Stage blocks and gradient of the QP with ρ/2·‖a_r d − b_r‖² added for every scaled
        stage equality row r (not the dynamics: they couple stages).  On the QP's feasible set
        the term and its gradient vanish, so the step and the multipliers are those of the
        unaugmented QP; but the indefinite curvature of a kept product λ·γ = 0 is now
        compensated along the row's normal before the blocks are convexified (Debreu's lemma),
        instead of being clipped away — which leaves the SQP converging linearly."""
        rho = self.options.rho
        if rho <= 0:
            return H, grad
        eqr = (lba == uba) & ~empty & ~self._dynamics_row
        rows, own, loc = self._jac_rc[0], self._own, self._local_col
        Aloc = np.zeros((self.n_g, self.nz))
        Aloc[rows[own], loc[own]] = snz[own]
        Aloc[~eqr] = 0.0
        b = np.where(eqr, lba, 0.0)
        Ast = Aloc[self._stage_rows].reshape(self.N, -1, self.nz) * self._stage_pad[..., None]
        bst = b[self._stage_rows].reshape(self.N, -1) * self._stage_pad
        H = H + rho * np.einsum("kri,krj->kij", Ast, Ast)
        gq = grad - rho * np.einsum("kri,kr->ki", Ast, bst).ravel()
        return H, gq

    def theta(self, g, lbg, ubg) -> float:
        """Constraint violation ‖·‖₁ (the bounds hold at every iterate)."""
        return float(np.sum(self.violation(g, lbg, ubg)))

    def _acceptable(self, f, theta, f_t, th_t, alpha, slope, filt, theta_max) -> bool:
        """Filter line search (Fletcher–Leyffer, as in Wächter & Biegler): a trial point is
        accepted if no filter entry dominates it and it improves the violation θ or the cost
        enough; when the step is a descent step for f and θ is small (switching condition)
        the Armijo test on f decides and the filter is left as it is."""
        g_th, g_f, o = 1e-5, 1e-5, self.options
        if not np.isfinite(f_t) or th_t > theta_max:
            return False
        if any(th_t >= (1 - g_th) * tj and f_t >= fj - g_f * tj for tj, fj in filt):
            return False
        if slope < 0 and alpha * (-slope) > 1e-4 * theta ** 1.1 and theta <= 1e-4 * theta_max:
            return f_t <= f + o.armijo * alpha * slope
        if th_t <= (1 - g_th) * theta or f_t <= f - g_f * theta:
            filt.append((theta, f))
            return True
        return False

    def _evaluate(self, x, p, lam_g):
        """f, g, ∇f, the Jacobian's nonzeros (in ``jac_sparsity``) and the (N, nz, nz)
        symmetric stage Hessian blocks at x."""
        lam_f = 1.0
        mu = lam_g if self.hessian == "exact" else 0.0
        f, g, grad, jv, hv = self._eval_buf(x, p, lam_f, mu)
        # Hb = [H_0 … H_{N−1}] (nz × N·nz, upper triangles), column-major nonzeros
        blocks = hv.reshape(self.N, self.nz, self.nz).transpose(0, 2, 1)
        B = blocks + np.transpose(blocks, (0, 2, 1))
        idx = np.arange(self.nz)
        B[:, idx, idx] *= 0.5
        return float(f[0]), g, grad, jv, B

    def _fg(self, x, p) -> tuple[float, np.ndarray]:
        f, g = self._fg_buf(x, p)
        return float(f[0]), g

    def _kkt(self, x, g, grad, J, lam_x, lam_g, lbx, ubx, lbg, ubg) -> dict[str, float]:
        """Primal violation, scaled stationarity and complementarity at (x, λ)."""
        rows, cols = self._jac_rc
        r = grad + np.bincount(cols, weights=J * lam_g[rows], minlength=self.n_x) + lam_x
        n = lam_x.size + lam_g.size
        s_d = max(100.0, (np.abs(lam_x).sum() + np.abs(lam_g).sum()) / max(n, 1)) / 100.0
        comp = max(complementarity(x, lam_x, lbx, ubx), complementarity(g, lam_g, lbg, ubg))
        primal = max(float(np.max(self.violation(g, lbg, ubg), initial=0.0)),
                     float(np.max(self.violation(x, lbx, ubx), initial=0.0)))
        return {"primal": primal, "dual": float(np.max(np.abs(r), initial=0.0)) / s_d,
                "comp": comp}
