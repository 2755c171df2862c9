"""The hardware rig's F/T watchdog: a sensor that stops streaming puts the drives in the safe
state (virtual CAN drives and the UDP emulator stand in for the hardware)."""
import re
from types import SimpleNamespace

import numpy as np
import pytest

from drivers.ati_emulator import AtiEmulator
from drivers.ati_netft import CMD_SET_BIAS, NetFT
from drivers.drive_bus import BusState
from drivers.emulators import EmulatedRig
from drivers.faults import StaleSensorFault
from drivers.plant import IdealJointPlant
from drivers.testing import unique_channel
from lab.control.controller import DriveCommand
from lab.protocol.config import BusGroupConfig
from lab.rig.rig import HardwareRig, RigConfig

# what bus_config reads of a robot model (no URDF needed for the drive side)
ROBOT = SimpleNamespace(nq=2, joint_names=("j1", "j2"), q_lower=[-2.0, -2.0],
                        q_upper=[2.0, 2.0], v_max=[5.0, 5.0], tau_max=[10.0, 10.0])
HOLD = DriveCommand(p_ref=np.zeros(2), v_ref=np.zeros(2), kp=np.full(2, 20.0),
                    kd=np.full(2, 1.0), tau_ff=np.zeros(2))


def test_rig_config_default_age_is_sane():
    assert 0.005 <= RigConfig().ft_max_age_s <= 0.5


def test_stale_ft_sample_faults_the_hardware_rig():
    buses = (BusGroupConfig(unique_channel(), ("j1",)), BusGroupConfig(unique_channel(), ("j2",)))
    cfg = RigConfig(kind="hardware", drive_ids=(1, 2), can_interface="virtual", buses=buses,
                    ft_address="127.0.0.1", ft_max_age_s=0.25)
    rig = HardwareRig(ROBOT, cfg, rate_hz=500.0)
    emu = AtiEmulator(lambda: np.zeros(6))
    drives = EmulatedRig.from_configs(IdealJointPlant(2), [m.config for m in rig.bus.members])
    rig.bus.on_sent = drives.on_sent          # drives answer in lock-step, no reply deadline
    rig.ft = NetFT(*emu.address, time_ns=rig.clock.now_ns)
    try:
        rig.start()
        assert emu.wait_streaming() and emu.wait_for_command(CMD_SET_BIAS)
        rig.arm()
        n = 0
        for _ in range(100):                  # a sample every period: no fault
            n += emu.emit(1)
            assert rig.ft.wait_for_samples(n)
            rig.cycle(HOLD)
        assert rig.bus.state is BusState.ARMED and rig.ft.age_s() < 0.25
        with pytest.raises(StaleSensorFault, match="rig.ft_max_age_s 0.25 s") as ei:
            for k in range(10_000):           # the sensor falls silent (2 ms a cycle)
                rig.cycle(HOLD)
        age = float(re.search(r"sample is (\d+\.\d+) s old", str(ei.value)).group(1))
        assert 0.25 <= age < 1.25 and k >= 1     # caught soon after the limit (printed to 1 ms), not before
        assert ei.value.safe_state_reached
        assert rig.bus.state is BusState.FAULTED and drives.all_in_safe_state()
    finally:
        rig.close()
        drives.close()
        emu.close()


def test_rig_limits_reach_the_drive_bus():
    cfg = RigConfig(drive_ids=(3, 4), max_temperature_c=65.0, damping_kd=1.0)
    from lab.rig.buses import bus_config
    buses = bus_config(ROBOT, cfg, 500.0, "virtual")      # the default split: j1 | j2
    assert [b.bus.channel for b in buses] == ["can0", "can1"]
    assert all(b.bus.max_temperature_c == 65.0 for b in buses)
    assert [[d.can_id for d in b.drives] for b in buses] == [[3], [4]]
