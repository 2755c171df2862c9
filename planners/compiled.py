"""Per-stage derivative functions, generated as C once and cached, mapped over the stages.

Every constraint of stage k depends nonlinearly on z_k only (the next stage enters the
dynamics defect linearly), so the constraint Jacobian is block-bidiagonal with a constant
upper band and the Lagrangian Hessian is block-diagonal.  We therefore differentiate *one*
stage symbolically (SX), compile those few functions to C, and assemble the NLP's
``grad_f``, ``jac_g`` and ``hess_lag`` from mapped calls — instead of letting CasADi
differentiate N expanded copies (thesis' FORCES approach: derivatives per stage, §5.2).

The shared library is cached under ``$CIO_CACHE`` (default ``<repo>/.cache/casadi``) keyed by a
hash of the generated source, so a changed task or robot recompiles and nothing else does.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from planners.atomic import atomic_path
from planners.constants import REPO

def enabled() -> bool:
    """Compiled stage functions unless ``$CIO_COMPILE`` is 0 (then CasADi's own virtual
    machine evaluates them: slower, and another optimum can come out — issue 22's variation)."""
    return os.environ.get("CIO_COMPILE", "1").strip() not in ("0", "no", "false", "off")


NAMES = ("sg", "sjac", "sl", "sgl", "sh", "tg", "tjac", "tl", "tgl", "th")
#: libraries compiled by this process (a re-plan with a cached structure adds nothing here)
COMPILED: list[Path] = []


@dataclass
class StageLibrary:
    """The stage functions to call, where they live and whether this call compiled them."""

    functions: dict[str, ca.Function]
    path: Path | None            # None: interpreted (no C compiler)
    compiled_now: bool


def cache_dir() -> Path:
    return Path(os.environ.get("CIO_CACHE", REPO / ".cache" / "casadi"))


def stage_functions(stage_fn: ca.Function, terminal_fn: ca.Function) -> dict[str, ca.Function]:
    """SX functions of one stage and of the terminal stage, with their derivatives."""
    nz, npar = stage_fn.size1_in(0), stage_fn.size1_in(2)
    z, zn, p, sigma = ca.SX.sym("z", nz), ca.SX.sym("zn", nz), ca.SX.sym("p", npar), ca.SX.sym("sigma")
    g, l = stage_fn(z, zn, p)
    if ca.depends_on(ca.jacobian(g, zn), ca.vertcat(z, zn)):
        raise ValueError("stage constraints must depend on the next stage linearly")
    mu = ca.SX.sym("mu", g.numel())
    gT, lT = terminal_fn(z, p)
    muT = ca.SX.sym("muT", gT.numel())
    opts = {"cse": True}
    H = ca.triu(ca.hessian(sigma * l + ca.dot(mu, g), z)[0])
    HT = ca.triu(ca.hessian(sigma * lT + ca.dot(muT, gT), z)[0])
    return {
        "sg": ca.Function("sg", [z, zn, p], [g], opts),
        "sjac": ca.Function("sjac", [z, p], [ca.jacobian(g, z)], opts),
        "sl": ca.Function("sl", [z, p], [l], opts),
        "sgl": ca.Function("sgl", [z, p], [ca.gradient(l, z)], opts),
        "sh": ca.Function("sh", [z, p, sigma, mu], [H], opts),
        "tg": ca.Function("tg", [z, p], [gT], opts),
        "tjac": ca.Function("tjac", [z, p], [ca.jacobian(gT, z)], opts),
        "tl": ca.Function("tl", [z, p], [lT], opts),
        "tgl": ca.Function("tgl", [z, p], [ca.gradient(lT, z)], opts),
        "th": ca.Function("th", [z, p, sigma, muT], [HT], opts),
    }


def compiled(functions: dict[str, ca.Function], compiler: str = "gcc",
             flags: tuple[str, ...] = ("-O1",), log=print, jobs: int | None = None
             ) -> StageLibrary:
    """The same functions from a cached C shared library (compiled on first use).

    Each function is generated into its own C file and the files are compiled side by side
    (``jobs`` compilers, default one per core), then linked into one library: the build takes
    about as long as its largest function (the stage Hessian), not as long as all of them.
    Falls back to the SX virtual machine, with a warning, when no C compiler is available.
    """
    if shutil.which(compiler) is None:
        warnings.warn(f"no C compiler '{compiler}' found: NLP derivatives run interpreted (slow)")
        return StageLibrary(functions, None, False)
    with tempfile.TemporaryDirectory() as tmp:
        sources = []
        for name in NAMES:
            # CasADi prefixes a file's helpers with its name: the objects link without clashes
            cg = ca.CodeGenerator(f"cio_{name}.c", {"with_header": False})
            cg.add(functions[name])
            cg.generate(tmp + os.sep)
            sources.append(Path(tmp, f"cio_{name}.c"))
        src = b"".join(f.read_bytes() for f in sources)
        key = hashlib.sha256(src + compiler.encode() + " ".join(flags).encode()
                             + ca.__version__.encode()).hexdigest()[:16]
        lib = cache_dir() / f"cio_stage_{key}.so"
        built = not lib.exists()
        if built:
            lib.parent.mkdir(parents=True, exist_ok=True)
            log(f"compiling NLP derivatives ({len(src) / 1e6:.1f} MB of C, once per problem "
                f"structure) -> {lib}")
            objects = _compile_objects(compiler, flags, sources, jobs or os.cpu_count() or 1)
            with atomic_path(lib) as part:  # parallel builds never load a half-written .so
                subprocess.run([compiler, "-shared", *map(str, objects), "-o", str(part)],
                               check=True)
            COMPILED.append(lib)
    return StageLibrary({name: ca.external(name, str(lib)) for name in NAMES}, lib, built)


def _compile_objects(compiler: str, flags: tuple[str, ...], sources: list[Path],
                     jobs: int) -> list[Path]:
    """Every source to an object file, at most ``jobs`` compilers at a time, largest first."""
    def build(f: Path) -> Path:
        out = f.with_suffix(".o")
        subprocess.run([compiler, *flags, "-fPIC", "-c", str(f), "-o", str(out)], check=True)
        return out

    largest_first = sorted(sources, key=lambda f: f.stat().st_size, reverse=True)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        list(pool.map(build, largest_first))        # re-raises a compiler's failure
    return [f.with_suffix(".o") for f in sources]
