"""Wire time of classic CAN frames and the bus load of an MIT-mode control loop
(pure functions, SI units: bits, bit/s, s, Hz).

Frame format (CAN 2.0A, standard 11-bit identifier, data frame; ISO 11898-1
classic format), in transmission order::

    field                       bits   stuffed?
    SOF  start of frame            1   yes
    identifier                    11   yes
    RTR  remote request            1   yes
    IDE  identifier extension      1   yes
    r0   reserved                  1   yes
    DLC  data length code          4   yes
    data                          8n   yes
    CRC  sequence                 15   yes      -> 34 + 8n stuffable bits
    CRC delimiter                  1   no
    ACK slot                       1   no
    ACK delimiter                  1   no
    EOF  end of frame              7   no
    IFS  interframe space          3   no       (intermission: the bus is not
                                                 free for the next SOF before)
                                 ---
                                 47 + 8n bits without stuffing

Bit stuffing (ISO 11898-1 §10.5): from SOF to the end of the CRC sequence,
after five consecutive bits of equal value the transmitter inserts one bit of
the opposite value (which counts towards the next run).  The worst case is a
first stuff bit after 5 bits and one after every further 4, i.e.
``floor((34 + 8n - 1) / 4)`` stuff bits.  :func:`stuff_bits_exact` counts the
stuff bits of a concrete frame (CRC-15 included).

CAN 2.0B extended frames (29-bit id: SRR, IDE, 18 more id bits, r1) have 54 + 8n
stuffable bits, 67 + 8n in all; remote frames carry no data bits.

Bus load of a control loop: every cycle the host sends one command to each
drive and each drive answers once (:func:`bus_load`).  :data:`MAX_LOAD` is the
planning limit; :func:`check_bus_load` says what to do when it is exceeded.
"""

from __future__ import annotations

import functools
import math

__all__ = [
    "MAX_LOAD",
    "STUFFING_MODES",
    "bus_load",
    "check_bus_load",
    "cycle_bits",
    "frame_bits",
    "frame_bits_exact",
    "frame_time_s",
    "stuff_bits_exact",
    "stuff_bits_worst",
    "stuffable_bits",
]

#: Planning limit on the fraction of the bus a control loop may use.  Above
#: ~80 % the lowest-priority frame's queueing delay grows steeply (a classic
#: rule of thumb of CAN schedulability analysis), there is no room left for
#: error frames and their retransmissions (an error frame costs up to 20 bits
#: plus the resent frame), and the host's send jitter pushes a cycle's frames
#: into the next period.  0.8 also leaves the 20 % most CAN design guides keep
#: for diagnostics and other nodes.
MAX_LOAD = 0.8

STUFFING_MODES = ("none", "worst", "exact")

_OVERHEAD_STD = 47     # 34 stuffable + CRC delim + ACK slot + ACK delim + EOF 7 + IFS 3
_STUFFABLE_STD = 34    # SOF 1 + id 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + CRC 15
_OVERHEAD_EXT = 67     # extended: SOF 1 + id 11 + SRR 1 + IDE 1 + id 18 + RTR 1 + r1 r0 2
_STUFFABLE_EXT = 54    #   + DLC 4 + CRC 15 = 54 stuffable, + 13 unstuffed
_CRC15_POLY = 0x4599   # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1


def _check_n(n_bytes: int) -> int:
    n = int(n_bytes)
    if n != n_bytes or not 0 <= n <= 8:
        raise ValueError(f"a classic CAN frame carries 0..8 data bytes, got {n_bytes!r}")
    return n


def stuffable_bits(n_bytes: int, extended: bool = False) -> int:
    """Bits from SOF to the end of the CRC sequence: 34 + 8n (extended: 54 + 8n)."""
    return (_STUFFABLE_EXT if extended else _STUFFABLE_STD) + 8 * _check_n(n_bytes)


def stuff_bits_worst(n_bytes: int, extended: bool = False) -> int:
    """Most stuff bits a frame with ``n_bytes`` data bytes can need:
    ``floor((stuffable - 1) / 4)``."""
    return (stuffable_bits(n_bytes, extended) - 1) // 4


def frame_bits(n_bytes: int, stuffing: str = "none", extended: bool = False) -> int:
    """Bits a data frame occupies the bus, interframe space included:
    47 + 8n (extended 67 + 8n), plus the worst-case stuff bits with
    ``stuffing="worst"``.  (``"exact"`` needs the frame: :func:`frame_bits_exact`.)"""
    n = _check_n(n_bytes)
    base = (_OVERHEAD_EXT if extended else _OVERHEAD_STD) + 8 * n
    if stuffing == "none":
        return base
    if stuffing == "worst":
        return base + stuff_bits_worst(n, extended)
    raise ValueError(f"stuffing must be 'none' or 'worst' here, got {stuffing!r}")


