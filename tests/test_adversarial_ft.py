"""Adversarial inputs to the ATI Net F/T client and emulator (issue 24, item 6).

Bad numbers at every public entry raise naming the parameter; datagrams of any size
up to the IPv4 UDP limit are received whole, over a real loopback socket: a batch of
records yields every sample with its forces, a datagram larger than the protocol's
maximum is counted as ``oversize`` and dropped, one of a length that is not a whole
number of records is ``malformed``.
"""

import dataclasses
import math
import re
import socket

import numpy as np
import pytest

from drivers.ati_emulator import AtiEmulator
from drivers.ati_netft import NetFT
from drivers.rdt_protocol import (CMD_START_REALTIME, MAX_DATAGRAM_SIZE, MAX_RECORDS_PER_DATAGRAM,
                                  RECORD_SIZE, RECV_BUFFER_SIZE, UDP_MAX_PAYLOAD, FTCalibration,
                                  RdtRecord, pack_record, pack_request, unpack_records,
                                  unpack_request)

WAIT_S = 5.0   # bound of every wait on the client's own receive / queue


def _raises(exc, name):
    """pytest.raises(exc) whose message names ``name`` and says what is allowed."""
    return pytest.raises(exc, match=rf"(^|\W){re.escape(name)} must be ")


# --------------------------------------------------------------- constructors
BAD_NUMBERS = [(0, ValueError), (0.0, ValueError), (-1e6, ValueError), (math.nan, ValueError),
               (math.inf, ValueError), (-math.inf, ValueError), (True, TypeError),
               ("1e6", TypeError), (None, TypeError)]


@pytest.mark.parametrize("name", ["counts_per_force", "counts_per_torque"])
@pytest.mark.parametrize("value,exc", BAD_NUMBERS)
def test_calibration_refuses_bad_factors(name, value, exc):
    with _raises(exc, name):
        FTCalibration(**{name: value})


@pytest.mark.parametrize("d,exc,name", [
    ({"counts_per_force": "nan"}, ValueError, "counts_per_force"),
    ({"counts_per_force": "lots"}, TypeError, "counts_per_force"),
    ({"counts_per_torque": 0}, ValueError, "counts_per_torque"),
    ({"counts_per_torque": False}, TypeError, "counts_per_torque")])
def test_calibration_from_dict_refuses_bad_factors(d, exc, name):
    with _raises(exc, name):
        FTCalibration.from_dict(d)


def test_good_calibration_is_kept_as_floats():
    cal = FTCalibration(counts_per_force=1_000_000, counts_per_torque=np.int64(2000))
    assert cal == FTCalibration(1e6, 2000.0) and type(cal.counts_per_torque) is float
    assert FTCalibration.from_dict({"counts_per_force": "62500"}).counts_per_force == 62500.0


@pytest.mark.parametrize("kw,exc,name", [
    ({"port": 0}, ValueError, "port"), ({"port": 65536}, ValueError, "port"),
    ({"port": -1}, ValueError, "port"), ({"port": True}, TypeError, "port"),
    ({"port": 49152.0}, TypeError, "port"), ({"port": "49152"}, TypeError, "port"),
    ({"buffer_size": 0}, ValueError, "buffer_size"),
    ({"buffer_size": -5}, ValueError, "buffer_size"),
    ({"buffer_size": True}, TypeError, "buffer_size"),
    ({"buffer_size": 10.5}, TypeError, "buffer_size"),
    ({"recv_timeout_s": 0}, ValueError, "recv_timeout_s"),
    ({"recv_timeout_s": -0.05}, ValueError, "recv_timeout_s"),
    ({"recv_timeout_s": math.nan}, ValueError, "recv_timeout_s"),
    ({"recv_timeout_s": math.inf}, ValueError, "recv_timeout_s"),
    ({"recv_timeout_s": 60.0}, ValueError, "recv_timeout_s"),
    ({"recv_timeout_s": True}, TypeError, "recv_timeout_s"),
    ({"resync_gap": 0}, ValueError, "resync_gap"),
    ({"resync_gap": 2**31}, ValueError, "resync_gap"),
    ({"resync_gap": True}, TypeError, "resync_gap"),
    ({"resync_gap": 2.5}, TypeError, "resync_gap"),
    ({"local_address": ("127.0.0.1", 70000)}, ValueError, "local_address port"),
    ({"local_address": ("127.0.0.1", False)}, TypeError, "local_address port"),
    ({"local_address": "127.0.0.1:0"}, TypeError, "local_address"),
    ({"calibration": None}, TypeError, "calibration"),
    ({"time_ns": 5}, TypeError, "time_ns"),
    ({"on_sample": 5}, TypeError, "on_sample"),
    ({"host": ""}, TypeError, "host"), ({"host": None}, TypeError, "host")])
