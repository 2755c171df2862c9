"""The SQP's evaluation pieces (planners.backends.sqp): CasADi calls on numpy nonzero
buffers, row maxima, the declared HPIPM OCP structure, and the stacked evaluators of f, g and
their derivatives from the compiled stage functions."""
from __future__ import annotations

import casadi as ca
import numpy as np


class Buffered:
    """A CasADi Function evaluated in place on numpy arrays (``Function.buffer``): inputs and
    outputs are nonzero vectors, no DM is built.  Python's DM conversions cost ≈ 0.1 µs per
    number — milliseconds per call for the Jacobian and Hessian nonzeros of a horizon.
    Arguments by position or by the Function's input names (scalars broadcast); returns
    copies of the outputs, as a list, or as a dict when called with names.

    ``fresh=True``: a new buffer for every call (≈ 0.1 ms).  CasADi 3.8's hpipm conic returns
    zeros from the second evaluation of one buffer on (its solution transfer adds into the
    outputs once only), so the QP needs it; the plain MX Functions do not."""

    def __init__(self, fn: ca.Function, fresh: bool = False):
        self.fn, self.fresh = fn, fresh
        self.names = fn.name_in()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._used = False
        self._bind()

    def _bind(self):
        self._buf, self._run = self.fn.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args, **named):
        for a, v in zip(self.args, args):
            a[...] = np.ravel(v) if np.ndim(v) else v
        for k, v in named.items():
            self.args[self.names.index(k)][...] = np.ravel(v) if np.ndim(v) else v
        if self.fresh and self._used:
            self._bind()
        self._used = True
        for r in self.res:       # CasADi's call zeroes the outputs, and some plugins add
            r[...] = 0.0         # into them (hpipm's x and λ_a): so must we
        self._run()
        out = [r.copy() for r in self.res]
        return dict(zip(self.fn.name_out(), out)) if named else out

    def stats(self) -> dict:
        return self._buf.stats()


class RowMax:
    """max over the entries of each row, for a fixed sparsity (``rows`` of the nonzeros):
    a sorted ``np.maximum.reduceat``; rows without entries give 0."""

    def __init__(self, rows: np.ndarray, n: int):
        rows = np.asarray(rows, int)
        self.order = np.argsort(rows, kind="stable")
        srt = rows[self.order]
        self.present, self.starts = np.unique(srt, return_index=True)
        self.n = n

    def __call__(self, v: np.ndarray) -> np.ndarray:
        out = np.zeros(self.n)
        if self.order.size:
            out[self.present] = np.maximum.reduceat(v[self.order], self.starts)
        return out


def hpipm_structure(ocp) -> dict[str, object]:
    """The OCP structure declared to CasADi's hpipm conic for this transcription.

    ocp.stage_structure() is the NLP's: N − 1 intervals, every stage [x_k, u_k] with the last
    stage's inputs u_N as well.  CasADi's HPIPM interface (3.8) requires nu[N] = 0 (its own
    column layout has no u_N), so the QP gets one empty stage more: N intervals, the last
    stage with nx = nu = ng = 0 and no gap rows into it; stage N − 1 keeps its u and its
    terminal rows as stage constraints.
    """
    s = ocp.stage_structure()
    return {"N": s["N"] + 1, "nx": s["nx"] + [0], "nu": s["nu"] + [0], "ng": s["ng"] + [0]}


def complementarity(v, lam, lo, hi) -> float:
    """Largest |λ|·distance to the bound λ's sign points at (CasADi convention: λ > 0 → upper)."""
    with np.errstate(invalid="ignore"):
        up = np.where(lam > 0, lam * (hi - v), 0.0)
        dn = np.where(lam < 0, -lam * (v - lo), 0.0)
    return float(np.max(np.abs(np.concatenate([up, dn])), initial=0.0))


def evaluators(ocp, funcs, derivs, cost_only=None) -> tuple[ca.Function, ca.Function]:
    """One Function per iteration (f, g, ∇f, J, stage Hessian blocks) and f, g alone for the
    line search, both from the mapped compiled stage functions (as MultipleShooting.nlp);
    SQP calls them through ``Buffered``.

    ``cost_only``: the stage functions as SX (planners.compiled.stage_functions) — the Hessian
    blocks are then the cost's alone (Gauss–Newton), from SX functions of the stage and
    terminal cost Hessians: the same matrices as the compiled Lagrangian Hessian with μ = 0,
    without its second derivatives of the dynamics and constraints (most of an
    iteration's evaluation time)."""
    N, nz, M = ocp.N, ocp.layout.nz, ocp.N - 1
    ngs = len(ocp.stage_rows.names)
    x, P = ca.MX.sym("x", nz * N), ca.MX.sym("p", len(ocp.task.params.names))
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ocp.n_constraints)
    f, grad = derivs["grad_f"](x, P)
    g, J = derivs["jac_g"](x, P)
    Z = ca.reshape(x, nz, N)
    Zk, zT, Pk = Z[:, :M], Z[:, M], ca.repmat(P, 1, M)
    MU = ca.reshape(lam_g[:ngs * M], ngs, M)
    if cost_only is None:
        Hs = funcs["sh"].map(M)(Zk, Pk, ca.repmat(lam_f, 1, M), MU)
        Ht = funcs["th"](zT, P, lam_f, lam_g[ngs * M:])
    else:
        z, p = ca.SX.sym("z", nz), ca.SX.sym("p", P.numel())
        sh, th = (ca.Function(f"sqp_{k}_cost_hess", [z, p], [ca.triu(ca.hessian(
            cost_only[k](z, p), z)[0])], {"cse": True}) for k in ("sl", "tl"))
        Hs = lam_f * sh.map(M)(Zk, Pk)
        Ht = lam_f * th(zT, P)
    Hb = ca.densify(ca.horzcat(Hs, Ht))
    ev = ca.Function("sqp_eval", [x, P, lam_f, lam_g], [f, g, grad, J, Hb])
    Zn = Z[:, 1:]
    fg_fn = ca.Function("sqp_fg", [x, P], [
        ca.sum2(funcs["sl"].map(M)(Zk, Pk)) + funcs["tl"](zT, P),
        ca.vertcat(ca.vec(funcs["sg"].map(M)(Zk, Zn, Pk)), funcs["tg"](zT, P))])

    return ev, fg_fn
