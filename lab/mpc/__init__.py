"""`lab mpc`: Algorithm 5.1 (planners.mpc) in closed loop with the pybullet world, real-time
semantics on a simulated clock (:mod:`~lab.mpc.mpc`), and the report of its recordings, the
thesis's NMPC comparison (:mod:`~lab.mpc.mpc_report`, drawing with
:mod:`~lab.mpc.mpc_figures`).

Imports lab.protocol, lab.control, lab.sim (the world and the task's object), lab.report (the
outcome metrics and the page) and lab.logs (its MCAP); only the CLI and the bench scripts use it.
"""
