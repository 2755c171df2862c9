"""Planner benchmark for exp1–3 (issue: planner core).  Prints markdown tables.

    .venv/bin/python bench/bench_planner.py [--seeds 20] [--lbfgs-seeds 5] [--only exp2]

Per experiment: build time; cold solve from the default guess (interpolation, no noise);
warm re-solve with the target moved by 3 cm; multi-start over seeds (each seed = one
`plan()` call with its restarts, budget 30 s); exact Hessian against limited-memory BFGS on
the same seeds.  Then where an iteration's time goes, for the evaluation strategies measured
side by side on one problem: CasADi AD of the mapped MX NLP, the same expanded to SX, and the
per-stage derivatives (interpreted and compiled).
"""
from __future__ import annotations

import argparse
import dataclasses
import platform
import statistics
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab import protocol as P                      # noqa: E402
from planners.problem import PlanningProblem      # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def med(xs):
    return statistics.median(xs) if xs else float("nan")


def experiment(name: str, seeds: int, lbfgs_seeds: int) -> dict:
    proto = P.load(REPO / "protocols" / f"{name}.yaml")
    solver_cfg = dataclasses.replace(proto.solver, time_budget_s=30.0)
    t0 = time.perf_counter()
    problem = PlanningProblem(proto.robot, proto.task, solver_cfg)
    build = time.perf_counter() - t0
    row = {"name": name, "build_s": build, "size": problem.ocp.count()}

    # cold from the default guess: the thesis's interpolation without perturbation
    problem_nn = PlanningProblem(proto.robot, proto.task,
                                 dataclasses.replace(solver_cfg, noise=0.0, restarts=1))
    cold = problem_nn.plan(seed=0)
    row["cold"] = (cold.status, cold.solver["solve_time_s"], cold.solver["iterations"])

    # multi-start over seeds, exact Hessian
    results = []
    ref = None
    for seed in range(seeds):
        plan = problem.plan(seed=seed)
        results.append((plan.usable, plan.solver["solve_time_s"], plan.solver["iterations"],
                        len(plan.solver["attempts"]),
                        plan.solver["attempts"][0]["success"]))
        if plan.usable and ref is None:
            ref = plan
        print(f"  {name} seed {seed}: {plan.status} {plan.solver['solve_time_s']:.1f} s "
              f"{plan.solver['iterations']} it, {len(plan.solver['attempts'])} attempt(s)",
              file=sys.stderr, flush=True)
    row["multi"] = results

    # warm re-solve with a changed target (3 cm further), from a solved plan
    warm_runs = []
    if ref is not None:
        for shift in (-0.03, 0.03, -0.01):
            target = (ref.target[0], ref.target[1] + shift)
            w = problem.plan(warm=ref, target=target)
            warm_runs.append((w.usable, w.solver["solve_time_s"], w.solver["iterations"],
                              float(np.linalg.norm(w.final_object_position - np.asarray(target)))))
    row["warm"] = warm_runs

    # limited-memory BFGS on the first seeds, same problem, same guesses
    lb = []
    for seed in range(lbfgs_seeds):
        plan = problem.plan(seed=seed, hessian="limited-memory")
        lb.append((plan.usable, plan.solver["solve_time_s"], plan.solver["iterations"]))
    row["lbfgs"] = lb
    row["exact_same_seeds"] = results[:lbfgs_seeds]
    return row


