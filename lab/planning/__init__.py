"""Planning a protocol's experiment with the lab around it: the task's physics check run inside
planning and the gate every tracking command passes a plan through
(:mod:`~lab.planning.plan_check`), the solved-plan cache (:mod:`~lab.planning.plan_cache`),
the validation of every file a command will use before anything runs
(:mod:`~lab.planning.preflight`: protocol, URDF, calibration, plan files) and a protocol's
experiment planned and simulated, with the restitution ablation of §6.2
(:mod:`~lab.planning.experiment`).

Imports lab.protocol, lab.sim (the check simulates) and lab.system; used by the commands, the
runner and the sweeps.  lab.sim never imports this package.
"""
