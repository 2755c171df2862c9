"""`--live`: what a run's recorders write goes out to Foxglove over the Foxglove WebSocket
protocol while it runs (lab.logs.live) — the same topics, schemas and bytes as the MCAP — and
the live path can neither stop nor slow the run."""
from __future__ import annotations

import base64
import json
import queue
import re
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader

from lab.logs.live import LiveView
from lab.logs.protobuf_decode import Decoder
from lab.logs.recorder import Recorder, mirrored_to, read_messages

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "tests" / "data" / "exp2_v1.plan.json"
SIM = ["sim", "protocols/exp2.yaml", "--plan", str(PLAN), "--no-check"]
# foxglove-sdk ≥ 0.x names the protocol foxglove.sdk.v1 (ws-protocol's foxglove.websocket.v1
# renamed, the same messages); a client offers both, as the Foxglove app does
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = struct.Struct("<BIQ")       # opcode 0x01, subscription id, timestamp [ns]


class _Tee:
    def __init__(self):
        self.channels, self.messages = [], []

    def channel(self, *args):
        self.channels.append(args)
        return len(self.channels) - 1

    def message(self, channel, data, t_ns):
        self.messages.append((self.channels[channel][0], bytes(data), t_ns))


def test_a_recorder_mirrors_every_message_with_its_channels_schema(tmp_path):
    from foxglove import messages as fox
    tee = _Tee()
    with mirrored_to(tee), Recorder(tmp_path / "r.mcap", time_ns=lambda: 0) as rec:
        rec.log_joint_states(["a", "b"], [0.1, 0.2], [0.0, 1.0], [3.0, 4.0], 5_000)
        rec.log_wrench(6_000, [1, 2, 3, 4, 5, 6])
        rec.log_event("arm", "drives armed", 7_000)
        rec.log_foxglove("/tf", fox.FrameTransforms(transforms=[fox.FrameTransform(
            parent_frame_id="base", child_frame_id="tool",
            translation=fox.Vector3(x=1, y=2, z=3))]), 8_000)
        rec.log_joint_states(["a", "b"], [0.3, 0.4], [0.0, 1.0], [3.0, 4.0], 9_000)
    with Recorder(tmp_path / "s.mcap", time_ns=lambda: 0) as outside:     # made outside
        outside.log_event("arm", "drives armed", 1)
    with open(tmp_path / "r.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        mcap = [(ch.topic, bytes(m.data), m.log_time) for _, ch, m in reader.iter_messages()]
    assert tee.messages == mcap and len(mcap) == 5
    by_topic = {ch.topic: ch for ch in summary.channels.values()}
    assert sorted(t for t, *_ in tee.channels) == sorted(by_topic)
    for topic, encoding, name, schema_encoding, data in tee.channels:
        schema = summary.schemas[by_topic[topic].schema_id]
        assert (encoding, name, schema_encoding, data) == (
            by_topic[topic].message_encoding, schema.name, schema.encoding, schema.data)


class _Blocking:
    """A server channel whose first log blocks until released (the publisher thread stuck)."""

    def __init__(self):
        self.entered, self.release, self.logged = threading.Event(), threading.Event(), []

    def has_sinks(self):
        return True

    def log(self, data, log_time, sink_id):
        self.entered.set()
        assert self.release.wait(30)
        self.logged.append((data, log_time))


def test_a_full_queue_drops_and_counts_and_errors_never_reach_the_caller():
    reports = []
    with LiveView(0, queue_size=3, report=reports.append) as view:
        ch = view.channel("/x", "json", "X", "jsonschema", b"{}")
        assert not ch.base.has_sinks()
        view.message(ch, b"{}", 1)                  # nobody subscribed: not queued
        assert (view.stats.unwatched, view.stats.queued) == (1, 0)
        ch.base = stuck = _Blocking()
        view.message(ch, b"0", 2)
        assert stuck.entered.wait(30)              # the publisher holds message 0
        for i in range(10):
            view.message(ch, str(i + 1).encode(), 3 + i)
        assert (view.stats.queued, view.stats.dropped) == (4, 7)
        stuck.release.set()
        view.message(None, b"", 0)                  # a channel the view could not make
        view.message(object(), b"", 0)              # a bug inside the live path: counted
        view.message(object(), b"", 0)
    assert stuck.logged == [(b"0", 2), (b"1", 3), (b"2", 4), (b"3", 5)]   # in order, then stop
    assert view.stats.errors == 2 and len(reports) == 1 and "AttributeError" in reports[0]


def _stderr_lines(proc) -> queue.Queue:
    lines: queue.Queue = queue.Queue()

    def read():
        for line in proc.stderr:
            lines.put(line)
        lines.put(None)
    threading.Thread(target=read, daemon=True).start()
    return lines


def _line(lines: queue.Queue, pattern: str, seen: list) -> re.Match:
    while True:
        line = lines.get(timeout=120)              # bounded: a stuck run fails the test
        assert line is not None, "".join(seen)[-3000:]
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m


@pytest.mark.slow
def test_lab_sim_live_serves_the_joint_states_and_transforms_it_records(tmp_path):
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect
    mcap = tmp_path / "sim.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "lab.cli", *SIM, "--mcap", str(mcap),
                             "--live", "0", "--live-wait-s", "300", "--json"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: list[str] = []
    try:
        lines = _stderr_lines(proc)
        url = _line(lines, r"(ws://127\.0\.0\.1:\d+) — Foxglove: Open connection", seen)[1]
        frames = []
        with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=60) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            info = json.loads(ws.recv(timeout=60))
            assert info["op"] == "serverInfo"
            channels = {}
            while not {"/joint_states", "/tf"} <= set(channels):     # announced at start
                msg = json.loads(ws.recv(timeout=60))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            js, tf = channels["/joint_states"], channels["/tf"]
            assert (js["encoding"], js["schemaName"], tf["encoding"], tf["schemaName"]) == (
                "json", "foxglove.JointStates", "protobuf", "foxglove.FrameTransforms")
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": js["id"]}, {"id": 2, "channelId": tf["id"]}]}))
            try:
                while True:                        # until the run ends and the server stops
                    frame = ws.recv(timeout=120)
                    if isinstance(frame, bytes):
                        frames.append(frame)
            except ConnectionClosed:
                pass
        out = proc.stdout.read()
        proc.wait(timeout=120)
        while (line := lines.get(timeout=120)) is not None:
            seen.append(line)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(seen)[-3000:]
    assert json.loads(out)["within_target"]
    decode = Decoder(base64.b64decode(tf["schema"]))
    live = {"/joint_states": {}, "/tf": {}}
    for frame in frames:
        op, sub, t_ns = MESSAGE_DATA.unpack_from(frame)
        assert op == 0x01 and sub in (1, 2)
        payload = frame[MESSAGE_DATA.size:]
        if sub == 1:
            live["/joint_states"][t_ns] = json.loads(payload)
        else:
            live["/tf"][t_ns] = decode.decode("foxglove.FrameTransforms", payload)
    recorded = {"/joint_states": {}, "/tf": {}}
    for topic, t_ns, msg in read_messages(mcap):
        if topic in recorded:
            recorded[topic][t_ns] = msg
    assert re.search(r"live view stopped: \d+ messages sent, \d+ unwatched, 0 dropped "
                     r"\(queue full\), 0 errors", seen[-2])
    # the run waited for the subscription: the live view saw the motion, not a moment of it
    assert len(live["/joint_states"]) > 0.5 * len(recorded["/joint_states"]) > 500
    assert len(live["/tf"]) > 0.5 * len(recorded["/tf"]) > 50
    for topic in live:
        for t_ns, msg in live[topic].items():
            assert recorded[topic][t_ns] == msg, (topic, t_ns)
    # the arm moved while it was watched: the joint positions it streamed span the push
    q0 = [j["position"] for j in live["/joint_states"][min(live["/joint_states"])]["joints"]]
    q1 = [j["position"] for j in live["/joint_states"][max(live["/joint_states"])]["joints"]]
    assert max(abs(a - b) for a, b in zip(q0, q1)) > 0.1
    assert len(live["/tf"][min(live["/tf"])]["transforms"]) >= 5