def test_netft_refuses_bad_arguments(kw, exc, name):
    kw = {"host": "127.0.0.1", **kw}
    with _raises(exc, name):
        NetFT(**kw)


@pytest.mark.parametrize("call,exc,name", [
    (lambda ft: ft.start(sample_count=-1), ValueError, "sample_count"),
    (lambda ft: ft.start(sample_count=2**32), ValueError, "sample_count"),
    (lambda ft: ft.start(sample_count=True), TypeError, "sample_count"),
    (lambda ft: ft.read_samples(max_n=-1), ValueError, "max_n"),
    (lambda ft: ft.read_samples(max_n=True), TypeError, "max_n"),
    (lambda ft: ft.wait_for_samples(-1), ValueError, "total"),
    (lambda ft: ft.wait_for_samples(1.5), TypeError, "total"),
    (lambda ft: ft.wait_for_samples(1, timeout=math.nan), ValueError, "timeout"),
    (lambda ft: ft.wait_for_samples(1, timeout=math.inf), ValueError, "timeout"),
    (lambda ft: ft.wait_for_samples(1, timeout=-1.0), ValueError, "timeout"),
    (lambda ft: ft.wait_for_samples(1, timeout=True), TypeError, "timeout")])
def test_netft_methods_refuse_bad_arguments(call, exc, name):
    ft = NetFT("127.0.0.1")
    with _raises(exc, name):
        call(ft)
    assert not ft.running and ft._sock is None      # refused before opening anything


@pytest.mark.parametrize("call,exc,name", [
    (lambda: pack_request(0x10000), ValueError, "command"),
    (lambda: pack_request(True), TypeError, "command"),
    (lambda: pack_request(2, -1), ValueError, "sample_count"),
    (lambda: pack_request(2, 2**32), ValueError, "sample_count"),
    (lambda: pack_request(2, 3.0), TypeError, "sample_count"),
    (lambda: pack_record(RdtRecord(1, 1, True, (0,) * 6)), TypeError, "status"),
    (lambda: pack_record(RdtRecord(1, 1, -1, (0,) * 6)), ValueError, "status"),
    (lambda: pack_record(RdtRecord(1.0, 1, 0, (0,) * 6)), TypeError, "rdt_sequence"),
    (lambda: pack_record(RdtRecord(1, 1, 0, (0, 0, 2**31, 0, 0, 0))), ValueError, "counts"),
    (lambda: pack_record(RdtRecord(1, 1, 0, (0, 0, 0.5, 0, 0, 0))), TypeError, "counts"),
    (lambda: FTCalibration().to_counts([0, 0, math.nan, 0, 0, 0]), ValueError, "wrench"),
    (lambda: FTCalibration().to_counts([0, 0, 1]), ValueError, "wrench"),
    (lambda: FTCalibration().to_counts([True] * 6), TypeError, "wrench")])
def test_wire_helpers_refuse_bad_numbers(call, exc, name):
    with _raises(exc, name):
        call()


@pytest.mark.parametrize("kw,exc,name", [
    ({"noise_std": -0.1}, ValueError, "noise_std"),
    ({"noise_std": math.nan}, ValueError, "noise_std"),
    ({"noise_std": [0.1] * 5}, ValueError, "noise_std"),
    ({"noise_std": True}, TypeError, "noise_std"),
    ({"sensor_bias": [0, 0, math.inf, 0, 0, 0]}, ValueError, "sensor_bias"),
    ({"sensor_bias": [0.0] * 3}, ValueError, "sensor_bias"),
    ({"seed": -1}, ValueError, "seed"), ({"seed": True}, TypeError, "seed"),
    ({"seed": 1.5}, TypeError, "seed"),
    ({"port": -1}, ValueError, "port"), ({"port": 65536}, ValueError, "port"),
    ({"port": True}, TypeError, "port"),
    ({"rate_hz": 0}, ValueError, "rate_hz"), ({"rate_hz": -100.0}, ValueError, "rate_hz"),
    ({"rate_hz": math.nan}, ValueError, "rate_hz"),
    ({"rate_hz": math.inf}, ValueError, "rate_hz"),
    ({"rate_hz": True}, TypeError, "rate_hz"),
    ({"first_rdt_sequence": -1}, ValueError, "first_rdt_sequence"),
    ({"first_rdt_sequence": 2**32}, ValueError, "first_rdt_sequence"),
    ({"first_rdt_sequence": True}, TypeError, "first_rdt_sequence"),
    ({"calibration": {"counts_per_force": 1e6}}, TypeError, "calibration"),
    ({"host": ""}, TypeError, "host")])
