"""Nothing lost, nothing trusted (issue 24): a run folder has an owner, and a full disk is a stop.

* `lab report` / `lab recover` of a folder `lab run` is writing refuse (exit 2, naming the
  owner) or, with --read-only, change nothing; the run keeps every message it writes;
* runs started in the same second each get their own folder;
* a stale lock file (its process dead) blocks nothing;
* not enough space before a step, or ENOSPC during one, is a safe stop (exit 1, no traceback,
  summary.json in its reserve); `lab recover` on a full disk changes nothing (exit 2).
"""
import errno
import json
import os
import subprocess
import sys
import textwrap
import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from lab import cli
from lab.logs import ownership, recovery
from lab.logs import recorder as recorder_module
from lab.logs.recorder import Recorder, read_recording
from lab.procedure.summary import RESERVE_BYTES, RunSummary
from lab.system import disk

REPO = Path(__file__).resolve().parents[1]
RUN_STEPS = ["friction", "plan", {"execute": {"repetitions": 1}}]


def _protocol(tmp_path, steps, name="adv.yaml") -> Path:
    data = yaml.safe_load((REPO / "protocols" / "exp3.yaml").read_text())
    data["steps"] = steps
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _lab(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "lab.cli", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


#: `lab run` (its main()) that holds still at one control cycle of the execute step until the
#: file $ADV_GATE exists — between two cycles, where no wall-clock timeout of the simulated
#: F/T sensor is running (a SIGSTOP could land inside one and fail the sensor's 2 s wait)
PAUSING_RUN = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from lab import cli
    from lab.procedure import steps
    gate = Path(os.environ["ADV_GATE"])
    each = steps.Steps._each_cycle
    def pausing(self, step, i):
        if step == "execute" and i == 300 and not gate.with_suffix(".passed").exists():
            gate.with_suffix(".paused").touch()
            while not gate.exists():
                time.sleep(0.01)
            gate.with_suffix(".passed").touch()
        each(self, step, i)
    steps.Steps._each_cycle = pausing
    sys.exit(cli.main(sys.argv[1:]))
""")


def _start_run(protocol: Path, runs: Path, env_var: bool = False,
               gate: Path | None = None) -> subprocess.Popen:
    """`lab run` into ``runs`` (by --runs-dir, or by $LAB_RUNS_DIR); with ``gate``, one that
    holds still during execute until ``gate`` exists (:data:`PAUSING_RUN`)."""
    where = [] if env_var else ["--runs-dir", str(runs)]
    env = {**os.environ, **({"LAB_RUNS_DIR": str(runs)} if env_var else {}),
           **({"ADV_GATE": str(gate)} if gate else {})}
    lab = ["-c", PAUSING_RUN] if gate else ["-m", "lab.cli"]
    return subprocess.Popen([sys.executable, *lab, "run", str(protocol), "--quiet", *where],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def _snapshot(folder: Path) -> dict:
    """Every file under ``folder``: its bytes and mtime."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _counts(folder: Path) -> dict:
    """Messages of every MCAP in the folder, as a seeking reader counts them."""
    out = {}
    for p in sorted(folder.glob("*.mcap")):
        with open(p, "rb") as fh:
            out[p.name] = make_reader(fh).get_summary().statistics.message_count
    return out


def _wait_writing(proc, runs: Path, name: str, min_bytes: int, timeout=300) -> Path:
    """The run folder once its lock is held and ``name`` has ``min_bytes`` (bounded poll)."""
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        for d in runs.glob("*"):
            f = d / name
            if f.exists() and f.stat().st_size >= min_bytes and ownership.owner(d) is not None:
                return d
        time.sleep(0.02)
    proc.kill()
    pytest.fail(f"the run never wrote {name}: {proc.communicate(timeout=60)[1][-3000:]}")


def _finish(proc, timeout=600):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One `lab run` of the short protocol (one repetition), left alone."""
    tmp = tmp_path_factory.mktemp("reference")
    proto = _protocol(tmp, RUN_STEPS)
    r = _lab("run", proto, "--quiet", "--runs-dir", tmp / "runs")
    assert r.returncode == 0, r.stderr[-3000:]
    (folder,) = (tmp / "runs").iterdir()
    return proto, folder


# ------------------------------------------------------------------ a folder has an owner
@pytest.mark.slow
def test_a_run_in_progress_survives_report_and_recover_of_its_folder(tmp_path, reference):
    proto, ref = reference
    runs, gate = tmp_path / "runs", tmp_path / "gate"
    proc = _start_run(proto, runs, gate=gate)
    try:
        d = _wait_writing(proc, runs, "execute_rep01.mcap", 100_000)
        lock = json.loads((d / ownership.LOCK_NAME).read_text())
        assert lock["pid"] == proc.pid and lock["host"] and lock["since"]
        assert "run" in lock["command"]
        for cmd in ("report", "recover"):
            r = _lab(cmd, d)
            assert r.returncode == 2, (cmd, r.stderr)
            assert f"pid {proc.pid}" in r.stderr and lock["since"] in r.stderr, r.stderr
            assert "Traceback" not in r.stderr
        deadline = time.monotonic() + 300        # the run holds still while we compare
        while not gate.with_suffix(".paused").exists() and proc.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.02)
        assert gate.with_suffix(".paused").exists(), proc.communicate(timeout=60)[1][-3000:]
        try:
            assert ownership.owner(d).pid == proc.pid
            before = _snapshot(d)
            r = _lab("report", "--read-only", d, "--out", tmp_path / "ro-report")
            assert r.returncode == 0, r.stderr[-3000:]
            assert "being written by" in r.stderr and (tmp_path / "ro-report").is_dir()
            r = _lab("recover", "--read-only", d)
            assert r.returncode == 0 and "would be recovered" in r.stdout, r.stdout + r.stderr
            r = _lab("report", "--read-only", d, "--out", d / "report")
            assert r.returncode == 2 and "field '--out'" in r.stderr
            assert _snapshot(d) == before            # not a byte, not a time stamp changed
        finally:
            gate.touch()
        code, out, err = _finish(proc)
        assert code == 0, err[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert not list(d.glob("*.orig*")) and not (d / ownership.LOCK_NAME).exists()
    assert _counts(d) == _counts(ref) and _counts(d)   # every message it wrote, as alone
    doc = json.loads((d / "summary.json").read_text())
    assert doc["status"] == "completed" and len(doc["repetitions"]) == 1
    assert (d / "summary.json").stat().st_size >= RESERVE_BYTES


@pytest.mark.slow
def test_three_runs_in_the_same_second_each_get_a_folder(tmp_path, reference):
    proto, _ = reference
    runs = tmp_path / "runs"
    now = datetime.now(timezone.utc)
    for s in range(600):          # every name the next ten minutes could take is taken
        stamp = (now + timedelta(seconds=s)).strftime("%Y%m%dT%H%M%SZ")
        (runs / f"{stamp}-exp3").mkdir(parents=True)
    procs = [_start_run(proto, runs, env_var=(i == 2)) for i in range(3)]
    results = [_finish(p) for p in procs]
    folders = set()
    for code, out, err in results:
        assert code in (0, 1), err[-3000:]
        assert "Traceback" not in err
        line = next(x for x in err.splitlines() if " rig -> " in x)
        folders.add(Path(line.split(" rig -> ")[1]))
    assert len(folders) == 3
    for d in folders:
        assert d.name.rsplit("-", 1)[1].isdigit()               # a `-N` of its own
        doc = json.loads((d / "summary.json").read_text())
        assert doc["run_dir"] == str(d) and doc["status"] in ("completed", "disk_full")


def test_run_folders_are_created_exclusively(tmp_path):
    got, start = [], threading.Barrier(8)

    def make():
        start.wait()
        got.append(ownership.create_run_dir(tmp_path, "20250101T000000Z-exp3"))
    threads = [threading.Thread(target=make) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(got)) == 8 and {p.name for p in got} == {
        "20250101T000000Z-exp3", *(f"20250101T000000Z-exp3-{n}" for n in range(2, 9))}


LOCKER = textwrap.dedent("""
    import sys, time
    from lab.logs import ownership
    ownership.acquire(sys.argv[1], command="lab run (killed)")
    print("LOCKED", flush=True)
    time.sleep(600)
""")


def _killed_owner(folder: Path) -> int:
    """A process that takes the folder's lock and is SIGKILLed: its lock file stays."""
    proc = subprocess.Popen([sys.executable, "-c", LOCKER, str(folder)], cwd=REPO,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "LOCKED"
    assert ownership.owner(folder).pid == proc.pid
    proc.kill()
    proc.wait(timeout=30)
    proc.stdout.close()
    assert json.loads((folder / ownership.LOCK_NAME).read_text())["pid"] == proc.pid
    return proc.pid


def test_a_stale_lock_file_blocks_nothing(tmp_path):
    from test_recovery import _killed_run
    path, _ = _killed_run(tmp_path)
    _killed_owner(tmp_path)
    assert ownership.owner(tmp_path) is None              # the flock died with its process
    r = _lab("recover", tmp_path)
    assert r.returncode == 0 and "recovered" in r.stdout, r.stderr
    assert recovery.is_complete(path) and not (tmp_path / ownership.LOCK_NAME).exists()


@pytest.mark.slow
def test_a_stale_lock_file_does_not_block_report(tmp_path, reference):
    import shutil
    _, ref = reference
    d = tmp_path / ref.name
    shutil.copytree(ref, d)
    _killed_owner(d)
    r = _lab("report", d)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (d / "report" / "report.html").is_file() and not (d / ownership.LOCK_NAME).exists()


def test_readers_use_the_complete_file_of_a_recovery_made_while_writing(tmp_path, capsys):
    """A folder of before the lock: recovered while the writer still wrote, the complete file
    ended up as .orig.  Readers read it; `lab recover` puts it back under its name."""
    from test_recorder import _write_sample
    done = tmp_path / "complete.mcap"
    _write_sample(done, n=3000, chunk_size=4096)
    full = done.read_bytes()
    path = tmp_path / "execute_rep01.mcap"
    path.write_bytes(full[: len(full) // 2])               # what the writer had written then
    assert recovery.recover_file(path).status == "recovered"
    (tmp_path / "execute_rep01.mcap.orig").write_bytes(full)   # ... and what it finished
    done.unlink()
    assert recovery.best_file(path) == tmp_path / "execute_rep01.mcap.orig"
    assert cli.main(["recover", "--read-only", str(tmp_path)]) == 0
    assert "would be put back" in capsys.readouterr().out
    assert cli.main(["recover", str(tmp_path)]) == 0
    assert "put back" in capsys.readouterr().out
    assert path.read_bytes() == full and recovery.best_file(path) == path


# ------------------------------------------------------------------ a full disk is a stop
def test_not_enough_space_before_a_step_is_a_safe_stop(tmp_path, monkeypatch, capsys):
    path = _protocol(tmp_path, ["friction", "place_block"])
    monkeypatch.setattr(disk, "free_bytes", lambda p: 5_000_000)
    assert cli.main(["run", str(path), "--quiet", "--runs-dir", str(tmp_path / "runs")]) == 1
    err = capsys.readouterr().err
    assert "stopped: not enough free space for step 'place_block': 5.0 MB free" in err
    assert "the step writes up to" in err and "Traceback" not in err
    (d,) = (tmp_path / "runs").iterdir()
    doc = json.loads((d / "summary.json").read_text())
    assert doc["status"] == "disk_full" and "5.0 MB free" in doc["message"]
    assert doc["safe_state"].startswith("drives: none commanded")
    assert not list(d.glob("*.mcap"))


class _FillingFile:
    """A file whose disk fills after ``budget`` bytes (ENOSPC from then on)."""

    def __init__(self, fh, budget):
        self._fh, self._left = fh, budget

    def write(self, data):
        if len(data) > self._left:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._left -= len(data)
        return self._fh.write(data)

    def __getattr__(self, name):
        return getattr(self._fh, name)


def test_enospc_in_an_mcap_write_is_a_safe_stop(tmp_path, monkeypatch, capsys):
    path = _protocol(tmp_path, ["friction", "place_block"])
    real_open = open

    def filling_open(p, mode="r", *a, **kw):
        fh = real_open(p, mode, *a, **kw)
        return _FillingFile(fh, 400_000) if "w" in mode and str(p).endswith(".mcap") else fh
    monkeypatch.setattr(recorder_module, "open", filling_open, raising=False)
    assert cli.main(["run", str(path), "--quiet", "--runs-dir", str(tmp_path / "runs")]) == 1
    err = capsys.readouterr().err
    assert "stopped: no space left on device" in err and "Traceback" not in err
    (d,) = (tmp_path / "runs").iterdir()
    doc = json.loads((d / "summary.json").read_text())
    assert doc["status"] == "disk_full" and "place_block_rep01.mcap" in doc["message"]
    assert doc["safe_state"] == "drives: all drives damped and motor mode exited"
    assert not doc["traceback"]
    rec = read_recording(d / "place_block_rep01.mcap")        # what reached the disk reads
    assert not rec.complete and len(rec.messages) > 1000


def test_enospc_saving_the_plan_is_a_safe_stop(tmp_path, monkeypatch, capsys):
    from lab.procedure import steps
    path = _protocol(tmp_path, ["friction", "plan"])

    real = steps.plan_file.save

    def full(plan, where, *a, **k):                 # the run folder's disk only (not the cache)
        if Path(where).name != "plan.plan.json":
            return real(plan, where, *a, **k)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(where))
    monkeypatch.setattr(steps.plan_file, "save", full)
    assert cli.main(["run", str(path), "--quiet", "--runs-dir", str(tmp_path / "runs")]) == 1
    err = capsys.readouterr().err
    assert "stopped: no space left on device" in err and "plan.plan.json" in err
    assert "Traceback" not in err
    (d,) = (tmp_path / "runs").iterdir()
    doc = json.loads((d / "summary.json").read_text())
    assert doc["status"] == "disk_full" and doc["safe_state"].startswith("drives: none")


def test_a_failed_recorder_raises_once_then_drops(tmp_path, monkeypatch):
    real_open = open
    monkeypatch.setattr(recorder_module, "open", lambda p, m="r", *a, **k: _FillingFile(
        real_open(p, m, *a, **k), 20_000), raising=False)
    rec = Recorder(tmp_path / "a.mcap", chunk_size=4096)
    with pytest.raises(OSError) as exc:
        for k in range(10_000):
            rec.log_event("tick", f"message {k}", k)
    assert disk.no_space(exc.value) and exc.value.filename == str(tmp_path / "a.mcap")
    rec.log_event("after", "dropped", 1)                      # no raise: the safe stop logs
    rec.add_metadata("late", {"a": "b"})
    assert rec.messages_dropped == 1 and rec.error is not None
    with pytest.raises(OSError, match="No space left on device") as again:
        rec.check()
    assert again.value.filename == str(tmp_path / "a.mcap")
    rec.close()                                               # no raise either


def test_summary_json_fits_its_reserve_on_a_full_disk(tmp_path, monkeypatch):
    import planners.atomic
    path = tmp_path / "summary.json"
    s = RunSummary(str(tmp_path), "exp3", "sim")
    s.write(path)
    assert path.stat().st_size == RESERVE_BYTES and json.loads(path.read_text())["status"] \
        == "running"

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(planners.atomic, "write_atomic", full)
    s.status, s.message, s.safe_state = "disk_full", "no space left", "drives: damped"
    s.write(path)
    doc = json.loads(path.read_text())
    assert doc["status"] == "disk_full" and doc["safe_state"] == "drives: damped"
    s.repetitions = [{"repetition": i, "note": "x" * 200} for i in range(1000)]   # too big
    s.write(path)
    doc = json.loads(path.read_text())
    assert doc["status"] == "disk_full" and doc["repetitions_count"] == 1000 and doc["short"]
    assert path.stat().st_size == RESERVE_BYTES
    path.unlink()                                 # no reserve: the error is raised
    with pytest.raises(OSError):
        s.write(path)


def test_recover_on_a_full_disk_changes_nothing(tmp_path, monkeypatch, capsys):
    from test_recovery import _killed_run
    path, _ = _killed_run(tmp_path)
    before = _snapshot(tmp_path)
    monkeypatch.setattr(disk, "free_bytes", lambda p: 999)
    assert cli.main(["recover", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not enough free space to recover 1 file(s): 999 B free" in err
    assert _snapshot(tmp_path) == before
    monkeypatch.undo()

    def copy_then_full(src, out, counts):                   # the disk fills mid-rewrite
        out.write(b"\x89MCAP0\r\n" + b"x" * 1000)
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(recovery, "_copy", copy_then_full)
    assert cli.main(["recover", str(tmp_path)]) == 2
    assert "while rewriting it" in capsys.readouterr().err
    assert _snapshot(tmp_path) == before                    # original untouched, nothing left


@pytest.fixture
def small_disk(tmp_path):
    """A 64 MB tmpfs (root only)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _fill(mnt: Path) -> Path:
    filler = mnt / "filler"
    with open(filler, "wb", buffering=0) as fh:
        for block in (1 << 20, 4096, 1):
            try:
                while True:
                    fh.write(b"\0" * block)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
    return filler


@pytest.mark.slow
def test_a_disk_that_fills_during_a_run_is_a_safe_stop(tmp_path, small_disk, reference):
    proto, _ = reference
    runs = small_disk / "runs"
    proc = _start_run(proto, runs)
    try:
        d = _wait_writing(proc, runs, "execute_rep01.mcap", 200_000)
        filler = _fill(small_disk)                         # another writer takes the rest
        code, out, err = _finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert code == 1, err[-3000:]
    assert "stopped: no space left on device" in err and "Traceback" not in err
    doc = json.loads((d / "summary.json").read_text())     # the reserve held it
    assert doc["status"] == "disk_full" and "execute_rep01.mcap" in doc["message"]
    assert doc["safe_state"] == "drives: all drives damped and motor mode exited"
    rec = read_recording(d / "execute_rep01.mcap")
    assert not rec.complete and len(rec.messages) > 1000
    before = _snapshot(d)
    r = _lab("recover", d)                                # still full: nothing changes
    assert r.returncode == 2 and "not enough free space" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and _snapshot(d) == before
    filler.unlink()                                       # space again: the prefix is kept
    r = _lab("recover", d)
    assert r.returncode == 0 and "recovered" in r.stdout, r.stderr
    assert _counts(d)["execute_rep01.mcap"] >= len(rec.messages)


def test_report_read_only_out_inside_the_folder_is_bad_input(tmp_path, capsys):
    (tmp_path / "execute_rep01.mcap").write_bytes(b"")
    assert cli.main(["report", "--read-only", str(tmp_path), "--out",
                     str(tmp_path / "r")]) == 2
    assert "error: lab report: field '--out'" in capsys.readouterr().err


def test_a_folder_on_a_read_only_disk_is_read_not_locked(tmp_path, small_disk):
    from test_recovery import _killed_run
    d = small_disk / "run"
    d.mkdir()
    _killed_run(d)
    r = subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot remount read-only: {r.stderr!r}")
    before = _snapshot(d)
    r = _lab("recover", d)
    assert r.returncode == 2 and "read-only file system" in r.stderr, r.stderr
    r = _lab("report", d, "--out", tmp_path / "report")
    assert "read as it is, nothing recovered" in r.stderr and "Traceback" not in r.stderr
    assert _snapshot(d) == before
