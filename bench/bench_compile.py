"""Build time of a new problem structure: the stage library compiled by one compiler at a time
against one per core (planners.compiled), side by side in one run.

    .venv/bin/python bench/bench_compile.py [--protocols exp2 ball] [--repeats 1]

Per protocol: the stage functions are generated once, then compiled into a fresh, empty cache
with ``jobs = 1`` and ``jobs = os.cpu_count()`` alternately (``--repeats`` times each); the
wall time of each build and the ratio serial / parallel are printed as a Markdown table.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lab.protocol import protocol as P             # noqa: E402
from planners import compiled as C                 # noqa: E402
from planners.problem import build_task, transcription  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def stage_functions(name: str) -> dict:
    """The stage functions planners.backends.nlp.Planner compiles for a protocol (no compile here)."""
    proto = P.load(REPO / "protocols" / f"{name}.yaml")
    _, task = build_task(proto.robot, proto.task, str(proto.path))
    ocp = transcription(task, proto.task)
    return C.stage_functions(ocp.stage_fn, ocp.terminal_fn)


def build_s(functions: dict, jobs: int) -> float:
    with tempfile.TemporaryDirectory() as cache:
        os.environ["CIO_CACHE"] = cache
        t0 = time.perf_counter()
        lib = C.compiled(functions, log=lambda _: None, jobs=jobs)
        dt = time.perf_counter() - t0
        assert lib.compiled_now
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocols", nargs="+", default=["exp2", "ball"])
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    cores = os.cpu_count() or 1
    print(f"# bench_compile: {platform.node()}, {cores} cores, load "
          f"{os.getloadavg()[0]:.2f}, gcc -O1")
    print("| protocol | C source MB | 1 compiler [s] | "
          f"{cores} compilers [s] | serial / parallel |")
    print("|---|---|---|---|---|")
    for name in args.protocols:
        funcs = stage_functions(name)
        serial, parallel = [], []
        for _ in range(args.repeats):      # alternated: a load change hits both alike
            serial.append(build_s(funcs, 1))
            parallel.append(build_s(funcs, cores))
        mb = _source_mb(funcs)
        s, p = float(np.median(serial)), float(np.median(parallel))
        print(f"| {name} | {mb:.1f} | {s:.1f} | {p:.1f} | {s / p:.2f} |", flush=True)
    print(f"# load at the end {os.getloadavg()[0]:.2f}")
    return 0


def _source_mb(funcs: dict) -> float:
    import casadi as ca
    with tempfile.TemporaryDirectory() as tmp:
        size = 0
        for name in C.NAMES:
            cg = ca.CodeGenerator(f"cio_{name}.c", {"with_header": False})
            cg.add(funcs[name])
            cg.generate(tmp + os.sep)
            size += Path(tmp, f"cio_{name}.c").stat().st_size
    return size / 1e6


if __name__ == "__main__":
    sys.exit(main())
