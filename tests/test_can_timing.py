"""CAN frame timing and bus load (drivers.can_timing), the emulated wire
(drivers.can_wire) and the adapter's slcan line protocol (drivers.slcan_protocol):
pure functions, no processes."""

import random

import can
import pytest

from drivers import can_timing as T
from drivers.can_wire import CanWire, WireFrame
from drivers.slcan_protocol import SlcanChannel, btr_bitrate, format_frame, parse_frame

# CAN 2.0A data frame, field by field (ISO 11898-1 classic format)
STUFFED_FIELDS = {"SOF": 1, "identifier": 11, "RTR": 1, "IDE": 1, "r0": 1, "DLC": 4, "CRC": 15}
UNSTUFFED_FIELDS = {"CRC delimiter": 1, "ACK slot": 1, "ACK delimiter": 1, "EOF": 7,
                    "interframe space": 3}


def bits_by_hand(n, worst_stuffing):
    stuffable = sum(STUFFED_FIELDS.values()) + 8 * n
    stuff = (stuffable - 1) // 4 if worst_stuffing else 0  # 1st after 5 bits, then every 4
    return stuffable + sum(UNSTUFFED_FIELDS.values()) + stuff


@pytest.mark.parametrize("n", range(9))
def test_frame_bits_match_the_field_list(n):
    assert T.frame_bits(n, "none") == bits_by_hand(n, False) == 47 + 8 * n
    assert T.stuffable_bits(n) == 34 + 8 * n
    assert T.frame_bits(n, "worst") == bits_by_hand(n, True)
    assert T.frame_time_s(n, 1e6) == pytest.approx((47 + 8 * n) * 1e-6)


def test_five_drives_at_1khz_need_more_than_one_1mbit_bus():
    drives, rate = 5, 1000.0
    # 8-byte commands, 6-byte replies, no stuffing: 5 x (111 + 95) bits per ms
    need_8_6 = drives * (bits_by_hand(8, False) + bits_by_hand(6, False)) * rate
    assert need_8_6 == 1_030_000
    assert T.bus_load(drives, rate, 1e6, 8, 6, "none") == pytest.approx(1.03)
    # 8-byte replies and worst-case stuffing: 5 x 2 x 135 bits per ms
    need_8_8_worst = drives * 2 * bits_by_hand(8, True) * rate
    assert need_8_8_worst == 1_350_000
    assert T.bus_load(drives, rate, 1e6, 8, 8, "worst") == pytest.approx(1.35)
    assert T.bus_load(drives, rate, 1e6, 8, 8, "none") == pytest.approx(1.11)
    assert T.bus_load(drives, rate, 1e6, 8, 6, "worst") == pytest.approx(
        drives * (135 + 115) * rate / 1e6)


def test_check_bus_load_names_the_load_and_the_ways_out():
    assert T.MAX_LOAD == 0.8
    assert T.check_bus_load(2, 1000, 1e6, 8, 8) is None          # 54 %
    msg = T.check_bus_load(5, 1000, 1e6, 8, 8, "worst")
    assert msg is not None
    assert "135%" in msg and "80%" in msg
    assert "split the drives over 3 CAN channels (2 per bus at most)" in msg
    assert "lower the rate to 593 Hz" in msg      # 0.8 * 1e6 / 1350 bits
    assert "CAN FD" in msg
    with pytest.raises(ValueError):
        T.bus_load(5, 0, 1e6)
    with pytest.raises(ValueError):
        T.frame_bits(9)


# ------------------------------------------------------------- exact stuffing
def crc15_by_hand(bits: str) -> str:
    """CRC-15/CAN by long division of the bit string times x^15 (ISO 11898-1)."""
    poly = "1100010110011001"                       # x^15+x^14+x^10+x^8+x^7+x^4+x^3+1
    work = list(bits + "0" * 15)
    for i in range(len(bits)):
        if work[i] == "1":
            for j, p in enumerate(poly):
                work[i + j] = "0" if work[i + j] == p else "1"
    return "".join(work[-15:])


def stuff_count_by_hand(bits: str) -> int:
    out, count = "", 0
    for b in bits:
        out += b
        if out.endswith(b * 5):
            out += "1" if b == "0" else "0"
            count += 1
    return count


