"""The simulated lab: the pybullet world (:mod:`~lab.sim.world`: the arm, the table and the
task's object), a plan tracked in it and what became of the object (:mod:`~lab.sim.sim`:
``simulate``, ``SimOutcome``, the checks that a plan fits the protocol's set-up), each task's
lab side (:mod:`lab.sim.objects`: the registry ``LAB_TASKS`` and the pybullet objects), the
independent forward simulation of the planar tasks (:mod:`~lab.sim.planar_sim` on the contact
solver :mod:`~lab.sim.planar_contact`), the Foxglove 3D replay of a push
(:mod:`~lab.sim.replay3d`) and the folder and report of a `lab sim` result
(:mod:`~lab.sim.sim_report`).

Imports lab.protocol, lab.control, lab.report (the outcome metrics, the page and the task
figures) and lab.logs (the recorder the 3D replay writes to) — never lab.planning: planning
runs this package's simulation as the task's physics check, the simulation does not import
planning.  pybullet is imported only when a world is built.
"""
