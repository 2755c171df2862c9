"""MIT-mode actuator CAN protocol: pure packing / unpacking functions.

The widely used "MIT mode" protocol (Ben Katz' mini-cheetah motor controller
firmware and the many drives that copied it: CubeMars AK, T-Motor, ...).

Command frame (host -> drive, CAN id = drive id, 8 bytes)::

    byte 0   p[15:8]
    byte 1   p[7:0]
    byte 2   v[11:4]
    byte 3   v[3:0]  << 4 | kp[11:8]
    byte 4   kp[7:0]
    byte 5   kd[11:4]
    byte 6   kd[3:0] << 4 | t[11:8]
    byte 7   t[7:0]

Reply frame (drive -> host, CAN id = host id, 6 or 8 bytes)::

    byte 0   drive id
    byte 1   p[15:8]
    byte 2   p[7:0]
    byte 3   v[11:4]
    byte 4   v[3:0] << 4 | t[11:8]
    byte 5   t[7:0]
    byte 6   temperature (raw, model dependent; 8-byte replies only)
    byte 7   error code  (raw, model dependent; 8-byte replies only)

Each field is an unsigned integer mapped linearly onto ``[min, max]`` of the
drive model: ``x = u * (max - min) / (2**bits - 1) + min``.  Float -> int uses
truncation towards zero after clamping, exactly like the reference firmware
(``(int)((x - min) * ((1 << bits) - 1) / (max - min))``), which gives e.g. the
reference vector ``7f ff 7f f0 00 00 07 ff`` for an all-zero command.

Special frames: ``FF FF FF FF FF FF FF FC`` enter motor mode, ``...FD`` exit
motor mode, ``...FE`` set the current position as zero.

The drive runs the law (thesis eq. 4.13)::

    tau = Kp (p_ref - q) + Kd (v_ref - v) + tau_ff

see :func:`drive_torque`.  All quantities are SI (rad, rad/s, N m, N m/rad,
N m s/rad).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

P_BITS = 16
V_BITS = 12
KP_BITS = 12
KD_BITS = 12
T_BITS = 12

COMMAND_LENGTH = 8
REPLY_LENGTHS = (6, 8)

ENTER_MOTOR_MODE = bytes((0xFF,) * 7 + (0xFC,))
EXIT_MOTOR_MODE = bytes((0xFF,) * 7 + (0xFD,))
ZERO_POSITION = bytes((0xFF,) * 7 + (0xFE,))
SPECIAL_FRAMES = {
    ENTER_MOTOR_MODE: "enter_motor_mode",
    EXIT_MOTOR_MODE: "exit_motor_mode",
    ZERO_POSITION: "zero_position",
}


class ProtocolError(ValueError):
    """A frame cannot be packed or unpacked (wrong length, bad value, bad model)."""


@dataclass(frozen=True)
class DriveModel:
    """Field ranges of one drive model (firmware dependent; take them from the
    drive's documentation).  Units: rad, rad/s, N m/rad, N m s/rad, N m."""

    name: str
    p_min: float
    p_max: float
    v_min: float
    v_max: float
    kp_min: float
    kp_max: float
    kd_min: float
    kd_max: float
    t_min: float
    t_max: float
    #: reply byte 6 -> degrees Celsius: ``raw - temperature_offset_c`` (CubeMars AK and
    #: most MIT-mode firmwares send the temperature + 40 as one unsigned byte)
    temperature_offset_c: float = 40.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.temperature_offset_c):
            raise ProtocolError(f"drive model {self.name!r}: temperature_offset_c must be "
                                f"finite, got {self.temperature_offset_c}")
        for lo, hi in (("p_min", "p_max"), ("v_min", "v_max"), ("kp_min", "kp_max"),
                       ("kd_min", "kd_max"), ("t_min", "t_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (math.isfinite(a) and math.isfinite(b)) or not a < b:
                raise ProtocolError(
                    f"drive model {self.name!r}: need finite {lo} < {hi}, got {a} and {b}")

    @classmethod
    def from_dict(cls, name: str, d: Mapping[str, Any]) -> "DriveModel":
        """Build from a configuration mapping (e.g. a YAML section); ``name``
        is used unless the mapping has its own ``name`` key."""
        keys = [f.name for f in fields(cls) if f.name != "name"]
        missing = [k for k in keys if k not in d and k not in _OPTIONAL_MODEL_KEYS]
        unknown = [k for k in d if k not in keys and k != "name"]
        if missing or unknown:
            raise ProtocolError(
                f"drive model {name!r}: missing keys {missing}, unknown keys {unknown}")
        vals = {}
        for k in keys:
            if k not in d:
                continue
            try:
                vals[k] = float(d[k])
            except (TypeError, ValueError):
                raise ProtocolError(f"drive model {name!r}: field {k!r}: must be a number, "
                                    f"got {d[k]!r}") from None
        return cls(name=str(d.get("name", name)), **vals)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    # quantisation steps (one LSB of each field)
    @property
    def p_step(self) -> float:
        return (self.p_max - self.p_min) / ((1 << P_BITS) - 1)

    @property
    def v_step(self) -> float:
        return (self.v_max - self.v_min) / ((1 << V_BITS) - 1)

    @property
    def kp_step(self) -> float:
        return (self.kp_max - self.kp_min) / ((1 << KP_BITS) - 1)

    @property
    def kd_step(self) -> float:
        return (self.kd_max - self.kd_min) / ((1 << KD_BITS) - 1)

    @property
    def t_step(self) -> float:
        return (self.t_max - self.t_min) / ((1 << T_BITS) - 1)

    def temperature_c(self, raw: int | None) -> float | None:
        """Reply temperature byte -> degrees Celsius (None for 6-byte replies)."""
        return None if raw is None else raw - self.temperature_offset_c

    def temperature_raw(self, celsius: float) -> int:
        """Degrees Celsius -> the reply's temperature byte (what a drive sends)."""
        return min(max(int(round(celsius + self.temperature_offset_c)), 0), 0xFF)


_OPTIONAL_MODEL_KEYS = ("temperature_offset_c",)


def load_drive_models(section: Mapping[str, Mapping[str, Any]]) -> dict[str, DriveModel]:
    """``{model_name: {p_min: .., p_max: .., ...}}`` -> ``{model_name: DriveModel}``."""
    return {str(name): DriveModel.from_dict(str(name), d) for name, d in section.items()}


#: Ben Katz' mini-cheetah controller defaults (the reference-vector ranges).
#: Other drives (CubeMars AK..., etc.) use other ranges: configure them.
MINI_CHEETAH = DriveModel("mini_cheetah", -12.5, 12.5, -65.0, 65.0,
                          0.0, 500.0, 0.0, 5.0, -18.0, 18.0)


@dataclass(frozen=True)
class MitCommand:
    """One MIT-mode command, SI units."""

    position: float = 0.0
    velocity: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    torque: float = 0.0


@dataclass(frozen=True)
class MitReply:
    """One decoded reply.  ``temperature_raw``/``error_code`` only for 8-byte
    replies (None otherwise); their meaning is model dependent."""

    drive_id: int
    position: float
    velocity: float
    torque: float
    temperature_raw: int | None = None
    error_code: int | None = None


def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Clamp ``x`` into ``[x_min, x_max]`` and map to ``0 .. 2**bits - 1``
    (truncation, as in the reference firmware).  NaN and +-inf are refused."""
    if not math.isfinite(x):
        raise ProtocolError(f"cannot pack non-finite value {x!r}")
    if x <= x_min:
        return 0
    top = (1 << bits) - 1
    if x >= x_max:
        return top
    u = int((x - x_min) * top / (x_max - x_min))
    return top if u > top else u


def uint_to_float(u: int, x_min: float, x_max: float, bits: int) -> float:
    """Inverse of :func:`float_to_uint` (up to one quantisation step)."""
    return u * (x_max - x_min) / ((1 << bits) - 1) + x_min


def pack_command(cmd: MitCommand, model: DriveModel) -> bytes:
    """Pack a command into the 8-byte MIT frame (values are clamped to the model
    ranges; NaN/inf raise :class:`ProtocolError`).  Callers that must not clamp
    silently (the drive bus) clamp and check themselves before calling this."""
    m = model
    p = float_to_uint(cmd.position, m.p_min, m.p_max, P_BITS)
    v = float_to_uint(cmd.velocity, m.v_min, m.v_max, V_BITS)
    kp = float_to_uint(cmd.kp, m.kp_min, m.kp_max, KP_BITS)
    kd = float_to_uint(cmd.kd, m.kd_min, m.kd_max, KD_BITS)
    t = float_to_uint(cmd.torque, m.t_min, m.t_max, T_BITS)
    return bytes((
        p >> 8, p & 0xFF,
        v >> 4, ((v & 0xF) << 4) | (kp >> 8),
        kp & 0xFF,
        kd >> 4, ((kd & 0xF) << 4) | (t >> 8),
        t & 0xFF,
    ))


def unpack_command(data: bytes, model: DriveModel) -> MitCommand:
    """Decode an 8-byte command frame (what a drive does).  Special frames are
    not commands: check :func:`special_frame_kind` first."""
    if len(data) != COMMAND_LENGTH:
        raise ProtocolError(f"command frame must be 8 bytes, got {len(data)}")
    m = model
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    # uint_to_float's expression inlined (the emulated drives decode 5000 frames a second)
    return MitCommand(p * (m.p_max - m.p_min) / 65535 + m.p_min,
                      v * (m.v_max - m.v_min) / 4095 + m.v_min,
                      kp * (m.kp_max - m.kp_min) / 4095 + m.kp_min,
                      kd * (m.kd_max - m.kd_min) / 4095 + m.kd_min,
                      t * (m.t_max - m.t_min) / 4095 + m.t_min)


def pack_reply(reply: MitReply, model: DriveModel, length: int = 6) -> bytes:
    """Encode a reply (what a drive does).  ``length`` 6, or 8 with the
    temperature and error-code bytes (0 when None)."""
    return pack_reply_values(reply.drive_id, reply.position, reply.velocity, reply.torque,
                             reply.temperature_raw, reply.error_code, model, length)


def pack_reply_values(drive_id: int, position: float, velocity: float, torque: float,
                      temperature_raw: int | None, error_code: int | None, model: DriveModel,
                      length: int = 6) -> bytes:
    """:func:`pack_reply` from the values (an emulated drive: no :class:`MitReply` made)."""
    if length not in REPLY_LENGTHS:
        raise ProtocolError(f"reply length must be 6 or 8, got {length}")
    if not 0 <= drive_id <= 0xFF:
        raise ProtocolError(f"drive id {drive_id} does not fit in one byte")
    m = model
    p = float_to_uint(position, m.p_min, m.p_max, P_BITS)
    v = float_to_uint(velocity, m.v_min, m.v_max, V_BITS)
    t = float_to_uint(torque, m.t_min, m.t_max, T_BITS)
    if length == 8:
        return bytes((drive_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF,
                      (temperature_raw or 0) & 0xFF, (error_code or 0) & 0xFF))
    return bytes((drive_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF))


def unpack_reply(data: bytes, model: DriveModel) -> MitReply:
    """Decode a 6- or 8-byte reply; other lengths raise :class:`ProtocolError`."""
    n = len(data)
    if n not in REPLY_LENGTHS:
        raise ProtocolError(f"reply frame must be 6 or 8 bytes, got {n}")
    m = model
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return MitReply(
        drive_id=data[0],
        position=uint_to_float(p, m.p_min, m.p_max, P_BITS),
        velocity=uint_to_float(v, m.v_min, m.v_max, V_BITS),
        torque=uint_to_float(t, m.t_min, m.t_max, T_BITS),
        temperature_raw=data[6] if n == 8 else None,
        error_code=data[7] if n == 8 else None,
    )


def special_frame_kind(data: bytes) -> str | None:
    """'enter_motor_mode' / 'exit_motor_mode' / 'zero_position' or None."""
    return SPECIAL_FRAMES.get(bytes(data))


def drive_torque(cmd: MitCommand, q: float, v: float) -> float:
    """The drive's control law, thesis eq. (4.13)::

        tau = Kp (p_ref - q) + Kd (v_ref - v) + tau_ff

    (unsaturated; a drive additionally limits it to its torque range).  An
    integral term, if wanted, is computed on the host and sent in ``tau_ff``.
    """
    return cmd.kp * (cmd.position - q) + cmd.kd * (cmd.velocity - v) + cmd.torque