def test_exact_stuffing_matches_an_independent_bit_string_model():
    rng = random.Random(7)
    for _ in range(300):
        can_id = rng.randrange(0x800)
        data = bytes(rng.choice((0, 0xFF, rng.randrange(256))) for _ in range(rng.randrange(9)))
        head = "0" + f"{can_id:011b}" + "0" + "00" + f"{len(data):04b}" \
            + "".join(f"{b:08b}" for b in data)
        bits = head + crc15_by_hand(head)
        n = stuff_count_by_hand(bits)
        assert T.stuff_bits_exact(can_id, data) == n
        assert 0 <= n <= T.stuff_bits_worst(len(data))
        assert T.frame_bits_exact(can_id, data) == 47 + 8 * len(data) + n


def test_exact_stuffing_of_an_all_zero_frame():
    # SOF + id 0 + RTR + IDE + r0 = 15 dominant bits, DLC 0: long dominant runs
    n = T.stuff_bits_exact(0, b"")
    assert n >= 4
    assert T.stuff_bits_exact(0, bytes(8)) > T.stuff_bits_exact(0x555, bytes([0x55] * 8))


# ------------------------------------------------------------------- the wire
def test_wire_serialises_in_arbitration_order_with_frame_times():
    done = []
    wire = CanWire(1e6, "none", done.append)
    for i in (5, 3, 4):                          # three nodes, ready together
        wire.submit(WireFrame(i, bytes(8), source=f"node{i}", t_ready=0.0))
    wire.submit(WireFrame(1, bytes(8), source="late", t_ready=1e-3))
    assert wire.advance(10.0) == 4
    assert [f.can_id for f in done] == [3, 4, 5, 1]
    assert [f.t_start for f in done[:3]] == pytest.approx([0, 111e-6, 222e-6])
    assert done[3].t_start == pytest.approx(1e-3)            # bus idle: starts when ready
    assert wire.stats.busy_s == pytest.approx(4 * 111e-6)
    assert wire.idle


def test_wire_reply_beats_the_next_command_and_queues_behind_the_frame_on_the_bus():
    done = []
    wire = CanWire(1e6, "none")

    def deliver(f):
        done.append(f)
        if f.source == "host":       # a drive answers on id 0, ready at once
            wire.submit(WireFrame(0, bytes(6), source=f.can_id, t_ready=f.t_end))

    wire.on_delivered = deliver
    for i in (1, 2, 3):
        wire.submit(WireFrame(i, bytes(8), source="host", t_ready=0.0))
    wire.advance(0.5e-3)             # part way
    wire.advance(1.0)
    assert [(f.can_id, f.source) for f in done] == [
        (1, "host"), (0, 1), (2, "host"), (0, 2), (3, "host"), (0, 3)]
    assert done[-1].t_end == pytest.approx(3 * (111 + 95) * 1e-6)


def test_one_node_transmits_in_the_order_it_wrote_and_competes_with_its_oldest_frame():
    """The host's adapter after a stall: two cycles' commands queued at once go out cycle by
    cycle (J3 of cycle 1 before J1 of cycle 2); another node's lower id still wins against
    the host's oldest frame."""
    done = []
    wire = CanWire(1e6, "none", done.append)
    for cycle in (1, 2):
        for i in (1, 2, 3):
            wire.submit(WireFrame(i, bytes([cycle] * 8), source="host", t_ready=0.0))
    wire.submit(WireFrame(0, bytes(6), source="drive", t_ready=100e-6))   # during the 1st
    wire.advance(1.0)
    assert [(f.can_id, f.data[:1]) for f in done if f.source == "host"] == [
        (1, b"\x01"), (2, b"\x01"), (3, b"\x01"), (1, b"\x02"), (2, b"\x02"), (3, b"\x02")]
    assert [f.source for f in done][:2] == ["host", "drive"]   # id 0 beats the host's next


