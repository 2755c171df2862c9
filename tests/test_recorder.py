"""lab.logs.recorder: MCAP round trip, truncation tolerance, SIGKILLed writer, bus logging."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from datetime import datetime, timezone
from pathlib import Path

import pytest
from mcap.reader import make_reader

from drivers.drive_bus import DriveBus
from drivers.emulators import EmulatedRig, FaultMode
from drivers.faults import WatchdogFault
from drivers.joint_command import JointCommand
from drivers.plant import IdealJointPlant
from drivers.testing import example_config
from lab.control.clock import SimClock
from lab.logs.recorder import Recorder, read_messages, read_recording, run_file_path, stamp

REPO = Path(__file__).resolve().parents[1]


def _write_sample(path, n=200, **kw):
    t = [1_000_000_000]

    def clock():
        return t[0]

    with Recorder(path, time_ns=clock, **kw) as rec:
        rec.add_metadata("protocol", {"name": "exp2", "repetition": "3"})
        rec.add_attachment("plan.json", "application/json", b'{"knots": [1, 2, 3]}')
        for k in range(n):
            t[0] += 1_000_000
            rec.log_can_frame("tx", 1 + k % 5, bytes.fromhex("7fff7ff0000007ff"), t[0])
            rec.log_joint_states(["j1", "j2"], [0.1 * k, 0.2], [0.0, -1.0], [0.5, 0.25], t[0])
            rec.log_reference(["j1", "j2"], [0.1, 0.2], [0, 0], [50, 50], [1, 1], [0, 0.1], t[0])
            rec.log_wrench(t[0], [1, 2, 3, 0.1, 0.2, 0.3], rdt_sequence=k + 1)
        rec.log_event("armed", "motor mode entered", t[0])
    return n


def test_round_trip_complete_file(tmp_path):
    p = tmp_path / "run.mcap"
    n = _write_sample(p, chunk_size=2048)
    rc = read_recording(p)
    assert rc.complete
    topics = [m[0] for m in rc.messages]
    assert topics.count("/can/tx") == n and topics.count("/joint_states") == n
    assert topics.count("/ft/wrench") == n and topics[-1] == "/events"
    times = [m[1] for m in rc.messages]
    assert times == sorted(times) and times[0] == 1_001_000_000
    tx = next(m for m in rc.messages if m[0] == "/can/tx")[2]
    assert tx == {"timestamp": {"sec": 1, "nsec": 1_000_000}, "direction": "tx", "id": 1,
                  "dlc": 8, "data": "7fff7ff0000007ff"}
    js = [m[2] for m in rc.messages if m[0] == "/joint_states"][7]
    assert js["joints"][0] == {"name": "j1", "position": pytest.approx(0.7), "velocity": 0.0,
                               "effort": 0.5}
    ev = rc.messages[-1][2]
    assert ev["kind"] == "armed" and ev["level"] == 2 and ev["message"] == "motor mode entered"
    assert rc.metadata["protocol"] == {"name": "exp2", "repetition": "3"}
    assert "recording" in rc.metadata
    assert rc.attachments["plan.json"] == ("application/json", b'{"knots": [1, 2, 3]}')
    # a standard (seeking) MCAP reader agrees, and sees JSON-schema channels
    with open(p, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(rc.messages)
        assert summary.statistics.chunk_count > 3  # written incrementally in small chunks
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas["foxglove.JointStates"].encoding == "jsonschema"
        json.loads(schemas["foxglove.JointStates"].data)
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}


def test_truncated_file_reads_a_prefix_at_any_cut(tmp_path):
    p = tmp_path / "full.mcap"
    _write_sample(p, n=60, chunk_size=1 << 20, flush_every=25)
    data = p.read_bytes()
    full = list(read_messages(p))
    cut = tmp_path / "cut.mcap"
    counts = []
    for off in list(range(0, len(data), max(1, len(data) // 250))) + [len(data) - 1]:
        cut.write_bytes(data[:off])
        got = list(read_messages(cut))
        assert got == full[: len(got)]
        counts.append(len(got))
    assert counts == sorted(counts)          # more bytes never yield fewer messages
    assert counts[-1] == len(full)           # footer missing only: all chunks are intact
    assert len(set(counts)) > 5              # really chunk by chunk
    assert not read_recording(cut).complete


def test_not_an_mcap_and_empty(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, not mcap")
    with pytest.raises(ValueError, match="not an MCAP"):
        list(read_messages(bad))
    empty = tmp_path / "e.mcap"
    empty.write_bytes(b"")
    assert list(read_messages(empty)) == []


CHILD = textwrap.dedent("""
    import sys
    from lab.logs.recorder import Recorder
    rec = Recorder(sys.argv[1], chunk_size=4096)
    seen = 0
    k = 0
    while True:
        rec.log("/joint_states", {"timestamp": {"sec": 0, "nsec": k}, "joints": [
            {"name": "j1", "position": k * 1e-3, "velocity": 1.0, "effort": -float(k)}]}, k + 1)
        k += 1
        if rec.chunks_written != seen:
            seen = rec.chunks_written
            print(f"CHUNK {seen} {rec.messages_flushed}", flush=True)
