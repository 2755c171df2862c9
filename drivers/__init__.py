"""Device drivers of the lab workbench and their emulators.

* :mod:`drivers.mit_protocol` -- MIT-mode actuator frames (pure functions).
* :mod:`drivers.drive_config` -- drive models, joint limits, bus settings.
* :mod:`drivers.drive_bus` -- N drives on one python-can bus (lifecycle,
  synchronous cycle with lock-step hook, watchdog, clamps, e-stop), with its
  helpers :mod:`drivers.joint_command`, :mod:`drivers.joint_states`,
  :mod:`drivers.command_frames`, :mod:`drivers.frame_io`,
  :mod:`drivers.bus_recording`, :mod:`drivers.bus_stats` and
  :mod:`drivers.sigint_estop`.
* :mod:`drivers.drive_group` -- drives on several CAN buses as one (one
  DriveBus per channel, one safe state for all; :mod:`drivers.bus_member`).
* :mod:`drivers.rdt_protocol` -- the ATI Net F/T RDT wire format;
  :mod:`drivers.ati_netft` -- its client over UDP.
* :mod:`drivers.plant`, :mod:`drivers.emulators`, :mod:`drivers.ati_emulator`
  -- the simulated rig's devices.
* :mod:`drivers.can_timing` -- classic CAN frame times and bus load (pure);
  :mod:`drivers.can_wire` -- an emulated CAN wire in arbitration order.
* The slcan rig (the hardware path over a pty, in wall-clock time):
  :mod:`drivers.slcan_adapter` (the adapter process), :mod:`drivers.slcan_protocol`
  (its line protocol), :mod:`drivers.slcan_drives` (drives + plant on the
  monotonic clock), :mod:`drivers.slcan_rig` (the host's end: start the process,
  control it, open the python-can bus).
"""

from .ati_netft import FTCalibration, FTSample, FTStats, NetFT
from .drive_bus import BusState, DriveBus
from .drive_config import (BusConfig, ConfigError, DriveBusConfig, DriveSpec, JointLimits,
                           ReplyMargin)
from .drive_group import DriveGroup
from .faults import (BusErrorFault, BusSilentFault, CycleErrorFault, DriveErrorFault, DriveFault,
                     EmergencyStop, InvalidCommandFault, LifecycleError, NonFiniteCommandFault,
                     OutOfRangeFault, OverTemperatureFault, StaleSensorFault, WatchdogFault)
from .joint_command import JointCommand
from .joint_states import CycleResult, JointState
from .mit_protocol import (MINI_CHEETAH, DriveModel, MitCommand, MitReply, ProtocolError,
                           load_drive_models, pack_command, pack_reply, unpack_command,
                           unpack_reply)
from .plant import IdealJointPlant, JointPlant

__all__ = [
    "BusConfig", "BusErrorFault", "BusSilentFault", "BusState", "ConfigError", "CycleErrorFault",
    "CycleResult", "DriveBus", "DriveBusConfig", "DriveErrorFault", "DriveFault", "DriveGroup",
    "DriveModel",
    "DriveSpec", "EmergencyStop", "InvalidCommandFault", "OverTemperatureFault",
    "StaleSensorFault",
    "FTCalibration", "FTSample", "FTStats", "IdealJointPlant", "JointCommand", "JointLimits",
    "JointPlant", "JointState", "LifecycleError", "MINI_CHEETAH", "MitCommand", "MitReply",
    "NetFT", "NonFiniteCommandFault", "OutOfRangeFault", "ProtocolError", "ReplyMargin",
    "WatchdogFault", "load_drive_models", "pack_command", "pack_reply", "unpack_command",
    "unpack_reply",
]
