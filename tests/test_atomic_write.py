"""planners.atomic: concurrent writers of one path (plans, caches, summaries) never leave a
partial file and never share a temporary name."""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from planners import atomic
from planners.atomic import atomic_path, temporary_path, write_atomic

REPO = Path(__file__).resolve().parents[1]

# Each child saves a ~0.15 MB plan with its own tag many times to the same path, after the
# parent says go; it prints every temporary name it used.
CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[3])
    import planners.atomic as A
    from planners import plan as plan_file
    from test_plan_file import _toy_plan

    names = []
    orig = A.temporary_path
    def recording(path):
        t = orig(path)
        names.append(t.name)
        return t
    A.temporary_path = recording
    p = _toy_plan(N=1000)
    p.source["writer"] = sys.argv[2]
    print("READY", flush=True)
    sys.stdin.readline()
    for _ in range(25):
        plan_file.save(p, sys.argv[1])
    print("NAMES " + " ".join(names), flush=True)
""")


def test_two_processes_saving_one_plan_path(tmp_path):
    path = tmp_path / "same.plan.json"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, str(path), tag, str(REPO / "tests")],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                              cwd=str(REPO)) for tag in ("A", "B")]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "READY"
        for p in procs:  # release both at once
            p.stdin.write("go\n")
            p.stdin.flush()
        reads, writers = 0, set()
        while any(p.poll() is None for p in procs):
            if path.exists():
                doc = json.loads(path.read_text())   # a partial file would not parse
                assert len(doc["arrays"]["q"]) == 1000
                writers.add(doc["source"]["writer"])
                reads += 1
        outs = [p.communicate(timeout=60)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert [p.returncode for p in procs] == [0, 0]
    names = [line.split()[1:] for out in outs for line in out.splitlines()
             if line.startswith("NAMES")]
    assert [len(n) for n in names] == [25, 25]
    assert not set(names[0]) & set(names[1])           # never a shared temporary name
    assert len(set(names[0])) == 25                     # nor within one process
    assert all(f".{path.name}.{pid}." in n for pid, ns in zip([p.pid for p in procs], names)
               for n in ns)
    assert reads > 0 and writers <= {"A", "B"}
    assert json.loads(path.read_text())["source"]["writer"] in {"A", "B"}
    assert sorted(os.listdir(tmp_path)) == [path.name]  # no temporary file left behind


def test_failed_write_leaves_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "summary.json"
    write_atomic(path, '{"status": "running"}')
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_text('{"status": "compl')     # the writer dies half way
            raise RuntimeError("crash")
    assert path.read_text() == '{"status": "running"}'
    assert os.listdir(tmp_path) == ["summary.json"]


def test_temporary_names_are_unique_hidden_and_beside_the_target(tmp_path):
    names = {temporary_path(tmp_path / "x.plan.json") for _ in range(1000)}
    assert len(names) == 1000
    t = next(iter(names))
    assert t.parent == tmp_path and t.name.startswith(".x.plan.json.") and t.suffix == ".tmp"
    assert str(os.getpid()) in t.name


def test_run_summary_writes_atomically(tmp_path, monkeypatch):
    from lab.procedure.summary import RunSummary

    used = []
    orig = atomic.temporary_path
    monkeypatch.setattr(atomic, "temporary_path", lambda p: used.append(orig(p)) or used[-1])
    RunSummary(run_dir=str(tmp_path), protocol="exp2", rig="sim").write(tmp_path / "summary.json")
    assert len(used) == 1 and not used[0].exists()
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "running"
