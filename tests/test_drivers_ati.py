"""ATI Net F/T RDT client against the UDP loopback emulator (lock-step emission)."""

import socket

import numpy as np
import pytest

from drivers.ati_emulator import AtiEmulator
from drivers.ati_netft import NetFT
from drivers.rdt_protocol import (CMD_SET_BIAS, CMD_START_REALTIME, CMD_STOP, RECORD_SIZE,
                                  FTCalibration, RdtRecord, pack_record, pack_request,
                                  unpack_records, unpack_request)
from lab.control.clock import SimClock

WRENCH = np.array([1.0, -2.0, 9.81, 0.1, -0.2, 0.05])
SENSOR_BIAS = np.array([3.0, 1.5, -4.0, 0.3, 0.2, -0.1])
NOISE = np.array([0.02, 0.02, 0.02, 0.001, 0.001, 0.001])


@pytest.fixture
def pair():
    made = []

    def factory(**emu_kw):
        emu_kw.setdefault("noise_std", NOISE)
        emu_kw.setdefault("sensor_bias", SENSOR_BIAS)
        emu = AtiEmulator(lambda: WRENCH, seed=7, **emu_kw)
        clock = SimClock()
        ft = NetFT(emu.address[0], emu.address[1], time_ns=clock.now_ns,
                   calibration=emu.calibration)
        made.append((emu, ft))
        return emu, ft, clock

    yield factory
    for emu, ft in made:
        ft.stop()
        emu.close()


def test_wire_formats():
    assert pack_request(CMD_START_REALTIME, 0) == bytes.fromhex("1234 0002 00000000")
    assert pack_request(CMD_SET_BIAS, 0) == bytes.fromhex("1234 0042 00000000")
    assert unpack_request(pack_request(CMD_STOP, 5)) == (CMD_STOP, 5)
    with pytest.raises(ValueError, match="header"):
        unpack_request(bytes.fromhex("4321 0002 00000000"))
    rec = RdtRecord(7, 9, 0, (1, -2, 3, -4, 5, -(1 << 31)))
    data = pack_record(rec)
    assert len(data) == RECORD_SIZE == 36
    assert data[:12] == bytes.fromhex("00000007 00000009 00000000")
    assert data[12:16] == (1).to_bytes(4, "big") and data[16:20] == (-2).to_bytes(4, "big",
                                                                                 signed=True)
    assert unpack_records(data + data) == [rec, rec]
    with pytest.raises(ValueError):
        unpack_records(data[:35])


def test_counts_conversion():
    cal = FTCalibration(counts_per_force=1e6, counts_per_torque=1e6)
    assert cal.to_counts([1.5, 0, 0, 0.25, 0, 0]) == (1500000, 0, 0, 250000, 0, 0)
    np.testing.assert_allclose(cal.to_wrench((1000000, 0, -2000000, 500, 0, 0)),
                               [1, 0, -2, 0.0005, 0, 0])
    cal2 = FTCalibration(counts_per_force=1e6 / 16, counts_per_torque=1e6 / 500)
    np.testing.assert_allclose(cal2.to_wrench(cal2.to_counts(WRENCH)), WRENCH, atol=500 / 1e6)


def test_streaming_timestamps_and_values(pair):
    emu, ft, clock = pair()
    ft.start()
    assert emu.wait_streaming(True)
    for k in range(50):
        clock.tick()
        assert emu.emit(1) == 1
    assert ft.wait_for_samples(50)
    samples = ft.read_samples()
    assert len(samples) == 50 and ft.stats.lost == 0
    assert [s.rdt_sequence for s in samples] == list(range(1, 51))
    # timestamps come from the pluggable (sim) clock: non-decreasing, within the run
    ts = [s.t_ns for s in samples]
    assert ts == sorted(ts) and 0 < ts[0] and ts[-1] <= clock.now_ns()
    mean = np.mean([s.wrench for s in samples], axis=0)
    assert np.all(np.abs(mean - (WRENCH + SENSOR_BIAS)) < 4 * NOISE / np.sqrt(50) + 1e-6)
    ft.stop()
    assert not ft.running and emu.wait_streaming(False)
    assert [c for c, _ in emu.commands] == [CMD_START_REALTIME, CMD_STOP]