def frame_time_s(n_bytes: int, bitrate: float, stuffing: str = "none",
                 extended: bool = False) -> float:
    """Wire time [s] of one data frame at ``bitrate`` [bit/s]."""
    if not bitrate > 0:
        raise ValueError(f"bitrate must be > 0, got {bitrate!r}")
    return frame_bits(n_bytes, stuffing, extended) / float(bitrate)


# ------------------------------------------------------------ exact stuffing
def _frame_bitstream(can_id: int, data: bytes, extended: bool, remote: bool,
                     dlc: int | None) -> list[int]:
    """SOF .. end of CRC of a concrete frame (0 = dominant)."""
    dlc = len(data) if dlc is None else dlc
    bits: list[int] = [0]                                    # SOF

    def put(value: int, width: int) -> None:
        bits.extend((value >> (width - 1 - i)) & 1 for i in range(width))

    if extended:
        put(can_id >> 18, 11)
        put(1, 1)                                            # SRR (recessive)
        put(1, 1)                                            # IDE (recessive: extended)
        put(can_id & 0x3FFFF, 18)
        put(1 if remote else 0, 1)                           # RTR
        put(0, 2)                                            # r1, r0
    else:
        put(can_id, 11)
        put(1 if remote else 0, 1)                           # RTR
        put(0, 2)                                            # IDE (dominant), r0
    put(dlc, 4)
    if not remote:
        for b in data:
            put(b, 8)
    crc = 0
    for b in bits:
        nxt = b ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= _CRC15_POLY
    put(crc, 15)
    return bits


def _crc15_table() -> tuple[int, ...]:
    """CRC-15/CAN of one byte from a register whose top 8 bits it meets (MSB first)."""
    out = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC15_POLY if crc & 0x4000 else crc << 1) & 0x7FFF
        out.append(crc)
    return tuple(out)


_CRC15_TABLE = _crc15_table()


def _stuff_run(last: int, run: int, bits) -> tuple[int, int, int]:
    """The stuffing rule over ``bits`` from a run of ``run`` bits equal to ``last``:
    (last, run, stuff bits inserted)."""
    count = 0
    for b in bits:
        if b == last:
            run += 1
        else:
            last, run = b, 1
        if run == 5:                      # insert the complement; it starts a new run
            count += 1
            last, run = 1 - b, 1
    return last, run, count


def _stuff_tables() -> tuple:
    """Per chunk width w (1..8): [state][w-bit chunk] -> (state, stuff bits), a state being
    last * 4 + run - 1 (run 1..4: a fifth equal bit is always stuffed)."""
    out = [None]
    for w in range(1, 9):
        tab = []
        for state in range(8):
            row = []
            for v in range(1 << w):
                last, run, n = _stuff_run(state // 4, state % 4 + 1,
                                          ((v >> (w - 1 - i)) & 1 for i in range(w)))
                row.append((last * 4 + run - 1, n))
            tab.append(tuple(row))
        out.append(tuple(tab))
    return tuple(out)


_STUFF_TABLES = _stuff_tables()


def _stuffable(can_id: int, data: bytes, extended: bool, remote: bool,
               dlc: int | None) -> tuple[int, int]:
    """SOF .. end of CRC as (an integer, its width in bits; SOF the top bit): the bits of
    :func:`_frame_bitstream`, the CRC a byte at a time through a table."""
    dlc = len(data) if dlc is None else dlc
    if extended:
        # SOF 0 on top; id 11, SRR 1, IDE 1, id 18, RTR, r1 r0 0, DLC 4
        head = ((can_id >> 18) << 27 | 0b11 << 25 | (can_id & 0x3FFFF) << 7
                | (1 if remote else 0) << 6 | dlc, 39)
    else:
        head = (can_id << 7 | (1 if remote else 0) << 6 | dlc, 19)   # id, RTR, IDE r0 0, DLC
    value, width = head
    crc, table = 0, _CRC15_TABLE
    for i in range(width - 1, width - 1 - width % 8, -1):   # the odd bits bit by bit
        nxt = ((value >> i) & 1) ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= _CRC15_POLY
    for i in range(width // 8 - 1, -1, -1):                # then the header's bytes
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ (value >> 8 * i)) & 0xFF]
    if not remote:
        for byte in data:
            crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
        value = value << 8 * len(data) | int.from_bytes(data, "big")
        width += 8 * len(data)
    return value << 15 | crc, width + 15


