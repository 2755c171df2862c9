"""The identify → re-plan loop against the run-to-run baseline (issue 25), on realities.

For every protocol × reality: ``lab run PROTOCOL --reality R --iterate K --json`` (iteration 0,
then K identify iterations and K run-to-run corrections on the same reality), one subprocess
each, ``--jobs`` at a time.  Realities: the shipped ``thesis_hardware`` and ``--draws`` drawn from
the issue's ranges (lab.sim.reality_draws.draw, seeded by ``--seed``; written next to the
results).  Prints the markdown table of bench/RESULTS.md and writes the JSON documents.

    python bench/bench_iterate.py --protocols exp1 exp2 exp3 --draws 3 --k 2 --jobs 2 \\
        --out /tmp/bench_iterate

``--fast`` runs each iteration with a one-rung time-scaling ladder [1.0] (the plan is still
tracked at k = 1 without the block first): the loop's numbers are those of the execute step.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def _protocol(name: str, out: Path, fast: bool) -> Path:
    path = REPO / "protocols" / f"{name}.yaml"
    if not fast:
        return path
    data = yaml.safe_load(path.read_text())
    steps = []
    for s in data.get("steps", []):
        if isinstance(s, dict) and "time_scaling" in s:
            s = {"time_scaling": {**s["time_scaling"], "ladder": [1.0]}}
        if s != "report":
            steps.append(s)
    data["steps"] = steps
    dest = out / f"{name}-fast.yaml"
    dest.write_text(yaml.safe_dump(data, sort_keys=False))
    return dest


def _realities(out: Path, draws: int, seed: int) -> dict[str, Path]:
    from lab.sim.reality_draws import draw
    found = {"thesis_hardware": REPO / "protocols" / "realities" / "thesis_hardware.yaml"}
    rng = np.random.default_rng(seed)
    for i in range(draws):
        path = out / f"draw{seed}-{i}.yaml"
        path.write_text(yaml.safe_dump(draw(rng, f"bench draw {i} of seed {seed}"),
                                       sort_keys=False))
        found[path.stem] = path
    return found


def _one(protocol: Path, reality: Path, k: int, runs: Path, dest: Path) -> dict:
    cmd = [sys.executable, "-m", "lab.cli", "run", str(protocol), "--reality", str(reality),
           "--iterate", str(k), "--json", "--quiet", "--runs-dir", str(runs)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, stdin=subprocess.DEVNULL)
    try:
        doc = json.loads(r.stdout)
    except json.JSONDecodeError:
        doc = {"error": r.stderr[-2000:]}
    doc["exit"] = r.returncode
    dest.write_text(json.dumps(doc, indent=1, default=float))  # each cell as it ends
    return doc


def _cell(e: dict | None) -> str:
    if not e or e.get("error_m", {}).get("mean") is None:
        return "—"
    return f"{e['inside']}/{e['repetitions']}, {e['error_m']['mean'] * 100:.1f} cm"


def table(results: dict) -> str:
    lines = ["| protocol | reality | iteration | identify + re-plan | run-to-run shift | "
             "μ_k used |", "|---|---|---|---|---|---|"]
    for (proto, real), doc in results.items():
        if "iterations" not in doc:
            lines.append(f"| {proto} | {real} | — | exit {doc['exit']} | | |")
            continue
        for it in doc["iterations"]:
            mu = (it.get("parameters") or {}).get("mu_k")
            lines.append(f"| {proto} | {real} | {it['iteration']} | {_cell(it)} | "
                         f"{_cell(it.get('baseline')) if it['iteration'] else '(same run)'} | "
                         f"{'—' if mu is None else f'{mu:.4f}'} |")
    return "\n".join(lines)


def truth(reality: Path, mu_s: float, physics_dt: float = 1e-3) -> dict:
    """μ_k and latency of a reality file (the real table's μ_s: the protocol's × mu_s_scale)."""
    r = yaml.safe_load(Path(reality).read_text()) or {}
    floor, drives = r.get("floor") or {}, r.get("drives") or {}
    mu = mu_s * float(floor.get("mu_s_scale", 1.0))
    return {"mu_k": mu * float(floor.get("mu_k_ratio", 1.0)),
            "latency_s": float(drives.get("latency_steps", 0)) * physics_dt}


def _ident(it: dict, name: str) -> float | None:
    e = (it.get("identified") or {}).get(name)
    return e.get("value") if isinstance(e, dict) else None


def full_table(cells: dict, realities: dict, mu_s: float = 0.13) -> str:
    """The RESULTS table: per protocol × reality × iteration both loops, and what
    identification found against the reality's values."""
    lines = ["| protocol | reality (μ_k, latency) | it. | identify + re-plan | run-to-run shift | "
             "identified μ_k, latency |", "|---|---|---|---|---|---|"]
    for (proto, real), doc in sorted(cells.items()):
        t = truth(realities[real], mu_s)
        head = f"{real} ({t['mu_k']:.4f}, {t['latency_s'] * 1e3:.0f} ms)"
        its = doc.get("iterations") or []
        if not its:
            lines.append(f"| {proto} | {head} | — | exit {doc.get('exit')}: "
                         f"{str(doc.get('error', ''))[-80:]} | | |")
        for it in its:
            mu, lat = _ident(it, "mu_k"), _ident(it, "latency_s")
            found = "—" if mu is None else (f"{mu:.4f} ({100 * (mu / t['mu_k'] - 1):+.1f} %), "
                                           f"{(lat or 0) * 1e3:.1f} ms")
            cell = _cell(it) if it.get("status") == "completed" else \
                f"{it.get('status')}: {str(it.get('message', ''))[:60]}"
            base = it.get("baseline")
            bcell = "(same run)" if not it["iteration"] else (
                "not run" if not base else _cell(base) if base.get("status", "completed")
                == "completed" else f"{base.get('status')}")
            lines.append(f"| {proto} | {head} | {it['iteration']} | {cell} | {bcell} | {found} |")
    return "\n".join(lines)