def test_packet_loss_from_sequence_gaps(pair):
    emu, ft, _ = pair()
    ft.start()
    assert emu.wait_streaming(True)
    emu.emit(10)         # rdt 1..10
    emu.drop_next(3)
    emu.emit(10)         # rdt 11..20, 11..13 never sent
    emu.drop_every = 10
    emu.emit(20)         # rdt 21..40, 30 and 40 never sent
    emu.drop_every = None
    assert ft.wait_for_samples(10 + 7 + 18)
    # the gap before 40 is only visible once 41 arrives
    assert ft.stats.lost == 3 + 1
    emu.emit(5)          # rdt 41..45
    assert ft.wait_for_samples(10 + 7 + 18 + 5)
    assert ft.stats.lost == 5 == emu.dropped
    assert ft.stats.samples == 40 and ft.stats.out_of_order == 0
    seqs = [s.rdt_sequence for s in ft.read_samples()]
    assert sorted(set(range(1, 46)) - set(seqs)) == [11, 12, 13, 30, 40]


def test_out_of_order_and_sequence_wrap(pair):
    emu, ft, _ = pair()
    ft.start()
    assert emu.wait_streaming(True)
    addr = ft._sock.getsockname()
    for seq in [2**32 - 2, 2**32 - 1, 0, 2, 1, 2, 3]:  # wrap, a gap (1), late 1, duplicate 2
        emu._sock.sendto(pack_record(RdtRecord(seq, seq, 0, (0,) * 6)), addr)
    assert ft.wait_for_samples(5)
    assert ft.stats.lost == 1 and ft.stats.out_of_order == 2


def test_bias_command_zeroes_constant_wrench(pair):
    emu, ft, _ = pair()
    ft.start()
    assert emu.wait_streaming(True)
    emu.emit(20)
    assert ft.wait_for_samples(20)
    raw = np.mean([s.wrench for s in ft.read_samples()], axis=0)
    assert np.all(np.abs(raw - (WRENCH + SENSOR_BIAS)) < 5 * NOISE)
    ft.bias()
    assert emu.wait_for_command(CMD_SET_BIAS)
    emu.emit(400)
    assert ft.wait_for_samples(420)
    w = np.array([s.wrench for s in ft.read_samples()])
    # the bias is one noisy reading: mean ~ 0 within a few sigma, spread = noise
    assert np.all(np.abs(w.mean(axis=0)) < 4 * NOISE), w.mean(axis=0)
    np.testing.assert_allclose(w.std(axis=0), NOISE, rtol=0.2)
    # no reading is far off: |bias noise| + |sample noise| stays well below 10 sigma
    assert np.all(np.abs(w).max(axis=0) < 10 * NOISE)


def test_sample_count_limited_stream_and_malformed(pair):
    emu, ft, _ = pair()
    ft.start(sample_count=5)
    assert emu.wait_streaming(True)
    assert emu.emit(10) == 5  # the sensor stops by itself after 5
    assert ft.wait_for_samples(5)
    # a datagram of a wrong length and one from a foreign address are counted
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"\x00" * 35, ft._sock.getsockname())
    emu._sock.sendto(b"\x00" * 35, ft._sock.getsockname())
    emu.emit(1)  # not streaming anymore: nothing
    # a well-formed record after the malformed one proves the reader survived
    emu._sock.sendto(pack_record(RdtRecord(6, 6, 0, (0,) * 6)), ft._sock.getsockname())
    assert ft.wait_for_samples(6)
    assert ft.stats.malformed == 1 and ft.stats.foreign == 1 and ft.error is None