def iteration_profile(name: str, iters: int = 40) -> list[tuple]:
    """Seconds per IPOPT iteration and its split, for each way of evaluating the NLP."""
    proto = P.load(REPO / "protocols" / f"{name}.yaml")
    problem = PlanningProblem(proto.robot, proto.task, dataclasses.replace(proto.solver, restarts=1))
    ocp, task = problem.ocp, problem.task
    p = task.params.vector(task.parameter_values())
    lbx, ubx = (a.ravel() for a in task.variable_bounds(ocp.N))
    x0 = task.initial_guess(ocp.N, ocp.T, np.random.default_rng(0), 1.0).ravel()
    lbg, ubg = ocp.constraint_bounds(1e-3)
    base = {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": iters,
            "ipopt.sb": "yes", "ipopt.linear_solver": "mumps", "ipopt.mu_strategy": "adaptive"}

    def naive_nlp():
        # the straightforward way: let CasADi differentiate the mapped MX NLP
        L, N = ocp.layout, ocp.N
        Z = ca.MX.sym("Z", L.nz, N)
        Pm = ca.MX.sym("P", len(task.params.names))
        G, Lk = ocp.stage_fn.map(N - 1)(Z[:, :N - 1], Z[:, 1:], ca.repmat(Pm, 1, N - 1))
        GT, LT = ocp.terminal_fn(Z[:, N - 1], Pm)
        return {"x": ca.vec(Z), "p": Pm, "f": ca.sum2(Lk) + LT, "g": ca.vertcat(ca.vec(G), GT)}

    variants = []
    for label, make in [
        ("CasADi AD of mapped MX NLP", lambda: ca.nlpsol("a", "ipopt", naive_nlp(), base)),
        ("CasADi AD, expanded to SX (N copies)",
         lambda: ca.nlpsol("b", "ipopt", naive_nlp(), {**base, "expand": True})),
        ("per-stage derivatives, interpreted (SX VM)", lambda: _custom(ocp, base, compiled=False)),
        ("per-stage derivatives, compiled C (default)", lambda: _custom(ocp, base, compiled=True)),
    ]:
        t0 = time.perf_counter()
        solver = make()
        build = time.perf_counter() - t0
        t0 = time.perf_counter()
        solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        wall = time.perf_counter() - t0
        st = solver.stats()
        n = max(int(st["iter_count"]), 1)
        fun = {k: st.get(f"t_wall_{k}", 0.0) / n for k in
               ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")}
        total = wall / n
        rest = total - sum(fun.values())
        variants.append((label, build, total, fun["nlp_hess_l"], fun["nlp_jac_g"],
                         fun["nlp_f"] + fun["nlp_g"] + fun["nlp_grad_f"], rest, n))
        print(f"  profile {label}: {1e3 * total:.1f} ms/it", file=sys.stderr, flush=True)
    return variants


def _custom(ocp, base, compiled: bool):
    from planners.compiled import compiled as compile_funcs, stage_functions
    plain = stage_functions(ocp.stage_fn, ocp.terminal_fn)
    funcs = compile_funcs(plain) if compiled else plain
    nlp, derivs = ocp.nlp(funcs, plain)
    return ca.nlpsol("c", "ipopt", nlp, {**base, **derivs, "calc_lam_p": False})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--lbfgs-seeds", type=int, default=5)
    ap.add_argument("--only", nargs="*", default=["exp1", "exp2", "exp3"])
    ap.add_argument("--profile-iters", type=int, default=40)
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {platform.system()}, "
          f"python {platform.python_version()}, casadi {ca.__version__}, "
          f"cores available {len(__import__('os').sched_getaffinity(0))}")
    rows = [experiment(n, args.seeds, args.lbfgs_seeds) for n in args.only]
    print("\n| exp | size (vars/eq/ineq) | build s | cold (default guess) | warm re-solve, target ±3 cm/1 cm (median s, it) | multi-start success | median s per seed | max s per seed | first attempt succeeds |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        s = r["size"]
        m = r["multi"]
        ok = [x for x in m if x[0]]
        warm_ok = [w for w in r["warm"] if w[0]]
        warm = (f"{med([w[1] for w in r['warm']]):.2f} s, {med([w[2] for w in r['warm']]):.0f} it"
                f" ({len(warm_ok)}/{len(r['warm'])} solved, max miss {max([w[3] for w in r['warm']], default=float('nan')) * 100:.1f} cm)")
        print(f"| {r['name']} | {s['variables']}/{s['equalities']}/{s['inequalities']} | "
              f"{r['build_s']:.1f} | {r['cold'][0]}, {r['cold'][1]:.1f} s, {r['cold'][2]} it | "
              f"{warm} | {len(ok)}/{len(m)} | {med([x[1] for x in m]):.1f} | "
              f"{max(x[1] for x in m):.1f} | {sum(x[4] for x in m)}/{len(m)} |")
    print("\n| exp | Hessian | seeds solved | median solve s | median iterations |")
    print("|---|---|---|---|---|")
    for r in rows:
        for label, res in (("exact", r["exact_same_seeds"]), ("limited-memory BFGS", r["lbfgs"])):
            print(f"| {r['name']} | {label} | {sum(x[0] for x in res)}/{len(res)} | "
                  f"{med([x[1] for x in res]):.1f} | {med([x[2] for x in res]):.0f} |")
    prof = iteration_profile(args.only[0], args.profile_iters)
    print(f"\nPer-iteration time on {args.only[0]} ({args.profile_iters} IPOPT iterations from the "
          "same guess, ε = 1e-3), milliseconds:\n")
    print("| evaluation | build s | total/it | Hessian | Jacobian | f, g, ∇f | IPOPT + MUMPS (rest) |")
    print("|---|---|---|---|---|---|---|")
    for label, build, total, hess, jac, fg, rest, n in prof:
        print(f"| {label} | {build:.1f} | {1e3 * total:.1f} | {1e3 * hess:.1f} | {1e3 * jac:.1f} | "
              f"{1e3 * fg:.2f} | {1e3 * rest:.1f} |")


if __name__ == "__main__":
    main()