def _load(dirs: list[Path]) -> tuple[dict, dict]:
    cells, realities = {}, {"thesis_hardware": REPO / "protocols" / "realities" /
                            "thesis_hardware.yaml"}
    for d in dirs:
        for f in sorted(Path(d).glob("draw*.yaml")):
            realities[f.stem] = f
        for f in sorted(Path(d).glob("cell-*.json")):
            proto, real = f.stem[len("cell-"):].split("-", 1)
            doc = json.loads(f.read_text())
            if doc.get("iterations") or (proto, real) not in cells:
                cells[(proto, real)] = doc        # a later complete cell wins over a failed one
    return cells, realities


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--protocols", nargs="+", default=["exp1", "exp2", "exp3"])
    ap.add_argument("--draws", type=int, default=3)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--k", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_iterate"))
    ap.add_argument("--table", type=Path, nargs="+", metavar="DIR",
                    help="print the table of the cells saved in these folders, run nothing")
    a = ap.parse_args()
    if a.table:
        print(full_table(*_load(a.table)))
        return 0
    a.out.mkdir(parents=True, exist_ok=True)
    realities = _realities(a.out, a.draws, a.seed)
    jobs = {(p, r): (_protocol(p, a.out, a.fast), path) for p in a.protocols
            for r, path in realities.items()}
    with ThreadPoolExecutor(a.jobs) as pool:
        futures = {key: pool.submit(_one, proto, real, a.k, a.out / "runs",
                                   a.out / f"cell-{key[0]}-{key[1]}.json")
                   for key, (proto, real) in jobs.items()}
        results = {key: f.result() for key, f in futures.items()}
    (a.out / "results.json").write_text(json.dumps({f"{p}|{r}": d for (p, r), d in
                                                    results.items()}, indent=1, default=float))
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