def test_wire_delivers_nothing_before_its_time_and_refuses_a_full_queue():
    wire = CanWire(125_000, "worst", max_pending=2)
    assert wire.submit(WireFrame(1, bytes(8), t_ready=0.0))
    assert wire.submit(WireFrame(2, bytes(8), t_ready=0.0))
    assert not wire.submit(WireFrame(3, bytes(8), t_ready=0.0))
    assert wire.advance(135 / 125_000 - 1e-9) == 0
    assert wire.next_event() == pytest.approx(135 / 125_000)
    assert wire.advance(135 / 125_000) == 1


def test_extended_and_standard_arbitration():
    done = []
    wire = CanWire(1e6, "exact", done.append)
    wire.submit(WireFrame(0x10 << 18, b"", extended=True, t_ready=0.0))
    wire.submit(WireFrame(0x10, b"", t_ready=0.0))
    wire.submit(WireFrame(0x10, b"", remote=True, dlc=2, t_ready=0.0))
    wire.advance(1.0)
    assert [(f.extended, f.remote) for f in done] == [(False, False), (False, True),
                                                       (True, False)]


# --------------------------------------------------------------- slcan lines
def test_slcan_frames_round_trip():
    f = parse_frame("t0018" + "7FFF7FF000000FFF")
    assert (f.can_id, f.data, f.extended) == (1, bytes.fromhex("7fff7ff000000fff"), False)
    assert format_frame(f) == b"t00187FFF7FF000000FFF\r"
    g = parse_frame("T123456782AA")
    assert g is None                                   # dlc 2 but one data byte
    g = parse_frame("T123456782AABB")
    assert (g.can_id, g.data, g.extended) == (0x12345678, b"\xaa\xbb", True)
    assert parse_frame("r0013").remote
    for bad in ("t8001", "t00190000000000000000", "t001", "tXYZ0", "t0012zz00"):
        assert parse_frame(bad) is None, bad
    # the timestamp wraps at 60000 ms: 61234 -> 1234 = 0x04D2
    assert format_frame(WireFrame(0, b"\x01"), timestamp_ms=61234) == b"t000101" + b"04D2\r"


def test_slcan_channel_answers_python_cans_open_sequence():
    ch = SlcanChannel()
    sent, rates = [], []
    tx = sent.append
    answers = [ch.command(c, lambda f: tx(f) or True, rates.append)
               for c in ("C", "S8", "", "O", "O", "t0012AABB", "V", "N", "F", "Z1", "C",
                         "t0010", "S4", "s4014", "M00000000")]
    assert answers == [b"\r", b"\r", b"\r", b"\r", b"\a", b"z\r", b"V1013\r", b"NEMU1\r",
                       b"F00\r", b"\a", b"\r", b"\a", b"\r", b"\r", b"\a"]
    assert [f.data for f in sent] == [b"\xaa\xbb"]
    assert rates == [1e6, 125e3, 1e6]
    for rate in (1_000_000, 500_000, 125_000):            # what python-can's timing sends
        t = can.BitTiming.from_sample_point(f_clock=8_000_000, bitrate=rate, sample_point=75)
        assert btr_bitrate(f"{t.btr0:02X}{t.btr1:02X}") == rate
    assert ch.bells == 4 and ch.bell_reasons["O while open"] == 1


def test_the_table_driven_stuff_count_is_the_bit_by_bit_rule_on_random_frames():
    """stuff_bits_exact (CRC a byte at a time, stuffing 8 bits a step from tables) against
    the rule applied bit by bit to _frame_bitstream (SOF .. CRC, bit-wise CRC)."""
    import random
    rng = random.Random(7)
    for _ in range(3000):
        ext, rem = rng.random() < 0.3, rng.random() < 0.1
        can_id = rng.randrange(1 << (29 if ext else 11))
        data = bytes(rng.choice([0x00, 0xFF, 0x55, rng.randrange(256)])
                     for _ in range(rng.randrange(9)))
        bits = T._frame_bitstream(can_id, data, ext, rem, None)
        value, width = T._stuffable(can_id, data, ext, rem, None)
        assert format(value, f"0{width}b") == "".join(map(str, bits))
        assert T.stuff_bits_exact(can_id, data, extended=ext, remote=rem) == \
            T._stuff_run(-1, 0, bits)[2]