def test_emulator_refuses_bad_arguments(kw, exc, name):
    with _raises(exc, name):
        AtiEmulator(lambda: np.zeros(6), **kw)


def test_emulator_refuses_a_wrench_source_that_is_not_callable():
    with _raises(TypeError, "wrench_source"):
        AtiEmulator(np.zeros(6))


@pytest.fixture
def emulator():
    with AtiEmulator(lambda: np.zeros(6)) as emu:
        yield emu


@pytest.mark.parametrize("call,exc,name", [
    (lambda e: e.drop_next(-1), ValueError, "k"),
    (lambda e: e.drop_next(True), TypeError, "k"),
    (lambda e: setattr(e, "drop_every", 0), ValueError, "drop_every"),
    (lambda e: setattr(e, "drop_every", True), TypeError, "drop_every"),
    (lambda e: e.restart(-1), ValueError, "first_rdt_sequence"),
    (lambda e: e.restart(2**32), ValueError, "first_rdt_sequence"),
    (lambda e: e.send_stray(-5), ValueError, "rdt_sequence"),
    (lambda e: e.send_stray(True), TypeError, "rdt_sequence"),
    (lambda e: e.emit(-1), ValueError, "n"),
    (lambda e: e.emit(2.0), TypeError, "n"),
    (lambda e: e.wait_streaming(timeout=math.nan), ValueError, "timeout"),
    (lambda e: e.wait_for_command(2, n=0), ValueError, "n"),
    (lambda e: e.wait_for_command(True), TypeError, "command"),
    (lambda e: e.wait_for_command(2, timeout=-1), ValueError, "timeout")])
def test_emulator_methods_refuse_bad_arguments(emulator, call, exc, name):
    with _raises(exc, name):
        call(emulator)
    assert emulator.drop_every is None and emulator.sent == 0


# ---------------------------------------------------------------- datagrams
def test_protocol_maximum_datagram():
    assert MAX_RECORDS_PER_DATAGRAM == 1819 == UDP_MAX_PAYLOAD // RECORD_SIZE
    assert MAX_DATAGRAM_SIZE == 1819 * 36 == 65484 <= UDP_MAX_PAYLOAD < MAX_DATAGRAM_SIZE + 36
    assert RECV_BUFFER_SIZE == MAX_DATAGRAM_SIZE + 1
    with pytest.raises(ValueError, match="exceeds the protocol's maximum"):
        unpack_records(bytes(MAX_DATAGRAM_SIZE + RECORD_SIZE))
    assert len(unpack_records(bytes(MAX_DATAGRAM_SIZE))) == MAX_RECORDS_PER_DATAGRAM


CAL = FTCalibration(counts_per_force=1000.0, counts_per_torque=200_000.0)


def _record(k: int) -> RdtRecord:
    """Record k (rdt_sequence k): Fx k N, Fy -0.25 k N, Fz 9.81 N, Tx 0.01 k N m,
    Ty -0.0005 k N m, Tz -k / 2e5 N m (in counts of CAL)."""
    return RdtRecord(k, 10 * k, 0, (1000 * k, -250 * k, 9810, 2000 * k, -100 * k, -k))


def _wrench(k: int) -> list[float]:
    return [k, -0.25 * k, 9.81, 0.01 * k, -0.0005 * k, -k / 2e5]


def _batch(first: int, n: int) -> bytes:
    return b"".join(pack_record(_record(k)) for k in range(first, first + n))


