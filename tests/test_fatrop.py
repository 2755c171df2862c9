"""The structure-exploiting path: fatrop on the same NLP and compiled stage functions as IPOPT."""
import numpy as np
import pytest

pytestmark = pytest.mark.slow


def test_fatrop_detects_the_declared_stage_structure(protocol_plans):
    """CasADi's structure detection can silently mis-detect: from the Jacobian's sparsity it
    must find exactly the stages the transcription declares (x_k = [q, q̇], u_k = [τ, λ, F_f],
    the dynamics defect first in every stage's rows)."""
    from planners.backends.base import SolverSettings
    from planners.backends.nlp import Planner

    _, problem = protocol_plans.problem("exp2")
    ocp, L = problem.ocp, problem.task.layout
    planner = Planner(ocp, SolverSettings(max_iter=1))
    declared = ocp.stage_structure()
    assert declared["N"] == ocp.N - 1
    assert declared["nx"] == [L.nx] * ocp.N == [16] * 40
    assert declared["nu"] == [7] * 40
    assert sum(declared["nx"]) + sum(declared["nu"]) == ocp.n_vars
    assert sum(declared["ng"]) + sum(declared["nx"][1:]) == ocp.n_constraints

    N = ocp.N
    x0 = problem.task.initial_guess(N, ocp.T).ravel()
    p = problem.task.params.vector(problem.task.parameter_values())
    lbx, ubx = (a.ravel() for a in problem.task.variable_bounds(N))
    lbg, ubg = ocp.constraint_bounds(1e-3)
    for structure in ("auto", "manual"):
        solver = planner.fatrop(structure=structure)
        out = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = solver.stats()
        assert {k: stats[k] for k in ("N", "nx", "nu", "ng")} == declared, structure
        assert np.all(np.isfinite(np.asarray(out["x"])))