""")


def sigkill_writer(child: str, path, chunks: int = 4) -> int:
    """Run ``child`` (a script printing ``CHUNK <chunks> <messages flushed>`` lines) on
    ``path``, SIGKILL it once it reports ``chunks`` chunks; returns the messages flushed."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", child, str(path)], stdout=subprocess.PIPE,
                            text=True, env=env, cwd=str(REPO))
    flushed = 0
    try:
        for line in proc.stdout:  # wait for the child's own report, never sleep
            _, done, flushed = line.split()
            if int(done) >= chunks:
                break
        else:
            pytest.fail(f"child ended early with {proc.wait()}")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    return int(flushed)


def test_sigkilled_recorder_leaves_readable_file(tmp_path):
    p = tmp_path / "killed.mcap"
    flushed = sigkill_writer(CHILD, p)
    rc = read_recording(p)
    assert not rc.complete                            # no footer: it really died
    msgs = rc.messages
    assert len(msgs) >= flushed > 0                   # everything reported flushed is there
    ks = [m[2]["timestamp"]["nsec"] for m in msgs]
    assert ks == list(range(len(msgs)))               # intact, ordered, no gaps
    assert [m[1] for m in msgs] == [k + 1 for k in ks]
    assert all(m[0] == "/joint_states" for m in msgs)
    assert msgs[-1][2]["joints"][0]["effort"] == -float(len(msgs) - 1)


def test_drive_bus_logs_frames_states_and_fault_events(tmp_path):
    cfg = example_config(3, watchdog_cycles=2)
    plant = IdealJointPlant(3)
    clock = SimClock()
    rig = EmulatedRig.from_config(plant, cfg, clock=clock)
    path = run_file_path(tmp_path, "exp2", repetition=1,
                         when=datetime(2026, 1, 2, 3, 4, 5, tzinfo=timezone.utc))
    assert path.name == "exp2_rep001_20260102T030405000000Z.mcap"
    rec = Recorder(path, time_ns=clock.now_ns)
    bus = DriveBus(cfg, on_sent=rig.on_sent, time_ns=clock.now_ns, recorder=rec)
    rec.add_metadata("drives", {d.name: str(d.can_id) for d in cfg.drives})
    try:
        bus.configure()
        bus.arm()
        for _ in range(10):
            bus.cycle([JointCommand(0.1, 0.0, 20.0, 1.0, 0.0)] * 3)
        rig.emulator(2).inject(FaultMode.SILENT)
        with pytest.raises(WatchdogFault):
            for _ in range(5):
                bus.cycle([JointCommand(0.1, 0.0, 20.0, 1.0, 0.0)] * 3)
    finally:
        bus.close()
        rig.close()
        rec.close()
    msgs = list(read_messages(path))
    by = {}
    for topic, t, m in msgs:
        by.setdefault(topic, []).append((t, m))
    assert len(by["/can/tx"]) == bus.stats.frames.sent
    assert len(by["/can/rx"]) == bus.stats.frames.received
    kinds = [m["kind"] for _, m in by["/events"]]
    assert kinds == ["configured", "armed", "watchdog"]
    fault = by["/events"][-1][1]
    assert fault["drive"] == "j2" and fault["level"] == 4
    # the last frames are the safe sequence: exit motor mode to every drive
    assert [m["data"] for _, m in by["/can/tx"][-3:]] == ["fffffffffffffffd"] * 3
    refs = by["/controller/reference"]
    assert len(refs) == 10 + 2 and refs[0][1]["joints"][0]["kp"] == 20.0
    js = by["/joint_states"][-1][1]
    assert [j["name"] for j in js["joints"]] == ["j1", "j2", "j3"]
    assert js["timestamp"] == stamp(by["/joint_states"][-1][0])


