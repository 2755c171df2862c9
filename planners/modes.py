"""Contact modes: the smooth branch NLPs of the MPCC, for fast warm re-solves.

Every complementarity pair 0 ≤ a ⟂ b ≥ 0 of the transcription (a gap ⟂ its normal force (4.2),
a sliding velocity ⟂ its Coulomb slack (6.3)) holds on one of two branches: a = 0 ≤ b or b = 0 ≤ a.
A *mode* picks one branch for every pair (which stages touch, which stages slide).  Holding
the chosen factor at zero and dropping the product turns the MPCC into an ordinary NLP, free
of the degenerate products that make IPOPT crawl: from a plan for a target 1–5 cm away the
relaxed MPCC took 20–482 iterations, the branch NLPs 11–93 in all, to the same objective
within 3e-5 (bench/bench_planner.py --warm-only, bench/RESULTS.md).  The two-sided products
λ·γ = 0 (impact law (4.19), no rotation, (6.5)) follow their guard: dropped where λ is held at
zero, γ = 0 (as λ·γ = 0) where λ is free.

Why the answer is a solution of the MPCC, not just of the branch: near a point where every pair
is strictly complementary (exactly one factor zero) the MPCC's feasible set *is* the branch's,
so a local minimiser of one is one of the other.  Where a pair is biactive (a = b = 0) the point
is strongly stationary for the MPCC only if the multiplier of the held factor does not ask it to
leave zero; ``switches`` finds the pairs where it does, and the caller flips them and solves the
new branch (an active-set step over modes).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planners.ocp import INF, MultipleShooting

#: a free factor at most this fraction of its largest value over the horizon counts as zero
BIACTIVE = 1e-6
#: below this (SI units of the factor: N, m, m/s) a factor's horizon-wide largest value is zero
ZERO = 1e-6
#: a held factor whose multiplier asks to leave zero by more than this (cost units per factor
#: unit, relative to the largest multiplier) is switched to the other branch
MULTIPLIER = 1e-6


@dataclass(frozen=True)
class Factor:
    """One non-negative factor of one product row: a decision variable or a constraint row."""

    kind: str            # "x" (index into the decision vector) or "g" (index into the constraints)
    index: int


@dataclass(frozen=True)
class Pair:
    """One complementarity row of the NLP and the factors that make its product."""

    name: str
    row: int                        # index of the product in g
    factors: tuple[Factor, ...]     # two for one-sided products, the guard for two-sided ones


def pairs(ocp: MultipleShooting) -> list[Pair]:
    """Every complementarity row of the NLP with its factors resolved to indices.

    Raises ValueError if a task names a factor that is neither a stage-vector part nor a
    constraint ``name ≥ 0`` of the same stage (a task-author error, found at build time).
    """
    L, nz = ocp.layout, ocp.layout.nz
    blocks = dict(L.blocks)
    found: list[Pair] = []

    def resolve(rows, name: str, j: int, offset_g: int, offset_x: int, product: str) -> Factor:
        if name in blocks:
            if j >= blocks[name]:
                raise ValueError(f"complementarity '{product}': stage part '{name}' has "
                                 f"{blocks[name]} entries, the product more")
            return Factor("x", offset_x + L.slice(name).start + j)
        idx = rows.rows_of(name)
        if not idx:
            raise ValueError(f"complementarity '{product}': factor '{name}' is neither a "
                             f"stage part {sorted(blocks)} nor a constraint of the stage")
        r = idx[j]
        if rows.kind[r] != "plain" or rows.lb[r] != 0.0 or rows.ub[r] != INF:
            raise ValueError(f"complementarity '{product}': factor '{name}' must be a "
                             f"constraint '{name} ≥ 0'")
        return Factor("g", offset_g + r)

    def collect(rows, offset_g: int, offset_x: int) -> None:
        seen: dict[str, int] = {}
        for r, (name, kind, names) in enumerate(zip(rows.names, rows.kind, rows.factors)):
            if kind not in ("one_sided", "two_sided"):
                continue
            j = seen[name] = seen.get(name, -1) + 1        # element j of a vector product
            found.append(Pair(name, offset_g + r, tuple(
                resolve(rows, f, j, offset_g, offset_x, name) for f in names)))

    ngs = len(ocp.stage_rows.names)
    for k in range(ocp.N - 1):
        collect(ocp.stage_rows, k * ngs, k * nz)
    collect(ocp.terminal_rows, (ocp.N - 1) * ngs, (ocp.N - 1) * nz)
    return found


def _value(f: Factor, x: np.ndarray, g: np.ndarray) -> float:
    return float(x[f.index] if f.kind == "x" else g[f.index])


def _scales(prs: list[Pair], x: np.ndarray, g: np.ndarray) -> list[tuple[float, ...]]:
    """Per pair, the largest |value| of each of its factors over all pairs of the same name,
    at least ``ZERO``: a factor that is zero all over the horizon (no contact force in a short
    NMPC window before the strike, 1e-8 N of solver noise) is not measured against its own
    noise — that made a 0.17 m gap look the smaller factor and held it at 0, an infeasible
    branch (every pre-contact QP of the 12-stage real-time iteration failed)."""
    big: dict[tuple[str, int], float] = {}
    for p in prs:
        for i, f in enumerate(p.factors):
            big[p.name, i] = max(big.get((p.name, i), 0.0), abs(_value(f, x, g)))
    return [tuple(max(big[p.name, i], ZERO) for i in range(len(p.factors))) for p in prs]


def modes_at(prs: list[Pair], x: np.ndarray, g: np.ndarray) -> np.ndarray:
    """The branch each one-sided pair is on at (x, g): the index of the factor that is zero.

    Decided by the smaller of the two factors, each relative to its largest value over the
    horizon (so metres and newtons compare); where both are zero (biactive), the factor that
    guards two-sided products is held.  Two-sided pairs get −1: they follow their guard.
    """
    zero = np.full(len(prs), -1)
    guards = {p.factors[0] for p in prs if len(p.factors) == 1}
    for i, (p, s) in enumerate(zip(prs, _scales(prs, x, g))):
        if len(p.factors) == 2:
            a, b = (abs(_value(f, x, g)) / si for f, si in zip(p.factors, s))
            zero[i] = 0 if a <= b else 1
            if max(a, b) <= BIACTIVE:
                # biactive: hold the factor that guards two-sided products (the force), so
                # that they drop; kept as equalities next to a zero force they are all
                # ∝ ∇λ and the branch Jacobian loses rank.  ``switches`` still frees it if
                # its multiplier asks to.
                held_guard = [j for j, f in enumerate(p.factors) if f in guards]
                if len(held_guard) == 1:
                    zero[i] = held_guard[0]
    return zero


def held(prs: list[Pair], zero: np.ndarray) -> set[Factor]:
    return {p.factors[z] for p, z in zip(prs, zero) if z >= 0}


def branch_bounds(prs: list[Pair], zero: np.ndarray, lbx, ubx, lbg, ubg):
    """Bounds of the branch NLP: held factors fixed at 0, one-sided products dropped, two-sided
    products dropped where their guard is held and kept at exactly 0 where it is free."""
    lbx, ubx, lbg, ubg = (np.array(a, float) for a in (lbx, ubx, lbg, ubg))
    hold = held(prs, zero)
    for f in hold:
        lo, hi = (lbx, ubx) if f.kind == "x" else (lbg, ubg)
        if lo[f.index] > 0.0:
            raise ValueError(f"cannot hold a factor at zero: its lower bound is {lo[f.index]}")
        lo[f.index] = hi[f.index] = 0.0
    for p in prs:
        if len(p.factors) == 2 or p.factors[0] in hold:
            lbg[p.row], ubg[p.row] = -INF, INF
        else:
            lbg[p.row] = ubg[p.row] = 0.0
    return lbx, ubx, lbg, ubg


def switches(prs: list[Pair], zero: np.ndarray, x, g, lam_x, lam_g) -> list[int]:
    """One-sided pairs that are biactive at a branch solution and whose held factor's multiplier
    asks to leave zero: the point is not strongly stationary for the MPCC there.

    CasADi's sign convention: ∇f + J_gᵀ λ_g + λ_x = 0, so a positive multiplier on a factor held
    at 0 means increasing it lowers the cost.
    """
    scale = max(1.0, float(np.max(np.abs(lam_g), initial=0.0)),
                float(np.max(np.abs(lam_x), initial=0.0)))
    out = []
    for i, (p, s) in enumerate(zip(prs, _scales(prs, x, g))):
        if zero[i] < 0:
            continue
        h, free = p.factors[zero[i]], p.factors[1 - zero[i]]
        if _value(free, x, g) > BIACTIVE * s[1 - zero[i]]:
            continue                                    # strictly complementary: nothing to do
        mult = lam_x[h.index] if h.kind == "x" else lam_g[h.index]
        if mult > MULTIPLIER * scale:
            out.append(i)
    return out


def leaving(prs: list[Pair], zero: np.ndarray, x, g) -> list[int]:
    """One-sided pairs whose *free* factor sits at zero at the last iterate of a branch solve
    that found its NLP infeasible: the mode asks for the other branch there.

    IPOPT ends an infeasible solve at a point of least constraint violation; a pair whose free
    factor that point pushed to its bound cannot be met on the held side — e.g. a sliding
    velocity held at zero at a stage where the warm start's object cannot have stopped yet
    (a Coulomb pair (6.3) of the NMPC's window past T: the held velocity is violated and the
    free slack sits at 0; bench/RESULTS.md, issue 11).  Flipping those pairs and solving
    again is the same active-set step over modes as :func:`switches`, from the other side.
    """
    out = []
    for i, (p, s) in enumerate(zip(prs, _scales(prs, x, g))):
        if zero[i] < 0:
            continue
        if _value(p.factors[1 - zero[i]], x, g) <= BIACTIVE * s[1 - zero[i]]:
            out.append(i)
    return out


def branch_multipliers(prs: list[Pair], zero: np.ndarray, x, g, lam_x, lam_g):
    """Multipliers for the branch NLP from those of the relaxed MPCC at (x, g).

    A dropped product a·b with multiplier ν acted on the held factor a through ν·b·∇a (a = 0),
    so ν·b moves onto a's own bound or row; a dropped two-sided product's multiplier is
    cleared.  Without this the warm start carries forces on rows that no longer exist.
    """
    lam_x, lam_g = np.array(lam_x, float), np.array(lam_g, float)
    hold = held(prs, zero)
    for p, z in zip(prs, zero):
        nu = lam_g[p.row]
        if z >= 0:
            h, free = p.factors[z], p.factors[1 - z]
            target = lam_x if h.kind == "x" else lam_g
            target[h.index] += nu * _value(free, x, g)
            lam_g[p.row] = 0.0
        elif p.factors[0] in hold:
            lam_g[p.row] = 0.0
    return lam_x, lam_g