@pytest.fixture(params=[True, False], ids=["reader-thread", "lock-step"])
def link(request):
    """A client streaming from a plain UDP socket that plays the sensor on loopback;
    -> (client, send) where send(datagram) sends from the sensor's address."""
    sensor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sensor.bind(("127.0.0.1", 0))
    sensor.settimeout(WAIT_S)
    ft = NetFT(*sensor.getsockname(), calibration=CAL)
    try:
        ft.start(reader=request.param)
        request_bytes, client = sensor.recvfrom(64)
        assert unpack_request(request_bytes) == (CMD_START_REALTIME, 0)

        def send(datagram: bytes) -> None:
            assert sensor.sendto(datagram, client) == len(datagram)

        yield ft, send
    finally:
        ft.stop()
        sensor.close()


def test_a_batch_of_120_records_yields_120_samples_with_their_forces(link):
    ft, send = link
    datagram = _batch(1, 120)
    assert len(datagram) == 4320
    send(datagram)
    assert ft.wait_for_samples(120, timeout=WAIT_S)
    samples = ft.read_samples()
    st = ft.stats
    assert (len(samples), st.samples, st.datagrams) == (120, 120, 1)
    assert (st.malformed, st.oversize, st.lost, st.out_of_order, st.foreign) == (0, 0, 0, 0, 0)
    assert [s.rdt_sequence for s in samples] == list(range(1, 121))
    assert [s.ft_sequence for s in samples] == list(range(10, 1210, 10))
    assert len({s.t_ns for s in samples}) == 1                # one datagram, one arrival time
    for k in (1, 57, 120):                                   # the physics, not just counts
        np.testing.assert_allclose(samples[k - 1].wrench, _wrench(k), rtol=1e-12, atol=1e-15)
    # record 120: 120 N along x, -30 N along y, the 1 kg weight (9.81 N) along z
    np.testing.assert_allclose(samples[-1].wrench[:3], [120.0, -30.0, 9.81])
    np.testing.assert_allclose(samples[-1].wrench[3:], [1.2, -0.06, -0.0006])


def test_a_datagram_of_the_protocol_maximum_is_received_whole(link):
    ft, send = link
    send(_batch(1, MAX_RECORDS_PER_DATAGRAM))
    assert ft.wait_for_samples(MAX_RECORDS_PER_DATAGRAM, timeout=WAIT_S)
    assert (ft.stats.samples, ft.stats.oversize, ft.stats.malformed) == (1819, 0, 0)
    last = ft.latest()
    assert last.rdt_sequence == 1819
    np.testing.assert_allclose(last.wrench, _wrench(1819), rtol=1e-12)


@pytest.mark.parametrize("size", [MAX_DATAGRAM_SIZE + 1, UDP_MAX_PAYLOAD])
def test_an_oversize_datagram_is_counted_and_yields_no_sample(link, size):
    ft, send = link
    # its first MAX_DATAGRAM_SIZE bytes are 1819 valid records: a client that parsed the
    # part that fitted its buffer would deliver them
    send(_batch(1, MAX_RECORDS_PER_DATAGRAM) + bytes(size - MAX_DATAGRAM_SIZE))
    send(pack_record(_record(5000)))        # then one good record: the reader survived
    assert ft.wait_for_samples(1, timeout=WAIT_S)
    assert [s.rdt_sequence for s in ft.read_samples()] == [5000]
    st = ft.stats
    assert (st.oversize, st.malformed, st.samples, st.datagrams) == (1, 0, 1, 1)
    np.testing.assert_allclose(ft.latest().wrench, _wrench(5000))
    assert ft.error is None
    assert dataclasses.asdict(st)["oversize"] == 1        # exposed with the other counters


@pytest.mark.parametrize("size", [37, 35, 0, 4320 - 1, 4320 + 1])
def test_a_datagram_that_is_not_whole_records_is_malformed(link, size):
    ft, send = link
    send(_batch(1, 120)[:size] if size <= 4320 else _batch(1, 120) + b"\x00")
    send(pack_record(_record(7)))
    assert ft.wait_for_samples(1, timeout=WAIT_S)
    assert [s.rdt_sequence for s in ft.read_samples()] == [7]
    st = ft.stats
    assert (st.malformed, st.oversize, st.samples, st.datagrams) == (1, 0, 1, 1)
    np.testing.assert_allclose(ft.latest().wrench, _wrench(7))
