"""lab.logs.recovery / `lab recover`: a SIGKILLed recorder's files become complete, indexed MCAPs
that mcap.reader.make_reader reads, with every record up to the last complete chunk."""
import json
import os
import textwrap
from pathlib import Path

import pytest
from mcap.reader import make_reader

from lab.cli import main
from lab.logs import recovery
from lab.logs.recorder import read_recording
from test_recorder import _write_sample, sigkill_writer


CHILD = textwrap.dedent("""
    import sys
    from lab.logs.recorder import Recorder
    rec = Recorder(sys.argv[1], chunk_size=4096)
    rec.add_metadata("protocol", {"name": "exp2", "repetition": "1"})
    rec.add_attachment("plan.json", "application/json", b'{"knots": [1, 2, 3]}')
    seen = 0
    k = 0
    while True:
        rec.log("/joint_states", {"timestamp": {"sec": 0, "nsec": k}, "joints": [
            {"name": "j1", "position": k * 1e-3, "velocity": 1.0, "effort": -float(k)}]}, k + 1)
        if k % 50 == 0:
            rec.log_event("tick", f"message {k}", k + 1)
        k += 1
        if rec.chunks_written != seen:
            seen = rec.chunks_written
            print(f"CHUNK {seen} {rec.messages_flushed}", flush=True)
""")


def _killed_run(run_dir: Path) -> tuple[Path, int]:
    """A run folder with one MCAP whose writer was SIGKILLed after >= 4 chunks; and how
    many messages the writer had flushed in complete chunks."""
    path = run_dir / "execute_rep01.mcap"
    return path, sigkill_writer(CHILD, path)


def _standard_read(path):
    """Everything a seeking, index-using reader gets out of the file."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        msgs = [(ch.topic, m.log_time, json.loads(m.data))
                for _, ch, m in reader.iter_messages(log_time_order=False)]
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        att = {a.name: (a.media_type, a.data) for a in reader.iter_attachments()}
    return summary, msgs, meta, att


def test_sigkilled_run_recovered_for_make_reader(tmp_path, capsys):
    path, flushed = _killed_run(tmp_path)
    original = path.read_bytes()
    with pytest.raises(Exception):                 # what other tools see before recovery
        with open(path, "rb") as fh:
            list(make_reader(fh).iter_messages())
    expected = read_recording(path)                # the project's stream reader
    assert not expected.complete and len(expected.messages) >= flushed > 100

    assert main(["recover", str(tmp_path)]) == 0
    assert "recovered" in capsys.readouterr().out
    summary, msgs, meta, att = _standard_read(path)
    assert msgs == expected.messages               # every message, in order, same bytes
    assert {t for t, _, _ in msgs} == {"/joint_states", "/events"}
    assert summary.statistics.message_count == len(msgs)
    assert summary.statistics.chunk_count >= 1 and summary.chunk_indexes
    assert {s.name for s in summary.schemas.values()} == {"foxglove.JointStates",
                                                          "foxglove.Log"}
    assert len(summary.channels) == 2 and summary.attachment_indexes
    assert meta["protocol"] == {"name": "exp2", "repetition": "1"} and "recording" in meta
    assert meta["recovery"]["original_bytes"] == str(len(original))   # it says it was cut
    assert meta["recovery"]["messages"] == str(len(msgs))
    assert att == {"plan.json": ("application/json", b'{"knots": [1, 2, 3]}')}
    assert read_recording(path).complete
    orig = path.with_name(path.name + ".orig")
    assert orig.read_bytes() == original           # the original is kept, untouched
    assert sorted(os.listdir(tmp_path)) == [path.name, orig.name]  # no temporary left

    recovered = path.read_bytes()                  # a second pass leaves complete files alone
    assert main(["recover", str(tmp_path)]) == 0
    assert "complete, left alone" in capsys.readouterr().out
    assert path.read_bytes() == recovered and not path.with_name(path.name + ".orig.1").exists()


def test_torn_chunk_cut_anywhere_recovers_the_readable_prefix(tmp_path):
    full = tmp_path / "full.mcap"
    _write_sample(full, n=60, chunk_size=1 << 20, flush_every=25)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    sizes = set()
    for off in range(64, len(data), len(data) // 9):
        cut.write_bytes(data[:off])
        expected = read_recording(cut)
        r = recovery.recover_file(cut)
        assert r.status == "recovered" and r.messages == len(expected.messages)
        _, msgs, meta, att = _standard_read(cut)
        assert msgs == expected.messages
        assert meta.pop("recovery")["original_name"] == "cut.mcap"
        assert meta == expected.metadata and att == expected.attachments
        sizes.add(len(msgs))
        for p in tmp_path.glob("cut.mcap*"):
            p.unlink()
    assert len(sizes) >= 3                          # really different prefixes


def test_empty_file_becomes_a_valid_empty_mcap_and_bad_input_exits_2(tmp_path, capsys):
    (tmp_path / "a.mcap").write_bytes(b"")        # killed before the header
    assert recovery.recover_run(tmp_path)[0].status == "recovered"
    summary, msgs, _, _ = _standard_read(tmp_path / "a.mcap")
    assert msgs == [] and summary.statistics.message_count == 0
    (tmp_path / "b.mcap").write_bytes(b"not an mcap file at all")
    (tmp_path / "c.mcap").write_bytes(b"")
    assert main(["recover", str(tmp_path)]) == 2
    assert "b.mcap: not an MCAP file" in capsys.readouterr().err
    assert recovery.is_complete(tmp_path / "c.mcap")   # the others are still done
    assert (tmp_path / "b.mcap").read_bytes() == b"not an mcap file at all"
    assert main(["recover", str(tmp_path / "nope")]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_report_recovers_first(tmp_path):
    path, _ = _killed_run(tmp_path)
    main(["report", str(tmp_path), "--out", str(tmp_path / "report")])
    assert recovery.is_complete(path) and path.with_name(path.name + ".orig").exists()
