"""The tracking control that the simulation and the rigs share: the controller (4.13)–(4.15)
and the drives' command (:mod:`~lab.control.controller`), the control loop over any plant
(:mod:`~lab.control.tracking`) and the loop clocks, simulated and real-time
(:mod:`~lab.control.clock`).

Imports lab.protocol (the ``controller`` section) and no other package of lab/; lab.sim,
lab.rig, lab.mpc and the runner track plans through here.
"""
