"""Library entry points of the drives validate their arguments (issue 24, item 6): a
JointCommand refuses a bool, a string, None, NaN / inf and a negative gain when it is
made; DriveBus.cycle_arrays and DriveBus.cycle refuse them before anything of the cycle
is sent; a valid command still packs to the bytes it always did."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from drivers.drive_bus import BusState
from drivers.faults import InvalidCommandFault, NonFiniteCommandFault
from drivers.joint_command import COMMAND_FIELDS, JointCommand
from lab.control.clock import SimClock
from lab.control.controller import DriveCommand
from lab.rig.rig import Rig
from test_drivers_bus import assert_only_safe_sequence, make  # noqa: F401

VALID = dict(position=0.5, velocity=-1.0, kp=50.0, kd=1.0, torque_ff=0.25)

# Frames the bus sent for these five commands (drives j1..j5, MINI_CHEETAH ranges, joint
# limits q +-3 rad, v +-20 rad/s, tau +-12 N m) before the arguments were validated: the
# fourth is clamped (q, v, kp, kd, tau_ff all beyond the limits), the fifth is given as ints.
COMMANDS = [JointCommand(0.5, -1.0, 50.0, 1.0, 0.25), JointCommand(),
            JointCommand(-2.0, 3.0, 500.0, 5.0, -12.0), JointCommand(5.0, -100.0, 900.0, 9.0, 50.0),
            JointCommand(1, 2, 30, 1, 0)]
FRAMES = [bytes.fromhex(h) for h in ("851e7e019933381b", "7fff7ff0000007ff", "6b8485effffff2aa",
                                     "9eb7589ffffffd54", "8a3c83e0f53337ff")]


def _cmd(**bad):
    return JointCommand(**{**VALID, **bad})


# ------------------------------------------------------------ JointCommand, when made
def test_bool_gain_is_refused():
    with pytest.raises(TypeError, match=r"JointCommand\.kp: .*bool is not a number.*True"):
        JointCommand(kp=True)


@pytest.mark.parametrize("field", COMMAND_FIELDS)
@pytest.mark.parametrize("bad", [True, False, np.True_])
def test_bool_is_refused_in_every_field(field, bad):
    with pytest.raises(TypeError, match=rf"JointCommand\.{field}: must be a finite number"):
        _cmd(**{field: bad})


@pytest.mark.parametrize("field", COMMAND_FIELDS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, np.float64("nan"), 10 ** 400])
def test_non_finite_is_refused(field, bad):
    with pytest.raises(ValueError, match=rf"JointCommand\.{field}: must be a finite number"):
        _cmd(**{field: bad})


def test_nan_gain_is_refused():
    with pytest.raises(ValueError, match=r"JointCommand\.kp: must be a finite number >= 0"):
        JointCommand(kp=math.nan)


@pytest.mark.parametrize("field", ["kp", "kd"])
@pytest.mark.parametrize("bad", [-1, -1.0, -1e-9])
def test_negative_gain_is_refused(field, bad):
    # the MIT gain fields start at 0 (mit_protocol.MINI_CHEETAH: kp_min = kd_min = 0)
    with pytest.raises(ValueError, match=rf"JointCommand\.{field}: must be a finite number >= 0"):
        _cmd(**{field: bad})


@pytest.mark.parametrize("field", COMMAND_FIELDS)
@pytest.mark.parametrize("bad", ["1", "1.0", b"1", None, 1j, [1.0], np.array(1.0), object()])
def test_a_value_that_is_no_real_number_is_refused(field, bad):
    with pytest.raises(TypeError, match=rf"JointCommand\.{field}: must be a finite number"):
        _cmd(**{field: bad})


def test_string_position_is_refused():
    with pytest.raises(TypeError, match=r"JointCommand\.position: .*not str.*'1'"):
        JointCommand(position="1")


def test_signed_fields_and_numeric_types_are_taken():
    c = JointCommand(-3.0, -20.0, 0.0, 0.0, -12.0)
    assert (c.position, c.velocity, c.torque_ff) == (-3.0, -20.0, -12.0)
    c = JointCommand(np.float32(0.5), np.int64(2), np.float64(50.0), 1, 0)
    assert c.kp == 50.0 and c.velocity == 2
    assert JointCommand(kp=-0.0).kp == 0.0


# ------------------------------------------------------------------ the same bytes
def test_valid_commands_pack_to_the_same_bytes(make):
    s = make().armed()
    s.host_frames()
    s.bus.cycle(COMMANDS)
    assert [d for _, d in s.host_frames()] == FRAMES
    assert s.bus.stats.frames.clamped == 1


def test_cycle_arrays_pack_to_the_same_bytes(make):
    s = make().armed()
    s.host_frames()
    cols = [[getattr(c, f) for c in COMMANDS] for f in COMMAND_FIELDS]
    s.bus.cycle_arrays(cols[0], np.array(cols[1]), *cols[2:])
    assert [d for _, d in s.host_frames()] == FRAMES


# --------------------------------------------- the bus: refused before anything is sent
def _refused(s, exc, match, call):
    s.host_frames()
    with pytest.raises(exc, match=match) as ei:
        call()
    assert isinstance(ei.value, ValueError)
    assert_only_safe_sequence(s.host_frames(), s.ids)       # nothing of the cycle went out
    assert s.bus.state is BusState.FAULTED and s.rig.all_in_safe_state()
    return ei.value


@pytest.mark.parametrize("field", COMMAND_FIELDS)
@pytest.mark.parametrize("bad", [True, np.True_, [0.0, True, 0.0, 0.0, 0.0],
                                 np.array([True] * 5), "1", ["0", "1", "2", "3", "4"]])
def test_cycle_arrays_refuses_bools_and_strings(make, field, bad):
    s = make().armed()
    args = {f: 20.0 if f == "kp" else 1.0 if f == "kd" else 0.0 for f in COMMAND_FIELDS}
    _refused(s, InvalidCommandFault, rf"command arrays for 5 drives: {field}=",
             lambda: s.bus.cycle_arrays(**{**args, field: bad}))


@pytest.mark.parametrize("field", ["kp", "kd"])
def test_cycle_arrays_refuses_a_negative_gain(make, field):
    s = make().armed()
    gains = {"kp": 20.0, "kd": 1.0, field: [1.0, 1.0, -1.0, 1.0, 1.0]}
    f = _refused(s, InvalidCommandFault, rf"JointCommand\.{field}: must be a finite number >= 0",
                 lambda: s.bus.cycle_arrays(0.0, 0.0, **gains))
    assert f.drive == "j3"


@pytest.mark.parametrize("bad", [math.nan, math.inf, None])
def test_cycle_arrays_refuses_non_finite_values(make, bad):
    s = make().armed()
    f = _refused(s, NonFiniteCommandFault, r"non-finite kd=",
                 lambda: s.bus.cycle_arrays(0.0, kp=20.0, kd=[1.0, bad, 1.0, 1.0, 1.0]))
    assert f.drive == "j2"


@pytest.mark.parametrize("bad", [True, False])
def test_cycle_refuses_a_bool_in_any_command_object(make, bad):
    s = make().armed()
    cmds = s.hold()
    cmds[3] = SimpleNamespace(**{**VALID, "kp": bad})
    f = _refused(s, InvalidCommandFault, rf"kp={bad} in SimpleNamespace is not a number",
                 lambda: s.bus.cycle(cmds))
    assert f.drive == "j4"


def test_a_nan_from_the_controller_faults_the_rig_to_the_safe_state(make):
    s = make(n=2).armed()
    rig = Rig(s.bus, None, SimClock(), s.bus.names)
    hold = DriveCommand(p_ref=np.zeros(2), v_ref=np.zeros(2), kp=np.full(2, 20.0),
                        kd=np.full(2, 1.0), tau_ff=np.zeros(2))
    rig.cycle(hold)
    bad = DriveCommand(p_ref=np.array([0.0, np.nan]), v_ref=np.zeros(2), kp=np.full(2, 20.0),
                       kd=np.full(2, 1.0), tau_ff=np.zeros(2))
    f = _refused(s, NonFiniteCommandFault, r"non-finite position=nan", lambda: rig.cycle(bad))
    assert f.drive == "j2"


# ------------------------------------------------ the drive's own limit: the URDF's effort
def test_a_drive_built_from_its_spec_never_outputs_more_than_the_joints_effort_limit():
    """A URDF is taken at its word: a PD law asking for more than the joint's effort limit
    (12 N·m here, the model encoding ±18) gets the limit from the drive, as a drive whose
    current limit the rig set at bring-up; without a spec only the model's range applies."""
    from drivers.drive_config import DriveSpec, JointLimits
    from drivers.emulators import EmulatedRig
    from drivers.mit_protocol import MINI_CHEETAH, MitCommand
    from drivers.plant import IdealJointPlant

    spec = DriveSpec("j1", 1, MINI_CHEETAH, JointLimits(-3.0, 3.0, 20.0, 12.0))
    rig = EmulatedRig(IdealJointPlant(1), [spec], channel="limit-test")
    try:
        emu = rig.emulators[0]
        emu.motor_mode = True
        for p_ref, expect in ((2.0, 12.0), (-2.0, -12.0), (0.05, 0.05 * 100.0)):
            emu.command = MitCommand(position=p_ref, velocity=0.0, kp=100.0, kd=0.0)
            assert emu.torque(0.0, 0.0) == pytest.approx(expect)
    finally:
        rig.close()
    from drivers.emulators import DriveEmulator
    free = DriveEmulator(1, MINI_CHEETAH, 0)
    free.motor_mode = True
    free.command = MitCommand(position=2.0, velocity=0.0, kp=100.0, kd=0.0)
    assert free.torque(0.0, 0.0) == pytest.approx(MINI_CHEETAH.t_max)
