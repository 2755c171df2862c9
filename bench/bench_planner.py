"""Planner benchmark for exp1–3 (issue: planner core).  Prints markdown tables.

    .venv/bin/python bench/bench_planner.py [--seeds 20] [--lbfgs-seeds 5] [--only exp2]
    .venv/bin/python bench/bench_planner.py --warm-only
    .venv/bin/python bench/bench_planner.py --methods --seeds 20   # IPOPT, fatrop, sqp: one run
    .venv/bin/python bench/bench_planner.py --only exp2 --settings \
        branch_constr_viol_tol=1e-9,branch_jacobian_regularization=1e-8   # defaults vs earlier

Per experiment: build time; cold solve from the default guess (interpolation, no noise);
warm re-solve with the target moved by ±1/3/5 cm, contact-mode branch NLP against the relaxed
MPCC side by side (``--warm-only`` runs just that); multi-start over seeds (each seed = one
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

from lab.protocol import protocol as P             # noqa: E402
from planners.backends.nlp import Planner                 # noqa: E402
from planners.config import METHODS                     # noqa: E402
from planners.planning import PlanningProblem      # noqa: E402
from planners.problem import residuals_ok          # noqa: E402
from planners.strategy.branch import branch_solve  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def med(xs):
    return statistics.median(xs) if xs else float("nan")


def experiment(name: str, seeds: int, lbfgs_seeds: int) -> dict:
    proto = P.load(REPO / "protocols" / f"{name}.yaml")
    solver_cfg = dataclasses.replace(proto.solver, time_budget_s=30.0)
    t0 = time.perf_counter()
    problem = PlanningProblem(proto.robot, proto.task, solver_cfg, source=name)
    build = time.perf_counter() - t0
    row = {"name": name, "build_s": build, "size": problem.ocp.count()}

    # cold from the default guess: the thesis's interpolation without perturbation
    problem_nn = PlanningProblem(proto.robot, proto.task,
                                 dataclasses.replace(solver_cfg, noise=0.0, restarts=1))
    cold = problem_nn.plan(seed=0)
    row["cold"] = (cold.status, cold.solver["solve_time_s"], cold.solver["iterations"])

    # multi-start over seeds, exact Hessian
    results = []
    ref = problem.plan(seed=0) if seeds == 0 else None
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

    row["warm"] = warm_resolves(problem, ref) if ref is not None else {}

    # limited-memory BFGS on the first seeds, same problem, same guesses
    lb = []
    for seed in range(lbfgs_seeds):
        plan = problem.plan(seed=seed, hessian="limited-memory")
        lb.append((plan.usable, plan.solver["solve_time_s"], plan.solver["iterations"]))
    row["lbfgs"] = lb
    row["exact_same_seeds"] = results[:lbfgs_seeds]
    return row


SHIFTS = (-0.05, -0.03, -0.01, 0.01, 0.03, 0.05)


def warm_resolves(problem: PlanningProblem, ref, repeats: int = 3) -> dict[str, list[tuple]]:
    """Re-solve ``ref`` with its target moved along the push by each of SHIFTS.

    Side by side from the same primal-dual start: the contact-mode branch NLP (the default warm
    attempt, planners.modes) and the relaxed MPCC at the final ε; and ``plan(warm=ref)`` end to
    end, which falls back to cold restarts when the warm answer lands more than
    ``land_tolerance`` from the request.  Time = median of ``repeats`` runs.
    Rows: (usable, median s, iterations, miss m, objective, attempts).
    """
    from planners.strategy.homotopy import homotopy
    out: dict[str, list[tuple]] = {"branch NLP (warm attempt)": [], "relaxed MPCC, final ε": [],
                                   "plan(warm=…) end to end": []}
    x0 = problem.stages_from_plan(ref).ravel()
    lam = (ref.warm_start["lam_x"], ref.warm_start["lam_g"])
    lbx, ubx = (a.ravel() for a in problem.task.variable_bounds(problem.ocp.N))
    strategies = {
        "branch NLP (warm attempt)": lambda p: branch_solve(problem.planner, x0, p, lbx, ubx, *lam),
        "relaxed MPCC, final ε": lambda p: homotopy(problem.planner, x0, p, lbx, ubx,
                                                      problem.solver_cfg.schedule[-1:], *lam),
    }
    for shift in SHIFTS:
        target = (ref.target[0], ref.target[1] + shift)
        values = problem.task.parameter_values(target_x=target[0], target_y=target[1])
        p = problem.task.params.vector(values)
        for label, run in strategies.items():
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                r = run(p)
                times.append(time.perf_counter() - t0)
            ok = r.success and residuals_ok(problem._residuals(r.x, p, lbx, ubx), True)
            out[label].append((ok, med(times), r.iterations, problem._miss(r.x, p, values),
                               problem.ocp.objective(r.x, p), 1))
        times = []
        for _ in range(repeats):
            w = problem.plan(warm=ref, target=target)
            times.append(w.solver["solve_time_s"])
            if len(w.solver["attempts"]) > 1:
                break                                   # a cold restart: seconds, once is enough
        out["plan(warm=…) end to end"].append((
            w.usable, med(times), w.solver["iterations"],
            float(np.linalg.norm(w.final_object_position - np.asarray(target))),
            w.solver["objective"], len(w.solver["attempts"])))
        b, m, e = (out[k][-1] for k in out)
        print(f"  {problem.source} warm shift {shift * 100:+.0f} cm: branch {b[1]:.2f} s {b[2]} it, "
              f"MPCC {m[1]:.2f} s {m[2]} it, plan() {e[1]:.2f} s ({e[5]} attempt(s), "
              f"miss {e[3] * 100:.1f} cm)", file=sys.stderr, flush=True)
    return out


def perturbations(task) -> list[tuple[str, dict]]:
    """The warm benchmark set: target −5…+5 cm along the push, mass ±10 %, μ_s ±0.02,
    block size ±2 cm (every side)."""
    v = task.parameter_values()
    out = [(f"target {s * 100:+.0f} cm", {"target_y": v["target_y"] + s}) for s in SHIFTS]
    out += [(f"mass {f:+.0%}", {"mass": v["mass"] * (1 + f)}) for f in (-0.1, 0.1)]
    out += [(f"mu_s {d:+.2f}", {"mu_s": v["mu_s"] + d}) for d in (-0.02, 0.02)]
    out += [(f"size {d * 100:+.0f} cm", {k: v[k] + d for k in ("length", "width", "height")})
            for d in (-0.02, 0.02)]
    return out


def method_runs(problem: PlanningProblem, ref, repeats: int = 1) -> dict[str, list[dict]]:
    """Each method's branch re-solve from ``ref`` on every perturbation, same start, same NLP.
    Success: solver success and every residual ≤ 1e-6; time: median of ``repeats``."""

    x0 = problem.stages_from_plan(ref).ravel()
    lam = (ref.warm_start["lam_x"], ref.warm_start["lam_g"])
    lbx, ubx = (a.ravel() for a in problem.task.variable_bounds(problem.ocp.N))
    out: dict[str, list[dict]] = {m: [] for m in METHODS}
    for label, over in perturbations(problem.task):
        values = problem.task.parameter_values(**over)
        p = problem.task.params.vector(values)
        for method in METHODS:
            times = []
            for _ in range(repeats if method == "ipopt" else 1):
                t0 = time.perf_counter()
                r = branch_solve(problem.planner, x0, p, lbx, ubx, *lam, method=method)
                times.append(time.perf_counter() - t0)
            res = problem._residuals(r.x, p, lbx, ubx)
            ev = sum(h.get("eval_s", 0.0) for h in r.history)
            out[method].append({
                "case": label, "ok": r.success and residuals_ok(res, True), "time": med(times),
                "it": r.iterations, "eval_s": ev, "solver_s": r.solve_time_s - ev,
                "res": max(res["dynamics"], res["complementarity"], res["restitution"],
                           res["friction"], res["other"], res["bounds"], -res["min_gap"]),
                "obj": problem.ocp.objective(r.x, p)})
            w = out[method][-1]
            print(f"  {problem.source} {label} {method}: {'ok' if w['ok'] else 'FAILED'} "
                  f"{w['time']:.2f} s {w['it']} it res {w['res']:.1e}", file=sys.stderr, flush=True)
    return out


def pct(xs, q):
    return float(np.percentile(xs, q)) if xs else float("nan")


def methods_table(rows) -> None:
    print("\n| exp | method | start | success | median it | median s | p90 s | eval ms/it | "
          "solver ms/it (linear algebra + rest; sqp: HPIPM QPs) | max residual | objective vs IPOPT (max rel.) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        cold = r["cold"]
        print(f"| {r['name']} | ipopt + homotopy | cold, {len(cold)} seeds | "
              f"{sum(c['ok'] for c in cold)}/{len(cold)} | {med([c['it'] for c in cold]):.0f} | "
              f"{med([c['time'] for c in cold]):.2f} | {pct([c['time'] for c in cold], 90):.2f} | "
              f"— | — | {max(c['res'] for c in cold):.1e} | — |")
        ref = r["methods"]["ipopt"]
        for method, runs in r["methods"].items():
            it = sum(w["it"] for w in runs) or 1
            rel = max(abs(w["obj"] - i["obj"]) / abs(i["obj"]) for w, i in zip(runs, ref))
            print(f"| {r['name']} | {method} | warm, {len(runs)} perturbations | "
                  f"{sum(w['ok'] for w in runs)}/{len(runs)} | {med([w['it'] for w in runs]):.0f} | "
                  f"{med([w['time'] for w in runs]):.3f} | {pct([w['time'] for w in runs], 90):.3f} | "
                  f"{1e3 * sum(w['eval_s'] for w in runs) / it:.2f} | "
                  f"{1e3 * sum(w['solver_s'] for w in runs) / it:.2f} | "
                  f"{max(w['res'] for w in runs):.1e} | "
                  f"{'—' if method == 'ipopt' else f'{rel:.1e}'} |")


def methods_bench(names, seeds: int, max_iter: int) -> None:
    rows = []
    for n in names:
        proto = P.load(REPO / "protocols" / f"{n}.yaml")
        t0 = time.perf_counter()
        problem = PlanningProblem(proto.robot, proto.task,
                                  dataclasses.replace(proto.solver, time_budget_s=30.0), source=n)
        build = time.perf_counter() - t0
        cold, ref = [], None
        for seed in range(seeds):
            plan = problem.plan(seed=seed)
            r = plan.residuals
            cold.append({"ok": plan.usable, "time": plan.solver["solve_time_s"],
                         "it": plan.solver["iterations"],
                         "res": max(r["dynamics"], r["complementarity"], r["restitution"],
                                    r["friction"], -r["min_gap"])})
            ref = ref or (plan if plan.usable else None)
            print(f"  {n} cold seed {seed}: {plan.status} {plan.solver['solve_time_s']:.1f} s",
                  file=sys.stderr, flush=True)
        warm = PlanningProblem(proto.robot, proto.task,
                               dataclasses.replace(proto.solver, max_iter=max_iter), source=n)
        rows.append({"name": n, "build_s": build, "cold": cold,
                     "cached": warm.planner.cached_structure,
                     "methods": method_runs(warm, ref) if ref is not None else {}})
    for r in rows:
        print(f"{r['name']}: build {r['build_s']:.1f} s (structure cached for the second "
              f"problem: {r['cached']})")
    methods_table(rows)


def parse_settings(variant: str) -> dict:
    """"NAME=VALUE[,NAME=VALUE…]" as SolverSettings overrides (numbers where they parse)."""
    from planners.backends.base import SolverSettings
    fields = {f.name for f in dataclasses.fields(SolverSettings)}
    out = {}
    for pair in variant.split(","):
        name, sep, value = pair.partition("=")
        if not sep or name not in fields:
            raise ValueError(f"'{pair}': expected NAME=VALUE with NAME one of {sorted(fields)}")
        for kind in (int, float, str):
            try:
                out[name] = kind(value)
                break
            except ValueError:
                continue
    return out


def settings_cases(task) -> list[tuple[str, dict]]:
    """perturbations() and the target moved ±1, ±2 cm (the set of bench_tasks.py)."""
    v = task.parameter_values()
    return perturbations(task) + [(f"target {s * 100:+.0f} cm", {"target_y": v["target_y"] + s})
                                  for s in (-0.02, 0.02)]


def settings_runs(problem: PlanningProblem, ref, variants: list[dict], repeats: int
                  ) -> dict[str, list[dict]]:
    """IPOPT's branch re-solve (branch_solve) from ``ref`` on every settings_cases() case with
    the problem's settings and with each of ``variants`` (overrides), same start, same NLP and
    compiled stage functions, alternating case by case; time = median of ``repeats`` runs."""

    planners = {"defaults": problem.planner}
    for over in variants:
        label = ", ".join(f"{k}={v}" for k, v in over.items())
        planners[label] = Planner(problem.ocp,
                                    dataclasses.replace(problem.planner.settings, **over))
    x0 = problem.stages_from_plan(ref).ravel()
    lam = (ref.warm_start["lam_x"], ref.warm_start["lam_g"])
    lbx, ubx = (a.ravel() for a in problem.task.variable_bounds(problem.ocp.N))
    out: dict[str, list[dict]] = {k: [] for k in planners}
    for case, over in settings_cases(problem.task):
        p = problem.task.params.vector(problem.task.parameter_values(**over))
        for name, planner in planners.items():
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                r = branch_solve(planner, x0, p, lbx, ubx, *lam)
                times.append(time.perf_counter() - t0)
            res = problem._residuals(r.x, p, lbx, ubx)
            ev = sum(h.get("eval_s", 0.0) for h in r.history)
            out[name].append({
                "case": case, "ok": r.success and residuals_ok(res, True), "time": med(times),
                "it": r.iterations, "rounds": [h["iterations"] for h in r.history],
                "eval_s": ev, "solver_s": r.solve_time_s - ev,
                "res": max(v for k, v in res.items() if k != "min_gap"),
                "obj": problem.ocp.objective(r.x, p)})
            w = out[name][-1]
            print(f"  {problem.source} {case} [{name}]: {'ok' if w['ok'] else 'FAILED'} "
                  f"{w['time'] * 1e3:.0f} ms {w['it']} it {w['rounds']} res {w['res']:.1e} "
                  f"objective {w['obj']:.6f}", file=sys.stderr, flush=True)
    return out


def settings_table(rows) -> None:
    print("\n| exp | cases | settings | solved | median ms | p90 ms | median / defaults' | "
          "median it (range) | eval ms/it | solver ms/it | max residual | objective vs defaults "
          "(max rel., both solved) | cases with objective off by > 1e-4 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        for subset, keep in (("all 14", lambda c: True),
                             ("target ±1, ±2 cm", lambda c: c in ("target -1 cm", "target +1 cm",
                                                                 "target -2 cm", "target +2 cm"))):
            runs_of = {k: [w for w in v if keep(w["case"])] for k, v in r["settings"].items()}
            base = runs_of["defaults"]
            for name, runs in runs_of.items():
                it = sum(w["it"] for w in runs) or 1
                both = [(w, b) for w, b in zip(runs, base) if w["ok"] and b["ok"]]
                rel = max((abs(w["obj"] - b["obj"]) / abs(b["obj"]) for w, b in both), default=0.0)
                moved = sum(abs(w["obj"] - b["obj"]) > 1e-4 * abs(b["obj"]) for w, b in both)
                ts = [w["time"] * 1e3 for w in runs]
                its = [w["it"] for w in runs]
                print(f"| {r['name']} | {subset} | {name} | {sum(w['ok'] for w in runs)}/{len(runs)} | "
                      f"{med(ts):.0f} | {pct(ts, 90):.0f} | "
                      f"{med(ts) / med([w['time'] * 1e3 for w in base]):.2f} | "
                      f"{med(its):.0f} ({min(its)}–{max(its)}) | "
                      f"{1e3 * sum(w['eval_s'] for w in runs) / it:.2f} | "
                      f"{1e3 * sum(w['solver_s'] for w in runs) / it:.2f} | "
                      f"{max(w['res'] for w in runs):.1e} | "
                      f"{'—' if name == 'defaults' else f'{rel:.1e}'} | "
                      f"{'—' if name == 'defaults' else moved} |")


def settings_bench(names, variants: list[dict], repeats: int, max_iter: int) -> None:
    rows = []
    for n in names:
        proto = P.load(REPO / "protocols" / f"{n}.yaml")
        cold = PlanningProblem(proto.robot, proto.task,
                               dataclasses.replace(proto.solver, time_budget_s=60.0), source=n)
        ref = next((pl for pl in (cold.plan(seed=s) for s in range(3)) if pl.usable), None)
        if ref is None:
            print(f"  {n}: no usable cold plan in 3 seeds", file=sys.stderr)
            continue
        warm = PlanningProblem(proto.robot, proto.task,
                               dataclasses.replace(proto.solver, max_iter=max_iter), source=n)
        rows.append({"name": n, "settings": settings_runs(warm, ref, variants, repeats)})
    settings_table(rows)


def warm_table(rows) -> None:
    print("\nWarm re-solve from the seed-0 plan with the target moved by "
          f"{', '.join(f'{s * 100:+.0f}' for s in SHIFTS)} cm along the push "
          "(time: median of 3 runs per shift):\n")
    print("| exp | strategy | usable | median s | max s | median it | max it | max miss cm | "
          "cold restarts | objective vs relaxed MPCC |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        mpcc = [w[4] for w in r["warm"].get("relaxed MPCC, final ε", [])]
        for label, runs in r["warm"].items():
            if not runs:
                continue
            rel = max(abs(w[4] - m) / abs(m) for w, m in zip(runs, mpcc))
            print(f"| {r['name']} | {label} | {sum(w[0] for w in runs)}/{len(runs)} | "
                  f"{med([w[1] for w in runs]):.2f} | {max(w[1] for w in runs):.2f} | "
                  f"{med([w[2] for w in runs]):.0f} | {max(w[2] for w in runs)} | "
                  f"{max(w[3] for w in runs) * 100:.1f} | "
                  f"{sum(w[5] > 1 for w in runs)} | "
                  f"{'—' if label.startswith('relaxed') else f'max rel. diff {rel:.1e}'} |")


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
    funcs = compile_funcs(plain).functions if compiled else plain
    nlp, derivs = ocp.nlp(funcs, plain)
    return ca.nlpsol("c", "ipopt", nlp, {**base, **derivs, "calc_lam_p": False})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--lbfgs-seeds", type=int, default=5)
    ap.add_argument("--only", nargs="*", default=["exp1", "exp2", "exp3"])
    ap.add_argument("--profile-iters", type=int, default=40)
    ap.add_argument("--methods", action="store_true",
                    help="methods side by side: cold seeds (--seeds) and the warm perturbation set")
    ap.add_argument("--max-iter", type=int, default=300,
                    help="--methods, --settings: iteration limit of each warm (branch) solve")
    ap.add_argument("--settings", nargs="+", metavar="NAME=VALUE[,NAME=VALUE]",
                    help="IPOPT's warm branch re-solve (planners.strategy.branch.branch_solve) with the "
                         "default SolverSettings and with each given set of overrides (one "
                         "argument each, e.g. branch_constr_viol_tol=1e-9,"
                         "branch_jacobian_regularization=1e-8, the earlier defaults), side by "
                         "side in one run, alternating case by case, from the first usable cold "
                         "plan of "
                         "seeds 0-2: the 12 perturbations of --methods plus the target -2/+2 cm; "
                         "--repeats runs per case, --max-iter per branch solve")
    ap.add_argument("--repeats", type=int, default=3,
                    help="--settings: runs per case and setting (the median is reported)")
    ap.add_argument("--warm-only", action="store_true",
                    help="only the warm re-solve comparison (one cold plan per experiment)")
    ap.add_argument("--tasks", action="store_true",
                    help="every task's protocol, cold and warm, beside the thesis's figures "
                         "(bench/bench_tasks.py; --seeds, default there 5)")
    args, rest = ap.parse_known_args()
    if args.tasks:
        import bench_tasks
        given = set(sys.argv)
        sys.argv = ([sys.argv[0]] + rest
                    + (["--seeds", str(args.seeds)] if "--seeds" in given else [])
                    + (["--only", ",".join(args.only)] if "--only" in given else []))
        bench_tasks.main()
        return
    if rest:
        ap.error(f"unrecognized arguments: {' '.join(rest)}")
    print(f"machine: {platform.processor() or platform.machine()}, {platform.system()}, "
          f"python {platform.python_version()}, casadi {ca.__version__}, "
          f"cores available {len(__import__('os').sched_getaffinity(0))}")
    if args.methods:
        methods_bench(args.only, args.seeds, args.max_iter)
        return
    if args.settings:
        try:
            variants = [parse_settings(v) for v in args.settings]
        except ValueError as exc:
            ap.error(str(exc))
        settings_bench(args.only, variants, args.repeats, args.max_iter)
        return
    if args.warm_only:
        rows = []
        for n in args.only:
            proto = P.load(REPO / "protocols" / f"{n}.yaml")
            problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=n)
            rows.append({"name": n, "warm": warm_resolves(problem, problem.plan(seed=0))})
        warm_table(rows)
        return
    rows = [experiment(n, args.seeds, args.lbfgs_seeds) for n in args.only]
    print("\n| exp | size (vars/eq/ineq) | build s | cold (default guess) | multi-start success | median s per seed | max s per seed | first attempt succeeds |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        s = r["size"]
        m = r["multi"]
        ok = [x for x in m if x[0]]
        print(f"| {r['name']} | {s['variables']}/{s['equalities']}/{s['inequalities']} | "
              f"{r['build_s']:.1f} | {r['cold'][0]}, {r['cold'][1]:.1f} s, {r['cold'][2]} it | "
              f"{len(ok)}/{len(m)} | {med([x[1] for x in m]):.1f} | "
              f"{max(x[1] for x in m):.1f} | {sum(x[4] for x in m)}/{len(m)} |")
    warm_table(rows)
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