def test_ft_samples_logged_from_reader_thread(tmp_path):
    from drivers.ati_emulator import AtiEmulator
    from drivers.ati_netft import NetFT

    path = tmp_path / "ft.mcap"
    rec = Recorder(path)
    emu = AtiEmulator(lambda: [0.0, 0.0, 5.0, 0.0, 0.0, 0.5])
    ft = NetFT(*emu.address, on_sample=rec.log_ft_sample)
    try:
        ft.start()
        assert emu.wait_streaming(True)
        emu.emit(30)
        assert ft.wait_for_samples(30)
    finally:
        ft.stop()
        emu.close()
        rec.close()
    w = [m for t, _, m in read_messages(path) if t == "/ft/wrench"]
    assert [m["rdt_sequence"] for m in w] == list(range(1, 31))
    assert w[0]["force"] == {"x": 0.0, "y": 0.0, "z": 5.0} and w[0]["torque"]["z"] == 0.5


def test_direct_message_path_writes_what_the_public_writer_writes(tmp_path):
    """The recorder packs message records straight into mcap's open chunk (speed); the file must
    read back, with mcap's own indexed reader, exactly as one written through the public
    ``add_message`` — messages, times, sequence numbers, per-channel counts and time range."""
    from mcap.reader import make_reader

    def write(path, fast: bool):
        rec = Recorder(path, chunk_size=4096, time_ns=lambda: 0)
        assert rec._sink.fast                     # the installed mcap has what the path needs
        rec._sink.fast = fast
        for i in range(500):                      # several chunks, two topics
            t = 1_000_000 * (i ^ 1) + 7           # pairs swapped: not in time order
            rec.log_joint_states(("a", "b"), (0.1 * i, -0.2), (0.0, 1.0), (0.5, 0.25), t)
            rec.log_event("tick", f"message {i}", t + 1)
        rec.close()
        with open(path, "rb") as fh:
            r = make_reader(fh)
            summary = r.get_summary()
            msgs = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                    for _, ch, m in r.iter_messages(log_time_order=False)]
        st = summary.statistics
        counts = {summary.channels[c].topic: n for c, n in st.channel_message_counts.items()}
        return msgs, (st.message_count, st.message_start_time, st.message_end_time, counts), \
            len(summary.chunk_indexes)

    fast = write(tmp_path / "fast.mcap", True)
    public = write(tmp_path / "public.mcap", False)
    assert fast[0] == public[0] and len(fast[0]) == 1000
    assert fast[1] == public[1] and fast[2] == public[2] > 1


