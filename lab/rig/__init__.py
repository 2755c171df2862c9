"""The rig, the one interface the lab procedure talks to (drives, F/T sensor, block, clock), with
its two back-ends (:mod:`~lab.rig.rig`): ``sim``, the pybullet world behind emulated MIT-mode
drives and an emulated ATI Net F/T, and ``hardware``, the same drive bus on SocketCAN and the
sensor on its address.

Imports lab.protocol, lab.control, lab.sim (the simulated rig's world) and lab.logs (the
recorder the bus logs to), and drivers/; only the runner (lab.procedure) opens a rig.
"""