@functools.lru_cache(maxsize=4096)       # a held arm sends the same commands every cycle
def _stuff_count(can_id: int, data: bytes, extended: bool, remote: bool,
                 dlc: int | None) -> int:
    value, width = _stuffable(can_id, data, extended, remote, dlc)
    tables = _STUFF_TABLES
    state, count = 4, 0                   # as after a recessive bit: SOF starts a run
    lead = width % 8
    if lead:
        state, count = tables[lead][state][value >> (width - lead)]
    tab8 = tables[8]
    for i in range(8 * (width // 8 - 1), -8, -8):
        state, n = tab8[state][(value >> i) & 0xFF]
        count += n
    return count


def stuff_bits_exact(can_id: int, data: bytes = b"", *, extended: bool = False,
                     remote: bool = False, dlc: int | None = None) -> int:
    """Stuff bits the transmitter inserts into this concrete frame (SOF .. CRC): after five
    equal bits their complement, which counts towards the next run (run by run: the wire
    model computes this for every frame it carries)."""
    data = bytes(data)
    _check_n(len(data))
    if not 0 <= can_id < (1 << (29 if extended else 11)):
        raise ValueError(f"CAN id {can_id:#x} does not fit {'29' if extended else '11'} bits")
    return _stuff_count(can_id, data, bool(extended), bool(remote), dlc)


def frame_bits_exact(can_id: int, data: bytes = b"", *, extended: bool = False,
                     remote: bool = False, dlc: int | None = None) -> int:
    """Bits this concrete frame occupies the bus (its own stuff bits included)."""
    n = 0 if remote else len(data)
    return frame_bits(n, "none", extended) + stuff_bits_exact(
        can_id, data, extended=extended, remote=remote, dlc=dlc)


# ------------------------------------------------------------------ bus load
def cycle_bits(drives: int, command_bytes: int = 8, reply_bytes: int = 6,
               stuffing: str = "worst") -> int:
    """Bits of one control cycle: one command and one reply per drive."""
    if int(drives) != drives or drives < 0:
        raise ValueError(f"drives must be a whole number >= 0, got {drives!r}")
    return int(drives) * (frame_bits(command_bytes, stuffing) + frame_bits(reply_bytes, stuffing))


def bus_load(drives: int, rate_hz: float, bitrate: float, command_bytes: int = 8,
             reply_bytes: int = 6, stuffing: str = "worst") -> float:
    """Fraction of the bus' time a control loop at ``rate_hz`` needs: per cycle one
    ``command_bytes`` command and one ``reply_bytes`` reply per drive, at
    ``bitrate`` [bit/s], with worst-case (``"worst"``) or no (``"none"``) stuffing.
    Above 1 the loop cannot run at that rate on one bus at all."""
    if not rate_hz > 0 or not bitrate > 0:
        raise ValueError(f"rate_hz and bitrate must be > 0, got {rate_hz!r}, {bitrate!r}")
    return cycle_bits(drives, command_bytes, reply_bytes, stuffing) * float(rate_hz) / bitrate


def check_bus_load(drives: int, rate_hz: float, bitrate: float, command_bytes: int = 8,
                   reply_bytes: int = 6, stuffing: str = "worst",
                   max_load: float = MAX_LOAD) -> str | None:
    """None if the loop fits under ``max_load``; otherwise a message with the computed
    load and the ways out."""
    load = bus_load(drives, rate_hz, bitrate, command_bytes, reply_bytes, stuffing)
    if load <= max_load:
        return None
    per_bus = cycle_bits(1, command_bytes, reply_bytes, stuffing) * rate_hz / bitrate
    fit = math.floor(max_load / per_bus) if per_bus > 0 else drives
    channels = math.ceil(drives / fit) if fit > 0 else None
    max_rate = max_load * bitrate / cycle_bits(drives, command_bytes, reply_bytes, stuffing)
    split = (f"split the drives over {channels} CAN channels ({fit} per bus at most)"
             if channels else "no drive fits one bus at this rate: lower the rate")
    return (f"CAN bus load {load:.0%} ({drives} drives x ({command_bytes}-byte command + "
            f"{reply_bytes}-byte reply) at {rate_hz:g} Hz on {bitrate / 1e6:g} Mbit/s, "
            f"{stuffing} bit stuffing: {cycle_bits(drives, command_bytes, reply_bytes, stuffing)}"
            f" bits per cycle) exceeds the {max_load:.0%} limit.  Ways out: {split}; lower "
            f"the rate to {max_rate:.0f} Hz or less; or use CAN FD (higher data phase "
            f"bitrate), if the drives support it.")