def test_deferred_messages_are_written_in_order_when_asked_and_at_close(tmp_path):
    """A live loop queues its per-cycle messages (defer) and encodes them after its send: the
    file then holds exactly what an undeferred recorder writes, in the same order."""
    plain, deferred = tmp_path / "plain.mcap", tmp_path / "deferred.mcap"
    _write_sample(plain, n=30)
    t = [1_000_000_000]
    rec = Recorder(deferred, time_ns=lambda: t[0])
    rec.add_metadata("protocol", {"name": "exp2", "repetition": "3"})
    rec.add_attachment("plan.json", "application/json", b'{"knots": [1, 2, 3]}')
    rec.defer(True)
    for k in range(30):
        t[0] += 1_000_000
        before = rec.messages_written
        rec.log_can_frame("tx", 1 + k % 5, bytes.fromhex("7fff7ff0000007ff"), t[0])
        rec.log_joint_states(["j1", "j2"], [0.1 * k, 0.2], [0.0, -1.0], [0.5, 0.25], t[0])
        rec.log_reference(["j1", "j2"], [0.1, 0.2], [0, 0], [50, 50], [1, 1], [0, 0.1], t[0])
        rec.log_wrench(t[0], [1, 2, 3, 0.1, 0.2, 0.3], rdt_sequence=k + 1)
        assert rec.messages_written == before                # queued, nothing encoded
        if k % 2:
            assert rec.write_deferred() == 8                 # two cycles' four messages
    with pytest.raises(ValueError, match="direction"):
        rec.log_can_frame("up", 1, b"", t[0])                # still refused where it is made
    rec.log_event("armed", "motor mode entered", t[0])       # events are not deferred
    rec.close()                                              # writes the queue first
    strip = lambda p: [(topic, lt, m) for topic, lt, m in read_messages(p)]  # noqa: E731
    assert strip(deferred) == strip(plain)
    with pytest.raises(ValueError, match="closed"):
        rec.log_joint_states(["j1"], [0.0], [0.0], [0.0], t[0])   # closed: no silent queue


def test_defer_off_and_flush_write_the_queue(tmp_path):
    rec = Recorder(tmp_path / "r.mcap", time_ns=lambda: 5)
    rec.defer(True)
    rec.log_can_frame("rx", 3, b"\x03" * 6, 5)
    rec.flush()
    assert rec.messages_written == 1
    rec.log_can_frame("rx", 3, b"\x03" * 6, 6)
    rec.defer(False)
    assert rec.messages_written == 2
    rec.log_can_frame("rx", 3, b"\x03" * 6, 7)                # at once again
    assert rec.messages_written == 3
    rec.close()


def test_another_threads_messages_are_written_a_few_per_cycle_and_never_pile_up(tmp_path):
    # the F/T reader logs from its own thread: while the loop defers, its samples wait in a
    # queue of their own, written a few per loop cycle (the reader no longer takes the
    # interpreter lock to encode them); a loop that waits (an operator's prompt) never lets
    # more than OTHERS_QUEUED_MAX pile up: the reader then writes them itself
    import threading

    from lab.logs.deferral import OTHERS_PER_WRITE, OTHERS_QUEUED_MAX
    rec = Recorder(tmp_path / "r.mcap", time_ns=lambda: 5)
    rec.defer(True)

    def reader(n):
        t = threading.Thread(target=lambda: [rec.log_wrench(5 + k, [0.0] * 6) for k in range(n)])
        t.start()
        t.join()

    reader(10)
    assert rec.messages_written == 0
    rec.log_wrench(99, [0.0] * 6)                          # the loop's own
    assert rec.write_deferred() == 1 + OTHERS_PER_WRITE    # its own, and a few of the reader's
    assert rec.messages_written == 1 + OTHERS_PER_WRITE
    reader(OTHERS_QUEUED_MAX)                              # the loop is not cycling
    total = 1 + 10 + OTHERS_QUEUED_MAX
    assert rec.messages_written > 1 + OTHERS_PER_WRITE     # the reader wrote them itself
    assert total - rec.messages_written <= OTHERS_QUEUED_MAX   # never more than that waiting
    before = rec.messages_written
    assert rec.write_deferred(None) == total - before and rec.messages_written == total
    reader(3)
    rec.defer(False)                                       # the loop ends: everything written
    assert rec.messages_written == 1 + 10 + OTHERS_QUEUED_MAX + 3
    rec.close()
    assert sum(t == "/ft/wrench" for t, _, _ in read_messages(tmp_path / "r.mcap")) == \
        1 + 10 + OTHERS_QUEUED_MAX + 3
