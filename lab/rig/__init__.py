"""The rig, the one interface the lab procedure talks to (drives, F/T sensor, block, clock), with
its back-ends (:mod:`~lab.rig.rig`, chosen by :func:`lab.rig.kinds.open_rig`): ``sim``, the
pybullet world behind emulated MIT-mode drives and an emulated ATI Net F/T in lock-step,
``emulated`` (:mod:`~lab.rig.emulated`), the hardware rig's host side against that world in
another process over slcan ptys and UDP in wall-clock time (:mod:`~lab.rig.emulated_world`: the
world there), and ``hardware``, the same drive bus on SocketCAN and the sensor on its address.

Imports lab.protocol, lab.control, lab.sim (the simulated rig's world) and lab.logs (the
recorder the bus logs to), and drivers/; only the runner (lab.procedure) opens a rig.
"""
