"""The layout shows the architecture (issue 23): no import circle anywhere in the project (every
import counts, the ones inside functions too), lab/ in packages by capability whose
``__init__`` says what each holds, no package of lab/ imported back by one it uses, the
planner's problem free of its solve strategy and back ends, and no module over 500 lines."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("lab", "planners", "drivers", "calibration")
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    out = {}
    for top in PACKAGES:
        for path in sorted((REPO / top).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module an import of ``name`` loads (its longest known prefix)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def imports(module: str) -> set[str]:
    """Project modules ``module`` imports, anywhere in its text."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            # `from pkg import mod` imports the module pkg.mod when there is one
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                     for a in node.names]
        else:
            continue
        for n in names:
            target = _resolve(n)
            if target is not None and target != module:
                found.add(target)
    return found


GRAPH = {m: imports(m) for m in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    import sys
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(graph) + 100))
    try:
        for v in sorted(graph):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return out


def _package_of(module: str) -> str:
    """The unit whose imports must form no circle: a module's package, a subpackage counting
    as one unit (its own modules may use each other freely) — except that a module straight
    under a top-level package is its own unit."""
    parts = module.split(".")
    return ".".join(parts[:2])


def test_no_import_circle_between_modules():
    cycles = _cycles(GRAPH)
    assert not cycles, "import circles: " + "; ".join(" ↔ ".join(c) for c in cycles)


def test_no_import_circle_between_the_packages_of_lab():
    graph: dict[str, set[str]] = {}
    for m, targets in GRAPH.items():
        if m.startswith("lab."):
            graph.setdefault(_package_of(m), set()).update(
                _package_of(t) for t in targets if t.startswith("lab.") and
                _package_of(t) != _package_of(m))
    cycles = _cycles(graph)
    assert not cycles, "packages of lab/ that import each other: " + "; ".join(
        " ↔ ".join(c) for c in cycles)


def test_lab_is_packages_by_capability():
    loose = sorted(str(p.relative_to(REPO)) for p in (REPO / "lab").glob("*.py")
                   if p.name != "__init__.py")
    assert not loose, f"modules of lab/ outside a package: {loose}"
    for init in sorted((REPO / "lab").rglob("__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and len(doc) > 40, f"{init.relative_to(REPO)} says nothing of what it holds"


def test_the_problem_knows_nothing_of_how_it_is_solved():
    strategy = {m for m in MODULES if m.startswith(("planners.strategy", "planners.backends",
                                                    "planners.planning"))}
    assert strategy, "the strategy and back-end modules moved: update this test"
    reach, todo = set(), ["planners.problem"]
    while todo:                                  # everything the problem module loads
        for t in GRAPH[todo.pop()]:
            if t not in reach:
                reach.add(t)
                todo.append(t)
    assert not reach & strategy, sorted(reach & strategy)


@pytest.mark.parametrize("top", ["lab", "planners", "drivers"])
def test_no_module_over_500_lines(top):
    long = {str(p.relative_to(REPO)): n for p in (REPO / top).rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, long


def test_the_graph_sees_the_imports():
    """The check can fail: it finds imports at module level and inside functions."""
    assert "planners.plan" in GRAPH["lab.planning.plan_check"]          # module level
    assert "lab.sim.objects" in GRAPH["lab.planning.plan_check"]        # inside a function
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_symlink_and_no_ignored_path_is_tracked():
    """A committed link (a worktree's .cache → elsewhere) replaces the folder on every clone;
    nothing the .gitignore names belongs in the repository."""
    import subprocess
    root = Path(__file__).resolve().parent.parent
    r = subprocess.run(["git", "ls-files", "-s"], capture_output=True, text=True, cwd=root)
    if r.returncode != 0:
        pytest.skip("not a git checkout")
    links = [line.split("\t", 1)[1] for line in r.stdout.splitlines() if line.startswith("120000")]
    assert not links, links
    ignored = subprocess.run(["git", "ls-files", "-ci", "--exclude-standard"], capture_output=True,
                             text=True, cwd=root).stdout.split()
    assert not ignored, ignored