def test_a_port_in_use_is_bad_input_before_anything_runs(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "lab.cli", *SIM, "--mcap",
                            str(tmp_path / "x.mcap"), f"--live={port}"], cwd=ROOT,
                           capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--live" in r.stderr and str(port) in r.stderr and "in use" in r.stderr
    assert "simulating" not in r.stderr and not (tmp_path / "x.mcap").exists()


def test_live_flags_are_checked_by_the_parser():
    from lab.cli.parser import build_parser
    p = build_parser()
    assert p.parse_args(["sim", "x.yaml", "--live"]).live == 8765
    assert p.parse_args(["mpc", "x.yaml", "--live=9000"]).live == 9000
    args = p.parse_args(["run", "x.yaml", "--live", "0", "--live-wait-s", "2.5"])
    assert (args.live, args.live_wait_s) == (0, 2.5)
    for bad in (["sim", "x.yaml", "--live=65536"], ["sim", "x.yaml", "--live=-1"],
                ["sim", "x.yaml", "--live", "--live-wait-s", "nan"]):
        with pytest.raises(SystemExit) as e:
            p.parse_args(bad)
        assert e.value.code == 2


def test_a_client_that_subscribes_late_gets_the_urdf_and_the_scene_already_logged(tmp_path):
    from websockets.sync.client import connect
    urdf = '{"data":"<robot name=\\"arm\\"/>"}'
    with LiveView(0) as view, mirrored_to(view):
        with Recorder(tmp_path / "r.mcap", time_ns=lambda: 0) as rec:
            rec.register_schema("std_msgs/String", {"title": "std_msgs/String",
                                                    "type": "object"})
            rec.log("/robot_description", json.loads(urdf), 42, "std_msgs/String")
            with connect(view.url, subprotocols=SUBPROTOCOLS, open_timeout=30) as ws:
                channels = {}
                while "/robot_description" not in channels:
                    msg = json.loads(ws.recv(timeout=30))
                    channels.update({c["topic"]: c["id"] for c in msg.get("channels", [])})
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": 3, "channelId": channels["/robot_description"]}]}))
                frame = ws.recv(timeout=30)
    assert MESSAGE_DATA.unpack_from(frame) == (0x01, 3, 42)
    assert frame[MESSAGE_DATA.size:] == urdf.encode()
    assert view.stats.unwatched == 1             # when it was logged, nobody watched