def test_bounded_buffer_and_clean_stop(pair):
    emu, _, _ = pair()
    ft = NetFT(*emu.address, buffer_size=16)
    try:
        ft.start()
        assert emu.wait_streaming(True)
        emu.emit(40)
        assert ft.wait_for_samples(40)
        assert len(ft.read_samples()) == 16 and ft.stats.buffer_overflow == 24
        assert ft.latest().rdt_sequence == 40
    finally:
        ft.stop()
        ft.stop()  # idempotent
    assert not ft.running
    with pytest.raises(Exception, match="not started"):
        ft.bias()


# ------------------------------------------------ resynchronisation, staleness
def _seqs(ft):
    return [s.rdt_sequence for s in ft.read_samples()]


def test_one_stray_record_far_ahead_is_dropped_and_samples_keep_flowing(pair):
    emu, ft, _ = pair()
    ft.start()
    assert emu.wait_streaming(True)
    emu.emit(10)                                   # rdt 1..10
    emu.send_stray(3_000_000_000, wrench=[1e3] * 6)
    emu.emit(10)                                   # rdt 11..20
    assert ft.wait_for_samples(20)
    assert _seqs(ft) == list(range(1, 21))         # every good sample, the stray none
    assert ft.latest().rdt_sequence == 20
    np.testing.assert_allclose(ft.latest().wrench, WRENCH + SENSOR_BIAS, atol=6 * NOISE.max())
    st = ft.stats
    assert (st.stray, st.jumps, st.restarts, st.lost, st.out_of_order) == (1, 0, 0, 0, 0)
    emu.send_stray(15)                             # a little behind: a late record
    emu.emit(5)
    emu.send_stray(2**31 + 30)                     # far behind: a stray
    emu.emit(5)
    assert ft.wait_for_samples(30)
    assert _seqs(ft) == list(range(21, 31))
    assert (ft.stats.out_of_order, ft.stats.stray, ft.stats.restarts) == (1, 2, 0)


@pytest.mark.parametrize("before,after", [(5000, 1), (500, 1), (2**32 - 3, 1)])
def test_sensor_restart_resynchronises(pair, before, after):
    emu, ft, _ = pair(first_rdt_sequence=before)
    ft.start()
    assert emu.wait_streaming(True)
    emu.emit(10)
    emu.restart(after)                            # the sensor reboots: sequence starts over
    emu.emit(30)
    assert ft.wait_for_samples(40)
    seqs = _seqs(ft)
    assert seqs[10:] == list(range(after, after + 30))   # none lost, the first one included
    assert ft.latest().rdt_sequence == after + 29
    st = ft.stats
    assert (st.restarts, st.jumps, st.stray, st.out_of_order, st.lost) == (1, 0, 0, 0, 0)


def test_sequence_jump_ahead_resynchronises(pair):
    emu, ft, _ = pair()
    ft.start()
    assert emu.wait_streaming(True)
    emu.emit(10)
    emu.restart(10_000_000)                        # e.g. a long outage: far ahead, then steady
    emu.emit(10)
    assert ft.wait_for_samples(20)
    assert _seqs(ft)[10:] == list(range(10_000_000, 10_000_010))
    assert (ft.stats.jumps, ft.stats.restarts, ft.stats.stray) == (1, 0, 0)


def test_age_of_the_newest_sample(pair):
    emu, ft, clock = pair()
    assert ft.age_s() is None                      # not started
    ft.start()
    assert emu.wait_streaming(True)
    for _ in range(3):
        clock.tick()
    assert ft.age_s() == pytest.approx(3 * clock.period_ns * 1e-9)   # silent since start
    emu.emit(1)
    assert ft.wait_for_samples(1)
    assert ft.age_s() == 0.0
    for _ in range(50):
        clock.tick()
    assert ft.age_s() == pytest.approx(50 * clock.period_ns * 1e-9)
    emu.send_stray(2**31)                          # a stray never refreshes the age
    emu.emit(1)
    assert ft.wait_for_samples(2)
    assert ft.age_s() == 0.0 and ft.latest().rdt_sequence == 2
